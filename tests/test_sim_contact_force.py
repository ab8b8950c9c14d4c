"""The simulated plant presses as deep as the geometry says: the PLC's force from the measured depth.

The simulated robot runs an optimised module (its own inverse kinematics of the robtargets) on
a felt whose true radius is worn 2 mm below what the cell believes, and on the sponge. At every
point it reaches, the floor's contact depth and the PLC's force (the drive FMU's for the felt,
the foam's spring for the sponge) must be the felt's compliance times the depth that an
independent oracle measures: the shoe's mesh carried by the independent forward kinematics
(`tests.fk_oracle`) to the sim's joints, and how far inside a finely faceted cylinder of the felt
at its true radius its surface samples lie from the felt's round face (trimesh's containment and
closest points), or inside the sponge's foam disc of 40 mm (trimesh's signed distance).
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh

from plant_bridge.clock import SimClock
from plant_bridge.devices.sim.floor import Floor
from plant_bridge.devices.sim.plc import SimPlc
from plant_bridge.devices.sim.robot import SimRobot
from tests import fk_oracle
from twin.cell import Cell
from twin.cell_tools import tools_module
from twin.fmu import PlantPhysics
from twin.optimiser import ShoeProgram, StepSpec, optimise_paths
from twin.robot import Robot
from twin.shoes import shoe_mesh
from twin.taught import TaughtPositions
from twin.templates import project_all

SHOE = {"model": "oxford", "size_eu": 42, "side": "right", "mesh": None}
TRUE_RADIUS_MM = 73.0  # the hard brush's felt, worn 2 mm below the cell's 75 mm
DEPTH_TOL_MM = 0.08  # the oracle's random samples (0.05 mm) and the twin's felt samples (0.025 mm)
FOAM_MM = 40.0


@pytest.fixture(scope="module")
def mesh(cell: Cell) -> trimesh.Trimesh:
    return shoe_mesh(cell, "oxford", 42, "right")


@pytest.fixture(scope="module")
def samples(mesh: trimesh.Trimesh) -> np.ndarray:
    return fk_oracle.surface_samples(mesh, 200_000)


@pytest.fixture(scope="module")
def program(cell: Cell, robot: Robot, mesh: trimesh.Trimesh) -> ShoeProgram:
    paths = project_all(cell, "oxford", 42, "right", names=["toe"])
    steps = [StepSpec(0, "brush", "hard-brush", 40.0, (paths["toe"],)),
             StepSpec(1, "cream", "sponge", None, (paths["toe"],))]
    prog = optimise_paths(cell, robot, "oxford", 42, "right", steps, mesh=mesh, key="S-1")
    assert prog.feasible, prog.reasons
    return prog


@pytest.fixture(scope="module")
def physics(cell: Cell) -> Iterator[PlantPhysics]:
    with PlantPhysics(cell) as p:
        yield p


def _tool_solid(tool: str, radius_mm: float | None = None) -> trimesh.Trimesh:
    """The felt's cylinder (at `radius_mm`) or the sponge's foam disc, faceted finely, in the base frame."""
    g = fk_oracle.tool_geometry(tool)
    axis = g["axis"] / np.linalg.norm(g["axis"])
    x = np.cross(axis, [0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.cross(axis, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(axis, x), axis])  # trimesh's cylinder lies along z
    if g["kind"] == "roller":
        T[:3, 3] = g["centre"]
        return trimesh.creation.cylinder(radius=radius_mm / 1000.0, height=g["width"], sections=720, transform=T)
    T[:3, 3] = g["centre"] - axis * FOAM_MM / 2000.0  # behind the face
    return trimesh.creation.cylinder(radius=g["radius"], height=FOAM_MM / 1000.0, sections=720, transform=T)


def oracle_depth_mm(tool: str, solid: trimesh.Trimesh, q: np.ndarray, samples: np.ndarray) -> float:
    """[mm] how deep the shoe's samples lie inside `solid` at joints q (trimesh's signed distance, + inside).

    Only the 300 samples in the solid's bounding box nearest the felt's axis (or farthest past
    the sponge's face) are asked: the deepest is among them.
    """
    g = fk_oracle.tool_geometry(tool)
    axis = g["axis"] / np.linalg.norm(g["axis"])
    T = fk_oracle.fk(q) @ fk_oracle.T_flange_shoe()
    pts = samples @ T[:3, :3].T + T[:3, 3]
    lo, hi = solid.bounds
    near = pts[np.all((pts >= lo - 1e-3) & (pts <= hi + 1e-3), axis=1)]
    if not len(near):
        return 0.0
    v = near - g["centre"]
    rank = np.linalg.norm(v - np.outer(v @ axis, axis), axis=1) if g["kind"] == "roller" else v @ axis
    near = near[np.argsort(rank)[:300]]
    if g["kind"] != "roller":
        return 1000.0 * max(float(trimesh.proximity.signed_distance(solid, near).max()), 0.0)
    # the felt is pressed radially: how far inside the solid a sample lies from its round face (not its ends)
    inside = near[solid.contains(near)]
    if not len(inside):
        return 0.0
    side = np.abs(solid.face_normals @ axis) < 0.5
    tube = trimesh.Trimesh(solid.vertices, solid.faces[side], process=False)
    return 1000.0 * float(trimesh.proximity.closest_point(tube, inside)[1].max())


async def _run(cell: Cell, robot: Robot, physics: PlantPhysics, modules: Path, module: str, tool: str,
               depth_mm: float, shoe: dict[str, Any] | None) -> tuple[SimRobot, SimPlc, list[tuple], dict[str, Any]]:
    """Run one module in the simulated robot; per contact change (point, depth, FMU force, PLC output force)."""
    clock = SimClock(5.0)
    floor = Floor(storage_count=len(cell.storages))
    floor.gripper = "S-1"
    sim = SimRobot(clock, floor, cell, robot, TaughtPositions(cell, robot), modules,
                   true_radius_mm=lambda t: TRUE_RADIUS_MM if t == "hard-brush" else cell.tool(t).radius_mm)
    plc = SimPlc(clock, floor, cell, physics)
    points = [0]
    sim.note_progress = lambda p: points.append(int(p["point"]))  # type: ignore[method-assign]
    seen: list[tuple] = []

    def heard(what: str) -> None:  # after the PLC's own listener: its physics already has the depth
        if what == "contact" and floor.contact is not None:
            physics.step(0.001)
            s = physics.signals()
            seen.append((points[-1], floor.contact[1], s.get(f"{tool}.force_n"), plc.outputs.get(f"{tool}.force_n")))

    floor.listeners.append(heard)
    args: dict[str, Any] = {"module": module, "tool": tool, "path": "toe", "depth_mm": depth_mm}
    if tool == "hard-brush":
        args.update(radius_mm=75.0)  # the cell still believes 75 mm, as the controller says
    if shoe is not None:
        args["shoe"] = shoe
    try:
        applied = await sim.execute("run", args)
    finally:
        plc.close()
    return sim, plc, seen, applied


def _on_path(motion: Any) -> np.ndarray:
    """(K,) the samples from the arrival at the path's first point to the arrival at its last."""
    moves = motion.path_moves()
    out = np.zeros(len(motion.times), dtype=bool)
    out[int(motion.ends[moves[0]]): int(motion.ends[moves[-1]]) + 1] = True
    return out


def test_the_felt_is_pressed_as_deep_as_the_shoe_lies_in_it(cell: Cell, robot: Robot, program: ShoeProgram,
                                                            physics: PlantPhysics, samples: np.ndarray,
                                                            tmp_path: Path) -> None:
    r = program.paths[(0, "toe")]
    (tmp_path / f"{r.module}.mod").write_text(program.modules[r.module])
    (tmp_path / "cell_tools.mod").write_text(tools_module(cell))  # the tools' PERS, loaded when the robot starts
    sim, _, seen, applied = asyncio.run(_run(cell, robot, physics, tmp_path, r.module, "hard-brush",
                                             r.depth_m * 1000.0, SHOE))
    motion = sim.last_motion  # the joints the simulated controller's own IK made of the robtargets, sampled
    assert applied["measured"] is True and len({i for i, *_ in seen}) >= 5
    felt = _tool_solid("hard-brush", TRUE_RADIUS_MM)
    compliance = fk_oracle.tool_geometry("hard-brush")["compliance_n_per_mm"]
    worn = r.depth_m * 1000.0 - (75.0 - TRUE_RADIUS_MM)  # the felt is 2 mm further away than planned
    on_path = _on_path(motion)
    presses = [p for p in sim.presses if on_path[p[0]: p[1] + 1].any()]
    assert len(presses) >= 5
    for first, last, depth in presses[:: max(1, len(presses) // 8)]:
        # the floor holds the shoe's depth over the samples until the robot next looks: the oracle's, there
        ks = [k for k in range(first, last + 1) if on_path[k]]
        want = float(np.mean([oracle_depth_mm("hard-brush", felt, motion.q[k], samples) for k in ks]))
        assert abs(depth - want) <= DEPTH_TOL_MM, (first, last, depth, want)
        assert abs(want - worn) <= 3.0  # and it is what the wear did: about 2 mm shallower than planned
    for _, depth, force_fmu, _ in seen:  # the drive FMU's force from the depth the floor held
        assert force_fmu == pytest.approx(compliance * depth, abs=compliance * 0.01)
    # worn 2 mm, the felt presses about 4 N less than the plan's 40 N over the path (between the points the
    # controller's interpolation may press deeper: the mean, not every sample)
    assert seen and np.mean([d for *_, d in presses]) * compliance < 40.0 - 3.0


def test_the_sponge_is_pressed_as_deep_as_the_shoe_lies_in_its_foam(cell: Cell, robot: Robot,
                                                                    program: ShoeProgram, physics: PlantPhysics,
                                                                    samples: np.ndarray, tmp_path: Path) -> None:
    r = program.paths[(1, "toe")]
    (tmp_path / f"{r.module}.mod").write_text(program.modules[r.module])
    (tmp_path / "cell_tools.mod").write_text(tools_module(cell))  # the tools' PERS, loaded when the robot starts
    sim, plc, seen, applied = asyncio.run(_run(cell, robot, physics, tmp_path, r.module, "sponge", 2.0, SHOE))
    motion = sim.last_motion
    assert applied["measured"] is True and len({i for i, *_ in seen}) >= 5
    foam = _tool_solid("sponge")
    compliance = fk_oracle.tool_geometry("sponge")["compliance_n_per_mm"]
    on_path = _on_path(motion)
    presses = [p for p in sim.presses if on_path[p[0]: p[1] + 1].any()]
    for first, last, depth in presses[:: max(1, len(presses) // 8)]:
        ks = [k for k in range(first, last + 1) if on_path[k]]
        want = float(np.mean([oracle_depth_mm("sponge", foam, motion.q[k], samples) for k in ks]))
        assert abs(depth - want) <= 0.05, (first, last, depth, want)
    for _, depth, _, force_plc in seen:
        assert force_plc == pytest.approx(compliance * depth, abs=compliance * 0.01)
    assert plc.outputs["sponge.force_n"] == 0.0  # released after the path


def test_without_the_shoe_the_commanded_depth_is_pressed(cell: Cell, robot: Robot, program: ShoeProgram,
                                                         physics: PlantPhysics, tmp_path: Path) -> None:
    r = program.paths[(0, "toe")]
    (tmp_path / f"{r.module}.mod").write_text(program.modules[r.module])
    (tmp_path / "cell_tools.mod").write_text(tools_module(cell))  # the tools' PERS, loaded when the robot starts
    _, _, seen, applied = asyncio.run(_run(cell, robot, physics, tmp_path, r.module, "hard-brush", 19.0, None))
    assert applied["measured"] is False
    assert {round(d, 6) for _, d, _, _ in seen} == {19.0 - (75.0 - TRUE_RADIUS_MM)}
