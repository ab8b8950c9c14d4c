"""MES order intake (CONTRACT.md section 2): validation, idempotency, amendment, cancellation, status.

`OrderBook` keeps every order the cell knows with its status history, publishes each status
on `P/orders/<id>/status` and answers `get` on `P/orders/**`, one reply per order.
`Intake` turns MES puts and deletes on `P/mes/orders/<id>` into book entries and tells the
controller what changed. Anything malformed is answered with a reason, and nothing else changes.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec
import zenoh

from plant_bridge.keys import valid_order_id
from plant_bridge.messages import (
    TERMINAL_STATES,
    Order,
    OrderError,
    OrderStatus,
    ShoeStatus,
    decode_order,
    encode,
)
from plant_bridge.session import JSON, Bus, undeclare
from plant_bridge.store import Store

__all__ = ["OrderRecord", "OrderBook", "Intake", "OrderValidator"]

log = logging.getLogger(__name__)

# Checks an order against the cell (models, plans, meshes); returns (plan name, plan hash) or raises OrderError.
OrderValidator = Callable[[Order], "tuple[str | None, str | None]"]


@dataclass
class OrderRecord:
    order: Order | None
    content: bytes  # canonical encoding of the order, for idempotent re-puts
    state: str
    reason: str | None = None
    plan_name: str | None = None
    plan_hash: str | None = None
    shoes: dict[str, ShoeStatus] = field(default_factory=dict)
    history: list[dict[str, Any]] = field(default_factory=list)
    entered: bool = False  # a shoe of this order has entered the cell
    seq: int = 0  # arrival order
    predicted_finish: float | None = None  # the schedule's forecast [unix s] (`forecast.DueWatch`)

    def status(self, order_id: str, ts: float) -> OrderStatus:
        return OrderStatus(
            order_id=order_id,
            state=self.state,
            reason=self.reason,
            shoes=list(self.shoes.values()),
            ts=ts,
            plan=self.plan_name,
            plan_hash=self.plan_hash,
            priority=self.order.priority if self.order else 0,
            due=self.order.due if self.order else None,
            predicted_finish=None if self.state in TERMINAL_STATES else self.predicted_finish,
        )


class OrderBook:
    """Every order the cell knows, with its latest status and its history."""

    def __init__(self, bus: Bus, on_state: Callable[[str, str], None] | None = None,
                 store: Store | None = None) -> None:
        self.bus = bus
        self.store = store
        self.records: dict[str, OrderRecord] = {}
        self.lock = threading.RLock()
        self.on_state = on_state
        self._seq = 0
        self._queryable: zenoh.Queryable | None = None

    def start(self) -> None:
        self._queryable = self.bus.session.declare_queryable(self.bus.keys.orders_any, self._on_query)

    def stop(self) -> None:
        undeclare(self._queryable)

    def get(self, order_id: str) -> OrderRecord | None:
        with self.lock:
            return self.records.get(order_id)

    def add(self, order_id: str, record: OrderRecord) -> OrderRecord:
        with self.lock:
            self._seq += 1
            record.seq = self._seq
            self.records[order_id] = record
        self.publish(order_id)
        return record

    def set_state(self, order_id: str, state: str, reason: str | None = None, **fields: Any) -> None:
        with self.lock:
            rec = self.records[order_id]
            if rec.state in TERMINAL_STATES and state != rec.state and rec.state != "rejected":
                log.warning("order %s is %s; refusing to set %s", order_id, rec.state, state)
                return
            rec.state = state
            rec.reason = reason
            for k, v in fields.items():
                setattr(rec, k, v)
        self.publish(order_id)

    def set_forecast(self, order_id: str, finish: float | None) -> bool:
        """The schedule's predicted finish of an order still to finish; published. False: no such order."""
        with self.lock:
            rec = self.records.get(order_id)
            if rec is None or rec.state in TERMINAL_STATES:
                return False
            rec.predicted_finish = finish
        self.publish(order_id)
        return True

    def set_shoe(self, order_id: str, shoe: ShoeStatus, publish: bool = True) -> None:
        with self.lock:
            rec = self.records.get(order_id)
            if rec is None:
                return
            rec.shoes[shoe.shoe_id] = shoe
        if publish:
            self.publish(order_id)

    def publish(self, order_id: str) -> OrderStatus:
        """Store the order's status, then announce it on `P/orders/<id>/status`."""
        with self.lock:
            rec = self.records[order_id]
            st = rec.status(order_id, self.bus.clock.now())
            if not rec.history or rec.history[-1]["state"] != st.state or rec.history[-1]["reason"] != st.reason:
                rec.history.append({"state": st.state, "reason": st.reason, "ts": st.ts})
            if self.store is not None:
                self.store.save_order(order_id, rec.content, rec.state, rec.reason, rec.plan_name, rec.plan_hash,
                                      rec.entered, rec.seq, [msgspec.to_builtins(s) for s in rec.shoes.values()],
                                      st.ts)
        self.bus.put(self.bus.keys.order_status(order_id), st)
        if self.on_state is not None:
            self.on_state(order_id, st.state)
        return st

    def restore(self) -> list[str]:
        """Rebuild the book from the store after a restart; returns the order ids, oldest first."""
        if self.store is None:
            return []
        ids = []
        with self.lock:
            for so in self.store.orders():
                order = msgspec.json.decode(so.content, type=Order) if so.content and so.state != "rejected" else None
                shoes = {s["shoe_id"]: msgspec.convert(s, ShoeStatus) for s in so.shoes}
                rec = OrderRecord(order=order, content=so.content, state=so.state, reason=so.reason,
                                  plan_name=so.plan_name, plan_hash=so.plan_hash, shoes=shoes, entered=so.entered,
                                  seq=so.seq, history=self.store.history(so.order_id))
                self.records[so.order_id] = rec
                self._seq = max(self._seq, so.seq)
                ids.append(so.order_id)
        return ids

    def statuses(self) -> list[OrderStatus]:
        now = self.bus.clock.now()
        with self.lock:
            return [rec.status(oid, now) for oid, rec in self.records.items()]

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            for st in self.statuses():
                key = self.bus.keys.order_status(st.order_id)
                if zenoh.KeyExpr(key).intersects(query.key_expr):
                    query.reply(key, encode(st), encoding=JSON)
        except Exception as e:  # noqa: BLE001
            log.warning("orders query failed: %s", e)


