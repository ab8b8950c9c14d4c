"""The robot over its line protocol and FTP on loopback: uploads read back, a line drop mid-command."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

from plant_bridge.errors import DeviceError
from tests.protocol_rig import Rig
from twin.rapid import joint_module


def _module(name: str, rig: Rig, n: int = 8, seed: int = 3) -> str:
    rng = np.random.default_rng(seed)
    q0 = rig.servers.robot.taught.q_home  # type: ignore[union-attr]
    q = [q0 + rng.normal(0.0, 0.02, 6) for _ in range(n)]
    return joint_module(name, q, speed_mm_s=100.0)


def test_robot_line_ftp_and_a_line_drop_in_the_middle_of_a_command() -> None:
    asyncio.run(_scenario())


async def _scenario() -> None:
    async with Rig(time_scale=50) as rig:
        c = rig.client
        robot = rig.servers.robot
        assert robot is not None
        # upload by FTP, verified by reading it back, loaded by the controller
        text = _module("toe_r", rig)
        applied = await c.call("robot", "upload", {"module": "toe_r", "text": text})
        assert applied == {"module": "toe_r", "bytes": len(text.encode()), "verified": True, "points": 8}
        assert (rig.servers.modules_dir / "toe_r.mod").read_bytes() == text.encode()
        await rig.until(lambda: rig.last("robot", "modules") == ["toe_r"], 5, "modules status")
        with pytest.raises(DeviceError, match="defines MODULE toe_r, not heel_r"):
            await c.call("robot", "upload", {"module": "heel_r", "text": text})
        # the controller refuses a module it cannot load, with the line (a statement without its `;`)
        broken = _module("vamp_r", rig)
        line = next(i for i, t in enumerate(broken.splitlines(), 1) if "MoveAbsJ jt3," in t)
        with pytest.raises(DeviceError, match=rf"module vamp_r: line {line}: syntax error: ';' expected"):
            await c.call("robot", "upload", {"module": "vamp_r", "text": broken.replace("z1, tool0;\n    MoveAbsJ jt4",
                                                                                        "z1, tool0\n    MoveAbsJ jt4")})
        with pytest.raises(DeviceError, match="RAPID identifier"):
            await c.call("robot", "upload", {"module": "../evil", "text": text})
        with pytest.raises(DeviceError, match="not on the controller"):
            await c.call("robot", "run", {"module": "nothing", "tool": "hard-brush"})

        # the controller down (its line cut, its FTP server gone: a restart) as a module is uploaded: the upload
        # waits for it to be back, it does not fail
        line = rig.bridge.device("robot")
        ftp = rig.servers.ftp
        assert ftp is not None
        ftp.stop()
        rig.servers.drop_robot_line(2.5)
        await rig.until(lambda: not line.link_up.is_set(), 5, "the bridge seeing the controller gone")
        heel = _module("heel_w", rig)
        upload = asyncio.create_task(c.call("robot", "upload", {"module": "heel_w", "text": heel}, timeout_s=600,
                                            retries=0))
        await asyncio.sleep(1.5)  # three FTP tries would have failed meanwhile (0.1 s x 2^k apart)
        assert not upload.done() and not (rig.servers.modules_dir / "heel_w.mod").exists()  # FTP refused so far
        ftp.start()
        applied = await upload
        assert applied["verified"] and (rig.servers.modules_dir / "heel_w.mod").read_bytes() == heel.encode()

        # a macro command; the line is cut while it runs; the controller finishes it, the bridge asks
        rig.floor.transfer = "S-9"
        done_before = robot.commands_done
        take = asyncio.create_task(c.call("robot", "take", {"source": "transfer", "shoe_id": "S-9"},
                                          timeout_s=600, retries=0))
        await rig.until(lambda: robot.executing == "take", 5, "the take running")
        rig.servers.drop_robot_line(0.3)
        await rig.until(lambda: not line.link_up.is_set(), 5, "the bridge seeing the drop")
        applied = await take
        assert {k: applied[k] for k in ("shoe_id", "from")} == {"shoe_id": "S-9", "from": "transfer"}
        np.testing.assert_allclose(applied["joints"], robot.q)  # where the take left the robot
        assert robot.commands_done == done_before + 1  # carried out once
        assert rig.floor.gripper == "S-9"
        await rig.until(lambda: rig.last("robot", "holding") == "S-9", 5, "holding after the re-sync")
        # the signals come over Zenoh from two publishers: `connected` may arrive after `holding`
        await rig.until(lambda: rig.last("robot", "connected") is True, 5, "connected again")
        assert rig.seen("robot", "connected")[-2:] == [False, True]
        assert any(e["source"] == "robot" and e["severity"] == "alarm" for e in rig.codes("link-down"))
        joints = rig.last("robot", "joints")
        assert len(joints) == 6 and np.allclose(joints, robot.q, atol=1e-6)

        # a command that arrives while the line is down is sent when it is back (the controller never had it)
        rig.servers.drop_robot_line(0.3)
        await rig.until(lambda: not line.link_up.is_set(), 5, "the second drop")
        applied = await c.call("robot", "put", {"target": "storage", "storage": 4, "shoe_id": "S-9"}, timeout_s=600)
        assert applied["to"] == "storage:4" and rig.floor.storages[4] == "S-9"
        assert line.resent >= 1


def test_line_protocol_with_a_raw_socket() -> None:
    asyncio.run(asyncio.wait_for(_raw(), 120))  # a hang in the rig's clean-up fails, it does not block


async def _raw() -> None:
    async with Rig(time_scale=50) as rig:
        line = rig.servers.line
        assert line is not None
        await rig.bridge.stop()  # one peer a line: the test takes it
        reader, writer = await asyncio.open_connection(line.host, line.port)

        async def ask(text: str, until: str) -> list[str]:
            writer.write(text.encode() + b"\n")
            await writer.drain()
            got = []
            while True:
                got.append((await asyncio.wait_for(reader.readline(), 5)).decode().rstrip("\n"))
                if got[-1].startswith(until):
                    return got

        assert (await ask("PING", "PONG"))[-1] == "PONG"
        assert (await ask("QUERY x.1", "UNKNOWN"))[-1] == "UNKNOWN x.1"
        err = (await ask("MOVE somewhere", "ERR"))[-1]
        assert "unknown message" in json.loads(err[4:])
        sync = await ask("SYNC", "SYNCED")
        stats = {s.split(" ")[1] for s in sync if s.startswith("STAT ")}
        assert {"joints", "busy", "holding", "tool"} <= stats
        got = await ask('CMD t.1 home {}', "DONE t.1")
        assert "ACK t.1" in got and json.loads(got[-1].split(" ", 2)[2])["joints"]
        again = await ask('CMD t.1 home {}', "DONE t.1")  # the same id again: answered, not run twice
        assert again[-1] == got[-1]
        fail = await ask('CMD t.2 take {"source": "storage", "storage": 99}', "FAIL t.2")
        assert "storage must be 1 to 18" in json.loads(fail[-1].split(" ", 2)[2])
        writer.close()
