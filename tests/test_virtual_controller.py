"""The virtual controller runs RAPID as a controller does: linear moves, speeds, limits, configurations, errors.

Modules are written here from joints chosen here, for a stationary tool and a robot-held shoe as the
cell writes them. The oracle is the independent forward kinematics (`tests.fk_oracle`, plain numpy
from the robot's public geometry): the flange at every sampled joint vector gives the TCP in the
shoe's frame, which for a MoveL must lie on the straight line between the two robtargets with its
orientation turned in proportion (slerp), at the move's speed; the joints' speeds come from the
samples' own differences against the data sheet's limits.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

import numpy as np
import pytest

from tests import fk_oracle
from twin.cell import load_cell
from twin.geometry import transform
from twin.rapid import confdata, robtarget_module
from twin.rapid_syntax import RapidError
from twin.robot import Robot, load_robot
from twin.taught import TaughtPositions
from twin.virtual_controller import execute

MAX_SPEED_DEG_S = np.array([150.0, 150.0, 150.0, 360.0, 360.0, 450.0])  # the IRB 2400/16's data sheet
T_TOOL = transform(np.eye(3), [1.1, 0.3, 1.0])  # a stationary tool in the base


@pytest.fixture(scope="module")
def robot() -> Robot:
    return load_robot(load_cell())


@pytest.fixture(scope="module")
def home(robot: Robot) -> np.ndarray:
    return TaughtPositions(load_cell(), robot).q_home


def _targets(q: np.ndarray) -> list[np.ndarray]:
    """The TCP in the shoe's frame at joints q (the oracle's kinematics)."""
    T_fw = fk_oracle.T_flange_shoe()
    return [fk_oracle.invert(fk_oracle.fk(qi) @ T_fw) @ T_TOOL for qi in q]


def _module(robot: Robot, q: np.ndarray, speeds: list[float] | None = None, speed: float = 100.0) -> str:
    return robtarget_module("m", _targets(q), [confdata(robot, qi) for qi in q], "felt", T_TOOL, "shoe",
                            fk_oracle.T_flange_shoe(), speed, 1.0, speeds_mm_s=speeds)


def _tcp(q: np.ndarray) -> np.ndarray:
    return fk_oracle.invert(fk_oracle.fk(q) @ fk_oracle.T_flange_shoe()) @ T_TOOL


def _line(text: str, needle: str) -> int:
    return next(i for i, t in enumerate(text.splitlines(), 1) if needle in t)


def test_a_movel_goes_straight_in_the_shoes_frame_at_its_speed(robot: Robot, home: np.ndarray) -> None:
    q = np.array([home, home + np.radians([6.0, -4.0, 5.0, 8.0, -6.0, 10.0])])
    a, b = _targets(q)
    dist_mm = float(np.linalg.norm(b[:3, 3] - a[:3, 3])) * 1000.0
    angle = fk_oracle.angle_deg(a[:3, 2], b[:3, 2])
    assert dist_mm > 50.0 and angle > 3.0
    v = 80.0
    m = execute(_module(robot, q, [0.0, v]), robot, q[0])
    assert m.kinds == ("MoveJ", "MoveL") and len(m.ends) == 2
    k0, k1 = int(m.ends[0]), int(m.ends[1])
    assert k1 - k0 >= 10  # sampled along the way, not only at its ends
    u = (b[:3, 3] - a[:3, 3]) / np.linalg.norm(b[:3, 3] - a[:3, 3])
    R_ab = a[:3, :3].T @ b[:3, :3]
    total = math.acos(min(1.0, (np.trace(R_ab) - 1.0) / 2.0))
    for k in range(k0, k1 + 1):
        X = _tcp(m.q[k])
        d = X[:3, 3] - a[:3, 3]
        assert np.linalg.norm(d - (d @ u) * u) * 1000.0 < 0.01  # on the straight line
        s = float(d @ u) / float(np.linalg.norm(b[:3, 3] - a[:3, 3]))
        R = a[:3, :3].T @ X[:3, :3]
        turned = math.acos(min(1.0, (np.trace(R) - 1.0) / 2.0))
        assert turned == pytest.approx(s * total, abs=1e-4)  # the orientation in proportion: slerp
    np.testing.assert_allclose(fk_oracle.fk(m.q[k1]), fk_oracle.fk(q[1]), atol=1e-6)
    # the TCP at \V (the module's positions are written to 0.001 mm)
    assert m.times[k1] - m.times[k0] == pytest.approx(dist_mm / v, abs=0.002 / v)
    assert not m.slowed


def test_the_reorientation_and_the_joints_set_the_pace_where_they_must(robot: Robot, home: np.ndarray) -> None:
    # a short move that turns the shoe far: the speeddata's v_ori (500 deg/s) decides its time
    q = np.array([home, home + np.radians([0.0, 0.0, 0.0, 15.0, 0.0, 20.0])])
    a, b = _targets(q)
    dist_mm = float(np.linalg.norm(b[:3, 3] - a[:3, 3])) * 1000.0
    angle = math.degrees(math.acos(min(1.0, (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0)))
    m = execute(_module(robot, q, [0.0, 7000.0]), robot, q[0])
    t = m.times[m.ends[1]] - m.times[m.ends[0]]
    joint_t = float(np.max(np.abs(np.degrees(q[1] - q[0])) / MAX_SPEED_DEG_S))
    assert angle / 500.0 > max(dist_mm / 7000.0, joint_t)
    assert t == pytest.approx(angle / 500.0, rel=1e-4) and not m.slowed
    # too fast for a joint: the controller slows the move, every sample within the data sheet's speeds
    q2 = np.array([home, home + np.radians([25.0, 10.0, -8.0, 0.0, 5.0, 0.0])])
    text = _module(robot, q2, [0.0, 7000.0])
    m2 = execute(text, robot, q2[0])
    rates = np.abs(np.degrees(np.diff(m2.q, axis=0))) / np.diff(m2.times)[:, None]
    assert np.all(rates <= MAX_SPEED_DEG_S * (1 + 1e-6))
    assert rates.max(axis=0)[0] > 0.9 * MAX_SPEED_DEG_S[0]  # joint 1 at its limit: slowed no more than needed
    assert m2.slowed == (_line(text, "MoveL p1"),)


def test_movej_ends_in_the_robtargets_configuration(robot: Robot, home: np.ndarray) -> None:
    q = np.array([home + np.radians([0, 0, 0, 0, 20.0, 0])])
    other = robot.ik(fk_oracle.fk(q[0]), q[0])
    flipped = next(s for s in other if confdata(robot, s)[3] != confdata(robot, q[0])[3])  # the wrist flipped
    m = execute(_module(robot, q), robot, flipped)  # from the other configuration: MoveJ goes to the named one
    np.testing.assert_allclose(m.q[-1], q[0], atol=1e-6)
    joint_t = float(np.max(np.abs(np.degrees(q[0] - flipped)) / MAX_SPEED_DEG_S))
    assert m.duration_s >= joint_t * (1 - 1e-6)
    assert np.all(np.abs(np.degrees(np.diff(m.q, axis=0))) <= 2.0 + 1e-9)  # sampled finely on the way


def test_hand_broken_modules_fail_with_their_line(robot: Robot, home: np.ndarray) -> None:
    q = np.array([home + np.radians([2.0 * k, -k, 1.5 * k, 3.0 * k, -2.0 * k, 4.0 * k]) for k in range(5)])
    text = _module(robot, q)
    assert execute(text, robot, q[0]).ends.size == 5
    lines = text.splitlines()

    def broken(needle: str, new: Callable[[str], str]) -> tuple[str, int]:
        n = _line(text, needle)
        out = list(lines)
        out[n - 1] = new(out[n - 1])
        return "\n".join(out), n

    cases = [(*broken("MoveL p2,", lambda s: s.rstrip(";")), r"';' expected"),
             (*broken("MoveL p3,", lambda s: s.replace("p3,", "p33,")), r"p33 is not declared")]
    far, _ = broken("robtarget p4 :=", lambda s: re.sub(r":= \[\[[^\]]*\]", ":= [[5000,0,0]", s))
    cases.append((far, _line(text, "MoveL p4,"), "out of the robot's reach"))  # 5 m from the shoe
    conf = confdata(robot, q[1])
    wrong, _ = broken("robtarget p1 :=", lambda s: s.replace(f"[{conf[0]},{conf[1]},{conf[2]},{conf[3]}]",
                                                             f"[{conf[0]},{conf[1]},{conf[2]},{conf[3] ^ 1}]"))
    cases.append((wrong, _line(text, "MoveL p1,"), r"confdata"))  # the other wrist configuration
    for bad, line, why in cases:
        with pytest.raises(RapidError, match=rf"^line {line}\b.*{why}") as e:
            execute(bad, robot, q[0])
        assert str(e.value).startswith(f"line {line}"), (line, str(e.value))


def test_a_resumed_run_goes_onto_its_point_and_on_from_there(robot: Robot, home: np.ndarray) -> None:
    q = np.array([home + np.radians([2.0 * k, -k, 1.5 * k, 3.0 * k, -2.0 * k, 4.0 * k]) for k in range(6)])
    text = _module(robot, q)
    whole = execute(text, robot, q[0])
    part = execute(text, robot, home + np.radians([10.0, 0, 0, 0, 0, 0]), start_move=3)
    assert part.kinds == ("MoveJ", "MoveL", "MoveL")  # a joint move onto point 3, then the path on
    np.testing.assert_allclose(part.targets_q, whole.targets_q[3:], atol=1e-6)
    seg = np.diff(whole.move_times())[3:]
    np.testing.assert_allclose(np.diff(part.move_times()), seg, rtol=1e-9)


def test_a_tooldata_of_another_module_moves_the_path(robot: Robot, home: np.ndarray) -> None:
    from twin.rapid import pose_text
    from twin.rapid_syntax import check_module

    q = np.array([home + np.radians([2.0 * k, -k, 1.5 * k, 3.0 * k, -2.0 * k, 4.0 * k]) for k in range(4)])
    targets = _targets(q)
    text = robtarget_module("m", targets, [confdata(robot, qi) for qi in q], "felt", None, "shoe",
                            fk_oracle.T_flange_shoe(), 100.0, 1.0)
    with pytest.raises(RapidError, match=r"felt is not declared"):
        execute(text, robot, q[0])
    load = "[2.5,[0,0,70],[1,0,0,0],0.01,0.01,0.01]"

    def system(T: np.ndarray) -> list:
        return [check_module(f"MODULE tools(SYSMODULE)\n  PERS tooldata felt := [FALSE,{pose_text(T)},{load}];\n"
                             "ENDMODULE\n")]

    at = execute(text, robot, q[0], system(T_TOOL))
    np.testing.assert_allclose(at.targets_q, q, atol=1e-6)
    worn = T_TOOL.copy()
    worn[:3, 3] += 0.002 * T_TOOL[:3, 2]  # the contact 2 mm further along the tool's z: a worn felt
    moved = execute(text, robot, q[0], system(worn))
    for qa, qb in zip(at.targets_q, moved.targets_q, strict=True):
        d = fk_oracle.fk(qb)[:3, 3] - fk_oracle.fk(qa)[:3, 3]
        # the shoe follows the TCP: every flange 2 mm along the tool's z, unturned
        np.testing.assert_allclose(d, 0.002 * T_TOOL[:3, 2], atol=1e-6)
