"""The primary task and its free parameters: contact frames, pressing depth, twists, steps, eq. 10."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from twin.cell import Cell, load_cell
from twin.optimiser.errors import StepError
from twin.optimiser.tasks import (
    CONTACT,
    N_PARAMS,
    OFFSET_X,
    OFFSET_Z,
    ROLL,
    StepSpec,
    path_task,
    pressing_depth_m,
    tool_contact,
)
from twin.optimiser.variable_tcp import contact_angles, eq10_virtual_point, virtual_targets
from twin.paths import ProjectedPath


@pytest.fixture(scope="module")
def cell() -> Cell:
    return load_cell()


def arc_path(name: str = "arc", n: int = 40, radius: float = 0.05, span: float = 2.5) -> ProjectedPath:
    """A horizontal arc round a vertical axis (like a toe seen from above), normals outward."""
    a = np.linspace(-span / 2, span / 2, n)
    normals = np.column_stack([np.cos(a), np.sin(a), np.zeros(n)])
    points = np.array([0.15, 0.0, -0.08]) + radius * normals
    return ProjectedPath(name, points, normals, radius * span / (n - 1), 1.0)


def test_pressing_depth_is_force_over_compliance(cell: Cell) -> None:
    assert pressing_depth_m(cell, "hard-brush", 42.0) == pytest.approx(0.02)  # 42 N / 2.1 N/mm
    assert pressing_depth_m(cell, "soft-brush", 0.0) == 0.0
    assert pressing_depth_m(cell, "spray-gun", 40.0) == 0.0
    assert pressing_depth_m(cell, "sponge", None) == pytest.approx(0.002)  # the plan compiler's default
    assert pressing_depth_m(cell, "sponge", 5.0) == pytest.approx(0.005)  # 1 N/mm


def test_roller_contacts_lie_on_the_pressed_circumference(cell: Cell) -> None:
    tool = tool_contact(cell, "hard-brush", 0.019)
    phi = np.linspace(-tool.arc_rad, tool.arc_rad, 9)
    C = tool.frames(phi)
    for T, a in zip(C, phi, strict=True):
        r = T[:3, 3] - tool.centre
        assert np.linalg.norm(r - (r @ tool.axis) * tool.axis) == pytest.approx(0.075 - 0.019)
        np.testing.assert_allclose(T[:3, 1], tool.axis, atol=1e-12)  # y along the roller's axis
        np.testing.assert_allclose(T[:3, 2], r / np.linalg.norm(r), atol=1e-12)  # z out of the felt
        assert np.degrees(np.arccos(np.clip(T[:3, 2] @ tool.T_base_contact[:3, 2], -1, 1))) == pytest.approx(
            abs(np.degrees(a)), abs=1e-9)
    nominal = tool_contact(cell, "hard-brush", 0.0).frames(np.zeros(1))[0]
    np.testing.assert_allclose(nominal, cell.T_base_contact("hard-brush"), atol=1e-12)


def test_a_depth_as_deep_as_the_roller_is_refused(cell: Cell) -> None:
    with pytest.raises(StepError, match="radius"):
        tool_contact(cell, "hard-brush", 0.08)


@pytest.mark.parametrize("tool,method", [("hard-brush", "paper"), ("sponge", "paper"), ("spray-gun", "paper"),
                                          ("soft-brush", "fixed-tcp")])
def test_twists_are_the_derivatives_of_the_flange_pose(cell: Cell, tool: str, method: str) -> None:
    task = path_task(cell, arc_path(), tool_contact(cell, tool, 0.01 if tool != "spray-gun" else 0.0), method, 0.5)
    rng = np.random.default_rng(21)
    s = rng.uniform(-0.3, 0.3, size=(len(task), N_PARAMS)) * 0.1
    T, C = task.flange_poses(s)
    Xi = task.twists(s, T, C)
    h = 1e-6
    for k in np.flatnonzero(task.free):
        d = np.zeros(N_PARAMS)
        d[k] = h
        Tp, Tm = task.flange_poses(s + d)[0], task.flange_poses(s - d)[0]
        for i in range(0, len(task), 7):
            np.testing.assert_allclose(Xi[i, :3, k], (Tp[i, :3, 3] - Tm[i, :3, 3]) / (2 * h), atol=1e-6)
            np.testing.assert_allclose(Xi[i, 3:, k], pin.log3(Tp[i, :3, :3] @ Tm[i, :3, :3].T) / (2 * h), atol=1e-6)


def test_free_parameters_follow_the_tool_and_the_method(cell: Cell) -> None:
    path = arc_path()
    roller = tool_contact(cell, "hard-brush", 0.01)
    assert path_task(cell, path, roller, "paper").free[CONTACT]
    assert not path_task(cell, path, roller, "paper").free[ROLL]  # the felt's axis stays across the travel
    assert not path_task(cell, path, roller, "fixed-tcp").free.any()
    sponge = path_task(cell, path, tool_contact(cell, "sponge", 0.002), "paper")
    assert sponge.free[ROLL] and sponge.free[OFFSET_X] and not sponge.free[CONTACT]
    spray = path_task(cell, path, tool_contact(cell, "spray-gun", 0.0), "paper")
    assert spray.free[OFFSET_Z] and spray.upper[OFFSET_Z] > 0
    assert not path_task(cell, path, roller, "dls").free.any()


def test_contact_points_are_on_the_target_with_the_tool_axis_against_the_normal(cell: Cell) -> None:
    path = arc_path()
    task = path_task(cell, path, tool_contact(cell, "soft-brush", 0.012), "paper")
    s = np.zeros((len(task), N_PARAMS))
    s[:, CONTACT] = np.linspace(-0.5, 0.5, len(task))
    T_bs, C = task.shoe_poses(s)
    target = np.einsum("nij,nj->ni", T_bs[:, :3, :3], path.points) + T_bs[:, :3, 3]
    np.testing.assert_allclose(target, C[:, :3, 3], atol=1e-12)
    normal = np.einsum("nij,nj->ni", T_bs[:, :3, :3], path.normals)
    np.testing.assert_allclose(normal, -C[:, :3, 2], atol=1e-12)


def test_variable_tcp_keeps_the_shoe_still_on_an_arc_round_the_roller_axis(cell: Cell) -> None:
    """Paper section 8: on a path that turns about the roller's axis the contact follows the turn."""
    n = 30
    a = np.linspace(-0.8, 0.8, n)  # turns 92 degrees about the shoe's y axis
    normals = np.column_stack([np.cos(a), np.zeros(n), np.sin(a)])
    path = ProjectedPath("cap", np.array([0.1, 0, -0.05]) + 0.04 * normals, normals, 0.04 * 1.6 / (n - 1), 1.0)
    task = path_task(cell, path, tool_contact(cell, "hard-brush", 0.01), "paper")
    s = np.zeros((n, N_PARAMS))
    s[:, CONTACT] = contact_angles(task.R_shoe_tool, task.tool.arc_rad)
    assert np.ptp(s[:, CONTACT]) == pytest.approx(1.6, abs=1e-6)
    R = task.shoe_poses(s)[0][:, :3, :3]
    turn = [np.degrees(np.arccos(np.clip((np.trace(R[0].T @ Ri) - 1) / 2, -1, 1))) for Ri in R]
    assert max(turn) < 1e-4  # [deg] the shoe only slides


