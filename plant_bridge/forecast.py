"""The schedule's forecast in the orders' status, and a late order announced as soon as it is predicted.

Each new look-ahead plan gives every order it covers whole a predicted finish (`ScheduledDispatcher.
forecast`, unix seconds). `DueWatch.update` puts it in the order's status (`predicted_finish`, published
when it moves by `min_change_s` or more) and compares it with the order's `due`:

- predicted after its due time: a `warning` on `P/events`, code `order-late`, with the order id, once;
- predicted on time again later: an `info`, code `order-on-time` (a later slip is announced again).

An order that finishes leaves the watch (its status then carries the true finish in `ts`).
"""

from __future__ import annotations

import datetime as dt
import threading
from collections.abc import Mapping

from plant_bridge.orders import TERMINAL_STATES, OrderBook
from plant_bridge.session import Bus

__all__ = ["DueWatch"]


def _clock(ts: float) -> str:
    return dt.datetime.fromtimestamp(ts, dt.UTC).strftime("%H:%M:%S UTC")


class DueWatch:
    def __init__(self, book: OrderBook, bus: Bus, min_change_s: float = 30.0) -> None:
        self.book = book
        self.bus = bus
        self.min_change_s = min_change_s
        self.late: set[str] = set()  # orders announced late (and not on time again since)
        self.announced = 0
        self._lock = threading.Lock()

    def update(self, finishes: Mapping[str, float]) -> None:
        with self._lock:
            for oid, finish in finishes.items():
                rec = self.book.get(oid)
                if rec is None or rec.order is None or rec.state in TERMINAL_STATES:
                    self.late.discard(oid)
                    continue
                if rec.predicted_finish is None or abs(rec.predicted_finish - finish) >= self.min_change_s:
                    self.book.set_forecast(oid, finish)
                due = rec.order.due
                if due is None:
                    continue
                if finish > due and oid not in self.late:
                    self.late.add(oid)
                    self.announced += 1
                    self.bus.event("warning", f"order {oid} is predicted to finish at {_clock(finish)}, "
                                              f"{(finish - due) / 60:.1f} min after its due time {_clock(due)}",
                                   code="order-late", order_id=oid, source="scheduler")
                elif finish <= due and oid in self.late:
                    self.late.discard(oid)
                    self.bus.event("info", f"order {oid} is predicted on time again ({_clock(finish)}, due "
                                           f"{_clock(due)})", code="order-on-time", order_id=oid, source="scheduler")
