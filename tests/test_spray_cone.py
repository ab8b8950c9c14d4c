"""The spray cone: rays evenly by solid angle, what they hit first, against analytic solid angles."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from twin.cell import Cell, load_cell
from twin.geometry import frame_from_z, transform
from twin.spray_cone import SprayCone, booth_meshes, check_spray, trace


def _sphere(centre: np.ndarray, radius: float) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    m.apply_translation(centre)
    return m


def _cap_fraction(beta: float, alpha: float) -> float:
    """The solid angle of a cone of half angle beta over that of one of half angle alpha."""
    return (1.0 - np.cos(beta)) / (1.0 - np.cos(alpha))


@pytest.fixture(scope="module")
def cell() -> Cell:
    return load_cell()


def test_rays_lie_in_the_cone_evenly_by_solid_angle() -> None:
    cone = SprayCone(np.array([0.1, -0.2, 0.3]), np.array([0.0, 1.0, -1.0]), 40.0)
    o, d = cone.rays(4000)
    np.testing.assert_allclose(o, np.repeat([[0.1, -0.2, 0.3]], 4000, axis=0))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    ang = np.arccos(np.clip(d @ cone.axis, -1, 1))
    assert ang.max() <= np.radians(20.0) + 1e-9
    # the share of rays within a narrower cone is the share of its solid angle
    for beta in np.radians([5.0, 10.0, 15.0]):
        assert np.mean(ang <= beta) == pytest.approx(_cap_fraction(beta, np.radians(20.0)), abs=2e-3)
    # no side preferred: the rays' mean direction is the axis
    m = d.mean(axis=0)
    assert np.degrees(np.arccos(m @ cone.axis / np.linalg.norm(m))) < 0.1
    assert cone.solid_angle() == pytest.approx(2 * np.pi * (1 - np.cos(np.radians(20.0))))


@pytest.mark.parametrize("offset_deg", [0.0, 6.0])
def test_a_sphere_inside_the_cone_takes_its_solid_angle_share(offset_deg: float) -> None:
    axis = np.array([0.3, 0.9, -0.2])
    cone = SprayCone(np.zeros(3), axis, 30.0)
    dist, radius = 0.4, 0.03
    beta = np.arcsin(radius / dist)
    assert np.radians(offset_deg) + beta < cone.half_angle  # wholly inside the cone
    R = frame_from_z(axis)
    direction = R @ np.array([np.sin(np.radians(offset_deg)), 0.0, np.cos(np.radians(offset_deg))])
    hits = trace(cone, _sphere(dist * direction, radius), {}, n=20000)
    assert hits.hit_fraction == pytest.approx(_cap_fraction(beta, cone.half_angle), rel=0.01)
    assert hits.escaped == hits.rays - hits.shoe and hits.inside == 0
    assert not hits.clean  # the rest flies off


def test_a_box_round_the_gun_catches_all_but_what_leaves_through_its_opening() -> None:
    # the gun inside an open box, spraying at its back wall: everything lands inside
    parts = {
        "back": trimesh.creation.box((1.0, 0.02, 1.0), transform(np.eye(3), [0, 0.51, 0])),
        "left": trimesh.creation.box((0.02, 1.0, 1.0), transform(np.eye(3), [0.51, 0, 0])),
        "right": trimesh.creation.box((0.02, 1.0, 1.0), transform(np.eye(3), [-0.51, 0, 0])),
        "roof": trimesh.creation.box((1.0, 1.0, 0.02), transform(np.eye(3), [0, 0, 0.51])),
        "floor": trimesh.creation.box((1.0, 1.0, 0.02), transform(np.eye(3), [0, 0, -0.51])),
    }  # open towards -y
    into = trace(SprayCone(np.zeros(3), np.array([0.0, 1.0, 0.0]), 30.0), None, parts, n=3000)
    assert into.inside == 3000 and into.clean
    # spraying out through the opening: nothing of the box is met
    out = trace(SprayCone(np.zeros(3), np.array([0.0, -1.0, 0.0]), 30.0), None, parts, n=3000)
    assert out.escaped == 3000 and not out.clean
    # aimed at the roof's front edge (y = -0.5, z = 0.5) from the middle: a ray meets the roof iff it
    # climbs at least as fast as it heads out (dz >= -dy), the plane z = -y through the apex, the edge
    # and the cone's axis: it halves the cone, so half lands on the roof and half leaves
    tilted = trace(SprayCone(np.array([0.0, 0.0, 0.0]), np.array([0.0, -0.5, 0.5]), 20.0), None, parts, n=20000)
    assert tilted.inside / tilted.rays == pytest.approx(0.5, abs=0.01)


def test_a_gripper_in_the_cone_is_named(cell: Cell) -> None:
    cone = SprayCone.from_cell(cell)
    tcp = cell.T_base_contact("spray-gun")[:3, 3]
    rod = trimesh.creation.cylinder(radius=0.01, height=0.3,
                                    transform=transform(frame_from_z([1.0, 0.0, 0.0]), cone.apex + 0.08 * cone.axis))
    hits = trace(cone, _sphere(tcp + 0.05 * cone.axis, 0.05), booth_meshes(cell), {"gripper": rod}, n=4000)
    assert hits.others["gripper"] > 0 and not hits.clean
    assert "gripper" in hits.describe()
    # oracle: a ray meets the rod iff its line passes within the rod's radius of the rod's axis
    # (line-to-line distance |(P - O) . (d x u)| / |d x u|); the rod lies before the ball
    o, d = cone.rays(4000)
    u = np.array([1.0, 0.0, 0.0])
    n = np.cross(d, u)
    line = np.abs((0.08 * cone.axis) @ n.T) / np.linalg.norm(n, axis=1)
    assert hits.others["gripper"] == pytest.approx(int(np.sum(line < 0.01)), rel=0.02)


def test_the_configured_gun_covers_a_shoe_at_its_tcp(cell: Cell) -> None:
    """A ball of the cone's radius at the TCP, just beyond it: the cone's share it subtends lands on it."""
    cone = SprayCone.from_cell(cell)
    standoff = float(cell.tool("spray-gun").params["standoff"])
    tcp = cell.T_base_contact("spray-gun")
    # the TCP is `standoff` along the gun's axis, the contact frame's z points from the gun to the shoe
    np.testing.assert_allclose(tcp[:3, 3], cone.apex + standoff * cone.axis, atol=1e-6)
    np.testing.assert_allclose(tcp[:3, 2], cone.axis, atol=1e-6)
    radius = 0.03
    ball = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    T = transform(np.eye(3), tcp[:3, 3] + radius * cone.axis)  # its nearest point on the TCP
    hits = check_spray(cell, ball, T, n=8000)
    beta = np.arcsin(radius / (standoff + radius))
    assert hits.hit_fraction == pytest.approx(_cap_fraction(beta, cone.half_angle), rel=0.02)
    assert hits.others == {"spray-cabin/stand": 0, "spray-cabin/gun-mount": 0}


def test_the_booth_meshes_are_its_walls_roof_and_tray(cell: Cell) -> None:
    inside = booth_meshes(cell)
    assert sorted(inside) == sorted(f"spray-cabin/{n}" for n in ("back-wall", "left-wall", "right-wall", "roof",
                                                                   "tray"))
    rest = booth_meshes(cell, inside=False)
    assert "spray-cabin/stand" in rest
    for m in inside.values():
        assert m.is_watertight and m.volume > 0
