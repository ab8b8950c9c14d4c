"""The robot over ABB Robot Web Services, RobotWare 6 and OmniCore's RWS 2.0 (issue 15).

The cell's RWS adapter against the simulated controller's RWS server (aiohttp, HTTP Basic, on
loopback), which answers each version only in its own form (RobotWare 6's `?action=` and `?json=1`,
RWS 2.0's path segments and hal+json): uploads read back through the file service and loaded, a
module the controller refuses, the brush's PERS tooldata written, a path module run by program
pointer and start with the execution state followed, a macro (take) with its arguments as RAPID
data, the joints and I/O polled, an output set, and the server gone in the middle of a command
and back. The oracle is the simulated controller itself: its files, its joints, its gripper, its
system module.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from plant_bridge.devices.live.config import load_plant_config
from plant_bridge.errors import DeviceError
from tests.protocol_rig import Rig
from tests.rapid_modules import module_of_joints
from twin.cell import default_config_dir
from twin.cell_tools import TOOLS_MODULE, tool_name, tooldata_value, tools_module
from twin.loads import load_record
from twin.rapid import Load
from twin.rapid_syntax import check_module


def _rws_config(folder: Path, version: int) -> Path:
    """The cell's plant.toml with `[robot] protocol = "rws"`."""
    text = (default_config_dir() / "plant.toml").read_text()
    head, _, rest = text.partition("\n[robot]\n")
    after = rest[rest.index("\n[") + 1:] if "\n[" in rest else ""
    robot = (f'\n[robot]\nprotocol = "rws"\nurl = "http://127.0.0.1:9"\nuser = "Default User"\n'
             f'password = "robotics"\nrws_version = {version}\npoll_s = 0.05\n\n')
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "plant.toml").write_text(head + robot + after)
    return folder


@pytest.mark.parametrize("version", [1, 2])
def test_the_robot_over_robot_web_services(tmp_path: Path, version: int) -> None:
    template = load_plant_config(_rws_config(tmp_path / "config", version))
    assert template.robot.rws_version == version  # type: ignore[union-attr]
    asyncio.run(_scenario(template))


async def _scenario(template) -> None:  # noqa: ANN001
    async with Rig(time_scale=100, template=template) as rig:
        c, cell = rig.client, rig.cell
        sim, server = rig.servers.robot, rig.servers.rws
        assert sim is not None and server is not None and rig.servers.line is None
        # the joints as the controller reports them (4 decimals of a degree)
        await rig.until(lambda: rig.last("robot", "joints") is not None, 5, "joints")
        np.testing.assert_allclose(rig.last("robot", "joints"), sim.q, atol=1e-5)
        assert rig.last("robot", "execution") == "stopped"

        # uploads: stored, read back, loaded; a module the controller refuses names its line
        await c.call("robot", "upload", {"module": TOOLS_MODULE, "text": tools_module(cell)})
        home = sim.taught.q_home
        q = np.array([home + np.radians([0.5 * k, -0.3 * k, 0.4 * k, 0.8 * k, -0.5 * k, 1.0 * k]) for k in range(6)])
        text = module_of_joints(cell, sim.robot, "toe_w", "hard-brush", q)
        applied = await c.call("robot", "upload", {"module": "toe_w", "text": text})
        assert applied["verified"] is True and (rig.servers.modules_dir / "toe_w.mod").read_text() == text
        assert "toe_w" in sim.modules
        broken = text.replace("MoveL p3, ", "MoveL p33, ")
        line = next(i for i, t in enumerate(broken.splitlines(), 1) if "MoveL p33," in t)
        with pytest.raises(DeviceError, match=rf"line {line}: p33 is not declared"):
            await c.call("robot", "upload", {"module": "toe_b", "text": broken.replace("toe_w", "toe_b")})

        # the brush's tooldata, written as RAPID data of the system module
        worn = cell.with_tool_radius("hard-brush", cell.tool("hard-brush").radius_mm - 1.0)
        value = tooldata_value(worn, "hard-brush")
        await c.call("robot", "tooldata", {"name": tool_name("hard-brush"), "value": value})
        system = sim.system[TOOLS_MODULE]
        want = check_module(f"MODULE v\n  VAR tooldata v := {value};\nENDMODULE\n")
        assert system.value(system.declaration(tool_name("hard-brush")).value) == want.value(
            want.declaration("v").value)

        # a macro with its arguments as RAPID data: the shoe from the line into the gripper
        # (GripLoad at the grip: the shoe's loaddata as cell_macros' num a_load__<field>; a broken one refused)
        rig.floor.transfer = "S-9"
        load = load_record(Load(1.25, (0.01, -0.02, 0.15), (1.0, 0.0, 0.0, 0.0), (0.002, 0.003, 0.004)))
        with pytest.raises(DeviceError, match="mass must be > 0"):
            await c.call("robot", "take", {"source": "transfer", "shoe_id": "S-9", "load": {**load, "mass_kg": 0.0}},
                         timeout_s=120)
        assert rig.floor.gripper is None and rig.floor.transfer == "S-9" and sim.payload is None
        took = await c.call("robot", "take", {"source": "transfer", "shoe_id": "S-9", "load": load}, timeout_s=120)
        assert took["shoe_id"] == "S-9" and rig.floor.gripper == "S-9"
        assert sim.payload is not None and sim.payload.mass_kg == 1.25
        np.testing.assert_allclose(sim.payload.cog, (0.01, -0.02, 0.15), atol=1e-9)
        await rig.until(lambda: rig.last("robot", "io") == {"diShoeHeld": 1}, 5, "the gripper's input")

        # a path module: program pointer, start, the execution state followed to its end
        seen_running = []
        ran = await c.call("robot", "run", {"module": "toe_w", "tool": "hard-brush", "path": "toe", "depth_mm": 0.0},
                           timeout_s=120)
        seen_running.append("running" in rig.seen("robot", "execution"))
        assert ran["module"] == "toe_w" and ran["duration_s"] > 0 and all(seen_running)
        assert sim.last_motion is not None and len(sim.last_motion.ends) == len(q)
        await rig.until(lambda: np.allclose(rig.last("robot", "joints"), sim.q, atol=1e-5), 5, "the joints polled")

        # an output set through the I/O system
        await c.call("robot", "io", {"signal": "doCellReady", "value": 1})
        assert server.signals["doCellReady"] == 1

        # the controller's web server gone while a command waits, and back: the command goes out then
        await server.stop()
        await rig.until(lambda: rig.last("robot", "connected") is False, 10, "the adapter seeing the drop")
        home_cmd = asyncio.create_task(c.call("robot", "home", {}, timeout_s=120, retries=0))
        await asyncio.sleep(0.5)
        assert not home_cmd.done()
        await server.start()
        await rig.until(lambda: rig.last("robot", "connected") is True, 20, "the link back")
        await home_cmd
        np.testing.assert_allclose(sim.q, sim.taught.q_home, atol=1e-9)
        assert rig.codes("link-down")
