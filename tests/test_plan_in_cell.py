"""An order with plan_text runs through the simulated cell: the robot commands and PLC set points seen
on Zenoh are those the plan compiled to."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from plant_bridge.plans import PlanContext, compile_work, load_plan_text
from tests.conftest import PREFIX, raw_session, start_service, stop_service, wait_ready
from tests.test_service import order
from twin.cell import load_cell

pytestmark = pytest.mark.slow

PLAN = """plan traced
  upper leather
  cream   sponge  amount=2.0ml                    paths=toe
  dry     3min
  brush   hard    speed=450rpm  wax=filling  force=30N  paths=toe
  spray   solvent=gloss                           paths=heel
  dry     2min
  polish  soft    speed=800rpm  wax=high-gloss  force=20N  paths=toe
end
"""
# the arguments the plan decides; the cell adds ids, storages and the calibrated TCP beside them
PLAN_KEYS = ("module", "tool", "path", "depth_mm", "speed_rpm", "wax", "feed_mm", "on", "cream", "amount_ml",
             "stroke_mm", "solvent", "source", "target")


def _plan_view(device: str, command: str, args: dict) -> tuple:
    return (device, command, tuple((k, args[k]) for k in PLAN_KEYS if k in args))


def test_plan_text_order_sends_exactly_the_compiled_work(tmp_path: Path) -> None:
    cell = load_cell()
    ctx = PlanContext.from_cell(cell)
    work = compile_work(load_plan_text(PLAN, ctx, "order TRACE-1"), ctx, "oxford", "right", "TRACE-1-R")
    expected = [_plan_view(a.device, a.command, a.args) for a in work.actions if a.device in ("robot", "plc")]

    svc = start_service(tmp_path, time_scale=200)
    s = raw_session(connect=[svc.endpoint])
    seen: list[tuple] = []
    lock = threading.Lock()

    def on_cmd(sample) -> None:
        device, command = str(sample.key_expr).split("/")[-2:]
        if device in ("robot", "plc") and command not in ("upload", "probe", "home", "load"):
            args = json.loads(sample.payload.to_bytes())["args"]
            with lock:  # a run with no tool is a transit between two commands (`plant_bridge.robot_moves`)
                seen.append(("transit",) if command == "run" and args.get("tool") is None
                            else _plan_view(device, command, args))

    sub = s.declare_subscriber(f"{PREFIX}/cmd/**", on_cmd)
    states: list[str] = []
    st_sub = s.declare_subscriber(f"{PREFIX}/orders/TRACE-1/status",
                                  lambda x: states.append(json.loads(x.payload.to_bytes())["state"]))
    try:
        wait_ready(svc, s)
        s.put(f"{PREFIX}/mes/orders/TRACE-1", json.dumps(order("TRACE-1", pair=False, plan_text=PLAN)).encode())
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (states and states[-1] in ("done", "failed")):
            time.sleep(0.2)
        assert states and states[-1] == "done", (states, svc.log()[-3000:])
    finally:
        sub.undeclare()
        st_sub.undeclare()
        s.close()
        assert stop_service(svc) == 0, svc.log()
    with lock:
        got = [a for a in seen if a != ("transit",)]
        # every take, put and path of the robot goes after a transit to where it starts, but a take from the
        # storage the robot has just put the shoe in (it dried while the robot waited there)
        moves = [a for a in seen if a == ("transit",) or (a[0] == "robot" and a[1] in ("take", "put", "run"))]
    assert got == expected
    for i, a in enumerate(moves):
        if a == ("transit",):
            assert i + 1 < len(moves) and moves[i + 1] != a, moves  # a transit leads to a command
        elif i == 0 or moves[i - 1] != ("transit",):  # none needed: the robot stands where the command starts
            assert a[1] == "take" and dict(a[2])["source"] == "storage" and moves[i - 1][1] == "put", moves
    # the set points are the plan's: roller speeds, wax, the cream dose as the cylinder's stroke
    assert ("plc", "roller_speed", (("tool", "hard-brush"), ("speed_rpm", 450))) in got
    assert ("plc", "roller_speed", (("tool", "soft-brush"), ("speed_rpm", 800))) in got
    dose = next(a for a in got if a[1] == "cream_dose")
    assert dict(dose[2])["amount_ml"] == 2 and dict(dose[2])["stroke_mm"] == pytest.approx(8.0)
    runs = [dict(a[2]) for a in got if a[1] == "run"]
    assert [r["tool"] for r in runs] == ["sponge", "hard-brush", "spray-gun", "soft-brush"]
    assert runs[1]["depth_mm"] == pytest.approx(30 / 2.1, abs=1e-6)  # force through the felt's compliance
