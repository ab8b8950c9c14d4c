"""A dense path is solved coarse to fine: every point still passes the full check, as good as the full solve.

`Solver.solve` solves a path with `Gains.coarse_factor` points or more to each obstacle
sample on those samples first and refines the interpolated free parameters on the whole
path. The solution must be feasible where the full-resolution solve is (the final check
measures every point: clearance, the tool's depth, limits, manipulability) and about as
short in joint travel.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.paths import resampled
from twin.cell import Cell
from twin.optimiser.collision import CollisionModel
from twin.optimiser.optimise import PathOptimiser
from twin.optimiser.penetration import ShoeSurface
from twin.optimiser.redundancy import Gains
from twin.optimiser.tasks import default_tilt_deg, path_task, pressing_depth_m, tool_contact
from twin.robot import Robot
from twin.shoes import shoe_mesh
from twin.taught import HOME_SEED
from twin.templates import project_all


@pytest.mark.parametrize(("tool", "force"), [("hard-brush", 40.0), ("sponge", None), ("spray-gun", None)])
@pytest.mark.parametrize("points", [300, 1000])
def test_a_dense_path_solved_coarse_to_fine_passes_the_full_check_like_the_full_solve(
    cell: Cell, robot: Robot, tool: str, force: float | None, points: int
) -> None:
    mesh = shoe_mesh(cell, "oxford", 42, "right")
    collision, surface = CollisionModel(cell, robot, mesh), ShoeSurface(mesh.vertices, mesh.faces)
    toe = resampled(project_all(cell, "oxford", 42, "right", names=["toe"])["toe"], points)
    task = path_task(cell, toe, tool_contact(cell, tool, pressing_depth_m(cell, tool, force)), "paper",
                     default_tilt_deg(cell, tool))
    coarse = PathOptimiser(robot, collision, Gains(coarse_factor=3), surface).optimise(task, "paper",
                                                                                        np.asarray(HOME_SEED))
    full = PathOptimiser(robot, collision, Gains(coarse_factor=10**9), surface).optimise(
        task, "paper", np.asarray(HOME_SEED))
    assert full.feasible, full.reason
    assert coarse.feasible, coarse.reason  # the final check measured every one of the points
    ev = coarse.evaluation
    assert ev is not None and len(coarse.q) == points and not np.isnan(coarse.q).any()
    assert ev.min_clearance >= Gains().clearance_min
    assert coarse.joint_travel <= 1.1 * full.joint_travel
