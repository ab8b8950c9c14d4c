"""The PLC and the SCADA over OPC UA on loopback: set points, signals, refusals, a PLC restart."""

from __future__ import annotations

import asyncio
import datetime as dt
import json

import pytest
from asyncua import Client, ua

from plant_bridge.devices.live.config import load_plant_config
from plant_bridge.devices.sim.opcua_server import namespace_uri
from plant_bridge.errors import DeviceError
from tests.protocol_rig import Rig
from twin.cell import default_config_dir


def test_plc_and_scada_through_opc_ua_and_a_plc_restart() -> None:
    asyncio.run(_scenario())


async def _scenario() -> None:
    async with Rig(time_scale=200) as rig:
        c = rig.client
        # a set point, acknowledged at speed, mirrored from the OPC UA subscription onto Zenoh
        applied = await c.call("plc", "roller_speed", {"tool": "hard-brush", "speed_rpm": 500}, timeout_s=60)
        assert applied == {"tool": "hard-brush", "speed_rpm": 500.0}
        await rig.until(lambda: abs(rig.last("plc", "hard-brush.speed_rpm", 0.0) - 500.0) < 12, what="speed")
        assert (await c.call("plc", "suction", {"on": True}))["on"] is True
        await rig.until(lambda: rig.last("plc", "suction") is True, what="suction signal")
        # a refusal keeps its reason across the protocol
        with pytest.raises(DeviceError, match="soft-brush") as e:
            await c.call("plc", "roller_speed", {"tool": "no-brush", "speed_rpm": 500})
        assert e.value.device == "plc"
        # the SCADA: a shoe requested arrives at the transfer; null is the empty String on OPC UA
        assert rig.last("scada", "shoe_at_transfer", "x") is None
        await c.call("scada", "request_shoe", {"shoe_id": "S-1"})
        await rig.until(lambda: rig.last("scada", "shoe_at_transfer") == "S-1", 10, "shoe at the transfer")
        assert rig.floor.transfer == "S-1"

        # a stock OPC UA client browses the simulated PLC's address space (not the bridge's code)
        cfg = rig.servers.plant_config().plc
        async with Client(cfg.endpoint) as client:
            ns = await client.get_namespace_index(namespace_uri("plc"))
            folder = client.get_node(ua.NodeId("plc.Signals", ns))
            names = {(await n.read_browse_name()).Name for n in await folder.get_children()}
            assert {"hard-brush.speed_rpm", "suction", "storage.18.occupied"} <= names
            speed = await client.get_node(ua.NodeId("plc.Signals.hard-brush.speed_rpm", ns)).read_value()
            assert abs(speed - 500.0) < 12
            # a value's `ts` on Zenoh is the PLC's own time of it: its OPC UA SourceTimestamp (the scan's, on
            # the simulation clock), not the time the bridge heard it
            suction = await client.get_node(ua.NodeId("plc.Signals.suction", ns)).read_data_value()
            stamp = suction.SourceTimestamp.replace(tzinfo=suction.SourceTimestamp.tzinfo or dt.UTC).timestamp()
            with rig.lock:
                heard = rig.stamps["plc/suction"][-1]
            assert abs(heard - stamp) < 1e-3, (heard, stamp)
            ack = json.loads(await client.get_node(ua.NodeId("plc.Command.Ack", ns)).read_value())
            assert ack["command"] == "roller_speed" and ack["ok"] is False  # the last one was the refusal

        # the PLC restarts: the link drops (alarm), comes back, the set points it forgot are replayed
        plc = rig.bridge.device("plc")
        drops = plc.drops
        rig.servers.restart_plc(down_s=0.3)
        await rig.until(lambda: plc.drops > drops, 10, "the bridge noticing the restart")
        # a command sent while the PLC is down is carried over, not dropped
        sponge = asyncio.create_task(c.call("plc", "sponge", {"on": True}, timeout_s=2000))
        await rig.until(lambda: plc.link_up.is_set(), 20, "the PLC back")
        assert (await sponge)["on"] is True
        await rig.until(lambda: plc.replays >= 2, 10, "latched set points replayed")
        assert rig.servers.plc is not None and rig.servers.plc.outputs["suction"] is True
        assert rig.servers.physics.signals()["hard-brush.speed_setpoint_rpm"] == 500.0
        assert [v for v in rig.seen("plc", "connected")][-2:] == [False, True]
        downs = rig.codes("link-down")
        assert downs and downs[0]["severity"] == "alarm" and downs[0]["source"] == "plc"
        assert rig.codes("link-up") and rig.codes("device-restarted")


def test_plant_config_names_what_is_wrong(tmp_path) -> None:  # noqa: ANN001
    from twin.errors import ConfigError

    good = (default_config_dir() / "plant.toml").read_text()
    cfg = load_plant_config(default_config_dir())
    assert cfg.plc.latched == ("roller_speed:tool", "suction", "sponge", "spray")
    assert cfg.robot.port == 4851 and cfg.robot.ftp_port == 4852
    (tmp_path / "plant.toml").write_text(good.replace('endpoint = "opc.tcp://127.0.0.1:4841/plc/"',
                                                      'endpoint = "http://plc"'))
    with pytest.raises(ConfigError, match=r"\[plc\] endpoint must be an opc.tcp:// URL"):
        load_plant_config(tmp_path)
    (tmp_path / "plant.toml").write_text(good.replace("[robot]", "[robo]"))
    with pytest.raises(ConfigError, match=r"a \[robot\] section is required"):
        load_plant_config(tmp_path)
    with pytest.raises(ConfigError, match="missing"):
        load_plant_config(tmp_path / "nowhere")
