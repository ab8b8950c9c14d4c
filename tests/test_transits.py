"""Transits between every pair of places, planned with OMPL, written as RAPID and replayed in the twin (issue 15).

Places: the line's transfer, the place in front of each tool and each of the 18 storages. Every pair is planned
once with the reference shoe (the contract's oxford) at size 48, the largest, in the gripper (what is free with a
shoe held is free without it: the shoe is one body more). Oracles of their own:

- PyBullet's replay of each module as the virtual controller runs it, with the shoe's real mesh (the planner
  checks with python-fcl on the shoe's convex hull and the optimiser's primitives): nothing touches;
- of the transits OMPL planned (the straight joint line not clear in the planner's model), some have a
  straight line that PyBullet's replay finds touching something (the planner is needed in the real cell);
- the joints' speeds from the controller's own samples, against the data sheet's limits at the transfer
  fraction (cell.toml), and the module's time against the plan's.

The layout does not take every shoe: an ankle boot of size 48 held at a storage's approach pose (0.12 m above
its hook) touches the storage (PyBullet: about 2 mm deep), and in storage 10 hangs into the spray cabin's
roof. The planner refuses to start or end a transit there, and PyBullet agrees that it touches; raising the
approach to 0.16 m clears PyBullet's mesh but not the planner's convex hull, and 0.2 m puts storage 9's
approach out of reach. That is said here and in the issue, not planned around.
"""

from __future__ import annotations

import multiprocessing
import os
import tomllib
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from tests.fk_oracle import CONFIG
from twin.cell import load_cell
from twin.optimiser.verify import _Replay, verify_transits
from twin.rapid_syntax import check_module
from twin.robot import load_robot
from twin.shoes import shoe_mesh
from twin.transits import Transit, TransitError, TransitPlanner, transit_module, transit_places
from twin.virtual_controller import run_program

pytestmark = pytest.mark.slow

MAX_SPEED_DEG_S = np.array([150.0, 150.0, 150.0, 360.0, 360.0, 450.0])  # the IRB 2400/16's data sheet


SHOE = ("oxford", 48.0, "right")


def _plan(pairs: list[tuple[str, str]], shoe: tuple[str, float, str]) -> list[Transit]:
    cell = load_cell()
    robot = load_robot(cell)
    held = TransitPlanner(cell, robot, shoe_mesh(cell, *shoe))
    places = transit_places(cell, robot, [held, TransitPlanner(cell, robot, None)])
    return [held.plan(a, b, places[a], places[b]) for a, b in pairs]


def test_transits_between_every_pair_of_places_replay_collision_free() -> None:
    cell = load_cell()
    robot = load_robot(cell)
    shoe = SHOE
    names = sorted(transit_places(cell, robot))
    assert len(names) == 1 + len(cell.tools) + 18 and "transfer" in names
    assert {n.split(":")[0] for n in names} == {"transfer", "tool", "storage"}
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
    workers = max(1, min(len(os.sched_getaffinity(0)), 4))
    shares = [pairs[k::workers] for k in range(workers)]
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        transits = [t for part in pool.map(_plan, shares, [shoe] * workers) for t in part]
    assert {(t.source, t.target) for t in transits} == set(pairs)

    modules = {f"tr{k}": transit_module(t, f"tr{k}") for k, t in enumerate(transits)}
    starts = {f"tr{k}": t.q[0] for k, t in enumerate(transits)}
    mesh = shoe_mesh(cell, *shoe)
    assert verify_transits(cell, robot, modules, mesh, starts) == []

    fraction = tomllib.loads((CONFIG / "cell.toml").read_text())["motion"]["transfer_speed_fraction"]
    planned = [t for t in transits if t.planned]
    assert planned, "some transit needs the planner (a straight joint line would hit something)"
    for k, t in enumerate(transits):
        motion = run_program(check_module(modules[f"tr{k}"]), robot, t.q[0])
        np.testing.assert_allclose(motion.q[-1], t.q[-1], atol=1e-6)
        rates = np.degrees(np.abs(np.diff(motion.q, axis=0))) / np.maximum(np.diff(motion.times), 1e-12)[:, None]
        moving = np.diff(motion.times) > 1e-9
        assert np.all(rates[moving] <= MAX_SPEED_DEG_S * fraction * (1 + 1e-3) + 1e-6), (t.source, t.target)
        assert motion.duration_s == pytest.approx(t.duration_s, rel=0.01, abs=0.01)
        assert len(t.q) <= 12, (t.source, t.target, len(t.q))  # shortcut: a few waypoints, not the tree's
    # the planner is needed in the real cell too, not only in its own (conservative) model: for some of the
    # transits it planned, the straight joint line replayed with the real mesh runs into something
    with _Replay(cell, robot, mesh) as rp:
        blocked = [t for t in planned
                   if any(rp.touches(q) for q in t.q[0] + np.linspace(0.0, 1.0, 200)[:, None] * (t.q[-1] - t.q[0]))]
    assert blocked, f"none of the {len(planned)} planned transits' straight lines touches anything in PyBullet"


def test_a_tall_boot_at_a_storage_is_refused_and_does_touch() -> None:
    cell = load_cell()
    robot = load_robot(cell)
    boot = shoe_mesh(cell, "ankle-boot", 48.0, "right")
    planner = TransitPlanner(cell, robot, boot)
    places = transit_places(cell, robot, [TransitPlanner(cell, robot, shoe_mesh(cell, *SHOE))])
    with pytest.raises(TransitError, match=r"^storage:1: the robot there touches an obstacle"):
        planner.plan("storage:1", "transfer", places["storage:1"], places["transfer"])
    with _Replay(cell, robot, boot) as rp:
        assert any(pair.startswith("shoe/storage") for pair, _ in rp.touches(places["storage:1"]))
    # the same transit with the reference shoe: planned
    assert _plan([("storage:1", "transfer")], SHOE)[0].duration_s > 0
