"""Issue 14's speed, held by what it depends on rather than by a clock (the machine's load makes times noisy).

A 300-point path with the obstacle and depth terms must take under 50 ms of CPU
(`bench/optimise.py --dense 300 --check`). What that takes is few evaluations of the
criteria (each measures the obstacles with fcl and the tool's depth): the
Levenberg-Marquardt iteration evaluates no step its model does not expect to decrease the
cost, stops when the model promises less than the tolerance, and holds a refused step's
successor back from the obstacles it ran into (`Solver._with_contacts_met`). The counts
here were 18, 4, 7 and 30 evaluations before. The faster pieces must compute what the
slower ones did: the sponge's depth with its vertices culled, the swept boxes, the tool
rotation in closed form.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import twin.contact_depth
from tests.paths import resampled
from twin.cell import Cell
from twin.contact_depth import sponge_depths, tool_surface
from twin.optimiser.collision import CollisionModel
from twin.optimiser.kinematics import BatchKinematics
from twin.optimiser.optimise import PathOptimiser
from twin.optimiser.penetration import ShoeSurface
from twin.optimiser.tasks import _rot, default_tilt_deg, path_task, pressing_depth_m, tool_contact
from twin.robot import Robot
from twin.shoes import shoe_mesh
from twin.taught import TaughtPositions
from twin.templates import project_all

# (tool, force [N], the most evaluations of the criteria the 300-point toe may take)
DENSE = [("hard-brush", 40.0, 12), ("soft-brush", 25.0, 6), ("sponge", None, 6), ("spray-gun", None, 16)]


@pytest.fixture(scope="module")
def shoe(cell: Cell, robot: Robot) -> tuple[CollisionModel, ShoeSurface]:
    mesh = shoe_mesh(cell, "oxford", 42, "right")
    return CollisionModel(cell, robot, mesh), ShoeSurface(mesh.vertices, mesh.faces)


def _dense_solution(cell: Cell, robot: Robot, shoe: tuple[CollisionModel, ShoeSurface], tool: str,
                    force: float | None, counted: list[int] | None = None):  # noqa: ANN202 - a PathSolution
    toe = resampled(project_all(cell, "oxford", 42, "right", names=["toe"])["toe"], 300)
    task = path_task(cell, toe, tool_contact(cell, tool, pressing_depth_m(cell, tool, force)), "paper",
                     default_tilt_deg(cell, tool))
    optimiser = PathOptimiser(robot, shoe[0], None, shoe[1])
    if counted is not None:
        evaluate = optimiser.solver.evaluate

        def counting(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
            counted.append(1)
            return evaluate(*args, **kwargs)

        optimiser.solver.evaluate = counting  # type: ignore[method-assign]
    return task, optimiser.optimise(task, "paper", TaughtPositions(cell, robot).q_home)


@pytest.mark.parametrize(("tool", "force", "most"), DENSE)
def test_a_300_point_path_takes_few_evaluations_and_stays_feasible(
    cell: Cell, robot: Robot, shoe: tuple[CollisionModel, ShoeSurface], tool: str, force: float | None, most: int
) -> None:
    counted: list[int] = []
    _, sol = _dense_solution(cell, robot, shoe, tool, force, counted)
    assert sol.feasible, sol.reason
    assert len(counted) <= most, f"{len(counted)} evaluations of the criteria (at most {most})"
    assert sol.evaluation is not None and sol.evaluation.min_clearance >= 0.005


def test_culling_the_sponges_vertices_changes_no_depth(
    cell: Cell, robot: Robot, shoe: tuple[CollisionModel, ShoeSurface], monkeypatch: pytest.MonkeyPatch
) -> None:
    task, sol = _dense_solution(cell, robot, shoe, "sponge", None)
    sponge = tool_surface(cell, "sponge")
    assert sponge is not None
    surface = shoe[1]
    T = sol.T_flange @ np.linalg.inv(task.T_shoe_flange)[None]
    poses = [T]
    for push_mm, tilt in ((3.0, 0.0), (8.0, 0.15), (20.0, -0.3), (-2.0, 0.1), (45.0, 0.0)):
        R = Rotation.from_rotvec([tilt, 0.5 * tilt, 0.0]).as_matrix()
        Tp = T.copy()
        Tp[:, :3, :3] = R @ T[:, :3, :3]
        Tp[:, :3, 3] = (T[:, :3, 3] - sponge.centre) @ R.T + sponge.centre - push_mm / 1000.0 * sponge.axis
        poses.append(Tp)
    culled = [sponge_depths(surface, sponge, Tp) for Tp in poses]
    monkeypatch.setattr(twin.contact_depth, "_may_reach_foam", lambda surface, idx, c, n, radius: idx)
    every = [sponge_depths(surface, sponge, Tp) for Tp in poses]
    for a, b in zip(culled, every, strict=True):
        np.testing.assert_array_equal(a, b)
    assert max(float(np.nanmax(d)) for d in every) > 0.005  # some poses press the shoe well into the foam


def test_swept_boxes_hold_every_cover_sphere(
    cell: Cell, robot: Robot, shoe: tuple[CollisionModel, ShoeSurface]
) -> None:
    _, sol = _dense_solution(cell, robot, shoe, "hard-brush", 40.0)
    model = shoe[0]
    poses = model.body_poses(BatchKinematics(robot).frames(sol.q))
    lo, hi = model.swept_bounds(poses)
    for k in range(model.n_moving):
        c, r = poses.centres(k)
        np.testing.assert_allclose(lo[k], (c - r[None, :, None]).min(axis=(0, 1)), atol=1e-12)
        np.testing.assert_allclose(hi[k], (c + r[None, :, None]).max(axis=(0, 1)), atol=1e-12)


@pytest.mark.parametrize("tool", ["hard-brush", "sponge", "spray-gun"])
def test_the_tool_rotation_in_closed_form_is_the_three_turns(cell: Cell, tool: str) -> None:
    toe = project_all(cell, "oxford", 42, "right", names=["toe"])["toe"]
    task = path_task(cell, toe, tool_contact(cell, tool, 0.0), "paper", default_tilt_deg(cell, tool))
    s = np.random.default_rng(3).normal(0.0, 0.6, (len(task), 7))
    turns = task.R_shoe_tool @ _rot(2, s[:, 0]) @ _rot(0, s[:, 2]) @ _rot(1, s[:, 3])
    np.testing.assert_allclose(task.tool_rotation(s), turns, atol=1e-14)
