"""Loads in the RAPID modules (issue 15): the gripper as a stationary tool's tload, the shoe and last by GripLoad.

Oracles: a box's mass, centre and inertia in closed form, carried into the flange by the configured
grip; the gripper's inertia against trimesh's own cylinder mesh; the written module read back by the
controller's parser.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from twin.cell import load_cell
from twin.cell_tools import tools_module
from twin.geometry import quat_to_matrix
from twin.loads import gripper_load, load_from_record, load_record, shoe_load
from twin.optimiser import StepSpec, optimise_paths
from twin.rapid import read_module
from twin.rapid_syntax import check_module
from twin.robot import load_robot
from twin.shoes import shoe_mesh
from twin.taught import TaughtPositions
from twin.templates import project_all


def _tensor(load) -> np.ndarray:  # noqa: ANN001
    R = quat_to_matrix(np.asarray(load.aom))
    return R @ np.diag(load.inertia) @ R.T


def test_a_box_carried_by_the_gripper_has_its_closed_form_load() -> None:
    cell = load_cell()
    a, b, c = 0.26, 0.10, 0.08
    centre = np.array([0.09, 0.004, -0.05])
    box = trimesh.creation.box(extents=(a, b, c))
    box.apply_translation(centre)
    load = shoe_load(cell, box)
    rho = cell.gripper.load_density_kg_m3
    m = rho * a * b * c
    assert load.mass_kg == pytest.approx(m, rel=1e-9)
    T = cell.T_flange_shoe()
    np.testing.assert_allclose(load.cog, T[:3, :3] @ centre + T[:3, 3], atol=1e-12)
    I_box = np.diag([m * (b * b + c * c), m * (a * a + c * c), m * (a * a + b * b)]) / 12.0
    np.testing.assert_allclose(_tensor(load), T[:3, :3] @ I_box @ T[:3, :3].T, atol=1e-9)
    assert np.linalg.norm(load.aom) == pytest.approx(1.0, abs=1e-12)


def test_the_gripper_load_is_a_cylinder_out_to_the_shoe() -> None:
    cell = load_cell()
    g = gripper_load(cell)
    length = float(np.linalg.norm(cell.T_flange_shoe()[:3, 3]))
    mesh = trimesh.creation.cylinder(radius=cell.gripper.radius, height=length, sections=256)
    inertia = mesh.moment_inertia * cell.gripper.mass_kg / mesh.volume  # about its centre, along z
    np.testing.assert_allclose(np.diag(inertia), g.inertia, rtol=2e-3)
    assert g.mass_kg == cell.gripper.mass_kg and g.cog == cell.gripper.cog


def test_a_path_module_carries_the_gripper_in_tload_and_sets_the_shoe_by_gripload() -> None:
    cell = load_cell()
    robot = load_robot(cell)
    paths = project_all(cell, "oxford", 42.0, "right", names=["toe"])
    step = StepSpec(0, "brush", "hard-brush", 20.0, (paths["toe"],), None, 1.0, 5.0)
    program = optimise_paths(cell, robot, "oxford", 42.0, "right", [step], q_seed=TaughtPositions(cell, robot).q_home)
    assert program.feasible, program.reasons
    (text,) = program.modules.values()
    system = check_module(tools_module(cell))  # the tools' PERS tooldata: the task's, not the path module's
    parsed = check_module(text, [system])
    tool = next(d for d in system.declarations.values() if d.type == "tooldata")
    tload = system.value(tool.value)[2]
    assert tload[0] == pytest.approx(cell.gripper.mass_kg)
    np.testing.assert_allclose(np.asarray(tload[1]) / 1000.0, cell.gripper.cog, atol=1e-4)
    calls = [c.name for c in next(iter(parsed.procedures.values())).calls]
    assert calls[:4] == ["ConfL", "SingArea", "GripLoad", "MoveJ"]
    volume = shoe_mesh(cell, "oxford", 42.0, "right").volume
    m = read_module(text, robot, loaded=[system])
    assert m.grip_load_kg == pytest.approx(volume * cell.gripper.load_density_kg_m3, rel=1e-3)


def test_the_take_commands_load_record_carries_the_loaddata_and_refuses_a_broken_one() -> None:
    cell = load_cell()
    box = trimesh.creation.box(extents=(0.25, 0.1, 0.08))
    load = shoe_load(cell, box)
    back = load_from_record(load_record(load))
    assert back.mass_kg == pytest.approx(0.25 * 0.1 * 0.08 * cell.gripper.load_density_kg_m3, rel=1e-6)
    np.testing.assert_allclose(back.cog, load.cog, atol=1e-6)  # the record holds mm, the load m
    np.testing.assert_allclose(back.aom, load.aom, atol=1e-6)
    np.testing.assert_allclose(back.inertia, load.inertia, atol=1e-6)
    good = load_record(load)
    for broken, what in (({k: v for k, v in good.items() if k != "cog_z_mm"}, "lacks cog_z_mm"),
                         ({**good, "mass_kg": 0.0}, "mass must be > 0"),
                         ({**good, "aom_q1": 2.0}, "unit quaternion"),
                         ({**good, "ix_kgm2": "heavy"}, "numbers"),
                         ({**good, "iy_kgm2": float("nan")}, "finite"),
                         ([1.0, 2.0], "record")):
        with pytest.raises(ValueError, match=what):
            load_from_record(broken)
