"""How deep a shoe lies in a felt roller (twin/optimiser/penetration.py), against analytic cases.

A sphere and a box pressed into a cylinder by a known amount: the deepest point of a sphere of
radius rho whose centre lies D from the axis inside the felt's band is radius - (D - rho); half
outside the band (its centre a beyond the band's edge), the deepest in-band point is on the
edge's plane, where the sphere's section has radius sqrt(rho^2 - a^2); a flat face pressed
delta lies delta deep wherever its closest line to the axis is, even on two triangles whose
corners are far outside the felt. Then the optimiser on the free-form mesh: the vamp on the hard
brush, whose surface bulges deeper than the pressing depth + 1 mm, is infeasible with a reason
that names the point, the depth, the allowance and a fix.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from twin.cell import load_cell
from twin.optimiser import StepSpec, optimise_paths
from twin.optimiser.penetration import ShoeSurface, felt_depths
from twin.optimiser.tasks import ToolContact
from twin.robot import load_robot
from twin.shoes import shoe_mesh
from twin.templates import project_all

EXAMPLE_MESH = Path(__file__).resolve().parent.parent / "examples" / "scan-oxford-42.stl"
RADIUS, WIDTH = 0.075, 0.080


def _roller(depth_m: float) -> ToolContact:
    """A felt roller whose axis is base y through (0, 0, 0), nominal contact on +x."""
    T = np.eye(4)
    T[:3, :3] = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # x, y (axis), z (out)
    T[:3, 3] = [RADIUS, 0.0, 0.0]
    return ToolContact("felt", "roller", T, RADIUS, depth_m, math.radians(110.0), WIDTH)


def _at(p: np.ndarray) -> np.ndarray:
    """(1, 4, 4) a shoe pose: the shoe's frame translated to p in the base."""
    T = np.eye(4)
    T[:3, 3] = p
    return T[None]


def test_the_felt_has_its_own_axis_and_centre() -> None:
    tool = _roller(0.01)
    assert np.allclose(tool.centre, 0.0) and np.allclose(tool.axis, [0.0, 1.0, 0.0])


@pytest.mark.parametrize("delta_mm", [0.5, 5.0, 19.05, 22.0])
def test_a_sphere_pressed_in_lies_as_deep_as_it_was_pressed(delta_mm: float) -> None:
    rho = 0.03
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=rho)
    surface = ShoeSurface(sphere.vertices, sphere.faces)
    delta = delta_mm / 1000.0
    # centre at distance D = R - delta + rho from the axis, in a direction off the nominal contact
    u = np.array([math.cos(0.4), 0.0, math.sin(0.4)])
    depth = felt_depths(surface, _roller(0.01), _at((RADIUS - delta + rho) * u + [0.0, 0.01, 0.0]))[0]
    faceting = rho * (1.0 - math.cos(np.max(sphere.edges_unique_length) / rho / math.sqrt(3.0)))
    assert delta - faceting - 1e-6 <= depth <= delta + 1e-6


def test_a_sphere_half_outside_the_band_lies_deepest_on_its_edge() -> None:
    rho, a, delta = 0.03, 0.012, 0.004
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=rho)
    surface = ShoeSurface(sphere.vertices, sphere.faces)
    D = RADIUS - delta + rho
    depth = felt_depths(surface, _roller(0.01), _at(np.array([D, WIDTH / 2 + a, 0.0])))[0]
    want = RADIUS - (D - math.sqrt(rho**2 - a**2))
    assert 0.0 < want < delta - 0.002  # the edge, not the sphere's deepest point
    assert depth == pytest.approx(want, abs=0.05e-3)


def test_a_flat_face_on_two_triangles_far_outside_the_felt() -> None:
    delta = 0.006
    box = trimesh.creation.box(extents=(0.05, 0.2, 0.2))  # 12 triangles, corners 141 mm from the face's centre
    surface = ShoeSurface(box.vertices, box.faces)
    assert len(box.vertices) == 8
    # the box's -x face at distance R - delta from the axis
    depths = felt_depths(surface, _roller(0.01), np.concatenate([_at(np.array([RADIUS - delta + 0.025, y, 0.0]))
                                                                for y in (0.0, 0.05)]))
    assert np.allclose(depths, delta, atol=surface.sag_m(RADIUS - delta) + 1e-9)
    # its corners alone (the vertices) say nothing is in the felt
    corners = ShoeSurface(box.vertices[:, None].repeat(3, axis=1).reshape(-1, 3), np.arange(24).reshape(8, 3))
    assert felt_depths(corners, _roller(0.01), _at(np.array([RADIUS - delta + 0.025, 0.0, 0.0])))[0] == 0.0


