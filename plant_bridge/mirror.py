"""The mirror: every `P/io/**` signal into the twin's state and world; `P/twin/state` out.

Signals are applied to the twin's state on the transport's thread as they arrive (the fast
path); what they do to the PyBullet world (joints, a shoe gripped or put down, a shoe's mesh
loaded) is handed to the world's own thread, so a mesh being built never delays the next
signal; a publisher thread puts the twin state whenever it changed, coalescing bursts, and at
least at 1 Hz. `P/twin/state` is also a queryable that answers with the current snapshot.
"""

from __future__ import annotations

import logging
import math
import queue
import reprlib
import threading
import time
from collections.abc import Callable
from typing import Any

import msgspec
import zenoh

from plant_bridge.clock import SimClock
from plant_bridge.keys import Keys
from plant_bridge.messages import encode
from plant_bridge.session import JSON, Bus, undeclare
from twin.state import TwinState
from twin.world import TwinWorld

__all__ = ["Mirror", "ShoeLoader", "signal_type_error"]

log = logging.getLogger(__name__)

# A function giving the mesh of a shoe the twin has not loaded yet: (vertices, faces, cache key) or None.
ShoeLoader = Callable[[str], "tuple[Any, Any, tuple] | None"]


class _Signal(msgspec.Struct):
    value: Any = None
    ts: float = 0.0


_decoder = msgspec.json.Decoder(_Signal)


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _str_or_null(v: Any) -> bool:
    return v is None or isinstance(v, str)


# The signals the cell acts on (twin, controller) and what their values must be; a value of the
# wrong type is refused and the last good one stays. Every other signal is kept as it comes.
_TYPED: dict[tuple[str, str], tuple[Callable[[Any], bool], str]] = {
    ("robot", "joints"): (lambda v: isinstance(v, list) and len(v) == 6 and all(_finite(x) for x in v),
                          "a list of 6 finite numbers (radians)"),
    ("robot", "busy"): (lambda v: isinstance(v, bool), "true or false"),
    ("robot", "tool"): (_str_or_null, "a tool name or null"),
    ("robot", "command"): (_str_or_null, "a command name or null"),
    ("robot", "holding"): (_str_or_null, "a shoe id or null"),
    ("robot", "placed"): (lambda v: isinstance(v, dict) and isinstance(v.get("shoe_id"), str)
                          and isinstance(v.get("location"), str), '{"shoe_id": str, "location": str}'),
    ("scada", "shoe_at_transfer"): (_str_or_null, "a shoe id or null"),
    ("scada", "line_running"): (lambda v: isinstance(v, bool), "true or false"),
    ("scada", "ready_to_receive"): (lambda v: isinstance(v, bool), "true or false"),
}
_TYPED_SUFFIX: dict[tuple[str, str], tuple[Callable[[Any], bool], str]] = {
    ("plc", ".contact_work_kj"): (_finite, "a finite number (kJ)"),
}


def signal_type_error(device: str, signal: str, value: Any) -> str | None:
    """Why `value` cannot be the value of a signal the cell acts on, or None."""
    check = _TYPED.get((device, signal))
    if check is None:
        check = next((c for (d, suffix), c in _TYPED_SUFFIX.items() if d == device and signal.endswith(suffix)), None)
    if check is None or check[0](value):
        return None
    return f"{device}/{signal} must be {check[1]}, got {reprlib.repr(value)}"


