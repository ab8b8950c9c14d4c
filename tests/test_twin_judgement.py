"""The twin judges what happened (twin/optimiser/verify.py): the contact at its planned depth, nothing else touched.

Oracles of their own: the depths the twin measures are checked against the mesh's own surface
samples (trimesh), carried by the independent forward kinematics (`tests.fk_oracle`) into the
tools' geometry read from cell.toml. Negative controls: a program whose planned depth is moved
by 3 mm, its joints moved 3 mm deeper into the felt, a sponge path pressed 2 mm deeper than
planned, and a path that brushes the other roller all fail the twin's check; a feasible program
passes it, and the classic-gloss plan as the optimiser makes it for an oxford 42 is verified.
"""

from __future__ import annotations

import copy
import dataclasses
import re

import numpy as np
import pytest
import trimesh

from tests import fk_oracle
from tests.rapid_modules import with_path
from twin.cell import Cell, load_cell
from twin.cell_tools import tools_module
from twin.optimiser import ShoeProgram, StepSpec, optimise_paths
from twin.optimiser.path_result import PathResult
from twin.optimiser.verify import Verification, controller_motion, twin_depths_into_report, verify_in_twin
from twin.rapid_syntax import check_module
from twin.robot import Robot, load_robot
from twin.shoes import shoe_mesh
from twin.templates import project_all

SAMPLE_TOL_MM = 0.05  # the oracle's random samples miss the deepest point by less than this
# the twin samples a felt's triangles 2.5 mm apart: between samples the surface lies at most h^2 / (6 g) deeper,
# 0.019 mm at g = 56 mm from the felt's axis (exact on the sponge's flat face)
FELT_SAG_MM = 0.025


@pytest.fixture(scope="module")
def mesh(cell: Cell) -> trimesh.Trimesh:
    return shoe_mesh(cell, "oxford", 42, "right")


@pytest.fixture(scope="module")
def samples(mesh: trimesh.Trimesh) -> np.ndarray:
    return fk_oracle.surface_samples(mesh, 200_000)


@pytest.fixture(scope="module")
def program(cell: Cell, robot: Robot, mesh: trimesh.Trimesh) -> ShoeProgram:
    paths = project_all(cell, "oxford", 42, "right", names=["toe", "vamp"])
    steps = [StepSpec(0, "brush", "hard-brush", 40.0, (paths["toe"], paths["vamp"])),
             StepSpec(1, "cream", "sponge", None, (paths["toe"],)),
             StepSpec(2, "polish", "soft-brush", 25.0, (paths["toe"],))]
    prog = optimise_paths(cell, robot, "oxford", 42, "right", steps, mesh=mesh)
    assert prog.feasible, prog.reasons
    return prog


@pytest.fixture(scope="module")
def verified(cell: Cell, robot: Robot, program: ShoeProgram, mesh: trimesh.Trimesh) -> Verification:
    return verify_in_twin(cell, robot, program, mesh)


def oracle_depth_mm(tool: str, q: np.ndarray, samples: np.ndarray) -> float:
    """[mm] how deep the mesh's samples lie in the tool at joints q: the felt's cylinder or the sponge's disc."""
    g = fk_oracle.tool_geometry(tool)
    T = fk_oracle.fk(q) @ fk_oracle.T_flange_shoe()
    if g["kind"] == "roller":
        return 1000.0 * fk_oracle._roller_penetration(g, T, samples)
    pts = samples @ T[:3, :3].T + T[:3, 3]
    n = g["axis"] / np.linalg.norm(g["axis"])
    v = pts - g["centre"]
    depth = -(v @ n)
    radial = np.linalg.norm(v + depth[:, None] * n, axis=1)
    inside = (radial <= g["radius"]) & (depth >= 0.0)
    return 1000.0 * min(float(depth[inside].max(initial=0.0)), 0.040)