class Intake:
    """MES puts and deletes on `P/mes/orders/<id>`, decided against the book."""

    def __init__(
        self,
        book: OrderBook,
        validate: OrderValidator,
        on_new: Callable[[str], None],
        on_cancel: Callable[[str], None],
    ) -> None:
        self.book = book
        self.bus = book.bus
        self.validate = validate
        self.on_new = on_new
        self.on_cancel = on_cancel

    def handle(self, key: str, kind: str, payload: bytes) -> None:
        """Entry point for every sample under `P/mes/orders/**` (runs on the service loop)."""
        order_id = self.bus.keys.order_id_from_mes_key(key)
        if not valid_order_id(order_id):
            self.bus.event(
                "alarm",
                f"order key {self.bus.keys.relative(key)!r} refused: an order id is 1 to 64 of "
                "A-Z a-z 0-9 . _ -",
                code="bad-order-key",
                source="orders",
            )
            return
        try:
            if kind == "delete":
                self._cancel(order_id)
            else:
                self._put(order_id, payload)
        except Exception as e:  # noqa: BLE001 - an order must never stop the cell
            log.exception("order %s", order_id)
            self.bus.event("alarm", f"order {order_id}: internal error: {e}", code="internal", order_id=order_id,
                           source="orders")

    # ------------------------------------------------------------------ put
    def _put(self, order_id: str, payload: bytes) -> None:
        known = self.book.get(order_id)
        try:
            order = decode_order(payload)
            if order.order_id != order_id:
                raise OrderError(f"order_id {order.order_id!r} in the payload does not match the key's {order_id!r}")
            content = msgspec.json.encode(order)
        except OrderError as e:
            self._refuse(order_id, known, str(e))
            return

        if known is not None and known.state != "rejected":
            if known.content == content:
                self.book.publish(order_id)  # idempotent: say the status again, change nothing
                return
            if known.entered or known.state in TERMINAL_STATES:
                self.bus.event(
                    "warning",
                    f"amendment of order {order_id} refused: it is {known.state}"
                    + (" and its shoes have entered the cell" if known.entered else ""),
                    code="amend-refused",
                    order_id=order_id,
                    source="orders",
                )
                return
            self.on_cancel(order_id)  # stop planning the old content
            self.bus.event("info", f"order {order_id} amended", code="amended", order_id=order_id, source="orders")

        try:
            plan_name, plan_hash = self.validate(order)
        except OrderError as e:
            self._refuse(order_id, known, str(e), content=content)
            return
        shoes = {
            sid: ShoeStatus(shoe_id=sid, step="waiting", side="right" if sid.endswith("-R") else "left",
                            location="line")
            for sid in order.shoe_ids()
        }
        self.book.add(order_id, OrderRecord(order=order, content=content, state="accepted", plan_name=plan_name,
                                            plan_hash=plan_hash, shoes=shoes))
        self.bus.event("info", f"order {order_id} accepted ({len(shoes)} shoe(s), plan {plan_name or 'plan_text'})",
                       code="accepted", order_id=order_id, source="orders")
        self.on_new(order_id)

    def _refuse(self, order_id: str, known: OrderRecord | None, reason: str, content: bytes = b"") -> None:
        if known is not None and known.state != "rejected":
            # the order stays as it was; only the MES hears why the new content was refused
            self.bus.event("alarm", f"order {order_id}: new content refused: {reason}", code="rejected",
                           order_id=order_id, source="orders")
            return
        self.book.add(order_id, OrderRecord(order=None, content=content, state="rejected", reason=reason))
        self.bus.event("alarm", f"order {order_id} rejected: {reason}", code="rejected", order_id=order_id,
                       source="orders")

    # ------------------------------------------------------------------ delete
    def _cancel(self, order_id: str) -> None:
        known = self.book.get(order_id)
        if known is None:
            self.bus.event("warning", f"cancel of unknown order {order_id} ignored", code="cancel-unknown",
                           order_id=order_id, source="orders")
            return
        if known.entered or known.state in TERMINAL_STATES:
            self.bus.event("warning", f"cancel of order {order_id} refused: it is {known.state}"
                           + (" and its shoes have entered the cell" if known.entered else ""),
                           code="cancel-refused", order_id=order_id, source="orders")
            return
        self.on_cancel(order_id)
        self.book.set_state(order_id, "cancelled", "cancelled by the MES")
        self.bus.event("info", f"order {order_id} cancelled", code="cancelled", order_id=order_id, source="orders")
