"""Recordings that replay: a short simulated run recorded, replayed into a fresh twin, and opened as Foxglove would."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.json_format import MessageToDict
from mcap.reader import make_reader

from plant_bridge.clock import SimClock
from plant_bridge.keys import Keys
from plant_bridge.mirror import Mirror
from plant_bridge.replay import Recording, Replayer, ReplayError
from plant_bridge.session import Bus
from plant_bridge.ui.feeds import BusFeed
from tests.conftest import PREFIX, REPO, free_port, raw_session, start_service, stop_service, wait_ready
from tests.test_service import order
from twin.cell import load_cell
from twin.robot import load_robot
from twin.state import TwinState

pytestmark = pytest.mark.slow
KEYS = Keys(PREFIX)


class _FreshTwinKeys(Keys):
    """The fresh twin's own state goes to a side key, so that the replayed P/twin/state stays apart."""

    @property
    def twin_state(self) -> str:
        return f"{self.prefix}/fresh-twin/state"


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("rec")
    path = tmp / "run.mcap"
    svc = start_service(tmp, "--record", str(path), time_scale=200)
    mes = raw_session(connect=[svc.endpoint])
    done = threading.Event()

    def on_status(sample) -> None:  # noqa: ANN001
        if json.loads(sample.payload.to_bytes())["state"] in ("done", "failed"):
            done.set()

    sub = mes.declare_subscriber(f"{PREFIX}/orders/REP-1/status", on_status)
    try:
        wait_ready(svc, mes)
        time.sleep(0.3)
        mes.put(f"{PREFIX}/mes/orders/REP-1", json.dumps(order("REP-1", pair=False)))
        assert done.wait(90), svc.log()
        time.sleep(1.5)  # a few heartbeats of the twin after the end
    finally:
        sub.undeclare()
        mes.close()
        assert stop_service(svc) == 0, svc.log()
    return path


def _as_dict(msg) -> dict:  # noqa: ANN001 - a protobuf message, field names as in its .proto
    return MessageToDict(msg, preserving_proto_field_name=True, always_print_fields_with_no_presence=True)


def _recorded(path: Path, topic: str) -> list[tuple[int, dict]]:
    with path.open("rb") as f:
        return [(m.log_time, json.loads(m.data)) for _s, _c, m in make_reader(f).iter_messages(topics=[topic])]


def test_replay_into_a_fresh_twin_finds_the_state_it_held(recording: Path) -> None:
    rec = Recording(recording)
    assert rec.prefix == PREFIX and rec.duration_s > 1.0
    assert not any("/mes/orders/" in t or "/cmd/" in t for t in rec.topics)  # a replay never commands a plant
    twin_msgs = _recorded(recording, KEYS.twin_state)
    joints_msgs = _recorded(recording, KEYS.io("robot", "joints"))
    port = free_port()
    twin_session = raw_session(listen=[f"tcp/127.0.0.1:{port}"])
    replay_session = raw_session(connect=[f"tcp/127.0.0.1:{port}"])
    state = TwinState()
    mirror = Mirror(Bus(twin_session, _FreshTwinKeys(PREFIX), SimClock(), source="twin"), state, None)
    feed = BusFeed(twin_session, KEYS)  # what the operators' page reads
    try:
        mirror.start()
        feed.start()
        time.sleep(0.5)
        pubs: dict[str, object] = {}

        def sink(key: str, data: bytes | None) -> None:
            if data is None:
                replay_session.delete(key)
            else:
                pub = pubs.get(key) or pubs.setdefault(key, replay_session.declare_publisher(key))
                pub.put(data)  # type: ignore[attr-defined]

        speed = max(4.0, rec.duration_s / 3.0)
        stats = asyncio.run(Replayer(rec, sink, speed=speed).run())
        time.sleep(0.5)
        assert stats.published > 100 and stats.wall_s < rec.duration_s / speed + 5
        # the fresh twin, fed only by the replay, holds what the cell's twin held at the end
        assert state.joints == pytest.approx(joints_msgs[-1][1]["value"])
        last = twin_msgs[-1][1]
        assert state.io["scada"]["shoes_out"] == last["io"]["scada"]["shoes_out"] == 1
        for k in ("hard-brush.radius_mm", "hard-brush.wax_left_mm", "storage.1.dryness"):
            assert state.io["plc"][k] == pytest.approx(last["io"]["plc"][k]), k
        # and the page's feed shows the recorded twin state and order
        _token, shown = feed.twin()
        assert shown is not None and shown["orders"]["REP-1"] == "done"
        _t, orders = feed.orders()
        assert {o["order_id"]: o["state"] for o in orders} == {"REP-1": "done"}
        for p in pubs.values():
            p.undeclare()  # type: ignore[attr-defined]
    finally:
        feed.stop()
        mirror.stop()
        replay_session.close()
        twin_session.close()


