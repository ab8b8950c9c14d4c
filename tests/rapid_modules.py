"""Path modules for hand-made joints, for tests that give the twin a path the optimiser did not make.

The twin judges what the controller runs (`twin.virtual_controller`), so a test that moves a path's
joints must move its module too: `module_of_joints` writes the robtargets that reach those joints
with the tool's TCP (the nominal TCP in the shoe's frame, and the joints' confdata), as the cell's
modules do, naming the tool's PERS of the cell's system module.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twin.cell import Cell
from twin.cell_tools import tool_name
from twin.geometry import invert
from twin.optimiser import PathResult, ShoeProgram
from twin.rapid import confdata, robtarget_module
from twin.robot import Robot

__all__ = ["module_of_joints", "with_path"]


def module_of_joints(cell: Cell, robot: Robot, name: str, tool: str, q: np.ndarray, speed_mm_s: float = 100.0) -> str:
    T_fs = cell.T_flange_shoe()
    T_tool = cell.T_base_contact(tool)
    targets = [invert(robot.fk(qi) @ T_fs) @ T_tool for qi in q]
    return robtarget_module(name, targets, [confdata(robot, qi) for qi in q], tool_name(tool), None, "w_shoe", T_fs,
                            speed_mm_s, 1.0)


def with_path(cell: Cell, robot: Robot, program: ShoeProgram, key: tuple[int, str], r: PathResult) -> ShoeProgram:
    """The program with only path `key`, as `r` says, and its module made of r's joints on r's tool."""
    assert r.module is not None
    text = module_of_joints(cell, robot, r.module, r.tool, r.q, r.speed_mm_s)
    return dataclasses.replace(program, paths={key: r}, modules={r.module: text})