def test_eq10_virtual_points_are_the_robtargets(cell: Cell) -> None:
    path = arc_path()
    tool = tool_contact(cell, "hard-brush", 0.019)
    task = path_task(cell, path, tool, "paper")
    s = np.zeros((len(task), N_PARAMS))
    s[:, CONTACT] = np.linspace(-1.0, 1.0, len(task))
    T_bs, _ = task.shoe_poses(s)
    V = virtual_targets(T_bs, tool.T_base_contact)
    for i in range(len(task)):
        x = eq10_virtual_point(path.points[i], T_bs[i, :3, :3], tool, s[i, CONTACT])
        np.testing.assert_allclose(V[i, :3, 3], x, atol=1e-12)
        np.testing.assert_allclose(T_bs[i] @ V[i], tool.T_base_contact, atol=1e-12)


def test_step_specs_refuse_what_the_report_cannot_check() -> None:
    p = arc_path()
    with pytest.raises(StepError, match="orientation_tolerance_deg"):
        StepSpec(0, "brush", "hard-brush", 40.0, (p,), orientation_tolerance_deg=31.0)
    with pytest.raises(StepError, match="force_n"):
        StepSpec(0, "brush", "hard-brush", -1.0, (p,))
    with pytest.raises(StepError, match="speed_mm_s"):
        StepSpec(0, "brush", "hard-brush", 40.0, (p,), speed_mm_s=0.0)
    with pytest.raises(StepError, match="ProjectedPath"):
        StepSpec(0, "brush", "hard-brush", 40.0, ("toe",))  # type: ignore[arg-type]
    assert StepSpec(3, "spray", "spray-gun", None, [p]).paths == (p,)