def test_a_shoe_beside_the_felt_and_a_pose_out_of_reach() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    surface = ShoeSurface(sphere.vertices, sphere.faces)
    T = np.concatenate([_at(np.array([0.2, 0.0, 0.0])), np.full((1, 4, 4), np.nan)])
    depths = felt_depths(surface, _roller(0.01), T)
    assert depths[0] == 0.0 and math.isnan(depths[1])


REASON = re.compile(r"vamp on hard-brush: point (\d+) of \d+ \(target \[.*\] mm in the shoe\): collision: the shoe "
                    r"lies (\d+\.\d\d) mm deep in the felt of hard-brush, (\d+\.\d\d) mm deeper than the pressing "
                    r"depth 19\.05 mm \+ 1 mm allows .*; suggestion: .*lower the step's force.*tilt=")


def _ridged_last(cell: object, path: object, height_m: float = 0.004, aside_m: float = 0.02) -> object:
    """The size-42 last with a smooth bump `height_m` high beside the middle of `path` (`aside_m` across it,
    under the felt's 80 mm width but off the path's own points)."""
    mesh = shoe_mesh(cell, "oxford", 42, "right").copy()
    i = len(path.points) // 2
    p, n = path.points[i], path.normals[i]
    travel = path.points[i + 1] - path.points[i - 1]
    across = np.cross(n, travel)
    c = p + aside_m * across / np.linalg.norm(across)
    v = np.asarray(mesh.vertices)
    w = height_m * np.exp(-np.sum((v - c) ** 2, axis=1) / (2 * 0.007**2))
    return trimesh.Trimesh(v + w[:, None] * mesh.vertex_normals, mesh.faces, process=False)


def test_a_vamp_deeper_in_the_felt_than_allowed_is_infeasible_and_says_where() -> None:
    cell = load_cell()
    robot = load_robot(cell)
    paths = project_all(cell, "oxford", 42, "right", names=["vamp", "toe"])
    steps = [StepSpec(0, "brush", "hard-brush", 40.0, (paths["vamp"], paths["toe"]))]
    ridged = _ridged_last(cell, paths["vamp"])
    program = optimise_paths(cell, robot, "oxford", 42, "right", steps, mesh=ridged)
    vamp, toe = program.paths[(0, "vamp")], program.paths[(0, "toe")]
    assert not vamp.feasible and vamp.module is None
    m = REASON.search(vamp.reason)
    assert m, vamp.reason
    point, depth, excess = int(m.group(1)), float(m.group(2)), float(m.group(3))
    assert depth == pytest.approx(40.0 / 2.1 + 1.0 + excess, abs=0.011)
    entries = {e["path"]: e for e in program.report["paths"]}
    assert entries["vamp"]["contact_depths_mm"][point - 1] == pytest.approx(depth, abs=0.005)
    # the toe is feasible and its report says how deep it lies, within 1 mm of depth_mm (CONTRACT section 6)
    assert toe.feasible
    got = entries["toe"]["contact_depths_mm"]
    assert len(got) == len(entries["toe"]["points"]) and all(abs(d - entries["toe"]["depth_mm"]) <= 1.0 for d in got)


def test_the_contact_angle_does_not_change_how_deep_the_shoe_lies() -> None:
    """The optimiser measures a tilt-free roller path once, at contact angle 0: the felt is a cylinder."""
    from twin.optimiser.collision import CollisionModel
    from twin.optimiser.optimise import PathOptimiser
    from twin.optimiser.tasks import path_task, pressing_depth_m, tool_contact
    from twin.shoes import shoe_mesh
    from twin.taught import HOME_SEED

    cell = load_cell()
    robot = load_robot(cell)
    mesh = shoe_mesh(cell, "oxford", 42, "right")  # smooth: the toe lies at the pressing depth all along
    surface = ShoeSurface(mesh.vertices, mesh.faces)
    toe = project_all(cell, "oxford", 42, "right", names=["toe"])["toe"]
    task = path_task(cell, toe, tool_contact(cell, "hard-brush", pressing_depth_m(cell, "hard-brush", 40.0)), "paper")
    sol = PathOptimiser(robot, CollisionModel(cell, robot, mesh), None, surface).optimise(task, "paper",
                                                                                          np.asarray(HOME_SEED))
    assert sol.feasible and np.ptp(sol.s[:, 1]) > math.radians(30)  # the contact moved round the felt
    s0 = sol.s.copy()
    s0[:, 1] = 0.0  # the same pose on the felt but for the contact angle
    at_zero = felt_depths(surface, task.tool, task.shoe_poses(s0)[0])
    assert np.allclose(felt_depths(surface, task.tool, sol.T_base_shoe), at_zero, atol=1e-9)
    assert np.allclose(at_zero, task.tool.depth_m, atol=0.5e-3)  # the toe lies at the pressing depth
