"""`up --foxglove PORT`: a real WebSocket client speaking Foxglove's protocol receives the live cell.

The client is aiohttp's, written here from the protocol's spec (ws-protocol `docs/spec.md`): it offers
the subprotocols `foxglove.websocket.v1` and `foxglove.sdk.v1` (the same protocol under its new name,
the only one foxglove-sdk 0.30 accepts), reads `serverInfo` and `advertise`, subscribes, and takes
apart each binary Message Data frame (opcode 0x01, subscription id u32, log time u64, payload, little
endian). Each payload is decoded with the schema its channel advertised: protobuf through classes
built from that FileDescriptorSet alone, JSON with `jsonschema` against that JSON Schema.
"""

from __future__ import annotations

import asyncio
import base64
import json
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import aiohttp
import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from plant_bridge.keys import Keys
from plant_bridge.ui.foxglove_live import FoxgloveLive
from tests.conftest import PREFIX, REPO, free_port, raw_session, start_service, stop_service, wait_ready
from tests.test_recording_schemas import _classes_from, _with_nulls, viewer_violations
from twin.cell import Cell
from twin.robot import Robot
from twin.state import TwinState

KEYS = Keys(PREFIX)
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


class FoxgloveClient:
    """The client side of the protocol, as much as these tests need."""

    def __init__(self, ws: aiohttp.ClientWebSocketResponse) -> None:
        self.ws = ws
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, dict[str, Any]] = {}  # advertised, by channel id
        self.subscriptions: dict[int, int] = {}  # subscription id -> channel id
        self.messages: list[tuple[dict[str, Any], int, bytes]] = []  # (channel, log time, payload)

    async def pump(self, until, timeout: float = 30.0) -> None:  # noqa: ANN001 - a predicate on self
        deadline = time.monotonic() + timeout
        while not until(self):
            left = deadline - time.monotonic()
            assert left > 0, f"timed out; advertised {sorted(c['topic'] for c in self.channels.values())}"
            try:
                msg = await self.ws.receive(timeout=left)
            except TimeoutError:
                advertised = sorted((c["id"], c["topic"]) for c in self.channels.values())
                raise AssertionError(f"timed out; advertised {advertised}, subscribed {self.subscriptions}, "
                                     f"got {len(self.messages)} messages") from None
            if msg.type == aiohttp.WSMsgType.TEXT:
                op = json.loads(msg.data)
                if op["op"] == "serverInfo":
                    self.server_info = op
                elif op["op"] == "advertise":
                    for ch in op["channels"]:
                        self.channels[ch["id"]] = ch
                elif op["op"] == "unadvertise":
                    for cid in op["channelIds"]:
                        self.channels.pop(cid, None)
            elif msg.type == aiohttp.WSMsgType.BINARY:
                data = bytes(msg.data)
                assert data[0] == 0x01, f"unexpected binary opcode {data[0]}"
                sub_id, log_time = struct.unpack_from("<IQ", data, 1)
                self.messages.append((self.channels[self.subscriptions[sub_id]], log_time, data[13:]))
            else:
                raise AssertionError(f"the server closed or failed: {msg}")

    def channel(self, topic: str) -> dict[str, Any] | None:
        return next((c for c in self.channels.values() if c["topic"] == topic), None)

    def has(self, *topics: str) -> bool:
        return all(self.channel(t) is not None for t in topics)

    async def subscribe(self, *topics: str) -> None:
        await asyncio.sleep(0.2)  # foxglove-sdk 0.30 may see a subscription to a just-advertised channel first
        subs = []
        for topic in topics:
            ch = self.channel(topic)
            assert ch is not None, topic
            sub_id = len(self.subscriptions) + 1
            self.subscriptions[sub_id] = ch["id"]
            subs.append({"id": sub_id, "channelId": ch["id"]})
        await self.ws.send_str(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def received(self, topic: str) -> list[tuple[int, bytes]]:
        return [(t, p) for ch, t, p in self.messages if ch["topic"] == topic]


def decode(channel: dict[str, Any], payload: bytes) -> Any:
    """A payload decoded with its channel's advertised schema (and checked against it)."""
    if channel["encoding"] == "protobuf":
        assert channel["schemaEncoding"] == "protobuf"
        cls = _classes_from(base64.b64decode(channel["schema"]))[channel["schemaName"]]
        msg = cls.FromString(payload)
        assert msg.SerializeToString(deterministic=True) == payload
        return msg
    assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema", channel
    schema = json.loads(channel["schema"])
    assert viewer_violations(schema) == [], channel["topic"]
    value = json.loads(payload)
    jsonschema.validate(value, _with_nulls(schema))
    return value


async def _connect(port: int) -> tuple[aiohttp.ClientSession, aiohttp.ClientWebSocketResponse]:
    http = aiohttp.ClientSession()
    try:
        ws = await http.ws_connect(f"ws://127.0.0.1:{port}", protocols=SUBPROTOCOLS, timeout=aiohttp.ClientWSTimeout(
            ws_close=5.0))
    except Exception:
        await http.close()
        raise
    assert ws.protocol in SUBPROTOCOLS
    return http, ws


def _put(session, key: str, value: Any) -> None:  # noqa: ANN001 - a zenoh session
    session.put(key, json.dumps(value))


def test_live_server_advertises_and_streams_the_cell(cell: Cell, robot: Robot) -> None:
    zport = free_port()
    server_session = raw_session(listen=[f"tcp/127.0.0.1:{zport}"])
    plant = raw_session(connect=[f"tcp/127.0.0.1:{zport}"])
    live = FoxgloveLive(server_session, KEYS, cell, port=free_port())
    live.start()
    state = TwinState(mode="sim", storage_count=len(cell.storages))
    joints = [0.3, -0.2, 0.4, 0.1, 0.5, -0.6]
    speed_key = KEYS.io("plc", "hard-brush.speed_rpm")

    def publish_all() -> None:
        _put(plant, speed_key, {"value": 512.0, "ts": time.time()})
        _put(plant, KEYS.events, {"severity": "alarm", "source": "test-rig", "message": "wax feed jammed",
                                  "ts": time.time(), "code": "wax-jam"})
        state.joints = joints
        _put(plant, KEYS.twin_state, state.snapshot(now=time.time()))

    async def scenario() -> FoxgloveClient:
        http, ws = await _connect(live.port)
        try:
            client = FoxgloveClient(ws)
            await client.pump(lambda c: c.server_info is not None and c.has("/cell/transforms", "/cell/scene",
                                                                            "/cell/log"))
            assert "cell-1" in client.server_info["name"]
            for topic, name in (("/cell/transforms", "foxglove.FrameTransforms"),
                                ("/cell/scene", "foxglove.SceneUpdate"), ("/cell/log", "foxglove.Log")):
                ch = client.channel(topic)
                assert ch["encoding"] == "protobuf" and ch["schemaName"] == name
            await asyncio.sleep(0.5)  # the Zenoh link up
            publish_all()  # first messages: the cell's channels are advertised as they come
            await client.pump(lambda c: c.has(speed_key, KEYS.events, KEYS.twin_state,
                                              "/cell/signals/plc/hard-brush/speed_rpm"))
            await client.subscribe("/cell/transforms", "/cell/log", speed_key, KEYS.twin_state,
                                   "/cell/signals/plc/hard-brush/speed_rpm")
            await asyncio.sleep(0.3)
            publish_all()  # now to the subscriber
            await client.pump(lambda c: all(c.received(t) for t in ("/cell/transforms", "/cell/log", speed_key,
                                                                     KEYS.twin_state,
                                                                     "/cell/signals/plc/hard-brush/speed_rpm")))
            return client
        finally:
            await ws.close()
            await http.close()

    try:
        client = asyncio.run(scenario())
    finally:
        live.stop()
        plant.close()
        server_session.close()

    decoded = {ch["topic"]: decode(ch, p) for ch, _t, p in client.messages}
    assert decoded[speed_key]["value"] == 512.0
    assert decoded["/cell/signals/plc/hard-brush/speed_rpm"].value == 512.0
    log = decoded["/cell/log"]
    assert log.message == "wax feed jammed" and log.name == "test-rig" and log.level == 4  # foxglove.Log ERROR
    assert decoded[KEYS.twin_state]["robot"]["joints"] == joints
    tfs = {tf.child_frame_id: tf for tf in decoded["/cell/transforms"].transforms}
    T6 = robot.link_transforms(joints)["link_6"]
    tr = tfs["link_6"].translation
    np.testing.assert_allclose([tr.x, tr.y, tr.z], T6[:3, 3], atol=1e-5)  # pose7: rounded to 1e-5 m
    assert tfs["link_6"].parent_frame_id == "base"


def test_up_with_foxglove_serves_the_running_cell(tmp_path: Path) -> None:
    port = free_port()
    svc = start_service(tmp_path, "--foxglove", str(port), "--opcua-port", "0", time_scale=100)
    mes = raw_session(connect=[svc.endpoint])

    async def scenario() -> FoxgloveClient:
        http, ws = await _connect(port)
        try:
            client = FoxgloveClient(ws)
            await client.pump(lambda c: c.server_info is not None and c.has(
                "/cell/transforms", "/cell/scene", "/cell/log", KEYS.twin_state, KEYS.events,
                KEYS.io("robot", "joints"), "/cell/signals/robot/joints/0"))
            await client.subscribe("/cell/transforms", KEYS.twin_state)
            await client.pump(lambda c: c.received("/cell/transforms") and c.received(KEYS.twin_state))
            return client
        finally:
            await ws.close()
            await http.close()

    try:
        wait_ready(svc, mes)
        client = asyncio.run(scenario())
    finally:
        mes.close()
        assert stop_service(svc) == 0, svc.log()
    ch = client.channel("/cell/transforms")
    tf = decode(ch, client.received("/cell/transforms")[0][1])
    assert {"link_6", "roller/hard-brush"} <= {t.child_frame_id for t in tf.transforms}
    snap = decode(client.channel(KEYS.twin_state), client.received(KEYS.twin_state)[0][1])
    assert len(snap["robot"]["joints"]) == 6 and len(snap["storages"]) == 18


def test_a_taken_port_is_an_alarm_and_the_cell_runs_on(tmp_path: Path) -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    holder.bind(("127.0.0.1", 0))
    holder.listen()
    port = holder.getsockname()[1]
    rec = tmp_path / "run.mcap"
    svc = start_service(tmp_path, "--foxglove", str(port), "--record", str(rec), "--opcua-port", "0")
    mes = raw_session(connect=[svc.endpoint])
    try:
        state = wait_ready(svc, mes)  # the service came up and answers for the twin
        assert state["mode"] == "sim"
        time.sleep(0.5)
        assert svc.alive()
    finally:
        mes.close()
        holder.close()
        assert stop_service(svc) == 0, svc.log()
    with rec.open("rb") as f:
        events = [json.loads(m.data) for _s, _c, m in make_reader(f).iter_messages(topics=[KEYS.events])]
    alarm = next(e for e in events if e.get("code") == "foxglove-port")
    assert alarm["severity"] == "alarm" and str(port) in alarm["message"] and "in use" in alarm["message"]
    assert any(e.get("code") == "up" for e in events)


@pytest.mark.parametrize("port", ["70000", "-1"])
def test_up_refuses_a_port_out_of_range(port: str, tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "plant_bridge.cli", "up", "--foxglove", port, "--state",
                          str(tmp_path / "state")], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "--foxglove" in lines[0] and port in lines[0], out.stderr
