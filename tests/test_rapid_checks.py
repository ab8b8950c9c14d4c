"""The controller's view of a module: hand-broken modules fail with their line, good ones give their joints back.

A module is written for a stationary tool and a robot-held shoe (as the cell writes them) from
joints chosen here; pinocchio's forward kinematics places the targets, so reading the module back
must return those joints (an oracle of its own, not the writer's output). Each broken copy changes
one line, found in the text by what it says, and the error must name that line.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from twin.cell import load_cell
from twin.geometry import invert, transform
from twin.rapid import RapidError, confdata, read_module, robtarget_module
from twin.rapid_syntax import check_module
from twin.robot import Robot, load_robot
from twin.taught import TaughtPositions


@pytest.fixture(scope="module")
def robot() -> Robot:
    return load_robot(load_cell())


def _flange_pinocchio(robot: Robot, q: np.ndarray) -> np.ndarray:
    model, data = robot.model, robot.data
    qp = np.zeros(model.nq)
    for name, v in zip(robot.joint_names, q, strict=True):
        qp[model.joints[model.getJointId(name)].idx_q] = v
    pin.framesForwardKinematics(model, data, qp)
    M = data.oMf[model.getFrameId("tool0")]
    return transform(M.rotation, M.translation)


@pytest.fixture(scope="module")
def written(robot: Robot) -> tuple[str, np.ndarray]:
    """A 6-point module along joints near the taught home, and those joints."""
    cell = load_cell()
    q0 = TaughtPositions(cell, robot).q_home
    q = np.array([q0 + np.array([0.02, -0.01, 0.015, 0.05, -0.04, 0.08]) * k for k in range(6)])
    T_tool = transform(np.eye(3), [1.1, 0.3, 1.0])  # a stationary tool in the base
    T_fw = cell.T_flange_shoe()  # the shoe, held by the flange, is the work object
    targets = [invert(T_fw) @ invert(_flange_pinocchio(robot, qi)) @ T_tool for qi in q]
    text = robtarget_module("toe_r", targets, [confdata(robot, qi) for qi in q], "felt", T_tool, "shoe", T_fw)
    return text, q


def _line(text: str, needle: str) -> int:
    return next(i for i, t in enumerate(text.splitlines(), 1) if needle in t)


def test_a_written_module_reads_back_to_its_joints(robot: Robot, written: tuple[str, np.ndarray]) -> None:
    text, q = written
    program = check_module(text)
    assert [c.name for c in program.procedures["toe_r"].calls] == ["ConfL", "SingArea", "MoveJ"] + ["MoveL"] * 5
    assert [list(c.optional) for c in program.procedures["toe_r"].calls[:2]] == [["On"], ["Off"]]
    m = read_module(text, robot, q[0])
    np.testing.assert_allclose(m.q, q, atol=2e-5)
    assert m.kind == "cartesian" and m.tool == "felt" and m.wobj == "shoe"
    assert m.zones == ("fine", "z1", "z1", "z1", "z1", "fine")


def test_keywords_and_names_are_case_insensitive(robot: Robot, written: tuple[str, np.ndarray]) -> None:
    text, q = written
    lower = text.replace("MoveL p3, vPath", "movel P3, VPATH").replace("ENDMODULE", "endmodule")
    np.testing.assert_allclose(read_module(lower, robot, q[0]).q, q, atol=2e-5)


@pytest.mark.parametrize(("what", "needle", "change", "message"), [
    ("a missing ;", "MoveL p2,", lambda t: t.replace("\\WObj:=shoe;\n    MoveL p3", "\\WObj:=shoe\n    MoveL p3"),
     "syntax error: ';' expected"),
    ("an undeclared robtarget", "MoveL p4,", lambda t: t.replace("MoveL p4,", "MoveL p44,"), "p44 is not declared"),
    ("a tooldata where a speed goes", "MoveL p5,", lambda t: t.replace("MoveL p5, vPath", "MoveL p5, felt"),
     "felt is a tooldata, a speeddata is needed"),
    ("an instruction the controller does not run", "MoveL p1,", lambda t: t.replace("MoveL p1,", "MoveC p1,"),
     "MoveC is not an instruction"),
    ("an optional argument MoveL has not", "MoveL p1,", lambda t: t.replace("MoveL p1, vPath, z1, felt\\WObj:=shoe",
                                                                            "MoveL p1, vPath, z1, felt\\Tool:=shoe"),
     "has no optional argument \\\\Tool"),
    ("a robtarget of the wrong shape", "robtarget p2 :=",
     lambda t: t.replace("robtarget p2 := [[", "robtarget p2 := [[0,"), "not a robtarget"),
    ("a name declared twice", "robtarget p3 :=", lambda t: t.replace("robtarget p3 :=", "robtarget p2 :="),
     "p2 is declared twice"),
    ("ConfL without its switch", "ConfL", lambda t: t.replace("ConfL \\On;", "ConfL;"), "exactly one of"),
])
def test_a_broken_module_fails_with_its_line(
    robot: Robot, written: tuple[str, np.ndarray], what: str, needle: str, change, message: str
) -> None:
    text, q = written
    broken = change(text)
    assert broken != text, what
    with pytest.raises(RapidError, match=rf"^line {_line(text, needle)}\b.*{message}"):
        read_module(broken, robot, q[0])


def _target_line(text: str, name: str) -> str:
    return next(t for t in text.splitlines() if f"robtarget {name} :=" in t)


def test_an_unreachable_target_fails_on_the_line_of_its_move(robot: Robot, written: tuple[str, np.ndarray]) -> None:
    text, q = written
    old = _target_line(text, "p3")
    xyz = old.split(":= [[", 1)[1].split("]", 1)[0]
    far = old.replace(f"[[{xyz}]", "[[4000.000,0.000,0.000]")  # 4 m from the shoe: no arm reaches it
    with pytest.raises(RapidError, match=rf"^line {_line(text, 'MoveL p3,')}: MoveL p3: the target is out of"):
        read_module(text.replace(old, far), robot, q[0])


def test_a_wrong_confdata_fails_on_the_line_of_its_move(robot: Robot, written: tuple[str, np.ndarray]) -> None:
    text, q = written
    cf = confdata(robot, q[2])
    old = _target_line(text, "p2")
    wrong = old.replace(f"[{cf[0]},{cf[1]},{cf[2]},{cf[3]}]", f"[{cf[0]},{cf[1]},{cf[2]},{cf[3] ^ 1}]")  # wrist flip
    assert wrong != old
    with pytest.raises(RapidError, match=rf"^line {_line(text, 'MoveL p2,')}: MoveL p2: no configuration reaches it "
                                         rf"with confdata \[{cf[0]}, {cf[1]}, {cf[2]}, {cf[3] ^ 1}\]"):
        read_module(text.replace(old, wrong), robot, q[0])


def test_a_tool_without_mass_and_an_unnormalised_orientation_are_refused(written: tuple[str, np.ndarray]) -> None:
    text, _ = written
    tool = next(t for t in text.splitlines() if "tooldata felt :=" in t)
    massless = tool.replace("[1,[0,0,1],", "[0,[0,0,1],")
    with pytest.raises(RapidError, match=rf"^line {_line(text, 'tooldata felt')}: .*no mass"):
        check_module(text.replace(tool, massless))
    target = _target_line(text, "p1")
    quat = target.split("],[", 1)[1].split("]", 1)[0]
    q = [float(x) for x in quat.split(",")]
    scaled = ",".join(f"{1.01 * x:.9f}" for x in q)
    with pytest.raises(RapidError, match=rf"^line {_line(text, 'robtarget p1')}: .*not a unit quaternion"):
        check_module(text.replace(quat, scaled))