def test_seek_puts_the_state_held_then_first(recording: Path) -> None:
    rec = Recording(recording)
    statuses = _recorded(recording, KEYS.order_status("REP-1"))
    t_prog = next(t for t, st in statuses if st["state"] == "in_progress")
    seek_s = (t_prog - rec.start_ns) / 1e9 + 0.01
    got: list[tuple[str, bytes | None]] = []
    replayer = Replayer(rec, lambda k, d: got.append((k, d)), speed=1000.0)

    async def main() -> None:
        task = asyncio.create_task(replayer.run(seek_s))
        await task

    asyncio.run(main())
    caught = got[: replayer.stats.caught_up]
    first = {k: json.loads(d) for k, d in caught if d is not None}
    assert first[KEYS.order_status("REP-1")]["state"] == "in_progress"
    held = rec.state_at(seek_s)
    assert {k: json.loads(v) for k, v in held.items() if v != b'{"deleted": true}'} == first
    twin_then = [st for t, st in _recorded(recording, KEYS.twin_state) if t < rec.start_ns + seek_s * 1e9][-1]
    assert first[KEYS.twin_state] == twin_then
    # after the catch-up, only messages from the seek on
    assert replayer.stats.published == sum(1 for _ in rec.messages(seek_s))


def test_recording_shows_robot_and_shoes_in_foxglove(recording: Path) -> None:
    cell = load_cell()
    robot = load_robot(cell)
    with recording.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        by_topic = {c.topic: c for c in summary.channels.values()}
        schemas = {s.id: s for s in summary.schemas.values()}
        tf_ch, scene_ch = by_topic["/cell/transforms"], by_topic["/cell/scene"]
        assert schemas[tf_ch.schema_id].name == "foxglove.FrameTransforms"
        assert schemas[scene_ch.schema_id].name == "foxglove.SceneUpdate"
        for ch in (tf_ch, scene_ch):  # Foxglove's own protobuf schemas (issue 16; JSON Schemas before)
            assert ch.message_encoding == "protobuf" and schemas[ch.schema_id].encoding == "protobuf"
            fds = FileDescriptorSet.FromString(schemas[ch.schema_id].data)
            assert f"foxglove/{schemas[ch.schema_id].name.split('.')[1]}.proto" in {f.name for f in fds.file}
        twin_by_time: dict[int, dict] = {}
        transforms, scenes = [], []
        for _s, ch, m in reader.iter_messages(topics=[KEYS.twin_state, "/cell/transforms", "/cell/scene"]):
            if ch.topic == KEYS.twin_state:
                twin_by_time[m.log_time] = json.loads(m.data)
            elif ch.topic == "/cell/transforms":
                transforms.append((m.log_time, _as_dict(FrameTransforms.FromString(m.data))))
            else:
                scenes.append(_as_dict(SceneUpdate.FromString(m.data)))
    assert len(transforms) > 5 and scenes
    rng = np.random.default_rng(3)
    shoe_frames = set()
    for i in rng.choice(len(transforms), size=min(15, len(transforms)), replace=False):
        t, msg = transforms[i]
        snap = twin_by_time[t]  # written with the twin state it comes from
        tfs = {x["child_frame_id"]: x for x in msg["transforms"]}
        assert all(x["parent_frame_id"] == "base" for x in tfs.values())
        T6 = robot.link_transforms(snap["robot"]["joints"])["link_6"]
        tr = tfs["link_6"]["translation"]
        np.testing.assert_allclose([tr["x"], tr["y"], tr["z"]], T6[:3, 3], atol=1e-3)
        shoe_frames |= {k for k in tfs if k.startswith("shoe/")}
        assert {"roller/hard-brush", "roller/soft-brush"} <= set(tfs)
    all_shoes = {k for _t, m in transforms for x in m["transforms"] if (k := x["child_frame_id"]).startswith("shoe/")}
    assert "shoe/REP-1-R" in all_shoes
    ids = {e["id"] for s in scenes for e in s["entities"]}
    assert "shoe/REP-1-R" in ids and "storage/1" in ids and any(i.startswith("robot/") for i in ids)
    shoe_entity = next(e for s in scenes for e in s["entities"] if e["id"] == "shoe/REP-1-R")
    assert shoe_entity["frame_id"] == "shoe/REP-1-R" and shoe_entity["frame_locked"]
    assert len(shoe_entity["triangles"][0]["points"]) % 3 == 0 and shoe_entity["triangles"][0]["points"]
    assert all(s["deletions"][0]["type"] == "ALL" for s in scenes)  # each update is the whole scene


def test_replay_command_republishes_and_refuses_bad_input(recording: Path, tmp_path: Path) -> None:
    port = free_port()
    listener = raw_session(listen=[f"tcp/127.0.0.1:{port}"])
    got: list[str] = []
    sub = listener.declare_subscriber(f"{PREFIX}/**", lambda s: got.append(str(s.key_expr)))
    try:
        rec = Recording(recording)
        speed = max(5.0, rec.duration_s / 2.0)
        out = subprocess.run([sys.executable, "-m", "plant_bridge.cli", "replay", str(recording), "--speed", str(speed),
                              "--connect", f"tcp/127.0.0.1:{port}", "--json"], cwd=REPO, capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        summary = json.loads(out.stdout)
        assert summary["stats"]["published"] > 100 and summary["keys"] == len(rec.topics)
        assert KEYS.twin_state in got and KEYS.order_status("REP-1") in got
    finally:
        sub.undeclare()
        listener.close()
    for argv, word in ((["no-such.mcap"], "no such file"), ([str(recording), "--speed", "0"], "--speed"),
                       ([str(recording), "--seek", "1e9"], "past the end")):
        bad = subprocess.run([sys.executable, "-m", "plant_bridge.cli", "replay", *argv], cwd=tmp_path,
                             capture_output=True, text=True, timeout=30)
        assert bad.returncode != 0
        lines = bad.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("finishing-cell: error:") and word in lines[0], bad.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(ReplayError):
        Recording(junk)
