"""RAPID modules of optimised paths: names, tooldata/wobjdata/robtargets/confdata, read back to the joints."""

from __future__ import annotations

import re

import numpy as np
import pytest

from plant_bridge.plans.compiler import module_name as compiler_module_name
from twin.cell import Cell
from twin.optimiser import ShoeProgram, StepSpec, module_name, optimise_paths, shoe_key
from twin.rapid import RapidError, confdata, joint_module, read_module, robtarget_module, zone_name
from twin.robot import Robot
from twin.templates import project_all


@pytest.fixture(scope="module")
def program(cell: Cell, robot: Robot) -> ShoeProgram:
    paths = project_all(cell, "oxford", 42, "left", names=["toe", "heel"])
    steps = [StepSpec(2, "brush", "hard-brush", 40.0, (paths["toe"],), speed_mm_s=80.0, zone_mm=5.0),
             StepSpec(3, "spray", "spray-gun", None, (paths["heel"],))]
    return optimise_paths(cell, robot, "oxford", 42, "left", steps, key="MES-000123-L")


def test_module_names_are_the_plan_compilers(program: ShoeProgram) -> None:
    for shoe_id, index, path in (("MES-000123-L", 2, "toe"), ("a" * 40, 12, "heel"), ("9-x", 0, "all")):
        name = module_name(shoe_id, index, path)
        assert name == compiler_module_name(shoe_id, index, path)
        assert re.fullmatch(r"[A-Za-z][A-Za-z0-9_]{0,31}", name)
    assert set(program.modules) == {module_name("MES-000123-L", 2, "toe"), module_name("MES-000123-L", 3, "heel")}
    assert shoe_key("oxford", 42.5, "left") == "oxford-42.5-L"


def test_the_module_holds_a_stationary_tool_and_the_robot_held_shoe(program: ShoeProgram, cell: Cell) -> None:
    r = program.paths[(2, "toe")]
    text = program.modules[r.module]
    assert text.startswith(f"MODULE {r.module}\n") and text.rstrip().endswith("ENDMODULE")
    assert f"PROC {r.module}()" in text
    # the nominal contact from cell.toml's numbers: machine at x 0.95, roller centre (0, 0.40, 1.0), radius 75 mm
    # towards the robot (-x): (950 - 75, 400, 1000) mm
    assert re.search(r"PERS tooldata t_hard_brush := \[FALSE,\[\[875\.000,400\.000,1000\.000\]", text)
    assert re.search(r"PERS wobjdata w_shoe := \[TRUE,TRUE,\"\",\[\[0\.000,0\.000,140\.000\]", text)
    assert "speeddata vPath := [80.0," in text
    moves = re.findall(r"^\s*(MoveJ|MoveL) p(\d+), (\w+(?:\\V:=[0-9.]+)?), (\w+), t_hard_brush\\WObj:=w_shoe;", text,
                       re.M)
    assert len(moves) == len(r.q) and moves[0][0] == "MoveJ" and all(m[0] == "MoveL" for m in moves[1:])
    assert [m[3] for m in moves[1:-1]] == ["z5"] * (len(r.q) - 2) and moves[-1][3] == "fine"
    assert len(re.findall(r"CONST robtarget p\d+ := \[\[", text)) == len(r.q)


def test_read_module_gives_back_the_optimised_joints(program: ShoeProgram, robot: Robot) -> None:
    for r in program.paths.values():
        m = read_module(program.modules[r.module], robot)
        assert m.kind == "cartesian" and m.name == r.module and m.tool and m.wobj == "w_shoe"
        np.testing.assert_allclose(m.q, r.q, atol=2e-5)
        assert m.speed_mm_s == pytest.approx(r.speed_mm_s)
    # without a robot the default cell's robot resolves the robtargets (the simulated robot's way)
    r = program.paths[(3, "heel")]
    np.testing.assert_allclose(read_module(program.modules[r.module]).q, r.q, atol=2e-5)


def test_confdata_picks_the_configuration(robot: Robot) -> None:
    assert confdata(robot, np.zeros(6)) == (0, 0, 0, 0)  # ABB's calibration position
    rng = np.random.default_rng(51)
    for q in rng.uniform(robot.lower, robot.upper, size=(60, 6)):
        sols = robot.ik(robot.fk(q), q)
        confs = [confdata(robot, s) for s in sols]
        c = confdata(robot, q)
        assert c in confs
        assert c[:3] == tuple(int(np.floor(a / (np.pi / 2))) for a in q[[0, 3, 5]])
        # the configuration alone tells the solution apart from the others
        assert sum(1 for x in confs if x == c) == 1


def test_robtarget_modules_refuse_bad_input_and_joint_modules_still_work(cell: Cell) -> None:
    T = np.eye(4)
    with pytest.raises(RapidError, match="identifier"):
        robtarget_module("1bad", [T], [(0, 0, 0, 0)], "t", T, "w", T)
    with pytest.raises(RapidError, match="confdata"):
        robtarget_module("ok", [T, T], [(0, 0, 0, 0)], "t", T, "w", T)
    text = robtarget_module("ok", [T], [(0, 0, 0, 0)], "t", T, "w", T)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if "MoveJ p0" in t)
    with pytest.raises(RapidError, match=rf"line {line}: p9 is not declared"):
        read_module(text.replace("MoveJ p0", "MoveJ p9"))
    q = np.radians([[0, 10, 20, 30, 40, 50], [1, 11, 21, 31, 41, 51]])
    m = read_module(joint_module("jm", q, 120.0))
    assert m.kind == "joint" and m.speed_mm_s == 120.0
    np.testing.assert_allclose(m.q, q, atol=1e-6)
    assert zone_name(0.0) == "fine" and zone_name(1.2) == "z1" and zone_name(12) == "z10"


def test_the_cache_key_follows_what_the_program_depends_on(cell: Cell) -> None:
    from twin.optimiser import program_cache_key

    base = program_cache_key(cell, "oxford", 42, "right", "abc")
    assert base == program_cache_key(cell, "oxford", 42.0, "right", "abc")
    assert base != program_cache_key(cell, "oxford", 42, "left", "abc")
    assert base != program_cache_key(cell, "oxford", 42, "right", "abd")
    assert base != program_cache_key(cell.with_tool_radius("hard-brush", 70.0), "oxford", 42, "right", "abc")
    assert base != program_cache_key(cell, "oxford", 42, "right", "abc", method="fixed-tcp")
