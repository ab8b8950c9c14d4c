"""A machine moved in the simulated plant: calibration finds it, and the next planned path follows it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from plant_bridge.cli import main
from plant_bridge.messages import decode_order
from plant_bridge.planner import Planner
from twin.calibration import load_calibrated_cell
from twin.cell import load_cell
from twin.cell_tools import tools_module
from twin.optimiser import check_report
from twin.rapid import read_module
from twin.rapid_syntax import check_module
from twin.robot import load_robot
from twin.templates import project_all

PLAN = """plan toe-brush
  upper leather
  brush   hard    speed=500rpm  wax=filling  force=20N  paths=toe
end
"""


def _toe_program(cell, order_id: str):
    planner = Planner(cell)
    order = decode_order(json.dumps({"order_id": order_id, "shoe": {"model": "oxford", "size_eu": 42,
                                     "upper": "leather"}, "pair": False, "plan_text": PLAN}).encode())
    runs = planner.plan_order(order)
    (name, text), = runs[0].modules.items()
    plan = planner.resolve_plan(order)
    return planner._program(order, "right", plan), read_module(text, load_robot(cell),
                                                               loaded=[check_module(tools_module(cell))])


def _distance_to_roller_axis(cell, points: np.ndarray) -> np.ndarray:
    tool = cell.tool("hard-brush")
    T = cell.machine(tool.machine).T_base_machine()
    c = T[:3, :3] @ np.asarray(tool.centre) + T[:3, 3]
    a = T[:3, :3] @ np.asarray(tool.axis)
    d = points - c
    return np.linalg.norm(d - np.outer(d @ a, a), axis=1)


def test_moved_machine_is_found_and_the_next_path_follows(tmp_path: Path, capsys) -> None:
    state = tmp_path / "state"
    shift = np.array([0.012, -0.008, 0.0])
    code = main(["calibrate", "run", "--sim", "--machine", "brushing-machine", "--displace",
                 f"brushing-machine:{shift[0]},{shift[1]},{shift[2]},0.5", "--state", str(state),
                 "--confirm-move", "--json"])
    assert code == 0, capsys.readouterr().err
    capsys.readouterr()
    nominal = load_cell()
    calibrated = load_calibrated_cell(None, state)
    moved = calibrated.machine("brushing-machine").pose.position
    assert np.allclose(np.subtract(moved, nominal.machine("brushing-machine").pose.position), shift, atol=5e-4)

    robot = load_robot(nominal)
    for cell in (nominal, calibrated):
        program, module = _toe_program(cell, "CAL")
        (path,) = program.report["paths"]
        assert check_report(program.report, robot) == []  # the contract's 0.5 mm / 1 degree check
        tcp = np.array([p["tcp"]["position"] for p in path["points"]])
        depth = 20.0 / cell.tool("hard-brush").compliance_n_per_mm / 1000.0
        pressed_radius = cell.tool("hard-brush").radius_mm / 1000.0 - depth
        # every contact lies on this cell's felt, pressed in by the depth (a variable TCP moves along it)
        assert np.allclose(_distance_to_roller_axis(cell, tcp), pressed_radius, atol=5e-4)
        # and the module the robot runs puts the shoe's targets there
        toe = project_all(cell, "oxford", 42, "right")["toe"]
        for q, target, p in zip(module.q[1:-1], toe.points, tcp, strict=True):  # between the approach and retract
            T_shoe = robot.fk(q) @ cell.T_flange_shoe()
            assert np.linalg.norm(T_shoe[:3, :3] @ target + T_shoe[:3, 3] - p) < 5e-4
    # the path made for the calibrated cell is not on the nominal felt: it followed the machine
    off = _distance_to_roller_axis(nominal, tcp) - pressed_radius
    assert np.max(np.abs(off)) > 0.005
