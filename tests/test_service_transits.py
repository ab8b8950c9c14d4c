"""The running cell moves between its commands by planned transits (issue 15), and they are collision-free.

A pair through a plan that visits the sponge, a storage and the hard felt (two paths on it) in the simulated
cell. Oracles of their own:

- the simulated plant's own journal of commands: before every take, put and path the robot ran a transit
  module (a MoveAbsJ program, no tool), under the command's id;
- PyBullet's replay of every transit module the robot ran, on the virtual controller, with the shoe's real
  mesh in the gripper where it held one (`verify_transits`; the planner checks on the mesh's convex hull with
  python-fcl): nothing touches anything;
- where each transit ends is where the next command starts: the joints the robot replied after the transit
  against the first target of the path module, as the virtual controller reaches it from there (the path's
  own MoveJ onto its stand-off then does not move), or against the place's approach (take, put).
"""

from __future__ import annotations

import json
import re
import sqlite3
from pathlib import Path

import numpy as np
import pytest
import trimesh

from tests.conftest import start_service, stop_service, wait_ready
from tests.test_service import Mes, order
from twin.cell import load_cell
from twin.cell_tools import tools_module
from twin.optimiser.verify import verify_transits
from twin.rapid_syntax import check_module
from twin.robot import load_robot
from twin.shoes import shoe_mesh
from twin.taught import TaughtPositions
from twin.virtual_controller import run_program

pytestmark = pytest.mark.slow

PLAN = """plan cream-dry-brush
  upper leather
  cream   sponge  amount=1.0ml  paths=toe
  dry     2min
  brush   hard    speed=500rpm  wax=filling  force=20N  paths=toe,vamp
end
"""


def _robot_commands(journal: Path) -> list[dict]:
    with sqlite3.connect(journal) as db:
        rows = db.execute("SELECT cmd_id, verb, args, state, result FROM commands WHERE device = 'robot' "
                          "ORDER BY started").fetchall()
    return [{"id": r[0], "verb": r[1], "args": json.loads(r[2]), "state": r[3],
             "result": json.loads(r[4]) if r[4] else None} for r in rows]


def _first_joints(text: str) -> np.ndarray:
    m = re.search(r"jointtarget j0 := \[\[([^\]]+)\]", text)
    assert m, text[:200]
    return np.radians([float(v) for v in m.group(1).split(",")])


def test_the_running_cell_moves_by_planned_collision_free_transits(tmp_path: Path) -> None:
    svc = start_service(tmp_path, time_scale=200)
    mes = None
    try:
        mes = Mes(svc.endpoint)
        wait_ready(svc, mes.session)
        mes.put("TR-1", order("TR-1", plan_text=PLAN))
        done = mes.wait_state("TR-1", {"done", "failed"}, 240)
        assert done["state"] == "done", (done, svc.log()[-3000:])
    finally:
        if mes is not None:
            mes.close()
        stop_service(svc)

    state = tmp_path / "state"
    modules_dir = state / "sim-robot-modules"
    commands = [c for c in _robot_commands(state / "sim-journal.db") if c["verb"] in ("take", "put", "run", "probe")]
    assert all(c["state"] == "done" for c in commands), [c for c in commands if c["state"] != "done"]
    work = [c for c in commands if ".tr." not in c["id"] and c["id"].startswith("TR-1")]  # not the probes
    transits = {c["id"]: c for c in commands if ".tr." in c["id"]}
    assert sum(c["verb"] == "run" for c in work) == 2 * 3  # a pair: the toe with the sponge, toe and vamp on the felt
    assert sum(c["verb"] == "take" for c in work) == 2 * 2 and sum(c["verb"] == "put" for c in work) == 2 * 2

    cell = load_cell()
    robot = load_robot(cell)
    taught = TaughtPositions(cell, robot)
    system = [check_module(tools_module(cell))]
    held: dict[str, dict[str, str]] = {"empty": {}}
    starts: dict[str, np.ndarray] = {}
    order_of = [c["id"] for c in commands]
    for c in work:
        before = [t for t in transits.values() if t["id"].startswith(c["id"] + ".tr.")]
        assert len(before) == 1, f"{c['id']} ({c['verb']}): {len(before)} transits before it"
        tr = before[0]
        i = order_of.index(tr["id"])
        assert order_of[i + 1] == c["id"], f"{c['id']} did not follow its transit"
        assert tr["args"].get("tool") is None  # a transit presses nothing
        name = tr["args"]["module"]
        text = (modules_dir / f"{name}.mod").read_text()
        starts[name] = _first_joints(text)
        assert i > 0  # the robot starts at home: the photocell probes at the start end there
        # it starts where the robot stood after the command before it (a probe: at home)
        stood = taught.q_home if commands[i - 1]["verb"] == "probe" else commands[i - 1]["result"]["joints"]
        np.testing.assert_allclose(starts[name], stood, atol=2e-5)
        end = np.asarray(tr["result"]["joints"])
        if c["verb"] == "run":
            path = (modules_dir / f"{c['args']['module']}.mod").read_text()
            motion = run_program(check_module(path, system), robot, end)
            np.testing.assert_allclose(motion.q[int(motion.ends[0])], end, atol=1e-3)  # the MoveJ onto it: no move
        else:
            where = c["args"].get("source") or c["args"].get("target")
            place = "transfer" if where == "transfer" else f"storage:{c['args']['storage']}"
            np.testing.assert_allclose(taught.place(place).q_approach, end, atol=1e-3)
        holding = c["verb"] != "take"
        held.setdefault(c["id"].split(".")[0] if holding else "empty", {})[name] = text  # `<shoe>.<visit>.<i>`

    # PyBullet with the real mesh of the shoe held (the empty gripper: a 2 mm cube at the shoe's frame)
    for who, mods in held.items():
        if not mods:
            continue
        if who == "empty":
            mesh = trimesh.creation.box((0.002, 0.002, 0.002))
        else:
            mesh = shoe_mesh(cell, "oxford", 42.0, "right" if who.endswith("-R") else "left")
        assert verify_transits(cell, robot, mods, mesh, {n: starts[n] for n in mods}) == [], who
