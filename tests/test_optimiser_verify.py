"""Verification in the twin (paper step e): a PyBullet replay finds contacts other than the intended one."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from tests.rapid_modules import with_path
from twin.cell import Cell
from twin.optimiser import ShoeProgram, StepSpec, optimise_paths, verify_in_twin
from twin.optimiser.tasks import default_tilt_deg
from twin.robot import Robot
from twin.shoes import shoe_mesh
from twin.templates import project_all


@pytest.fixture(scope="module")
def mesh(cell: Cell) -> trimesh.Trimesh:
    return shoe_mesh(cell, "oxford", 40, "right")


@pytest.fixture(scope="module")
def program(cell: Cell, robot: Robot, mesh: trimesh.Trimesh) -> ShoeProgram:
    paths = project_all(cell, "oxford", 40, "right", names=["toe", "vamp"])
    tilt = {t: default_tilt_deg(cell, t) for t in ("hard-brush", "spray-gun")}  # as the service gives each step
    steps = [StepSpec(0, "brush", "hard-brush", 40.0, (paths["toe"], paths["vamp"]),
                      orientation_tolerance_deg=tilt["hard-brush"]),
             StepSpec(1, "spray", "spray-gun", None, (paths["toe"],), orientation_tolerance_deg=tilt["spray-gun"])]
    return optimise_paths(cell, robot, "oxford", 40, "right", steps, mesh=mesh)


def test_optimised_paths_touch_only_where_intended(cell: Cell, robot: Robot, program: ShoeProgram,
                                                   mesh: trimesh.Trimesh) -> None:
    assert program.feasible, program.reasons
    assert verify_in_twin(cell, robot, program, mesh).problems == []


def test_a_path_moved_into_the_machine_is_caught(cell: Cell, robot: Robot, program: ShoeProgram,
                                                 mesh: trimesh.Trimesh) -> None:
    key = (0, "toe")
    r = program.paths[key]
    # the same joints with joint 1 turned 12 degrees: the shoe swings into the roller and the shaft
    shifted = dataclasses.replace(r, q=r.q + np.radians([-12.0, 0, 0, 0, 0, 0]))
    bad = with_path(cell, robot, program, key, shifted)  # the module of those joints: the twin runs modules
    problems = verify_in_twin(cell, robot, bad, mesh).problems
    assert problems and all(p.startswith("step 1 brush toe on hard-brush, point ") for p in problems)
    assert any("the shoe touches machine:brushing-machine" in p for p in problems)
    assert len(problems) == len({p.split(": ", 1)[1].split(" (")[0] for p in problems})  # one line a pair
