"""Optimised paths against an oracle of their own (tests/fk_oracle.py), not the report's fields.

The oracle's forward kinematics is written from the IRB 2400/16's public facts with plain numpy
rotations and checked here on ABB's zero pose and signs; the cell's frames come straight from
cell.toml; the contact is checked against the shoe mesh's own geometry (trimesh). From the
optimiser's output only the joints and the RAPID modules are used.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from tests.fk_oracle import (
    T_flange_shoe,
    angle_deg,
    fk,
    program_breaches,
    quat_matrix,
    rot,
    smooth_normals,
    surface_samples,
    template_tilt_deg,
)
from tests.scans import scan_of
from twin.cell import Cell, load_cell
from twin.cell_tools import tools_module
from twin.optimiser import ShoeProgram, StepSpec, optimise_paths
from twin.optimiser.tasks import default_tilt_deg
from twin.robot import Robot
from twin.shoes import shoe_mesh
from twin.templates import project_all

SYSTEM = tools_module(load_cell())  # the tools' PERS tooldata, the task's system module
EXAMPLE_MESH = Path(__file__).resolve().parent.parent / "examples" / "scan-oxford-42.stl"


def test_the_oracle_has_abbs_zero_pose_and_signs() -> None:
    T = fk([0.0] * 6)
    assert np.allclose(T[:3, 3], [0.940, 0.0, 1.455], atol=1e-12)  # ABB's catalogue: tool0 at zero
    assert np.allclose(T[:3, 2], [1.0, 0.0, 0.0]) and np.allclose(T[:3, 0], [0.0, 0.0, -1.0])  # tool0
    a = math.radians(30.0)
    # joint 1 counter-clockwise from above: the flange swings towards +y, at the same radius and height
    p = fk([a, 0, 0, 0, 0, 0])[:3, 3]
    assert np.allclose(p, [0.940 * math.cos(a), 0.940 * math.sin(a), 1.455])
    # joint 2 tilts the upper arm forward: the elbow (0.705 m above joint 2) moves to +x and down
    p = fk([0, a, 0, 0, 0, 0])[:3, 3]
    wrist = np.array([0.100, 0.0, 0.615]) + rot("y", a) @ np.array([0.840, 0.0, 0.840])
    assert np.allclose(p, wrist) and p[0] > 0.940 and p[2] < 1.455
    # joint 3 tilts the forearm down: the flange drops, about the elbow
    p = fk([0, 0, a, 0, 0, 0])[:3, 3]
    assert np.allclose(p, np.array([0.100, 0.0, 1.320]) + rot("y", a) @ np.array([0.840, 0.0, 0.135]))
    assert p[2] < 1.455
    # joint 5 tilts the flange down; joint 4 and joint 6 turn about the forearm's axis
    assert fk([0, 0, 0, 0, a, 0])[2, 2] == pytest.approx(-math.sin(a))
    assert np.allclose(fk([0, 0, 0, a, 0, 0])[:3, 3], [0.940, 0.0, 1.455])
    assert np.allclose(fk([0, 0, 0, 0, 0, a])[:3, 0], rot("x", a) @ [0.0, 0.0, -1.0])
    # a wrist turn about an axis that is the flange's own axis leaves the flange's z alone
    assert np.allclose(fk([0, 0, 0, a, 0, -a])[:3, :3], np.eye(3) @ fk([0.0] * 6)[:3, :3])


def _steps(paths: dict) -> list[StepSpec]:  # noqa: ANN401 - ProjectedPath by name
    tilt = {t: default_tilt_deg(load_cell(), t) for t in ("hard-brush", "sponge", "spray-gun")}  # the tools' defaults
    return [StepSpec(0, "brush", "hard-brush", 40.0, (paths["toe"], paths["vamp"]),
                     orientation_tolerance_deg=tilt["hard-brush"]),
            StepSpec(1, "cream", "sponge", None, (paths["toe"], paths["heel"]),
                     orientation_tolerance_deg=tilt["sponge"]),
            StepSpec(2, "spray", "spray-gun", None, (paths["toe"], paths["quarter"], paths["vamp"]),
                     orientation_tolerance_deg=tilt["spray-gun"]),
            StepSpec(3, "polish", "soft-brush", 25.0, (paths["toe"],), orientation_tolerance_deg=0.5)]


@pytest.fixture(scope="module")
def last_program(cell: Cell, robot: Robot) -> tuple[ShoeProgram, list[StepSpec], object]:
    paths = project_all(cell, "oxford", 37.5, "left")
    steps = _steps(paths)
    return optimise_paths(cell, robot, "oxford", 37.5, "left", steps), steps, shoe_mesh(cell, "oxford", 37.5, "left")


def test_a_last_meets_the_oracle_on_every_tool(last_program) -> None:  # noqa: ANN001
    program, steps, mesh = last_program
    feasible = {(r.tool, r.path) for r in program.paths.values() if r.feasible}
    assert {t for t, _ in feasible} == {"hard-brush", "soft-brush", "sponge", "spray-gun"}
    assert ("spray-gun", "vamp") in feasible
    assert program_breaches(program.report, program.modules, steps, mesh, system=SYSTEM) == []


def test_a_free_form_mesh_meets_the_oracle(cell: Cell, robot: Robot) -> None:
    paths = project_all(cell, "oxford", 42, "right", mesh_path=EXAMPLE_MESH)
    steps = _steps(paths)
    program = optimise_paths(cell, robot, "oxford", 42, "right", steps, mesh_path=EXAMPLE_MESH)
    assert sum(r.feasible for r in program.paths.values()) >= 4
    mesh = shoe_mesh(cell, "oxford", 42, "right", EXAMPLE_MESH)
    assert program_breaches(program.report, program.modules, steps, mesh, system=SYSTEM) == []


def test_the_oracle_finds_what_is_wrong(last_program) -> None:  # noqa: ANN001
    program, steps, mesh = last_program
    samples = surface_samples(mesh)
    # a joint off by a tenth of a degree: the robtarget no longer resolves to it
    report = copy.deepcopy(program.report)
    report["paths"][0]["points"][3]["joints"][1] += math.radians(0.1)
    found = program_breaches(report, program.modules, steps, mesh, samples=samples, system=SYSTEM)
    assert any("point 4" in b and "robtarget" in b for b in found)
    assert any("point 4" in b and "felt" in b for b in found)
    # pressed harder than the optimiser was told: the felt is not where the shoe is
    harder = [dataclasses.replace(steps[0], force_n=50.0), *steps[1:]]
    assert any("off the pressed felt" in b for b in program_breaches(program.report, program.modules, harder, mesh,
                                                                     samples=samples, system=SYSTEM))
    # a tighter tolerance than the polish was optimised with
    tight = [*steps[:3], dataclasses.replace(steps[3], orientation_tolerance_deg=0.0)]
    found = program_breaches(program.report, program.modules, tight, mesh, samples=samples, system=SYSTEM)
    assert all("soft-brush" in b for b in found)
    # another shoe's surface: the template's points are not where the tools are
    other = shoe_mesh(load_cell(), "oxford", 40, "left")
    assert len(program_breaches(program.report, program.modules, steps, other, system=SYSTEM)) > 50


def test_a_free_form_report_carries_the_true_normal_the_axis_and_the_tolerance(
    cell: Cell, robot: Robot, tmp_path: Path
) -> None:
    """CONTRACT.md section 6 on a mesh nobody modelled (a size-41 last reshaped by smooth 1 mm bumps, in a
    scanner's frame, registered): `normal` is the mesh's own normal at `target` (its vertex normals
    interpolated; within 5 degrees of the facet's, as the issue asks of any mesh), `axis` the template's
    angles off it (a roller: along it), and the independent kinematics put the tcp on the target and its z
    within `tolerance_deg` of `axis`."""
    scan = tmp_path / "scan.stl"
    scan_of(shoe_mesh(cell, "oxford", 41, "right"), seed=7, bumps_mm=1.0, noise_mm=0.0).export(scan)
    paths = project_all(cell, "oxford", 42, "right", mesh_path=scan)
    steps = [StepSpec(0, "cream", "sponge", None, (paths["toe"], paths["vamp"]), orientation_tolerance_deg=10.0),
             StepSpec(1, "spray", "spray-gun", None, (paths["vamp"], paths["heel"]), orientation_tolerance_deg=15.0),
             StepSpec(2, "brush", "hard-brush", 30.0, (paths["toe"],), orientation_tolerance_deg=5.0)]
    program = optimise_paths(cell, robot, "oxford", 42, "right", steps, mesh_path=scan)
    mesh = shoe_mesh(cell, "oxford", 42, "right", scan)
    T_fs = T_flange_shoe()
    checked = 0
    for p in program.report["paths"]:
        step = next(s for s in steps if s.index == p["step_index"])
        assert p["tolerance_deg"] == pytest.approx(step.orientation_tolerance_deg)
        want_tilt = 0.0 if p["tool"] == "hard-brush" else template_tilt_deg("oxford", p["path"], p["tool"])
        targets = np.asarray([pt["target"] for pt in p["points"]])
        _closest, smooth = smooth_normals(mesh, targets)  # the oracle's: trimesh's vertex normals interpolated
        _c, _d, tri = trimesh.proximity.closest_point(mesh, targets)
        for i, pt in enumerate(p["points"]):
            assert angle_deg(pt["normal"], smooth[i]) < 1.0, (p["path"], i)
            assert angle_deg(pt["normal"], mesh.face_normals[tri[i]]) < 5.0, (p["path"], i)  # the facet it lies on
            assert angle_deg(pt["axis"], -np.asarray(pt["normal"])) == pytest.approx(want_tilt, abs=0.01)
            if not p["feasible"]:
                continue
            T_bs = fk(pt["joints"]) @ T_fs
            target = T_bs[:3, :3] @ np.asarray(pt["target"]) + T_bs[:3, 3]
            assert np.linalg.norm(target - np.asarray(pt["tcp"]["position"])) < 0.0005
            z = quat_matrix(pt["tcp"]["quaternion"])[:, 2]
            assert angle_deg(z, T_bs[:3, :3] @ np.asarray(pt["axis"])) <= p["tolerance_deg"] + 0.1
            checked += 1
    assert checked > 100
    # the redundancy is used: somewhere the tool is tilted off the axis by more than the old 0.9 degree
    tilts = [angle_deg(quat_matrix(pt["tcp"]["quaternion"])[:, 2],
                       (fk(pt["joints"]) @ T_fs)[:3, :3] @ np.asarray(pt["axis"]))
             for p in program.report["paths"] if p["feasible"] for pt in p["points"]]
    assert max(tilts) > 1.0
