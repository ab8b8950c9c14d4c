"""Optimised paths meet the contract's check: sizes 35-48, both sides, every template, a free-form mesh.

Every reported joint vector of a feasible path puts the target on the TCP within 0.5 mm
and turns the normal against the TCP's z within 1 degree, inside the joint limits
(`check_report`, with pinocchio's forward kinematics); every infeasible path says at
which point, what binds and what to try. Every program is also checked against an oracle of its
own (tests/fk_oracle.py: an independent forward kinematics, cell.toml's frames, the RAPID
modules read as a controller would, the mesh's own geometry), which uses only the joints.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from tests.fk_oracle import program_breaches
from twin.cell import Cell, load_cell
from twin.cell_tools import tools_module
from twin.optimiser import StepSpec, check_report, optimise_paths
from twin.optimiser.tasks import default_tilt_deg
from twin.paths import ProjectedPath
from twin.robot import Robot
from twin.shoes import shoe_mesh
from twin.templates import project_all

SYSTEM = tools_module(load_cell())  # the tools' PERS tooldata, the task's system module
EXAMPLE_MESH = Path(__file__).resolve().parent.parent / "examples" / "scan-oxford-42.stl"
TOOLS = (("hard-brush", 40.0), ("soft-brush", 25.0), ("sponge", None), ("spray-gun", None))
REASON = re.compile(r"point \d+ of \d+ \(target \[.*\] mm in the shoe\): "
                    r"(reach|limit|singularity|collision|jump|accuracy): .+; suggestion: .+")
# what the default cell can do on the default last (the sponge's face and the spray gun's
# stand-off are 4 and 5 cm in front of their housings: the vamp, whose normal runs nearly
# along the gripper, cannot reach them, nor the quarter the sponge)
FEASIBLE = {("toe", "hard-brush"), ("toe", "soft-brush"), ("toe", "sponge"), ("toe", "spray-gun"),
            ("vamp", "hard-brush"), ("vamp", "soft-brush"), ("heel", "sponge"), ("heel", "spray-gun"),
            ("quarter", "spray-gun")}


def _tilt(tool: str) -> float:
    """The tool's default tilt= (cell.toml), as the service gives a step that does not say one."""
    return default_tilt_deg(load_cell(), tool)


def _steps(paths: dict[str, ProjectedPath], tools: tuple[tuple[str, float | None], ...]) -> list[StepSpec]:
    return [StepSpec(i, "x", tool, force, tuple(paths.values()), orientation_tolerance_deg=_tilt(tool))
            for i, (tool, force) in enumerate(tools)]


def _check_program(program, robot: Robot, steps: list[StepSpec] | None = None, mesh=None) -> None:  # noqa: ANN001
    """`program` a ShoeProgram; with `steps` and the shoe's `mesh`, also against the independent oracle."""
    assert check_report(program.report, robot) == []
    if steps is not None:
        assert program_breaches(program.report, program.modules, steps, mesh, system=SYSTEM) == []
    for r in program.paths.values():
        if r.feasible:
            assert np.all(np.isfinite(r.q))
            assert np.all(r.q >= robot.lower - 1e-9) and np.all(r.q <= robot.upper + 1e-9)
            assert np.all(np.diff(r.times) > 0)
            assert r.min_clearance >= 0.005 and r.min_manipulability >= 0.015
        else:
            assert r.module is None and REASON.search(r.reason), r.reason


def test_every_template_on_sizes_35_to_48_both_sides_meets_the_contract(cell: Cell, robot: Robot) -> None:
    rng = np.random.default_rng(41)
    sizes = [35.0, 48.0, *(float(x) for x in rng.choice(np.arange(35.5, 48.0, 0.5), size=4, replace=False))]
    seen = set()
    for k, size in enumerate(sizes):
        side = ("left", "right")[k % 2]
        tool = TOOLS[k % len(TOOLS)]
        paths = project_all(cell, "oxford", size, side)
        steps = _steps(paths, (tool,))
        program = optimise_paths(cell, robot, "oxford", size, side, steps)
        _check_program(program, robot, steps, shoe_mesh(cell, "oxford", size, side))
        for (_, name), r in program.paths.items():
            seen.add((name, r.tool))
            if (name, r.tool) in FEASIBLE:
                assert r.feasible, f"{name} on {r.tool}, size {size} {side}: {r.reason}"
    assert {t for _, t in seen} == {t for t, _ in TOOLS}
    assert {n for n, _ in seen} >= {"toe", "vamp", "quarter", "heel"}


