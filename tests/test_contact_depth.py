"""How deep a mesh lies in the working tool's real surface (twin/contact_depth.py), against analytic cases.

The tools' geometry comes from config/cell.toml through the test's own reading of it
(`tests.fk_oracle.tool_geometry`), the robot's pose from its independent forward kinematics:
- a sphere of radius rho pressed delta into a felt roller (centre R - delta + rho from the axis,
  in the band) lies delta deep; against a worn felt of radius R' it lies R' - (R - delta) deep;
- a sphere pressed delta into the sponge's face within its disc lies delta deep; one whose centre
  lies e > r off the face's axis lies deepest on the rim: d_c + sqrt(rho^2 - (e - r)^2), d_c the
  centre's depth past the face;
- a plane of two triangles, all corners far outside the disc, tilted by theta about a line of the
  face through its centre lies r tan(theta) deep (on the rim, where no corner and no edge is);
- a box whose flat face is pressed delta lies delta deep; one that goes through the foam, its thickness;
- the spray gun has no depth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from tests import fk_oracle
from twin.cell import Cell
from twin.contact_depth import ContactGauge, tool_surface
from twin.robot import Robot

SPHERE = trimesh.creation.icosphere(subdivisions=5, radius=0.03)


def _faceting(mesh: trimesh.Trimesh, rho: float) -> float:
    """How far inside its sphere an icosphere's flat triangles can lie (its sampling sag)."""
    return rho * (1.0 - math.cos(float(np.max(mesh.edges_unique_length)) / rho / math.sqrt(3.0)))


def _depth(cell: Cell, robot: Robot, tool: str, mesh: trimesh.Trimesh, T_base_shoe: np.ndarray,
           radius_mm: float | None = None) -> float:
    """The gauge's depth of `mesh` (shoe frame) at a shoe pose reached through the joints of the robot."""
    T_flange = T_base_shoe @ np.linalg.inv(cell.T_flange_shoe())
    q = robot.ik_nearest(T_flange, np.radians([0.0, 10.0, 10.0, 0.0, 30.0, 0.0]))
    assert q is not None, "the pose is within reach"
    # the shoe's pose the joints really give (independent forward kinematics): the mesh goes there
    T_real = fk_oracle.fk(q) @ fk_oracle.T_flange_shoe()
    assert np.allclose(T_real, T_base_shoe, atol=1e-6)
    d = ContactGauge(cell, robot, mesh.vertices, mesh.faces).depths_mm(tool, np.asarray([q]), radius_mm)
    assert d is not None and d.shape == (1,)
    return float(d[0])


def _pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


# At the sponge the test meshes sit where a shoe's toe would (this far from the shoe's origin, its frame):
# a mesh at the origin itself would put the flange beside the robot's base, out of reach.
TOE = np.array([0.20, 0.0, -0.05])


def _toe_held(mesh: trimesh.Trimesh, T_base_mesh: np.ndarray) -> tuple[trimesh.Trimesh, np.ndarray]:
    """`mesh` moved to `TOE` in the shoe's frame and the shoe's pose that leaves it at `T_base_mesh`."""
    shifted = mesh.copy()
    shifted.apply_translation(TOE)
    T = np.eye(4)
    T[:3, 3] = -TOE
    return shifted, T_base_mesh @ T


