from pathlib import Path

import numpy as np
import pytest

from twin.cell import load_cell
from twin.robot import load_robot
from twin.shoes import make_last
from twin.state import TwinState
from twin.world import TwinWorld


@pytest.fixture(scope="module")
def world():
    cell = load_cell()
    robot = load_robot(cell)
    with TwinWorld(cell, robot.urdf()) as w:
        yield cell, robot, w


def test_world_flange_follows_forward_kinematics(world) -> None:
    cell, robot, w = world
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform(robot.spec.lower, robot.spec.upper) * 0.8
        w.set_joints(q)
        assert np.allclose(w.flange_pose()[:3, 3], robot.fk(q)[:3, 3], atol=1e-5)


def test_shoe_is_carried_by_the_gripper_and_left_in_storage(world) -> None:
    cell, robot, w = world
    last = make_last(cell.shoe_model("oxford"), 42, "right")
    w.add_shoe("S1", last.vertices, last.faces, key=("oxford", 42, "right"))
    w.attach("S1")
    q = np.array([0.3, 0.1, 0.2, 0.0, 1.2, 0.0])
    w.set_joints(q)
    expected = robot.fk(q) @ cell.T_flange_shoe()
    assert np.allclose(w.shoe_pose("S1")[:3, 3], expected[:3, 3], atol=1e-5)
    w.place("S1", "storage:7")
    w.set_joints(np.zeros(6))
    assert np.allclose(w.shoe_pose("S1")[:3, 3], cell.T_base_storage_shoe(7)[:3, 3], atol=1e-6)
    w.place("S1", "out")
    assert not w.has_shoe("S1")


def test_state_mirrors_unknown_signals_and_robot_semantics() -> None:
    st = TwinState()
    st.apply_io("plc", "brand.new.signal", {"x": 1}, 10.0)
    assert st.snapshot()["io"]["plc"]["brand.new.signal"] == {"x": 1}
    eff = st.apply_io("robot", "joints", [0.1] * 6, 11.0)
    assert eff == [("joints", [0.1] * 6)]
    st.apply_io("robot", "holding", "A-R", 12.0)
    assert st.shoes["A-R"].location == "gripper"
    st.apply_io("robot", "placed", {"shoe_id": "A-R", "location": "storage:3"}, 13.0)
    snap = st.snapshot()
    assert snap["storages"][2]["shoe_id"] == "A-R"
    assert snap["shoes"]["A-R"]["location"] == "storage:3"
    assert len(snap["storages"]) == 18
    st.apply_io("robot", "joints", ["bad"] * 6, 14.0)  # refused quietly, kept as io
    assert st.snapshot()["robot"]["joints"] == [0.1] * 6


def test_a_killed_world_leaves_nothing_in_the_temp_folder(tmp_path: Path) -> None:
    """A process holding a world is killed with SIGKILL: its temp folder is as empty as before."""
    import os
    import signal
    import subprocess
    import sys

    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    code = ("from twin.cell import load_cell\nfrom twin.robot import load_robot\nfrom twin.world import TwinWorld\n"
            "import sys, time\ncell = load_cell()\nw = TwinWorld(cell, load_robot(cell).urdf())\n"
            "print('ready', flush=True)\ntime.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "TMPDIR": str(tmpdir)})
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        assert proc.poll() is None
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert list(tmpdir.iterdir()) == []
