"""The machines as a plant has them: the brushing machine's hoods and the roller's usable arc, the open booth."""

from __future__ import annotations

import shutil
from pathlib import Path

import fcl
import numpy as np
import pytest
import trimesh

from twin.cell import Body, Cell, load_cell
from twin.contact_arc import Obstacle, blocked, contact_direction_at, usable_arc
from twin.errors import ConfigError
from twin.geometry import frame_from_z, transform
from twin.optimiser.tasks import ToolContact

REPO = Path(__file__).resolve().parent.parent

# a roller as in cell.toml: axis +y, nominal contact towards -x (the robot)
CENTRE, AXIS, TOWARDS = (0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0)
R, WIDTH = 0.08, 0.08


@pytest.fixture(scope="module")
def cell() -> Cell:
    return load_cell()


def _at(angle: float, radius: float) -> np.ndarray:
    """The point at `radius` from the roller's centre in the direction of contact angle `angle`."""
    return np.asarray(CENTRE) + radius * contact_direction_at(AXIS, TOWARDS, np.array([angle]))[0]


def _rod_limit(theta_e: float, r_e: float, rod: float, rho: float, gap: float) -> float:
    """The contact angle at which a shoe circle (radius rho) touching the felt comes `gap` from a rod.

    Law of cosines: shoe centre at r + rho, rod axis at r_e, distance rho + rod + gap between them.
    """
    c = (r_e**2 + (R + rho) ** 2 - (rho + rod + gap) ** 2) / (2.0 * r_e * (R + rho))
    return float(np.arccos(c))


def test_the_contact_angle_turns_the_frame_as_the_optimiser_does() -> None:
    # the sign convention: ToolContact.frames turns the nominal contact frame about the roller's axis
    tool = load_cell().tool("soft-brush")
    tc = ToolContact(name="soft-brush", kind="roller", T_base_contact=tool.T_machine_contact(), radius_m=R,
                     depth_m=0.0, arc=(-np.pi, np.pi), width_m=WIDTH)
    phi = np.radians([-120.0, -90.0, -30.0, 0.0, 45.0, 90.0, 150.0])
    z = tc.frames(phi)[:, :3, 2]
    np.testing.assert_allclose(contact_direction_at(tool.axis, tool.contact_direction(), phi), z, atol=1e-12)
    # +90 deg is the top of a roller whose axis is +y and whose nominal contact faces -x
    np.testing.assert_allclose(contact_direction_at(AXIS, TOWARDS, np.radians([90.0]))[0], [0, 0, 1], atol=1e-12)


@pytest.mark.parametrize("rho", [0.02, 0.05, 0.12])
def test_a_hood_edge_rod_ends_the_arc_where_the_law_of_cosines_says(rho: float) -> None:
    # a hood with a rolled front edge (a rod along the felt) above the front, and a wax unit's rod below the back
    top, bottom = np.radians(100.0), np.radians(-140.0)
    r_e, rod, gap = 0.105, 0.006, 0.004
    obs = [Obstacle("cylinder", (rod, 0.3), tuple(_at(a, r_e)), AXIS) for a in (top, bottom)]  # type: ignore[arg-type]
    lo, hi = usable_arc(CENTRE, AXIS, TOWARDS, R, WIDTH, obs, rho, gap)
    margin = _rod_limit(top, r_e, rod, rho, gap)
    assert np.degrees(hi) == pytest.approx(np.degrees(top - margin), abs=0.05)
    assert np.degrees(lo) == pytest.approx(np.degrees(bottom + margin), abs=0.05)
    # the flatter the shoe, the larger the margin it needs at the edge
    assert margin > _rod_limit(top, r_e, rod, rho / 2, gap)


