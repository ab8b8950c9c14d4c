"""`finishing-cell up --foxglove PORT`: the live cell in Foxglove, over its WebSocket protocol.

The server is foxglove-sdk's (`foxglove.start_server`, its own `foxglove.Context`, so nothing else
in the process logs to it). It publishes the channels a recording has, from the same code:

- every `P/**` key as a JSON channel with its flat JSON Schema (`plant_bridge.recording_schemas`,
  the same `RawChannels` the recorder uses), the payload as it came;
- the Foxglove channels derived from them (`FoxgloveChannels`: `/cell/transforms`, `/cell/scene`,
  `/cell/log`, `/cell/signals/...`), protobuf with Foxglove's own schemas.

Samples are queued on Zenoh's thread and published by one thread of this server (the 3D
derivation runs there, and only while a client subscribes to a 3D channel). A channel is advertised
when its first message comes (the 3D channels and the log from the start); the scene goes out at
least every `scene_every_s`, so a client that subscribes late draws the cell within that time.

foxglove-sdk 0.30 speaks the protocol under its subprotocol name `foxglove.sdk.v1` (the same
messages as `foxglove.websocket.v1`): Foxglove and Lichtblick releases that know it connect.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import foxglove
import zenoh

from plant_bridge.keys import Keys
from plant_bridge.recording_schemas import ChannelSchema, RawChannels
from plant_bridge.session import undeclare
from plant_bridge.ui.foxglove import SCENE_SCHEMA, TOPIC_SCENE, TOPIC_TRANSFORMS, TRANSFORMS_SCHEMA
from plant_bridge.ui.foxglove_channels import LOG_SCHEMA, TOPIC_LOG, FoxgloveChannels
from twin.cell import Cell

__all__ = ["FoxgloveLive", "FoxgloveLiveError"]

log = logging.getLogger(__name__)

QUEUE_MAX = 20_000  # samples waiting to be published; past it the oldest go (counted in `dropped`)


class FoxgloveLiveError(OSError):
    """The live Foxglove server cannot start (a port taken, a host that is not this machine's)."""

    def __init__(self, host: str, port: int, reason: str) -> None:
        super().__init__(f"the Foxglove server cannot listen on {host}:{port}: {reason}")
        self.host, self.port, self.reason = host, port, reason


class FoxgloveLive:
    def __init__(self, session: zenoh.Session, keys: Keys, cell: Cell, port: int, host: str = "127.0.0.1",
                 scene_every_s: float = 2.0) -> None:
        self.session = session
        self.keys = keys
        self.host = host
        self.requested_port = port
        self.name = f"finishing-cell {cell.cell_id}"
        self.derive = FoxgloveChannels(keys, cell, scene_every_s=scene_every_s)
        self._ctx = foxglove.Context()
        self._server: foxglove.WebSocketServer | None = None
        self._raw: RawChannels[foxglove.Channel] = RawChannels(keys, self._open)
        self._derived: dict[str, foxglove.Channel] = {}
        self._queue: deque[tuple[str, bytes, int]] = deque(maxlen=QUEUE_MAX)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="foxglove-live", daemon=True)
        self._sub: zenoh.Subscriber | None = None
        self.published = 0
        self.received = 0

    # ------------------------------------------------------------------ life cycle
    @property
    def port(self) -> int:
        """The port it listens on (the one the system chose for port 0)."""
        return self._server.port if self._server is not None else self.requested_port

    def start(self) -> None:
        try:
            self._server = foxglove.start_server(name=self.name, host=self.host, port=self.requested_port,
                                                 context=self._ctx)
        except RuntimeError as e:  # the SDK's FoxgloveError, e.g. "Failed to bind port: Address already in use"
            raise FoxgloveLiveError(self.host, self.requested_port, str(e).removeprefix("FoxgloveError: ")) from None
        for topic, schema in ((TOPIC_TRANSFORMS, TRANSFORMS_SCHEMA), (TOPIC_SCENE, SCENE_SCHEMA),
                              (TOPIC_LOG, LOG_SCHEMA)):
            self._derived[topic] = self._open(topic, schema)
        self._thread.start()
        self._sub = self.session.declare_subscriber(self.keys.all, self._on_sample)
        log.info("Foxglove server on ws://%s:%d", self.host, self.port)

    def stop(self) -> None:
        undeclare(self._sub)
        self._sub = None
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        if self._server is not None:
            self._server.stop()
            self._server = None

    @property
    def dropped(self) -> int:
        return max(0, self.received - self.published - len(self._queue))

    # ------------------------------------------------------------------ publishing
    def _open(self, topic: str, schema: ChannelSchema | None) -> foxglove.Channel:
        if schema is None:
            return foxglove.Channel(topic, message_encoding="json", context=self._ctx)
        return foxglove.Channel(topic, schema=foxglove.Schema(name=schema.name, encoding=schema.encoding,
                                                              data=schema.data),
                                message_encoding=schema.message_encoding, context=self._ctx)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            payload = b'{"deleted": true}'
        else:
            payload = sample.payload.to_bytes()
        self.received += 1
        self._queue.append((str(sample.key_expr), payload, time.time_ns()))
        self._wake.set()

    def _wanted(self, topic: str) -> bool:
        ch = self._derived.get(topic)
        return ch is None or ch.has_sinks()

    def _publish(self, key: str, payload: bytes, t_ns: int) -> None:
        self._raw.channel(key, payload).log(payload, log_time=t_ns)
        for topic, schema, data in self.derive(key, payload, t_ns, self._wanted):
            ch = self._derived.get(topic)
            if ch is None:
                ch = self._derived[topic] = self._open(topic, schema)
            ch.log(data, log_time=t_ns)
        self.published += 1

    def _loop(self) -> None:
        q = self._queue
        while not self._stop.is_set():
            self._wake.wait(timeout=0.5)
            self._wake.clear()
            while q and not self._stop.is_set():
                key, payload, t_ns = q.popleft()
                try:
                    self._publish(key, payload, t_ns)
                except Exception as e:  # noqa: BLE001 - one bad message must not end the live view
                    log.warning("foxglove: %s: %s", key, e)