def _moved(robot: Robot, cell: Cell, r: PathResult, toward_shoe_m: float) -> PathResult:
    """The same path with the shoe moved along each point's contact normal (out of the tool) by `toward_shoe_m`."""
    T_fs_inv = np.linalg.inv(cell.T_flange_shoe())
    q_new, prev = [], r.q[0]
    for q, C in zip(r.q, r.tcp, strict=True):
        T_shoe = robot.fk(q) @ cell.T_flange_shoe()
        T_shoe[:3, 3] += toward_shoe_m * C[:3, 2]
        qn = robot.ik_nearest(T_shoe @ T_fs_inv, prev)
        assert qn is not None
        q_new.append(qn)
        prev = qn
    return dataclasses.replace(r, q=np.asarray(q_new))


def _only(program: ShoeProgram, key: tuple[int, str], r: PathResult) -> ShoeProgram:
    """Only path `key`, as `r` says: its module made of r's joints (the twin judges what the controller runs)."""
    cell = load_cell()
    return with_path(cell, load_robot(cell), program, key, r)


def _depth_line(problems: list[str], where: str) -> tuple[float, float]:
    """(measured, planned) [mm] of the depth problem of path `where`."""
    lines = [p for p in problems if p.startswith(where) and "mm deep in" in p]
    assert len(lines) == 1, problems
    m = re.search(r"lies (-?[\d.]+) mm deep in [\w-]+, planned ([\d.]+) ± 1 mm", lines[0])
    assert m, lines[0]
    return float(m.group(1)), float(m.group(2))


# ---------------------------------------------------------------------- a feasible program passes
def test_a_feasible_program_is_verified_at_its_planned_depths(cell: Cell, robot: Robot, program: ShoeProgram,
                                                              verified: Verification, samples: np.ndarray) -> None:
    assert verified.ok and verified.problems == [] and not list(verified)
    system = [check_module(tools_module(cell))]
    for key, r in program.paths.items():
        d = verified.depths_mm[key]
        assert d is not None and d.shape == (len(r.q),)
        assert np.all(np.abs(d - r.depth_m * 1000.0) <= 1.0), (key, d)
        # the twin measures where the controller takes the shoe: the module's robtargets (written to 0.001 mm)
        q_run = controller_motion(program.modules[r.module], robot, r.q[0], system).path_q
        assert np.abs(q_run - r.q).max() < 1e-5
        for i in range(0, len(r.q), 7):  # the twin's depth against the mesh's own samples
            want = oracle_depth_mm(r.tool, q_run[i], samples)
            sag = FELT_SAG_MM if r.tool != "sponge" else 1e-4
            assert want - sag <= d[i] and d[i] - want <= SAMPLE_TOL_MM, (key, i, d[i], want)


def test_the_measured_depths_go_into_the_report(program: ShoeProgram, verified: Verification) -> None:
    report = twin_depths_into_report(copy.deepcopy(program.report), verified)
    assert len(report["paths"]) == len(program.paths)
    for p in report["paths"]:
        d = verified.depths_mm[(p["step_index"], p["path"])]
        got = [pt["contact_depth_mm"] for pt in p["points"]]
        assert d is not None and got == pytest.approx(list(d), abs=1e-4) and all(isinstance(x, float) for x in got)
    # the spray gun's points, a path the twin did not replay, a report nobody verified: null
    sprayed = Verification([], {(3, "toe"): None})
    spray = {"paths": [{"step_index": 3, "path": "toe", "tool": "spray-gun", "points": [{}, {}]},
                       {"step_index": 4, "path": "heel", "tool": "spray-gun", "points": [{}]}]}
    assert [pt for p in twin_depths_into_report(spray, sprayed)["paths"] for pt in p["points"]] == [
        {"contact_depth_mm": None}] * 3
    unverified = twin_depths_into_report({"paths": [{"step_index": 0, "path": "toe", "points": [{}, {}]}]}, None)
    assert unverified["paths"][0]["points"] == [{"contact_depth_mm": None}, {"contact_depth_mm": None}]


# ---------------------------------------------------------------------- negative controls
def test_a_program_whose_depth_is_moved_by_3_mm_fails(cell: Cell, robot: Robot, program: ShoeProgram,
                                                      mesh: trimesh.Trimesh) -> None:
    key = (0, "toe")
    r = program.paths[key]
    shifted = dataclasses.replace(r, depth_m=r.depth_m + 0.003)  # the plan says 3 mm deeper than the joints go
    v = verify_in_twin(cell, robot, _only(program, key, shifted), mesh)
    measured, planned = _depth_line(v.problems, "step 1 brush toe on hard-brush, point ")
    assert planned == pytest.approx(r.depth_m * 1000 + 3.0, abs=0.01)
    assert measured == pytest.approx(r.depth_m * 1000, abs=0.2)
    assert len(v.problems) == 1


