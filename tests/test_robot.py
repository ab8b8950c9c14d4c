"""The IRB 2400/16 model: conventions, pinocchio vs PyBullet vs OPW, IK, Jacobian, timing."""

from __future__ import annotations

import copy
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from twin import opw
from twin.cell import load_cell
from twin.errors import ConfigError
from twin.geometry import invert
from twin.quiet import c_output_silenced
from twin.robot import InvalidMotion, Robot, RobotSpec, load_robot

with c_output_silenced():  # PyBullet prints its build time on import
    import pybullet
    from pybullet_utils.bullet_client import BulletClient


@pytest.fixture(scope="module")
def cell():
    return load_cell()


@pytest.fixture(scope="module")
def robot(cell) -> Robot:
    return load_robot(cell)


def _random_q(robot: Robot, n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(robot.lower, robot.upper, size=(n, 6))


def test_spec_is_the_irb2400_16(robot: Robot) -> None:
    assert robot.name == "irb2400-16"
    assert robot.joint_names == tuple(f"joint_{i}" for i in range(1, 7))
    np.testing.assert_allclose(np.degrees(robot.lower), [-180, -100, -60, -200, -120, -400])
    np.testing.assert_allclose(np.degrees(robot.upper), [180, 110, 65, 200, 120, 400])
    np.testing.assert_allclose(np.degrees(robot.max_speed), [150, 150, 150, 360, 360, 450])


def test_zero_pose_is_abb_calibration_position(robot: Robot) -> None:
    T = robot.fk(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [0.940, 0.0, 1.455], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [1.0, 0.0, 0.0], atol=1e-12)  # out of the flange face
    np.testing.assert_allclose(T[:3, 0], [0.0, 0.0, -1.0], atol=1e-12)  # ABB tool0 x


def test_abb_sign_conventions(robot: Robot) -> None:
    p0 = robot.fk(np.zeros(6))[:3, 3]
    a = np.radians(10.0)
    # joint 1 positive: counter-clockwise seen from above
    assert robot.fk([a, 0, 0, 0, 0, 0])[1, 3] > p0[1] + 0.1
    # joint 2 positive: upper arm tilts forward (flange goes forward and down)
    p = robot.fk([0, a, 0, 0, 0, 0])[:3, 3]
    assert p[0] > p0[0] + 0.05 and p[2] < p0[2]
    # joint 3 positive: forearm tilts down
    assert robot.fk([0, 0, a, 0, 0, 0])[2, 3] < p0[2] - 0.1
    # joint 5 positive: flange face turns down
    assert robot.fk([0, 0, 0, 0, a, 0])[2, 2] < -0.1


def test_pinocchio_agrees_with_opw_forward(robot: Robot) -> None:
    for q in _random_q(robot, 200, 1):
        np.testing.assert_allclose(robot.fk(q), opw.forward(robot.spec.opw, q), atol=1e-12)


def test_urdf_loads_in_pybullet_and_agrees_with_pinocchio(robot: Robot) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "robot.urdf"
        path.write_text(robot.urdf())
        with c_output_silenced():  # connecting prints `argv[0]=` on stdout
            client = BulletClient(connection_mode=pybullet.DIRECT)
        try:
            body = client.loadURDF(str(path), useFixedBase=True)
            info = [client.getJointInfo(body, j) for j in range(client.getNumJoints(body))]
            names = [i[1].decode() for i in info]
            moving = [names.index(n) for n in robot.joint_names]
            tool0 = [i[12].decode() for i in info].index("tool0")
            np.testing.assert_allclose([info[j][8] for j in moving], robot.lower)
            np.testing.assert_allclose([info[j][11] for j in moving], robot.max_speed)
            for q in _random_q(robot, 50, 2):
                for j, a in zip(moving, q, strict=True):
                    client.resetJointState(body, j, float(a))
                st = client.getLinkState(body, tool0, computeForwardKinematics=True)
                pos = np.asarray(st[4])
                R = np.asarray(client.getMatrixFromQuaternion(st[5])).reshape(3, 3)
                T = robot.fk(q)
                np.testing.assert_allclose(pos, T[:3, 3], atol=1e-6)
                np.testing.assert_allclose(R, T[:3, :3], atol=1e-6)
        finally:
            client.disconnect()


def test_urdf_loads_in_pinocchio_from_text(robot: Robot) -> None:
    model = pin.buildModelFromXML(robot.urdf())
    assert model.nq == 6
    assert [model.names[i] for i in range(1, 7)] == list(robot.joint_names)
    np.testing.assert_allclose(model.velocityLimit, robot.max_speed)


def test_ik_round_trip_every_solution_reaches_the_pose_within_limits(robot: Robot) -> None:
    for q in _random_q(robot, 150, 3):
        T = robot.fk(q)
        sols = robot.ik(T, q)
        assert sols, f"no IK solution for a pose made by q = {q.tolist()}"
        for s in sols:
            assert robot.within_limits(s)
            Ts = robot.fk(s)
            assert np.linalg.norm(Ts[:3, 3] - T[:3, 3]) < 1e-6
            assert np.abs(Ts[:3, :3] - T[:3, :3]).max() < 1e-6
        if abs(q[4]) > 1e-3:  # away from the wrist singularity the seed itself comes first
            np.testing.assert_allclose(sols[0], q, atol=1e-6)
        d = [np.linalg.norm(s - q) for s in sols]
        assert d == sorted(d)


def test_ik_includes_2pi_variants_of_joints_4_and_6(robot: Robot) -> None:
    q = np.radians([10.0, 5.0, 10.0, 170.0, 45.0, 120.0])
    sols = robot.ik(robot.fk(q), q)
    keys = {tuple(np.round(s, 6)) for s in sols}
    for dq4, dq6 in [(0, 0), (-2 * np.pi, 0), (0, -2 * np.pi), (-2 * np.pi, -2 * np.pi)]:
        v = q + np.array([0, 0, 0, dq4, 0, dq6])
        assert tuple(np.round(v, 6)) in keys
    assert all(robot.within_limits(s) for s in sols)
    assert len(keys) == len(sols)  # no duplicates


def test_ik_nearest_and_unreachable(robot: Robot) -> None:
    q = np.radians([-30.0, 20.0, -10.0, 40.0, -50.0, 200.0])
    np.testing.assert_allclose(robot.ik_nearest(robot.fk(q), q), q, atol=1e-6)
    far = np.eye(4)
    far[:3, 3] = [2.5, 0.0, 1.0]
    assert robot.ik(far) == []
    assert robot.ik_nearest(far, q) is None


def test_ik_at_wrist_singularity_keeps_the_seed_joint_4(robot: Robot) -> None:
    q = np.radians([15.0, 10.0, 5.0, 30.0, 0.0, 20.0])
    seed = q + np.radians([1, 1, 1, 5, 1, 1])
    s = robot.ik_nearest(robot.fk(q), seed)
    assert s is not None
    assert s[3] == pytest.approx(seed[3])
    np.testing.assert_allclose(robot.fk(s), robot.fk(q), atol=1e-9)


def test_jacobian_matches_finite_differences(robot: Robot) -> None:
    h = 1e-6
    for q in _random_q(robot, 20, 4):
        J = robot.jacobian(q)
        T0 = robot.fk(q)
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            Tp, Tm = robot.fk(q + dq), robot.fk(q - dq)
            v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            w = (pin.log3(Tp[:3, :3] @ T0[:3, :3].T) - pin.log3(Tm[:3, :3] @ T0[:3, :3].T)) / (2 * h)
            np.testing.assert_allclose(J[:3, i], v, atol=1e-6)
            np.testing.assert_allclose(J[3:, i], w, atol=1e-6)


def test_manipulability_vanishes_at_the_wrist_singularity(robot: Robot) -> None:
    q = np.radians([0.0, 10.0, 10.0, 20.0, 45.0, 0.0])
    m = robot.manipulability(q)
    assert m > 1e-3
    assert m == pytest.approx(abs(np.linalg.det(robot.jacobian(q))), rel=1e-9)
    q[4] = 0.0
    assert robot.manipulability(q) < 1e-9


def test_within_limits(robot: Robot) -> None:
    assert robot.within_limits(np.zeros(6))
    assert not robot.within_limits(np.radians([0, 0, 70, 0, 0, 0]))
    assert robot.within_limits(np.radians([0, 0, 0, 0, 0, 399]))


def test_travel_time_is_the_trajectory_duration_and_speeds_hold(robot: Robot) -> None:
    rng = np.random.default_rng(5)
    for _ in range(30):
        q0, q1 = _random_q(robot, 2, int(rng.integers(1 << 30)))
        f = float(rng.uniform(0.1, 1.0))
        T = robot.travel_time(q0, q1, f)
        slowest = float(np.max(np.abs(q1 - q0) / (robot.max_speed * f)))
        assert T >= slowest
        t, Q = robot.joint_trajectory(q0, q1, f, dt=0.004)
        assert t[0] == 0.0 and t[-1] == pytest.approx(T)
        assert np.all(np.diff(t) > 0)
        np.testing.assert_allclose(Q[0], q0)
        np.testing.assert_allclose(Q[-1], q1)
        v = np.diff(Q, axis=0) / np.diff(t)[:, None]
        assert np.all(np.abs(v) <= robot.max_speed * f * (1 + 1e-9))
        # the slowest joint does reach (nearly) its speed on a long move
        if slowest > 2 * robot.spec.accel_ramp_s:
            assert np.max(np.abs(v) / (robot.max_speed * f)) > 0.99
    # slower fraction, longer move; no move, no time
    q0, q1 = _random_q(robot, 2, 6)
    assert robot.travel_time(q0, q1, 0.5) > robot.travel_time(q0, q1, 1.0)
    assert robot.travel_time(q0, q0) == 0.0


def test_short_move_is_triangular_and_respects_speed(robot: Robot) -> None:
    q0 = np.zeros(6)
    q1 = np.radians([1.0, 0, 0, 0, 0, 0])
    t, Q = robot.joint_trajectory(q0, q1, 1.0, dt=0.001)
    v = np.diff(Q[:, 0]) / np.diff(t)
    assert np.all(v >= -1e-12) and v.max() <= robot.max_speed[0]
    np.testing.assert_allclose(Q[-1], q1)


def test_bad_motion_requests_raise(robot: Robot) -> None:
    with pytest.raises(InvalidMotion, match="speed_fraction"):
        robot.travel_time(np.zeros(6), np.ones(6), 0.0)
    with pytest.raises(InvalidMotion, match="dt"):
        robot.joint_trajectory(np.zeros(6), np.ones(6), 1.0, dt=0.0)
    with pytest.raises(InvalidMotion):
        robot.fk([0.0, 1.0])


def test_link_shapes_follow_the_links(robot: Robot, cell) -> None:
    n = sum(len(t["shapes"]) for t in cell.robot_config["links"].values())
    shapes = robot.link_shapes(np.zeros(6))
    assert len(shapes) == n
    forearm = next(s for s in shapes if s.shape.name == "forearm")
    np.testing.assert_allclose(forearm.T_base_shape[:3, 2], [1, 0, 0], atol=1e-12)  # cylinder along x
    np.testing.assert_allclose(forearm.T_base_shape[:3, 3], [0.1 + 0.258 + 0.21, 0, 1.455], atol=1e-12)
    # turning joint 1 by 90 degrees carries the forearm to base +y
    turned = next(s for s in robot.link_shapes(np.radians([90, 0, 0, 0, 0, 0])) if s.shape.name == "forearm")
    np.testing.assert_allclose(turned.T_base_shape[:3, 3], [0, 0.568, 1.455], atol=1e-12)
    foot = next(s for s in shapes if s.link == "base_link")
    assert foot.kind == "box" and len(foot.size) == 3


def test_spec_from_dict_rejects_bad_data(cell) -> None:
    good = cell.robot_config
    assert RobotSpec.from_dict(good).name == "irb2400-16"
    bad = copy.deepcopy(dict(good))
    bad["joints"] = bad["joints"][:5]
    with pytest.raises(ConfigError, match="6"):
        RobotSpec.from_dict(bad)
    bad = copy.deepcopy(dict(good))
    bad["joints"][2]["limits_deg"] = [65.0, -60.0]
    with pytest.raises(ConfigError, match="lower < upper"):
        RobotSpec.from_dict(bad)
    bad = copy.deepcopy(dict(good))
    bad["joints"][0]["max_speed_deg_s"] = -1
    with pytest.raises(ConfigError, match="positive"):
        RobotSpec.from_dict(bad)
    bad = copy.deepcopy(dict(good))
    bad["links"]["link_9"] = {"shapes": []}
    with pytest.raises(ConfigError, match="unknown link"):
        RobotSpec.from_dict(bad)
    with pytest.raises(ConfigError, match="empty"):
        RobotSpec.from_dict({})


def test_storages_and_transfer_are_reachable_with_flange_pointing_down(robot: Robot, cell) -> None:
    T_shoe_flange = invert(cell.T_flange_shoe())
    lift = np.eye(4)
    lift[2, 3] = cell.motion.approach_height
    poses = [cell.T_base_storage_shoe(i) for i in range(1, 19)] + [cell.T_base_transfer_shoe()]
    for T_shoe in poses:
        for T in (T_shoe, lift @ T_shoe):
            T_flange = T @ T_shoe_flange
            np.testing.assert_allclose(T_flange[:3, 2], [0, 0, -1], atol=1e-9)
            assert robot.ik(T_flange), f"unreachable flange pose {T_flange[:3, 3].tolist()}"