def test_a_box_corner_ends_the_arc_where_the_shoe_circle_reaches_it() -> None:
    # a hood's top plate (a box running back from its front corner E); at the arc's end the shoe
    # circle's centre lies below and in front of E, so E is the box's nearest point
    rho, gap = 0.02, 0.0
    e = _at(np.radians(100.0), 0.11)
    box = Obstacle("box", (0.2, 0.3, 0.2), (e[0] + 0.1, 0.0, e[2] + 0.1))
    lo, hi = usable_arc(CENTRE, AXIS, TOWARDS, R, WIDTH, [box], rho, gap)
    r_e = float(np.linalg.norm(e - np.asarray(CENTRE)))
    expected = np.radians(100.0) - _rod_limit(np.radians(100.0), r_e, 0.0, rho, gap)
    c = _at(expected, R + rho)
    assert c[0] < e[0] and c[2] < e[2]  # the oracle's premise: the corner is the nearest point
    assert np.degrees(hi) == pytest.approx(np.degrees(expected), abs=0.05)
    # nothing below: the arc runs round underneath and the back up to the plate's far side
    assert lo < -np.pi / 2


def test_an_open_roller_is_usable_all_round_and_a_covered_contact_is_refused() -> None:
    assert usable_arc(CENTRE, AXIS, TOWARDS, R, WIDTH, [], 0.05) == (-np.pi, np.pi)
    wall = Obstacle("box", (0.02, 0.3, 0.4), (-R - 0.01, 0.0, 1.0))  # a plate on the felt's front
    with pytest.raises(ValueError, match="nominal contact"):
        usable_arc(CENTRE, AXIS, TOWARDS, R, WIDTH, [wall], 0.05)


@pytest.mark.parametrize("tool", ["hard-brush", "soft-brush"])
def test_the_configured_rollers_arc_clears_every_body_by_an_independent_distance(cell: Cell, tool: str) -> None:
    """fcl's exact cylinder-to-primitive distance (not the arc's sampling) agrees with the arc's ends."""
    t = cell.tool(tool)
    lo, hi = t.contact_arc_rad()
    rho, gap = 0.05, 0.005  # the defaults (DEFAULT_ARC_SHOE_RADIUS_MM, DEFAULT_ARC_CLEARANCE_MM)
    r = t.radius_mm / 1000.0
    width = float(t.params["width_mm"]) / 1000.0
    objs = []
    for b in cell.machine(t.machine).bodies:
        geom = fcl.Box(*b.size) if b.kind == "box" else fcl.Cylinder(*b.size)
        Rb = np.eye(3) if b.kind == "box" else frame_from_z(b.axis)
        objs.append(fcl.CollisionObject(geom, fcl.Transform(Rb, np.asarray(b.position))))
    shoe_geom = fcl.Cylinder(rho, width)

    def clearance(phi: float) -> float:
        d = contact_direction_at(t.axis, t.contact_direction(), np.array([phi]))[0]
        c = np.asarray(t.centre) + (r + rho) * d
        shoe = fcl.CollisionObject(shoe_geom, fcl.Transform(frame_from_z(t.axis), c))
        req = fcl.DistanceRequest(enable_signed_distance=True)
        return min(fcl.distance(shoe, o, req, fcl.DistanceResult()) for o in objs)

    for phi in np.linspace(lo + 0.01, hi - 0.01, 60):
        assert clearance(float(phi)) >= gap - 5e-4, np.degrees(phi)
    assert clearance(hi + np.radians(1.0)) < gap + 5e-4
    assert clearance(lo - np.radians(1.0)) < gap + 5e-4
    # a plant's machine: the felt open from the front and underneath, the hood over the top
    assert lo < -np.pi / 2 < 0.0 < hi < np.pi / 2
    assert hi - lo > np.radians(180.0)  # a quarter path turns the shoe by half a turn about the felt's axis