def test_joints_that_press_3_mm_deeper_fail(cell: Cell, robot: Robot, program: ShoeProgram,
                                            mesh: trimesh.Trimesh, samples: np.ndarray) -> None:
    key = (0, "toe")
    r = program.paths[key]
    deeper = _moved(robot, cell, r, -0.003)
    v = verify_in_twin(cell, robot, _only(program, key, deeper), mesh)
    measured, planned = _depth_line(v.problems, "step 1 brush toe on hard-brush, point ")
    assert planned == pytest.approx(r.depth_m * 1000, abs=0.01)
    d = v.depths_mm[key]
    assert d is not None and np.all(d - r.depth_m * 1000 >= 2.9)
    i = 20
    assert d[i] - oracle_depth_mm("hard-brush", deeper.q[i], samples) <= SAMPLE_TOL_MM
    assert oracle_depth_mm("hard-brush", deeper.q[i], samples) >= r.depth_m * 1000 + 2.9  # the oracle agrees


def test_a_sponge_path_pressed_2_mm_deeper_than_planned_fails(cell: Cell, robot: Robot, program: ShoeProgram,
                                                              mesh: trimesh.Trimesh, samples: np.ndarray) -> None:
    key = (1, "toe")
    r = program.paths[key]
    assert r.tool == "sponge" and r.depth_m == pytest.approx(0.002)
    deeper = _moved(robot, cell, r, -0.002)
    v = verify_in_twin(cell, robot, _only(program, key, deeper), mesh)
    measured, planned = _depth_line(v.problems, "step 2 cream toe on sponge, point ")
    assert planned == pytest.approx(2.0) and measured >= 3.9
    assert all("touches" not in p for p in v.problems)  # the foam is judged by its depth, nothing else is hit
    for i in (0, len(r.q) // 2, len(r.q) - 1):
        want = oracle_depth_mm("sponge", deeper.q[i], samples)
        assert want >= 3.9 and v.depths_mm[key][i] - want <= SAMPLE_TOL_MM  # type: ignore[index]


def test_a_shoe_brushing_the_other_roller_fails(cell: Cell, robot: Robot, program: ShoeProgram,
                                                mesh: trimesh.Trimesh, samples: np.ndarray) -> None:
    # the polish path on the soft brush, pulled back to leave the shoe 0.5 mm in its felt, given to the hard
    # brush with no pressing: on the hard brush it is as planned (not touching), but it brushes the soft brush
    r = program.paths[(2, "toe")]
    lightly = _moved(robot, cell, r, r.depth_m - 0.0005)
    assert 0.3 <= oracle_depth_mm("soft-brush", lightly.q[5], samples) <= 0.7
    claimed = dataclasses.replace(lightly, tool="hard-brush", depth_m=0.0, step_index=0, step="brush")
    v = verify_in_twin(cell, robot, _only(program, (0, "toe"), claimed), mesh)
    assert v.depths_mm[(0, "toe")] is not None and np.all(v.depths_mm[(0, "toe")] == 0.0)  # type: ignore[union-attr]
    assert v.problems and all(p.startswith("step 1 brush toe on hard-brush, point ") for p in v.problems)
    assert any("the shoe touches tool:soft-brush" in p for p in v.problems), v.problems
    assert not any("mm deep in hard-brush" in p for p in v.problems)


# ---------------------------------------------------------------------- the paper's cycle, as the optimiser makes it
def test_classic_gloss_for_an_oxford_42_is_verified(cell: Cell, robot: Robot, mesh: trimesh.Trimesh) -> None:
    from plant_bridge.commands.optimise import steps_from_plan

    steps, _ = steps_from_plan(cell, "classic-gloss", "oxford", 42, "right", None)
    prog = optimise_paths(cell, robot, "oxford", 42, "right", steps, mesh=mesh)
    assert prog.feasible, prog.reasons
    v = verify_in_twin(cell, robot, prog, mesh)
    assert v.problems == []
