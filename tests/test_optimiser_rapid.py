"""RAPID modules of optimised paths: names, tooldata/wobjdata/robtargets/confdata, read back to the joints."""

from __future__ import annotations

import re

import numpy as np
import pytest

from plant_bridge.plans.compiler import module_name as compiler_module_name
from tests import fk_oracle
from twin.cell import Cell
from twin.cell_tools import tools_module
from twin.optimiser import ShoeProgram, StepSpec, module_name, optimise_paths, shoe_key
from twin.rapid import RapidError, confdata, joint_module, read_module, robtarget_module, zone_name
from twin.rapid_syntax import check_module
from twin.robot import Robot
from twin.shoes import shoe_mesh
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
    assert shoe_key("oxford", 42.5, "left") == "oxford-42.5-L"
    # the optimiser's modules: the shoe, step and path, and a digest that holds the text
    for (i, path), r in program.paths.items():
        name = program.module_for(i, path)
        assert name == r.module and re.fullmatch(r"MES_000123_L_\d_\w+_[0-9a-f]{6}", name)
        assert name.startswith(module_name("MES-000123-L", i, path)[:-6])
        assert program.modules[name].startswith(f"MODULE {name}\n")


def test_modules_of_different_content_never_share_a_name(cell: Cell, robot: Robot) -> None:
    # the same shoe, step and path pressed at two forces (two plans): two modules, two names; the same again: one
    paths = project_all(cell, "oxford", 42, "left", names=["heel"])
    made = {force: optimise_paths(cell, robot, "oxford", 42, "left",
                                  [StepSpec(0, "brush", "hard-brush", force, (paths["heel"],))])
            for force in (10.0, 12.0)}
    again = optimise_paths(cell, robot, "oxford", 42, "left", [StepSpec(0, "brush", "hard-brush", 10.0,
                                                                         (paths["heel"],))])
    (a,), (b,), (c,) = (set(p.modules) for p in (made[10.0], made[12.0], again))
    assert made[10.0].modules[a] != made[12.0].modules[b] and a != b
    assert a == c and made[10.0].modules[a] == again.modules[c]


def test_the_module_holds_a_stationary_tool_and_the_robot_held_shoe(program: ShoeProgram, cell: Cell) -> None:
    r = program.paths[(2, "toe")]
    text = program.modules[r.module]
    assert text.startswith(f"MODULE {r.module}\n") and text.rstrip().endswith("ENDMODULE")
    assert f"PROC {r.module}()" in text
    # the brush is the task's PERS, in the cell's system module: the path module uses it and does not declare it
    assert "tooldata" not in text
    system = tools_module(cell)
    assert system.startswith("MODULE cell_tools(SYSMODULE)\n")
    # the nominal contact from cell.toml's numbers: machine at x 0.95, roller centre (0, 0.40, 1.0), radius 75 mm
    # towards the robot (-x): (950 - 75, 400, 1000) mm
    assert re.search(r"^  PERS tooldata t_hard_brush := \[FALSE,\[\[875\.000,400\.000,1000\.000\]", system, re.M)
    assert len(re.findall(r"^  PERS tooldata t_\w+ := \[FALSE,", system, re.M)) == len(cell.tools)
    assert re.search(r"PERS wobjdata w_shoe := \[TRUE,TRUE,\"\",\[\[0\.000,0\.000,140\.000\]", text)
    assert "speeddata vPath := [80.0," in text
    moves = re.findall(r"^\s*(MoveJ|MoveL) (p\w+), (\w+(?:\\V:=[0-9.]+)?), (\w+), t_hard_brush\\WObj:=w_shoe;",
                       text, re.M)
    # on from the stand-off along the tool's axis, the path, off again
    assert moves[0] == ("MoveJ", "pIn", "v200", "fine") and moves[1] == ("MoveL", "p0", "vApproach", "fine")
    assert moves[-1] == ("MoveL", "pOut", "vApproach", "fine")
    path = moves[1:-1]
    assert [m[1] for m in path] == [f"p{i}" for i in range(len(r.q))] and all(m[0] == "MoveL" for m in path)
    assert [m[3] for m in path[1:-1]] == ["z5"] * (len(r.q) - 2) and path[-1][3] == "fine"
    assert len(re.findall(r"CONST robtarget p\d+ := \[\[", text)) == len(r.q)
    assert f"speeddata vApproach := [{cell.motion.approach_speed * 1000:.1f}," in text
    # pIn and pOut: the shoe straight out of the felt, not turned, along the radius through the contact point
    # the contact angle chose, by the stand-off (cell.toml) or up to 3 times it, and then clear of the felt: no
    # vertex of the shoe's mesh inside the felt's cylinder (the independent kinematics of the robtargets: tool .
    # target^-1 . wobj^-1; the felt from cell.toml)
    flange = dict(zip(("pIn", "p0", "pOut", "plast"), _flanges(text, cell, ["pIn", "p0", "pOut", f"p{len(r.q) - 1}"]),
                      strict=True))
    felt = fk_oracle.tool_geometry("hard-brush")
    standoff = fk_oracle.config()["motion"]["standoff"]
    vertices = np.asarray(shoe_mesh(cell, "oxford", 42, "left").vertices)  # the fixture's shoe
    for a, b, k in (("pIn", "p0", 0), ("pOut", "plast", -1)):
        np.testing.assert_allclose(flange[a][:3, :3], flange[b][:3, :3], atol=1e-6)
        out = flange[a][:3, 3] - flange[b][:3, 3]
        radial = r.tcp[k][:3, 3] - felt["centre"]
        radial -= np.dot(radial, felt["axis"]) * felt["axis"]
        np.testing.assert_allclose(out / np.linalg.norm(out), radial / np.linalg.norm(radial), atol=1e-4)  # 1 um
        assert standoff - 1e-6 <= np.linalg.norm(out) <= 3 * standoff + 1e-6
        T_shoe = flange[a] @ cell.T_flange_shoe()
        v = vertices @ T_shoe[:3, :3].T + T_shoe[:3, 3] - felt["centre"]
        along = v @ felt["axis"]
        across = np.linalg.norm(v - along[:, None] * felt["axis"], axis=1)
        inside = (np.abs(along) <= felt["width"] / 2) & (across < felt["radius"])
        deepest = 1e3 * float(np.max(felt["radius"] - across[inside], initial=0.0))
        assert not inside.any(), f"{a}: {int(inside.sum())} vertices in the felt, {deepest:.1f} mm deep"


