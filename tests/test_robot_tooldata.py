"""A brush's TCP is one PERS tooldata in the robot's system module: written through the robot's interface, followed
by every path module on that brush without uploading it again (issue 15).

Over the robot's real line protocol and FTP (the simulated controller on loopback): the cell's system module
and a path module for the hard felt are uploaded once, the path is run, the felt's tooldata is written for a
worn radius with the `tooldata` command, and the same module is run again. The oracle is the felt's geometry
in cell.toml and the independent kinematics (`tests.fk_oracle`): a radius 2 mm smaller puts the contact point
2 mm further in along the felt's contact direction, so every flange position of the second run lies 2 mm from
the first's along that direction, unturned. A controller started again on the same files keeps the value.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from plant_bridge.devices.sim.robot import SimRobot
from plant_bridge.errors import DeviceError
from tests import fk_oracle
from tests.protocol_rig import Rig
from tests.rapid_modules import module_of_joints
from twin.cell_tools import TOOLS_MODULE, tool_name, tooldata_value, tools_module
from twin.rapid_syntax import check_module

WORN_MM = 2.0


def test_a_written_tooldata_moves_the_uploaded_path() -> None:
    asyncio.run(_scenario())


async def _scenario() -> None:
    async with Rig(time_scale=100) as rig:
        c, cell = rig.client, rig.cell
        sim = rig.servers.robot
        assert sim is not None
        home = sim.taught.q_home
        # a path near the hard felt's working pose: the taught home, turned a little point by point
        q = np.array([home + np.radians([0.5 * k, -0.3 * k, 0.4 * k, 0.8 * k, -0.5 * k, 1.0 * k]) for k in range(8)])
        module = module_of_joints(cell, sim.robot, "toe_w", "hard-brush", q)
        with pytest.raises(DeviceError, match=r"t_hard_brush is not declared"):  # no system module yet
            await c.call("robot", "upload", {"module": "toe_w", "text": module})
        await c.call("robot", "upload", {"module": TOOLS_MODULE, "text": tools_module(cell)})
        applied = await c.call("robot", "upload", {"module": "toe_w", "text": module})
        assert applied["verified"] is True
        rig.floor.gripper = "S-1"
        run = {"module": "toe_w", "tool": "hard-brush", "path": "toe", "depth_mm": 0.0}
        await c.call("robot", "run", run, timeout_s=120)
        first = sim.last_motion.targets_q
        np.testing.assert_allclose(first, q, atol=1e-5)  # the module's own joints at the calibrated TCP

        worn = cell.with_tool_radius("hard-brush", cell.tool("hard-brush").radius_mm - WORN_MM)
        name, value = tool_name("hard-brush"), tooldata_value(worn, "hard-brush")
        stamp = (rig.servers.modules_dir / "toe_w.mod").stat().st_mtime_ns
        assert (await c.call("robot", "tooldata", {"name": name, "value": value}))["module"] == TOOLS_MODULE
        await c.call("robot", "run", run, timeout_s=120)  # the same module, not uploaded again
        assert (rig.servers.modules_dir / "toe_w.mod").stat().st_mtime_ns == stamp
        second = sim.last_motion.targets_q
        g = fk_oracle.tool_geometry("hard-brush")
        inward = -g["contact_direction"]  # a smaller felt: the contact point further in
        for qa, qb in zip(first, second, strict=True):
            Ta, Tb = fk_oracle.fk(qa), fk_oracle.fk(qb)
            np.testing.assert_allclose(Tb[:3, 3] - Ta[:3, 3], WORN_MM / 1000.0 * inward, atol=2e-6)
            np.testing.assert_allclose(Tb[:3, :3], Ta[:3, :3], atol=1e-6)

        # refused, and nothing changed: a name that is no PERS tooldata, a value that is no tooldata
        with pytest.raises(DeviceError, match=r"t_nothing is not a PERS tooldata"):
            await c.call("robot", "tooldata", {"name": "t_nothing", "value": value})
        with pytest.raises(DeviceError, match=r"not a tooldata"):
            await c.call("robot", "tooldata", {"name": name, "value": "[FALSE,[[1,2,3]]]"})
        saved = check_module((rig.servers.modules_dir / f"{TOOLS_MODULE}.mod").read_text())
        want = check_module(f"MODULE v\n  VAR tooldata v := {value};\nENDMODULE\n")
        assert saved.value(saved.declaration(name).value) == want.value(want.declaration("v").value)

        # a controller started again on its files (a warm start) has the value
        again = SimRobot(sim.clock, rig.floor, cell, sim.robot, sim.taught, rig.servers.modules_dir)
        assert TOOLS_MODULE in again.system
        again.q = first[0].copy()
        await again.execute("run", run)
        np.testing.assert_allclose(again.last_motion.targets_q, second, atol=1e-9)