def _sponge_frame(cell: Cell, robot: Robot) -> np.ndarray:
    """A rotation whose z is the sponge's face normal, turned about it and with the shoe's z along or against
    it, so that a shoe whose toe is at the face is in reach (`_facing_sponge`, `_toe_held`). The face is round
    and the meshes these tests press (a sphere, a box, a plane through its centre) are symmetric: neither
    changes a depth."""
    g = fk_oracle.tool_geometry("sponge")
    n = g["axis"] / np.linalg.norm(g["axis"])
    around = [g["centre"] + d for d in (np.zeros(3), *(0.05 * e for e in np.vstack([np.eye(3), -np.eye(3)])))]
    for flip in (math.pi, 0.0):
        for turn in np.radians(np.arange(0.0, 360.0, 30.0)):
            R = _frame(n) @ fk_oracle.rot("z", turn) @ fk_oracle.rot("x", flip)
            for tilt in (0.0, math.radians(8.0)):  # the tilted plane's pose too
                if not all(_reachable(cell, robot, _toe_held(SPHERE, _pose(R @ fk_oracle.rot("y", tilt), p))[1])
                           for p in around):  # the tests' poses lie within 5 cm of the face's centre
                    break
            else:
                return R @ fk_oracle.rot("x", math.pi)  # so that `_facing_sponge` gives R
    raise AssertionError("no shoe at the sponge is in reach")


def _reachable(cell: Cell, robot: Robot, T_base_shoe: np.ndarray) -> bool:
    T_flange = T_base_shoe @ np.linalg.inv(cell.T_flange_shoe())
    return robot.ik_nearest(T_flange, np.radians([0.0, 10.0, 10.0, 0.0, 30.0, 0.0])) is not None


def _facing_sponge(F: np.ndarray) -> np.ndarray:
    """The shoe's rotation at the sponge, its z along the face's normal (F: `_sponge_frame`)."""
    return F @ fk_oracle.rot("x", math.pi)


def _sponge_depth(cell: Cell, robot: Robot, mesh: trimesh.Trimesh, T_base_mesh: np.ndarray) -> float:
    """[mm] `_depth` on the sponge of `mesh` placed at `T_base_mesh`, held as a shoe's toe."""
    held, T = _toe_held(mesh, T_base_mesh)
    return _depth(cell, robot, "sponge", held, T)


def _frame(z: np.ndarray) -> np.ndarray:
    """A rotation whose z is `z` (any x)."""
    z = z / np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _held_towards(point: np.ndarray, turn_deg: float = 20.0) -> np.ndarray:
    """The shoe's rotation with the flange level and pointing from the robot's base at `point` (in reach)."""
    z = np.array([point[0], point[1], 0.0])
    z /= np.linalg.norm(z)
    x = np.array([0.0, 0.0, -1.0])
    R_flange = np.column_stack([x, np.cross(z, x), z]) @ fk_oracle.rot("z", math.radians(turn_deg))
    return R_flange @ fk_oracle.T_flange_shoe()[:3, :3]


@pytest.mark.parametrize(("delta_mm", "worn_mm"), [(0.5, None), (19.05, None), (8.0, 72.0)])
def test_a_sphere_pressed_into_the_felt(cell: Cell, robot: Robot, delta_mm: float, worn_mm: float | None) -> None:
    g = fk_oracle.tool_geometry("hard-brush")
    rho, delta = 0.03, delta_mm / 1000.0
    u = g["contact_direction"] * math.cos(0.3) + np.array([0.0, 0.0, 1.0]) * math.sin(0.3)  # off the nominal
    u -= (u @ g["axis"]) * g["axis"]
    u /= np.linalg.norm(u)
    centre = g["centre"] + (g["radius"] - delta + rho) * u + 0.01 * g["axis"]
    got = _depth(cell, robot, "hard-brush", SPHERE, _pose(_held_towards(centre), centre), worn_mm)
    want = delta if worn_mm is None else worn_mm / 1000.0 - (g["radius"] - delta)
    assert want - _faceting(SPHERE, rho) - 1e-6 <= got / 1000.0 <= want + 1e-6


def test_a_sphere_pressed_into_the_sponge(cell: Cell, robot: Robot) -> None:
    g = fk_oracle.tool_geometry("sponge")
    rho, delta = 0.03, 0.002
    n = g["axis"] / np.linalg.norm(g["axis"])
    F = _sponge_frame(cell, robot)
    side = F[:, 0]
    centre = g["centre"] + (rho - delta) * n + 0.5 * g["radius"] * side  # within the disc, off its centre
    got = _sponge_depth(cell, robot, SPHERE, _pose(_facing_sponge(F), centre)) / 1000.0
    assert delta - _faceting(SPHERE, rho) - 1e-6 <= got <= delta + 1e-6