def _flanges(text: str, cell: Cell, names: list[str]) -> list[np.ndarray]:
    """The flange poses of robtargets `names` (regex-read; the tool from the cell's system module)."""
    system = tools_module(cell)
    num = r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?"
    pose = rf"\[\[({num}),({num}),({num})\],\[({num}),({num}),({num}),({num})\]\]"

    def T(groups: tuple[str, ...]) -> np.ndarray:
        v = [float(g) for g in groups]
        return fk_oracle.pose([x / 1000.0 for x in v[:3]], v[3:7])

    tool = re.search(rf"tooldata t_hard_brush := \[FALSE,{pose}", system)
    wobj = re.search(rf"wobjdata w_shoe := \[TRUE,TRUE,\"\",{pose},{pose}", text)
    assert tool and wobj
    T_tool, T_wobj = T(tool.groups()), T(wobj.groups()[:7]) @ T(wobj.groups()[7:])
    out = []
    for n in names:
        m = re.search(rf"robtarget {n} := \[{pose[2:-2]},", text)  # [[x,y,z],[q1..q4],[conf],[ext]]
        assert m, n
        out.append(T_tool @ fk_oracle.invert(T(m.groups())) @ fk_oracle.invert(T_wobj))
    return out


def test_read_module_gives_back_the_optimised_joints(program: ShoeProgram, robot: Robot, cell: Cell) -> None:
    system = [check_module(tools_module(cell))]
    for r in program.paths.values():
        with pytest.raises(RapidError, match=r"line \d+: t_\w+ is not declared"):  # a controller without the tools
            read_module(program.modules[r.module], robot)
        m = read_module(program.modules[r.module], robot, loaded=system)
        assert m.kind == "cartesian" and m.name == r.module and m.tool and m.wobj == "w_shoe"
        np.testing.assert_allclose(m.q[1:-1], r.q, atol=2e-5)  # between the approach's and the retract's
        assert m.speed_mm_s == pytest.approx(r.speed_mm_s)
    # without a robot the default cell's robot resolves the robtargets (the simulated robot's way)
    r = program.paths[(3, "heel")]
    np.testing.assert_allclose(read_module(program.modules[r.module], loaded=system).q[1:-1], r.q, atol=2e-5)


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