def test_the_arc_follows_the_felt_and_the_override(cell: Cell, tmp_path: Path) -> None:
    t = cell.tool("soft-brush")
    lo, hi = t.contact_arc_rad()
    worn = cell.with_tool_radius("soft-brush", 62.0).tool("soft-brush")
    wlo, whi = worn.contact_arc_rad()
    assert (wlo, whi) != (lo, hi)  # the hood stays, the felt shrinks: a new arc
    # a tighter shoe reaches nearer the hood
    assert t.contact_arc_rad(shoe_radius_m=0.02)[1] > hi
    cfg = tmp_path / "config"
    shutil.copytree(REPO / "config", cfg)
    text = (cfg / "cell.toml").read_text()
    waxes = 'waxes = ["high-gloss", "neutral"]'
    text = text.replace(waxes, waxes + "\nusable_arc_deg = [-100.0, 60.0]")
    (cfg / "cell.toml").write_text(text)
    over = load_cell(cfg).tool("soft-brush").contact_arc_rad()
    np.testing.assert_allclose(np.degrees(over), [-100.0, 60.0])
    with pytest.raises(ConfigError):
        cell.tool("sponge").contact_arc_rad()


def _booth_cell(tmp_path: Path, extra: str) -> Path:
    cfg = tmp_path / "config"
    shutil.copytree(REPO / "config", cfg)
    text = (cfg / "cell.toml").read_text()
    start = text.index("bodies = [", text.index("[machines.spray-cabin]"))
    end = text.index("\n]\n", start) + 3
    (cfg / "cell.toml").write_text(text[:start] + f"bodies = [\n  {extra},\n]\n" + text[end:])
    return cfg


def test_a_booth_is_five_boxes_round_an_empty_inside_open_at_its_front(tmp_path: Path) -> None:
    cfg = _booth_cell(tmp_path, '{ name = "booth", booth = [0.6, 0.4, 0.5], position = [0.1, -0.2, 0.7], '
                                'opening = [-1.0, 0.0, 0.0], wall = 0.03 }')
    cell = load_cell(cfg)
    bodies = cell.machine("spray-cabin").bodies
    assert [b.name for b in bodies] == ["back-wall", "left-wall", "right-wall", "roof", "tray"]
    assert all(b.kind == "box" and b.part_of == "booth" for b in bodies)
    meshes = {b.name: trimesh.creation.box(extents=b.size, transform=transform(np.eye(3), b.position)) for b in bodies}
    scene = trimesh.util.concatenate(list(meshes.values()))
    c = np.array([0.1, -0.2, 0.7])
    inside = c + np.random.default_rng(1).uniform(-1, 1, (500, 3)) * np.array([0.3, 0.2, 0.25]) * 0.999
    for m in meshes.values():
        assert not m.contains(inside).any()  # the inside is empty
    # from the middle: a wall in every direction but the opening's (-x); each wall `wall` thick
    dirs = {"back-wall": [1, 0, 0], "roof": [0, 0, 1], "tray": [0, 0, -1], "left-wall": [0, 1, 0],
            "right-wall": [0, -1, 0]}
    half = {"back-wall": 0.3, "roof": 0.25, "tray": 0.25, "left-wall": 0.2, "right-wall": 0.2}
    for name, d in dirs.items():
        loc, _, _ = meshes[name].ray.intersects_location([c], [d])
        dist = sorted(np.linalg.norm(loc - c, axis=1))
        assert dist == pytest.approx([half[name], half[name] + 0.03], abs=1e-9), name
    assert not scene.ray.intersects_any([c], [[-1.0, 0.0, 0.0]])[0]  # out through the opening
    # the viewer stands at -x looking along +x: their left is +y
    assert meshes["left-wall"].bounds[0][1] > c[1] and meshes["right-wall"].bounds[1][1] < c[1]


def test_body_names_must_be_distinct(tmp_path: Path) -> None:
    cfg = _booth_cell(tmp_path, '{ name = "booth", booth = [0.6, 0.4, 0.5], position = [0, 0, 0.7], '
                                'opening = [0.0, 1.0, 0.0] },\n  { name = "roof", box = [0.1, 0.1, 0.1], '
                                'position = [0, 0, 2] }')
    with pytest.raises(ConfigError, match="roof"):
        load_cell(cfg)
    bad = _booth_cell(tmp_path / "b", '{ name = "booth", booth = [0.6, 0.4, 0.5], position = [0, 0, 0.7], '
                                      'opening = [0.0, 0.0, 1.0] }')
    with pytest.raises(ConfigError, match="opening"):
        load_cell(bad)


