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
# (model, tool, path) the optimiser finds infeasible on some sizes or sides, and the constraint it names there.
# None today: the sneaker's toe on the sponge (joint 3 past its limit at every size) went with the sponge 0.90 m
# high, the quarter on the sponge (up to 1.3 mm too deep on the sneaker and the ankle boot) with a 40 mm face,
# the soft felt's heels at 48 (3 mm from the motor) with a 0.24 m motor, the sneaker's toe on the gun with the
# gun's own pitch (`tool_angles_deg`). A path listed here must fail for the reason given, wherever it fails.
KNOWN_INFEASIBLE: dict[tuple[str, str, str], tuple[str, str]] = {}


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
