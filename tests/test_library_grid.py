"""The whole plan library on every shoe type, size and side: optimised, checked and verified in the twin.

Every library plan x every shoe type of the cell x sizes {35, 38.5, 42, 45.5, 48} x left and right (issue 14).
The library's contact steps are gathered per shoe (a path run on the same tool with the same force and
tolerance is optimised once: plans share them), optimised as the service does (`steps_from_plan`: each step's
tolerance; the taught home as the seed), held to the contract's check with pinocchio's kinematics
(`check_report`), replayed in the twin (`verify_in_twin`: the module as the virtual controller runs it, the
shoe within 1 mm of the pressing depth at every point, nothing else touched) and run on the virtual controller
against the independent kinematics (the contact within 0.5 mm of the optimiser's, at the plan's speed within 5
%, the scheduler's time for it within 5 % of the controller's: issue 15). Any infeasible path, any breach of
the check, any problem the twin finds fails the test. The 30 shoes are spread over the machine's cores
(spawned processes: each its own cell, robot, fcl objects and PyBullet world, as the service's planning pool
has them).
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from itertools import repeat

import numpy as np
import pytest

from plant_bridge.commands.optimise import steps_from_plan
from plant_bridge.plans import PlanContext, PlanLibrary
from plant_bridge.scheduler.durations import CellDurations
from tests import fk_oracle
from twin.cell import Cell, load_cell
from twin.cell_tools import tools_module
from twin.optimiser import ShoeProgram, StepSpec, check_report, optimise_paths, verify_in_twin
from twin.optimiser.verify import controller_motion
from twin.rapid_syntax import check_module
from twin.robot import Robot, load_robot
from twin.shoes import shoe_mesh
from twin.taught import TaughtPositions

pytestmark = pytest.mark.slow

SIZES = (35.0, 38.5, 42.0, 45.5, 48.0)
SIDES = ("left", "right")
# Nothing is listed as forbidden any more. Gone, each with its reason in the config: the sneaker's toe on the
# sponge (the sponge 0.90 m high), the quarter on the sponge (a 40 mm face), the sneaker's toe on the gun (its own
# pitch, `tool_angles_deg`), the heel on the soft felt at size 48 (suede-refresh's felt tilts 8 degrees,
# full-gloss polishes the heel at 12 N: config/plans).


def _library_steps(cell: Cell, model: str, size: float, side: str) -> tuple[list[StepSpec], dict]:
    """Every distinct contact step x path of the library for one shoe, and which plans use each."""
    library = PlanLibrary.load(cell, PlanContext.from_cell(cell), strict=False)
    out: list[StepSpec] = []
    users: dict[tuple[int, str], list[str]] = {}
    seen: dict[tuple, int] = {}
    for plan in library.names():
        steps, _ = steps_from_plan(cell, plan, model, size, side, None)
        for s in steps:
            for p in s.paths:
                key = (s.tool, s.force_n, s.orientation_tolerance_deg, p.name)
                if key not in seen:
                    seen[key] = len(out)
                    out.append(dataclasses.replace(s, index=len(out), paths=(p,)))
                users.setdefault((seen[key], p.name), []).append(plan)
    return out, users


def _one_shoe(model: str, size: float, side: str) -> list[str]:
    """What is wrong with the library on one shoe (empty: every path feasible, checked and verified)."""
    cell = load_cell()
    robot = load_robot(cell)
    home = TaughtPositions(cell, robot).q_home  # where the service starts every shoe
    steps, users = _library_steps(cell, model, size, side)
    program = optimise_paths(cell, robot, model, size, side, steps, q_seed=home)
    shoe = f"{model} {size:g} {side}"
    out = [f"{shoe}: the contract's check: {b}" for b in check_report(program.report, robot)]
    verification = verify_in_twin(cell, robot, program, shoe_mesh(cell, model, size, side))
    out += [f"{shoe}: the twin: {p}" for p in verification.problems[:5]]
    out += _on_the_controller(cell, robot, program, shoe)
    for (i, path), r in program.paths.items():
        if not r.feasible:
            out.append(f"{shoe} {r.tool} {path} ({', '.join(users[(i, path)])}): {r.reason}")
    return out


def _on_the_controller(cell: Cell, robot: Robot, program: ShoeProgram, shoe: str) -> list[str]:
    """Every module run by the virtual controller, against the independent kinematics (`tests.fk_oracle`).

    At every point the real contact point (the template's point on the shoe, carried by the flange at the
    controller's joints) lies within 0.5 mm of where the optimiser's joints put it; between two points it
    slides at the plan's speed (its distance on the shoe over the controller's time) within 5 %; and the
    time the scheduler takes for the path (`durations_s`, `CellDurations.contact_step_s`) is the
    controller's within 5 %."""
    system = [check_module(tools_module(cell))]
    durations = CellDurations(cell)
    T_fs = fk_oracle.T_flange_shoe()
    out = []
    for (_, path), r in program.paths.items():
        if not r.feasible:
            continue
        where = f"{shoe} {r.tool} {path} (module {r.module})"
        m = controller_motion(program.modules[r.module], robot, r.q[0], system)

        def contact(q: np.ndarray, x: np.ndarray) -> np.ndarray:
            T = fk_oracle.fk(q) @ T_fs
            return T[:3, :3] @ x + T[:3, 3]

        off = max(float(np.linalg.norm(contact(a, x) - contact(b, x))) for a, b, x in zip(m.path_q, r.q, r.targets,
                                                                                           strict=True)) * 1000.0
        if off > 0.5:
            out.append(f"{where}: the controller's contact point is {off:.2f} mm off the optimiser's")
        slide = np.linalg.norm(np.diff(r.targets, axis=0), axis=1)  # [m] on the shoe
        real, planned = slide / np.diff(m.path_times()), slide / np.diff(r.times)
        moving = slide > 1e-6
        worst = float(np.max(np.abs(real[moving] / planned[moving] - 1.0))) if moving.any() else 0.0
        if worst > 0.05:
            out.append(f"{where}: the contact slides {100 * worst:.1f} % off the plan's speed on a segment")
        ran = float(m.move_times()[-1] - m.move_times()[0])  # from the stand-off in to the stand-off out
        # the step's path alone (no cream dose, no wax feed: those are the machine's, not the robot's)
        scheduled = durations.contact_step_s({"step": "brush", "tool": r.tool, "paths": [path],
                                              "path_s": {path: program.durations_s[r.module]}}, "oxford", 42.0)
        if abs(scheduled - ran) > 0.05 * ran:
            out.append(f"{where}: the scheduler times it {scheduled:.2f} s, the controller runs it {ran:.2f} s")
    return out


@pytest.fixture(scope="module")
def pool() -> Iterator[ProcessPoolExecutor]:
    workers = max(1, min(len(os.sched_getaffinity(0)), len(SIZES) * len(SIDES)))
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as executor:
        yield executor


@pytest.mark.parametrize("model", sorted(load_cell().shoe_models))
def test_the_library_is_feasible_and_verified_on_every_size_and_side(pool: ProcessPoolExecutor, model: str) -> None:
    shoes = [(size, side) for size in SIZES for side in SIDES]
    found = pool.map(_one_shoe, repeat(model), [s for s, _ in shoes], [d for _, d in shoes])
    failures = [line for lines in found for line in lines]
    assert not failures, "\n".join(failures)
