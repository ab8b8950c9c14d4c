"""Due dates in the running cell: a rush order with a due date overtakes the queue; an order the schedule
cannot finish by its due date is announced late before it finishes; statuses carry the due date and the forecast.

Oracles: the cell's own order statuses (their `ts` on the cell's clock) and its events, against the due
dates this test gave. Whether the rush order keeps its promise is not asserted: at x200 every wall second
the robot's programs and transits take to plan is 200 s of the cell's clock, which the scheduler's
duration model does not know (README, "Due dates").
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import PREFIX, get_json, start_service, stop_service, wait_ready
from tests.test_service import Mes, order

pytestmark = pytest.mark.slow

QUEUE = 5  # pairs ahead of the rush order


def test_rush_order_with_due_date_overtakes_and_late_order_is_announced(tmp_path: Path) -> None:
    svc = start_service(tmp_path, time_scale=200)
    mes = Mes(svc.endpoint)
    try:
        wait_ready(svc, mes.session)
        ids = [f"N-{i}" for i in range(QUEUE)]
        now = get_json(mes.session, f"{PREFIX}/twin/state")[0]["ts"]  # the cell's clock
        for oid in ids:
            mes.put(oid, order(oid))
        rush_due = now + 25 * 60.0
        late_due = now + 60.0  # a pair cannot be finished in a minute
        mes.put("RUSH", order("RUSH", priority=1, due=rush_due))
        mes.put("LATE", order("LATE", due=late_due))
        finals = {oid: mes.wait_state(oid, {"done", "failed", "rejected"}, timeout=240)
                  for oid in [*ids, "RUSH", "LATE"]}
        with mes.lock:
            statuses = {k: list(v) for k, v in mes.statuses.items()}
            events = list(mes.events)
    finally:
        mes.close()
        assert stop_service(svc) == 0, svc.log()[-3000:]

    assert all(st["state"] == "done" for st in finals.values()), ({k: v["state"] for k, v in finals.items()},
                                                                 svc.log()[-3000:])
    done_ts = {oid: st["ts"] for oid, st in finals.items()}
    # the rush order, put after the whole queue, finishes before orders that came before it, and by its due time
    overtaken = [oid for oid in ids if done_ts[oid] > done_ts["RUSH"]]
    def first(sts: list[dict], state: str) -> float | None:
        return next((round((st["ts"] - now) / 60, 1) for st in sts if st["state"] == state), None)

    timeline = {oid: (first(sts, "planned"), first(sts, "in_progress"), first(sts, "done"))
                for oid, sts in statuses.items()}  # minutes after the rush order: planned, entered, done
    assert len(overtaken) >= QUEUE // 2, timeline
    # its statuses carried its due date and, before it was done, the schedule's forecast
    assert all(st["due"] == pytest.approx(rush_due) for st in statuses["RUSH"])
    forecasts = [st["predicted_finish"] for st in statuses["RUSH"] if st["state"] != "done"]
    assert any(f is not None for f in forecasts), statuses["RUSH"]
    assert finals["RUSH"]["predicted_finish"] is None  # a finished order has its finish, not a forecast
    # the impossible promise is announced late, once, before the order is done, naming it
    late = [e for e in events if e.get("code") == "order-late" and e.get("order_id") == "LATE"]
    assert len(late) == 1, [e for e in events if e.get("code") in ("order-late", "order-on-time")]
    assert late[0]["severity"] == "warning" and late[0]["ts"] < done_ts["LATE"]
