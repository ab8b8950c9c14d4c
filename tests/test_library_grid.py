"""The whole plan library on every shoe type, size and side: optimised, checked and verified in the twin.

Every library plan x every shoe type of the cell x sizes {35, 38.5, 42, 45.5, 48} x left and right (issue 14).
The library's contact steps are gathered per shoe (a path run on the same tool with the same force and
tolerance is optimised once: plans share them), optimised as the service does (`steps_from_plan`: each
step's tolerance; the taught home as the seed), held to the contract's check with pinocchio's kinematics
(`check_report`) and replayed in the twin (`verify_in_twin`: the shoe within 1 mm of the pressing depth at
every point, nothing else touched). The paths the geometry forbids today on some sizes or sides are listed
with the constraint that binds them: where one of them fails it must fail for that reason; any other
infeasible path, any problem the twin finds, fails the test.
"""

from __future__ import annotations

import dataclasses

import pytest

from plant_bridge.commands.optimise import steps_from_plan
from plant_bridge.plans import PlanContext, PlanLibrary
from twin.cell import Cell, load_cell
from twin.optimiser import StepSpec, check_report, optimise_paths, verify_in_twin
from twin.robot import Robot
from twin.shoes import shoe_mesh
from twin.taught import TaughtPositions

pytestmark = pytest.mark.slow

SIZES = (35.0, 38.5, 42.0, 45.5, 48.0)
SIDES = ("left", "right")
# (model, tool, path) the optimiser finds infeasible on some sizes or sides, and the constraint it names there:
# - the sneaker's blunt, high toe box puts the forearm past joint 3's limit on the sponge (every size and
#   side; tilting the template lets the flat face dig 1.4 to 4.7 mm too deep instead). The gun sprays it from
#   its own pitch (`tool_angles_deg` in sneaker.toml) and is no longer listed;
# - the quarter on the sponge, the sneaker's (35 right, 48) and the ankle boot's (35 and 48 left): the flat
#   face meets its side up to 0.7 mm deeper than the 1 mm allowed, a larger tilt (15 deg) does not help.
# The soft felt's heel at size 48 is no longer listed: the motor is 0.24 m long (config/cell.toml).
KNOWN_INFEASIBLE = {
    ("sneaker", "sponge", "toe"): ("limit", "joint_3"),
    ("sneaker", "sponge", "quarter"): ("collision", "sponge's face"),
    ("ankle-boot", "sponge", "quarter"): ("collision", "sponge's face"),
}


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


@pytest.mark.parametrize("model", sorted(load_cell().shoe_models))
def test_the_library_is_feasible_and_verified_on_every_size_and_side(cell: Cell, robot: Robot, model: str) -> None:
    home = TaughtPositions(cell, robot).q_home  # where the service starts every shoe
    failures, known_seen = [], []
    for size in SIZES:
        for side in SIDES:
            steps, users = _library_steps(cell, model, size, side)
            program = optimise_paths(cell, robot, model, size, side, steps, q_seed=home)
            assert check_report(program.report, robot) == [], (model, size, side)
            mesh = shoe_mesh(cell, model, size, side)
            verification = verify_in_twin(cell, robot, program, mesh)
            assert verification.ok, (model, size, side, verification.problems[:5])
            for (i, path), r in program.paths.items():
                known = KNOWN_INFEASIBLE.get((model, r.tool, path))
                if known is not None and not r.feasible:
                    constraint, what = known
                    assert f": {constraint}: " in r.reason and what in r.reason, r.reason
                    known_seen.append((size, side, r.tool, path))
                elif not r.feasible:
                    failures.append(f"{model} {size:g} {side} {r.tool} {path} ({', '.join(users[(i, path)])}): "
                                    f"{r.reason}")
    assert not failures, "\n".join(failures)
    if model == "sneaker":  # its toe is out of reach on the sponge at every size and side
        assert sum(p == "toe" for *_x, p in known_seen) == len(SIZES) * len(SIDES)
