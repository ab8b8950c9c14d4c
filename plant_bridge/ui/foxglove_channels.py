"""The Foxglove channels derived from the cell's own messages, for recordings and the live server.

From each message on `P/**` (one place, used by `Recorder` and by `FoxgloveLive`):

- `P/twin/state` -> `/cell/transforms` (`foxglove.FrameTransforms`) and `/cell/scene`
  (`foxglove.SceneUpdate`), by `FoxgloveRecording`;
- `P/events` -> `/cell/log` (`foxglove.Log`): `message` the event's text, `name` its source, `file`
  its code, `timestamp` its `ts`, `level` from its severity (info: INFO, warning: WARNING,
  alarm: ERROR, anything else: UNKNOWN);
- `P/io/<device>/<signal>` holding a number or a boolean -> `/cell/signals/<device>/<signal>` (the
  dots of the signal's name become `/`), `google.protobuf.DoubleValue`: `value` the number (a
  boolean as 0 or 1), log time the time it arrived; a list of at most 16 numbers (the robot's
  joints) -> `/cell/signals/<device>/<signal>/<i>`, one channel an element.

The Plot panel plots `/cell/signals/plc/hard-brush/speed_rpm.value` against the log time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import msgspec
from foxglove_schemas_protobuf.Log_pb2 import Log
from google.protobuf.timestamp_pb2 import Timestamp
from google.protobuf.wrappers_pb2 import DoubleValue

from plant_bridge.keys import Keys
from plant_bridge.recording_schemas import ChannelSchema
from plant_bridge.ui.foxglove import Derived, FoxgloveRecording
from twin.cell import Cell

__all__ = ["FoxgloveChannels", "TOPIC_LOG", "SIGNALS", "LOG_SCHEMA", "SIGNAL_SCHEMA", "LOG_LEVELS", "signal_topic"]

TOPIC_LOG = "/cell/log"
SIGNALS = "/cell/signals"
LOG_SCHEMA = ChannelSchema.protobuf(Log)
SIGNAL_SCHEMA = ChannelSchema.protobuf(DoubleValue)
LOG_LEVELS: dict[str, int] = {"info": Log.Level.INFO, "warning": Log.Level.WARNING, "alarm": Log.Level.ERROR}
MAX_LIST = 16  # a longer list of numbers is not split into signals


def signal_topic(device: str, signal: str) -> str:
    return f"{SIGNALS}/{device}/{signal.replace('.', '/')}"


def _number(v: Any) -> float | None:
    if isinstance(v, bool):
        return 1.0 if v else 0.0
    if isinstance(v, (int, float)) and math.isfinite(v):
        return float(v)
    return None


def _stamp_s(ts: Any, fallback_ns: int) -> Timestamp:
    t_ns = int(float(ts) * 1e9) if isinstance(ts, (int, float)) and not isinstance(ts, bool) and math.isfinite(ts) \
        and ts >= 0 else fallback_ns
    return Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)


class FoxgloveChannels:
    """`(key, payload, log time [ns], wanted) -> [Derived]`: the Foxglove messages one cell message makes."""

    def __init__(self, keys: Keys, cell: Cell, scene_every_s: float = 10.0) -> None:
        self.keys = keys
        self.three_d = FoxgloveRecording(cell, scene_every_s=scene_every_s)

    def __call__(self, key: str, payload: bytes, t_ns: int,
                 wanted: Callable[[str], bool] | None = None) -> list[Derived]:
        if key == self.keys.twin_state:
            return self.three_d(payload, t_ns, wanted)
        if key == self.keys.events:
            return self._log(payload, t_ns)
        io = self.keys.split_io(key)
        if io is not None:
            return self._signals(*io, payload)
        return []

    @staticmethod
    def _decode(payload: bytes) -> dict[str, Any] | None:
        try:
            msg = msgspec.json.decode(payload)
        except msgspec.DecodeError:
            return None
        return msg if isinstance(msg, dict) else None

    def _log(self, payload: bytes, t_ns: int) -> list[Derived]:
        ev = self._decode(payload)
        if ev is None:
            return []
        code = ev.get("code")
        level = LOG_LEVELS.get(str(ev.get("severity")), Log.Level.UNKNOWN)
        log = Log(timestamp=_stamp_s(ev.get("ts"), t_ns), level=level, message=str(ev.get("message", "")),
                  name=str(ev.get("source", "")), file=str(code) if code is not None else "")
        return [(TOPIC_LOG, LOG_SCHEMA, log.SerializeToString())]

    def _signals(self, device: str, signal: str, payload: bytes) -> list[Derived]:
        msg = self._decode(payload)
        if msg is None:
            return []
        value = msg.get("value")
        x = _number(value)
        if x is not None:
            return [(signal_topic(device, signal), SIGNAL_SCHEMA, DoubleValue(value=x).SerializeToString())]
        if isinstance(value, list) and 0 < len(value) <= MAX_LIST and not any(isinstance(v, bool) for v in value):
            xs = [_number(v) for v in value]
            if all(v is not None for v in xs):
                base = signal_topic(device, signal)
                return [(f"{base}/{i}", SIGNAL_SCHEMA, DoubleValue(value=v).SerializeToString())
                        for i, v in enumerate(xs)]
        return []
