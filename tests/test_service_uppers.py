"""Suede and fabric pairs through the running cell: the library's plans for them reach `done`, and the
simulated PLC's brush force, which follows from how deep the held shoe's mesh actually lies in the felt,
stays within 2 N of the force the plan asks for (issue 14)."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from tests.conftest import PREFIX, start_service, stop_service, wait_ready
from tests.pressings import pressings
from tests.test_service import Mes

pytestmark = pytest.mark.slow

PLAN_FORCE_N = {"suede-refresh": 12.0, "fabric-care": 10.0}  # config/plans: brush soft ... force=
PASSES = 2 * 3  # both plans: a pair, the soft brush on paths=toe,vamp,heel
WINDOW_N = 2.0


def _order(order_id: str, model: str, upper: str, plan: str) -> dict:
    return {"order_id": order_id, "shoe": {"model": model, "size_eu": 41.5, "upper": upper, "colour": "grey"},
            "pair": True, "plan": plan, "plan_text": None, "mesh": None, "priority": 0}


def test_a_suede_and_a_fabric_pair_are_finished_pressed_as_planned(tmp_path: Path) -> None:
    svc = start_service(tmp_path, time_scale=40)  # a pass lasts ~0.1 s of wall time: the PLC publishes it
    mes = None
    events: list[tuple[str, str, float, float]] = []  # (plan, signal, value, ts) of the soft brush
    lock = threading.Lock()
    current = {"order": ""}
    try:
        mes = Mes(svc.endpoint)
        wait_ready(svc, mes.session)

        def on_plc(sample) -> None:  # noqa: ANN001
            key = str(sample.key_expr).rsplit("/", 1)[-1]
            if key not in ("soft-brush.force_n", "soft-brush.pressing_depth_mm"):
                return
            message = json.loads(sample.payload.to_bytes())
            with lock:
                events.append((current["order"], key, float(message["value"]), float(message["ts"])))

        sub = mes.session.declare_subscriber(f"{PREFIX}/io/plc/*", on_plc)
        # the suede pair: sneakers. An ankle boot at a storage's approach (0.12 m above its hook) touches the
        # storage (PyBullet: 2.2 mm deep at size 42; the planner's hull too): the cell's transits refuse it, so a
        # plan that dries an ankle boot does not run in this layout (said in the issue and the README)
        for oid, model, upper, plan in (("SUEDE-1", "sneaker", "suede", "suede-refresh"),
                                        ("FABRIC-1", "oxford", "fabric", "fabric-care")):
            current["order"] = plan
            mes.put(oid, _order(oid, model, upper, plan))
            done = mes.wait_state(oid, {"done", "failed", "rejected"}, 240)
            assert done["state"] == "done", done
        sub.undeclare()
    finally:
        if mes is not None:
            mes.close()
        assert stop_service(svc) == 0, svc.log()

    for plan, force in PLAN_FORCE_N.items():
        # paired in the PLC's time, a pressing's first and last depth (the approach and the retract) apart
        runs, inside, deepest = pressings([(ts, k, v) for p, k, v, ts in events if p == plan])
        assert len(runs) >= PASSES and len(deepest) >= PASSES, (plan, runs)  # the felt was pressed each pass
        off = [(round(f, 2), round(d, 2)) for f, d in inside + deepest if abs(f - force) > WINDOW_N]
        assert not off, (plan, force, off[:10], len(off), len(inside), len(deepest))