def test_a_sphere_beyond_the_sponges_rim_lies_deepest_on_it(cell: Cell, robot: Robot) -> None:
    g = fk_oracle.tool_geometry("sponge")
    rho, r = 0.03, g["radius"]
    n = g["axis"] / np.linalg.norm(g["axis"])
    F = _sponge_frame(cell, robot)
    side = F[:, 0]
    e, d_c = r + 0.015, -0.02  # the centre 15 mm beyond the rim, 20 mm in front of the face
    centre = g["centre"] - d_c * n + e * side
    want = d_c + math.sqrt(rho**2 - (e - r) ** 2)
    assert 0.0 < want < rho + d_c - 0.001  # the rim, not the sphere's deepest point
    got = _sponge_depth(cell, robot, SPHERE, _pose(_facing_sponge(F), centre)) / 1000.0
    assert want - _faceting(SPHERE, rho) - 1e-6 <= got <= want + 1e-6


def test_a_tilted_plane_far_outside_the_disc_lies_deepest_on_the_rim(cell: Cell, robot: Robot) -> None:
    g = fk_oracle.tool_geometry("sponge")
    r, theta = g["radius"], math.radians(8.0)
    F = _sponge_frame(cell, robot)
    # a square 0.4 m across in the shoe frame's xy plane (two triangles), its normal the shoe's z
    plane = trimesh.Trimesh([[-0.2, -0.2, 0.0], [0.2, -0.2, 0.0], [0.2, 0.2, 0.0], [-0.2, 0.2, 0.0]],
                            [[0, 1, 2], [0, 2, 3]], process=False)
    # through the face's centre, turned theta about the face's y: its z towards the tool's face is -n tilted
    R = F @ fk_oracle.rot("y", theta) @ fk_oracle.rot("x", math.pi)  # as `_facing_sponge`, tilted
    got = _sponge_depth(cell, robot, plane, _pose(R, g["centre"])) / 1000.0
    assert got == pytest.approx(r * math.tan(theta), abs=1e-9)


def test_a_box_pressed_flat_and_one_through_the_foam(cell: Cell, robot: Robot) -> None:
    g = fk_oracle.tool_geometry("sponge")
    n = g["axis"] / np.linalg.norm(g["axis"])
    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    R = _facing_sponge(_sponge_frame(cell, robot))
    flat = _sponge_depth(cell, robot, box, _pose(R, g["centre"] + (0.025 - 0.003) * n)) / 1000.0
    assert flat == pytest.approx(0.003, abs=1e-9)
    through = _sponge_depth(cell, robot, box, _pose(R, g["centre"] + (0.025 - 0.047) * n)) / 1000.0
    assert through == pytest.approx(0.040, abs=1e-9)  # no deeper than the 40 mm of foam


def test_nothing_near_the_tool_and_the_spray_gun(cell: Cell, robot: Robot) -> None:
    g = fk_oracle.tool_geometry("hard-brush")
    centre = g["centre"] + (g["radius"] + 0.035) * g["contact_direction"]
    assert _depth(cell, robot, "hard-brush", SPHERE, _pose(_held_towards(centre), centre)) == 0.0
    gauge = ContactGauge(cell, robot, SPHERE.vertices, SPHERE.faces)
    assert gauge.depths_mm("spray-gun", np.zeros((3, 6))) is None
    assert tool_surface(cell, "spray-gun") is None


def test_a_point_without_joints_has_no_depth(cell: Cell, robot: Robot) -> None:
    q = np.full((2, 6), np.nan)
    q[0] = 0.0
    d = ContactGauge(cell, robot, SPHERE.vertices, SPHERE.faces).depths_mm("sponge", q)
    assert d is not None and d[0] == 0.0 and math.isnan(d[1])
