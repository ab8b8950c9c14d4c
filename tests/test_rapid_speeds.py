"""Each MoveL's speed moves the real contact point at the plan's speed (issue 15).

With the variable TCP the robtargets are the nominal (virtual) TCP, which travels further or less far
than the contact point slides over the shoe. The oracle is the shoe's own path: the template's points
projected on the shoe, where the felt touches it. A segment's time is what the controller takes: the
longer of the TCP distance over its speed (`\\V`) and the reorientation over the speeddata's v_ori; the
contact's speed is the shoe path's length over that time. Where a joint's speed limit makes the segment
slower, the plan is slower too (`path_times`), and the module may not be faster than the joint allows.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from twin.cell import load_cell
from twin.cell_tools import tools_module
from twin.geometry import quat_to_matrix
from twin.optimiser import StepSpec, optimise_paths
from twin.rapid import read_module
from twin.rapid_syntax import check_module
from twin.robot import load_robot
from twin.taught import TaughtPositions
from twin.templates import project_all

SPEED_MM_S = 60.0


@pytest.mark.parametrize("tool", ["hard-brush", "sponge"])
def test_the_contact_moves_at_the_plans_speed(tool: str) -> None:
    cell = load_cell()
    robot = load_robot(cell)
    paths = project_all(cell, "oxford", 42.0, "right", names=["toe"])
    force = 20.0 if tool == "hard-brush" else None
    step = StepSpec(0, "brush" if force else "cream", tool, force, (paths["toe"],), SPEED_MM_S, 1.0, 5.0)
    program = optimise_paths(cell, robot, "oxford", 42.0, "right", [step], q_seed=TaughtPositions(cell, robot).q_home)
    assert program.feasible, program.reasons
    (r,) = program.paths.values()
    text = program.modules[r.module]
    system = [check_module(tools_module(cell))]
    parsed = check_module(text, system)
    every = [c for c in list(parsed.procedures.values())[0].calls if c.name in ("MoveJ", "MoveL")]
    # the path's own moves: onto p0 (the approach from pIn), then p1 ... (the retract to pOut after them)
    assert [c.args[0].name for c in every] == ["pIn", *(f"p{i}" for i in range(len(r.q))), "pOut"]
    moves = every[1:-1]
    assert [c.name for c in moves[1:]] == ["MoveL"] * (len(r.q) - 1)
    v_ori = parsed.value(moves[1].args[1])[1]  # deg/s
    targets = [parsed.value(c.args[0]) for c in moves]
    read = read_module(text, robot, r.q[0], loaded=system)
    module = dataclasses.replace(read, q=read.q[1:-1], speeds_mm_s=read.speeds_mm_s[1:-1])
    shoe = paths["toe"].points * 1000.0  # mm: where the contact slides on the shoe
    contact_speeds, total = [], 0.0
    for i in range(1, len(targets)):
        d = float(np.linalg.norm(np.subtract(targets[i][0], targets[i - 1][0])))
        Ra, Rb = quat_to_matrix(np.asarray(targets[i - 1][1])), quat_to_matrix(np.asarray(targets[i][1]))
        angle = math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(Ra.T @ Rb) - 1.0) / 2.0))))
        t = max(d / module.speeds_mm_s[i], angle / v_ori)
        joint_t = float(np.max(np.abs(module.q[i] - module.q[i - 1]) / robot.max_speed))
        assert t >= joint_t * 0.95, (i, t, joint_t)  # no joint asked faster than it can go
        real = float(np.linalg.norm(shoe[i] - shoe[i - 1]))
        total += t
        if joint_t < real / SPEED_MM_S and angle / v_ori < d / module.speeds_mm_s[i]:
            contact_speeds.append(real / t)
    assert len(contact_speeds) >= 0.8 * (len(targets) - 1)
    np.testing.assert_allclose(contact_speeds, SPEED_MM_S, rtol=0.05)
    # the scheduler's contact duration (the report's) is the controller's time
    assert total == pytest.approx(r.duration_s, rel=0.05)