def test_a_free_form_mesh_meets_the_contract_and_says_why_not(cell: Cell, robot: Robot) -> None:
    paths = project_all(cell, "oxford", 42, "right", mesh_path=EXAMPLE_MESH)
    steps = _steps(paths, TOOLS)
    program = optimise_paths(cell, robot, "oxford", 42, "right", steps, mesh_path=EXAMPLE_MESH)
    _check_program(program, robot, steps, shoe_mesh(cell, "oxford", 42, "right", EXAMPLE_MESH))
    feasible = [r for r in program.paths.values() if r.feasible]
    infeasible = [r for r in program.paths.values() if not r.feasible]
    assert len(feasible) >= 6 and infeasible
    assert not program.feasible and len(program.reasons) == len(infeasible)
    assert any("opposite directions" in r.reason for r in infeasible)  # the criteria that fight are named


def test_variable_tcp_saves_joint_travel_on_the_toe(cell: Cell, robot: Robot) -> None:
    for size in (36, 42, 47):
        paths = project_all(cell, "oxford", size, "right", names=["toe"])
        steps = [StepSpec(0, "brush", "hard-brush", 40.0, (paths["toe"],),
                          orientation_tolerance_deg=_tilt("hard-brush")),
                 StepSpec(1, "polish", "soft-brush", 25.0, (paths["toe"],),
                          orientation_tolerance_deg=_tilt("soft-brush"))]
        paper = optimise_paths(cell, robot, "oxford", size, "right", steps, method="paper")
        fixed = optimise_paths(cell, robot, "oxford", size, "right", steps, method="fixed-tcp")
        for key, r in paper.paths.items():
            assert r.feasible and fixed.paths[key].feasible
            assert r.joint_travel <= 0.7 * fixed.paths[key].joint_travel, (size, key)
            assert np.ptp(r.contact_angles) > np.radians(30)  # the contact moved round the felt
            assert np.all(fixed.paths[key].contact_angles == 0.0)


def test_an_unreachable_path_and_a_rigid_roller_say_what_binds(cell: Cell, robot: Robot) -> None:
    n = 12
    normals = np.tile([0.0, 0.0, -1.0], (n, 1))
    far = ProjectedPath("far", np.column_stack([np.linspace(2.0, 2.1, n), np.zeros(n), np.full(n, -0.1)]),
                        normals, 0.1 / (n - 1), 1.0)
    paths = project_all(cell, "oxford", 42, "right", names=["vamp"])
    steps = [StepSpec(0, "brush", "hard-brush", 40.0, (far, paths["vamp"]))]
    program = optimise_paths(cell, robot, "oxford", 42, "right", steps, method="fixed-tcp")
    far_r, vamp_r = program.paths[(0, "far")], program.paths[(0, "vamp")]
    assert not far_r.feasible and ": reach: " in far_r.reason and far_r.module is None
    assert not vamp_r.feasible and "no free degree of freedom" in vamp_r.reason
    assert check_report(program.report, robot) == []
    entry = program.report["paths"][0]
    assert entry["feasible"] is False and entry["points"][0]["joints"] is None


def test_the_dls_baseline_reports_like_the_others(cell: Cell, robot: Robot) -> None:
    paths = project_all(cell, "oxford", 42, "right", names=["toe", "heel"])
    steps = [StepSpec(0, "polish", "soft-brush", 25.0, (paths["toe"], paths["heel"]))]
    program = optimise_paths(cell, robot, "oxford", 42, "right", steps, method="dls")
    _check_program(program, robot, steps, shoe_mesh(cell, "oxford", 42, "right"))
    assert all(r.method == "dls" for r in program.paths.values())
    assert any(r.feasible for r in program.paths.values())