def _inside_box(cell: Cell) -> tuple[np.ndarray, np.ndarray]:
    """The booth's inside in the base frame, from its walls (the machine stands unrotated)."""
    m = cell.machine("spray-cabin")
    parts = {b.name: b for b in m.bodies if b.part_of}
    p = np.asarray(m.pose.position)
    lo = np.array([parts["right-wall"].position[0] + parts["right-wall"].size[0] / 2,
                   parts["back-wall"].position[1] + parts["back-wall"].size[1] / 2,
                   parts["tray"].position[2] + parts["tray"].size[2] / 2])
    hi = np.array([parts["left-wall"].position[0] - parts["left-wall"].size[0] / 2,
                   parts["roof"].position[1] + parts["roof"].size[1] / 2,
                   parts["roof"].position[2] - parts["roof"].size[2] / 2])
    return lo + p, hi + p


def test_the_gun_and_its_tcp_are_inside_the_booth_with_room_for_a_shoe(cell: Cell) -> None:
    assert np.allclose(cell.machine("spray-cabin").pose.quaternion, (1, 0, 0, 0))
    lo, hi = _inside_box(cell)
    t = cell.tool("spray-gun")
    T_bm = cell.machine("spray-cabin").T_base_machine()
    nozzle = T_bm[:3, :3] @ np.asarray(t.centre) + T_bm[:3, 3]
    tcp = cell.T_base_contact("spray-gun")[:3, 3]
    for p in (nozzle, tcp):
        assert np.all(p > lo) and np.all(p < hi)
    assert np.linalg.norm(tcp - nozzle) == pytest.approx(float(t.params["standoff"]))
    # the TCP: room for a 0.3 m shoe to turn about it sideways and above, and it lies inside the opening
    assert min(tcp[0] - lo[0], hi[0] - tcp[0]) >= 0.3
    assert hi[2] - tcp[2] >= 0.3 and tcp[2] - lo[2] >= 0.2
    assert hi[1] - tcp[1] >= 0.1
    # the roof under the drying shoes' envelope on it
    env_bottom = min(cell.T_base_storage_shoe(i)[2, 3] for i in range(10, 19)) - 0.125
    assert hi[2] + 0.02 <= env_bottom


def test_world_and_collision_model_name_every_new_body(cell: Cell) -> None:
    from twin.optimiser.collision import CollisionModel
    from twin.robot import load_robot
    from twin.world import TwinWorld

    robot = load_robot(cell)
    names = {b.name for b in CollisionModel(cell, robot, None).bodies}
    for n in ("spray-cabin/left-wall", "spray-cabin/roof", "spray-cabin/tray", "spray-cabin/back-wall",
              "brushing-machine/soft-brush-hood-top", "brushing-machine/hard-brush-wax-unit",
              "brushing-machine/soft-brush-duct", "brushing-machine/motor"):
        assert n in names
    with TwinWorld(cell, robot.urdf()) as w:
        assert sorted(w.body_names.values()) == sorted(f"{m}/{b.name}" for m, mm in cell.machines.items()
                                                        for b in mm.bodies)
        # the wax unit presses its bar on the felt: PyBullet sees the two touch, by the bodies' names
        touching = {(a, b) for a, b, _ in w.contacts(0.001)}
        assert ("machine:brushing-machine/soft-brush-wax-unit", "tool:soft-brush") in touching


def test_blocked_sees_a_body_the_shoe_circle_overlaps() -> None:
    ob = Obstacle("box", (0.02, 0.02, 0.02), tuple(_at(0.0, R + 0.05)))  # type: ignore[arg-type]
    b = blocked(CENTRE, AXIS, TOWARDS, R, WIDTH, [ob], 0.05, 0.0, np.radians([0.0, 60.0]))
    assert b.tolist() == [True, False]


def test_body_is_plain_for_old_configs() -> None:
    assert Body("x", "box", (1.0, 1.0, 1.0), (0.0, 0.0, 0.0)).part_of == ""
