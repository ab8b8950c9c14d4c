"""Where the page's data comes from: the running service's own state, or the Zenoh bus.

`ServiceFeed` reads the service in its own process (twin state, order book, controller
queue, the scheduler's look-ahead when one is wired); `BusFeed` rebuilds the same view from
`P/twin/state`, `P/orders/*/status` and `P/schedule` on a Zenoh session (a replay, or a
page beside a cell that runs elsewhere). Both answer the same four questions.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Protocol

import msgspec
import zenoh

from plant_bridge.keys import Keys
from plant_bridge.session import undeclare
from plant_bridge.ui.gantt import QueuedShoe, operations_from_schedule

__all__ = ["Feed", "ServiceFeed", "BusFeed"]

log = logging.getLogger(__name__)


class Feed(Protocol):
    def twin(self) -> tuple[int, dict[str, Any] | None]:
        """(a token that changes with the state, the twin snapshot or None before the first)."""

    def orders(self) -> tuple[int, list[dict[str, Any]]]:
        """(a token that changes with any order's status, every order's latest status)."""

    def queue(self) -> list[QueuedShoe] | None:
        """The controller's remaining work, or None where it is not known."""

    def planned(self) -> list[dict[str, Any]] | None:
        """The scheduler's operations ahead (absolute times), or None."""


class ServiceFeed:
    """The service's own objects, read in place (no decoding, no copies of the bus traffic)."""

    def __init__(self, service: Any) -> None:
        self.service = service
        self._sched_failed = False

    def twin(self) -> tuple[int, dict[str, Any] | None]:
        state = self.service.state
        return state.version, state.snapshot(self.service.clock.now())

    def orders(self) -> tuple[int, list[dict[str, Any]]]:
        """Every order's status as `get P/orders/**` answers it; the token follows its content.

        The token hashes every field but `ts` (which is the time of asking), shoes
        included: a shoe moving on to its next step or storage within one order state
        changes it, as every put on `P/orders/<id>/status` does.
        """
        statuses = self.service.book.statuses()
        token = hash(tuple((st.order_id, st.state, st.reason, tuple(st.shoes), st.plan, st.plan_hash, st.priority,
                            st.due, st.predicted_finish) for st in statuses))
        return token, [msgspec.to_builtins(st) for st in statuses]

    def queue(self) -> list[QueuedShoe] | None:
        ctl = getattr(self.service, "controller", None)
        if ctl is None:
            return None
        out = []
        for r in list(ctl.shoes.values()):
            if r.state in ("finished", "failed", "cancelled"):
                continue
            dries = tuple(v.dry_s for v in r.visits[r.next_visit:])
            out.append(QueuedShoe(r.shoe_id, r.state, r.priority, r.seq, r.ready_at, dries))
        return out

    def planned(self) -> list[dict[str, Any]] | None:
        for owner in (getattr(self.service, "dispatcher", None), getattr(self.service, "scheduler", None),
                      getattr(getattr(self.service, "controller", None), "dispatcher", None)):
            plan_ahead = getattr(owner, "plan_ahead", None)
            if plan_ahead is None or self._sched_failed:
                continue
            try:
                return operations_from_schedule(plan_ahead())
            except Exception as e:  # noqa: BLE001 - the page falls back to the queue
                log.warning("plan_ahead failed, showing the controller's queue: %s", e)
                self._sched_failed = True
        return None


class BusFeed:
    """The view rebuilt from Zenoh: the twin state, order statuses and the schedule as published."""

    def __init__(self, session: zenoh.Session | None, keys: Keys) -> None:
        self.session = session
        self.keys = keys
        self._lock = threading.Lock()
        self._twin_bytes: bytes | None = None
        self._twin_token = 0
        self._twin_cache: tuple[int, dict[str, Any] | None] = (-1, None)
        self._orders: dict[str, dict[str, Any]] = {}
        self._orders_token = 0
        self._schedule: Any = None
        self._subs: list[Any] = []
        self.received = 0

    def start(self) -> None:
        s = self.session
        assert s is not None, "a BusFeed without a session is fed by on_twin_bytes / on_status_bytes"
        self._subs = [
            s.declare_subscriber(self.keys.twin_state, self._on_twin),
            s.declare_subscriber(self.keys.order_status_all, self._on_status),
            s.declare_subscriber(self.keys.schedule, self._on_schedule),
        ]

    def stop(self) -> None:
        undeclare(*self._subs)
        self._subs = []

    def reset(self) -> None:
        """Forget everything seen (a replay seeks back)."""
        with self._lock:
            self._orders.clear()
            self._orders_token += 1
            self._schedule = None

    # ------------------------------------------------------------------ in
    def on_twin_bytes(self, payload: bytes) -> None:
        with self._lock:
            self._twin_bytes = payload
            self._twin_token += 1
            self.received += 1

    def on_status_bytes(self, payload: bytes) -> None:
        try:
            st = msgspec.json.decode(payload)
        except msgspec.DecodeError:
            return
        if isinstance(st, dict) and isinstance(st.get("order_id"), str):
            with self._lock:
                self._orders[st["order_id"]] = st
                self._orders_token += 1

    def _on_twin(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.on_twin_bytes(sample.payload.to_bytes())

    def _on_status(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.on_status_bytes(sample.payload.to_bytes())

    def _on_schedule(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            sched = msgspec.json.decode(sample.payload.to_bytes())
        except msgspec.DecodeError:
            return
        with self._lock:
            self._schedule = sched

    # ------------------------------------------------------------------ out
    def twin(self) -> tuple[int, dict[str, Any] | None]:
        with self._lock:
            token, payload = self._twin_token, self._twin_bytes
        if token == self._twin_cache[0]:
            return self._twin_cache
        snap = None
        if payload is not None:
            try:
                snap = msgspec.json.decode(payload)
            except msgspec.DecodeError:
                snap = None
        self._twin_cache = (token, snap if isinstance(snap, dict) else None)
        return self._twin_cache

    def orders(self) -> tuple[int, list[dict[str, Any]]]:
        with self._lock:
            return self._orders_token, list(self._orders.values())

    def queue(self) -> list[QueuedShoe] | None:
        return None

    def planned(self) -> list[dict[str, Any]] | None:
        with self._lock:
            sched = self._schedule
        ops = operations_from_schedule(sched)
        return ops or None