class Mirror:
    def __init__(
        self,
        bus: Bus,
        state: TwinState,
        world: TwinWorld | None,
        shoe_loader: ShoeLoader | None = None,
        heartbeat_s: float = 1.0,
        coalesce_s: float = 0.02,
    ) -> None:
        self.bus = bus
        self.keys: Keys = bus.keys
        self.clock: SimClock = bus.clock
        self.state = state
        self.world = world
        self.shoe_loader = shoe_loader
        self.heartbeat_s = heartbeat_s
        # changes closer together than this go out in one state (its latest): at 10,000 signal changes
        # a second the state is not encoded 10,000 times, and no change waits longer than this
        self.coalesce_s = coalesce_s
        self.signals_applied = 0
        self.signals_refused = 0
        self._dirty = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish_loop, name="twin-state-publisher", daemon=True)
        self._effects: queue.SimpleQueue[list[tuple[str, Any]] | None] = queue.SimpleQueue()
        self._world_thread = threading.Thread(target=self._world_loop, name="twin-world", daemon=True)
        self.world_idle = threading.Event()  # set whenever the world has caught up with every signal
        self.world_idle.set()
        self._pending = 0
        self._pending_lock = threading.Lock()
        self._sub: zenoh.Subscriber | None = None
        self._queryable: zenoh.Queryable | None = None
        self._pub: zenoh.Publisher | None = None
        self._last_refusal: dict[str, float] = {}
        # `get P/twin/state` is answered once the whole service is up (orders are taken): a client that
        # sees the twin can push orders
        self.answering = threading.Event()

    # ------------------------------------------------------------------ life cycle
    def start(self, answer_now: bool = True) -> None:
        """Mirror and publish from now on; answer `get` now, or once `answering` is set."""
        if answer_now:
            self.answering.set()
        session = self.bus.session
        self._pub = session.declare_publisher(self.keys.twin_state, encoding=JSON)
        self._sub = session.declare_subscriber(self.keys.io_all, self._on_sample)
        self._queryable = session.declare_queryable(self.keys.twin_state, self._on_query)
        self._thread.start()
        if self.world is not None:
            self._world_thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._dirty.set()
        self._effects.put(None)
        for t in (self._thread, self._world_thread):
            if t.is_alive():
                t.join(timeout=2.0)
        undeclare(self._sub, self._queryable, self._pub)

    # ------------------------------------------------------------------ signals in
    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            return
        key = str(sample.key_expr)
        parts = self.keys.split_io(key)
        if parts is None:
            return
        device, signal = parts
        try:
            sig = _decoder.decode(sample.payload.to_bytes())
            ts = float(sig.ts)
            if not math.isfinite(ts):
                raise ValueError("ts is not finite")
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as e:
            self._refuse(key, f'a signal must be {{"value": ..., "ts": <unix seconds>}}: {e}')
            return
        self.apply(device, signal, sig.value, ts)

    def apply(self, device: str, signal: str, value: Any, ts: float) -> None:
        """Mirror one signal into the state and the world (a value of the wrong type is refused)."""
        wrong = signal_type_error(device, signal, value)
        if wrong is not None:
            self._refuse(self.keys.io(device, signal), wrong)
            return
        effects = self.state.apply_io(device, signal, value, ts)
        self.signals_applied += 1
        if effects and self.world is not None:
            with self._pending_lock:
                self._pending += 1
                self.world_idle.clear()
            self._effects.put(effects)
        self._dirty.set()

    def _world_loop(self) -> None:
        """The world follows the signals in order; of a run of joint samples only the newest is drawn."""
        while True:
            batch = [self._effects.get()]
            while True:
                try:
                    batch.append(self._effects.get_nowait())
                except queue.Empty:
                    break
            if any(b is None for b in batch):
                return
            flat = [e for effects in batch if effects is not None for e in effects]
            last_joints = max((i for i, (kind, _) in enumerate(flat) if kind == "joints"), default=-1)
            last_other = max((i for i, (kind, _) in enumerate(flat) if kind != "joints"), default=-1)
            flat = [e for i, e in enumerate(flat) if e[0] != "joints" or i == last_joints or i < last_other]
            try:
                self._apply_effects(flat)
            except Exception as e:  # noqa: BLE001 - a bad signal must not stop the mirror
                log.warning("twin world refused %s: %s", [k for k, _ in flat], e)
            with self._pending_lock:
                self._pending -= len(batch)
                if self._pending == 0:
                    self.world_idle.set()

    def _apply_effects(self, effects: list[tuple[str, Any]]) -> None:
        world = self.world
        assert world is not None
        for kind, data in effects:
            if kind == "joints":
                world.set_joints(data)
            elif kind == "attach":
                self._ensure_shoe(data)
                world.attach(data)
            elif kind == "place":
                shoe_id, location = data
                if location not in ("out", "line"):
                    self._ensure_shoe(shoe_id)
                world.place(shoe_id, location)

    def _ensure_shoe(self, shoe_id: str) -> None:
        assert self.world is not None
        if self.world.has_shoe(shoe_id) or self.shoe_loader is None:
            return
        loaded = self.shoe_loader(shoe_id)
        if loaded is not None:
            vertices, faces, key = loaded
            self.world.add_shoe(shoe_id, vertices, faces, key)

    def _refuse(self, key: str, reason: str) -> None:
        self.signals_refused += 1
        now = time.monotonic()
        if now - self._last_refusal.get(key, -1e9) > 5.0:  # at most one event per key per 5 s
            self._last_refusal[key] = now
            self.bus.event("warning", f"signal {self.keys.relative(key)} refused: {reason}", code="bad-signal",
                           source="mirror")

    # ------------------------------------------------------------------ state out
    def notify(self) -> None:
        """Publish soon: the controller changed something the twin shows."""
        self._dirty.set()

    def snapshot_bytes(self) -> bytes:
        return encode(self.state.snapshot(self.clock.now()))

    def _publish_loop(self) -> None:
        last = 0.0
        while not self._stop.is_set():
            fired = self._dirty.wait(timeout=self.heartbeat_s)
            self._dirty.clear()
            if self._stop.is_set():
                break
            now = time.monotonic()
            if not fired and now - last < self.heartbeat_s * 0.9:
                continue
            if fired and now - last < self.coalesce_s:
                self._stop.wait(last + self.coalesce_s - now)  # what comes meanwhile rides along
                self._dirty.clear()
                now = time.monotonic()
            try:
                assert self._pub is not None
                self._pub.put(self.snapshot_bytes())
                last = now
            except Exception as e:  # noqa: BLE001 - keep publishing
                log.warning("twin state publish failed: %s", e)

    def _on_query(self, query: zenoh.Query) -> None:
        if not self.answering.is_set():
            return  # still starting: no reply (the caller's get times out and asks again)
        try:
            query.reply(self.keys.twin_state, self.snapshot_bytes(), encoding=JSON)
        except Exception as e:  # noqa: BLE001
            log.warning("twin state query failed: %s", e)
