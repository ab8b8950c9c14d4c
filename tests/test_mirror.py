"""The mirror over real Zenoh sessions: a PLC puts a signal, the twin state shows it."""

from __future__ import annotations

import json
import threading
import time

import pytest

from plant_bridge.clock import SimClock
from plant_bridge.keys import Keys
from plant_bridge.mirror import Mirror
from plant_bridge.session import Bus, open_session, zenoh_config
from tests.conftest import free_port, get_json, raw_session
from twin.cell import load_cell
from twin.robot import load_robot
from twin.state import TwinState
from twin.world import TwinWorld


@pytest.fixture
def mirror():
    cell = load_cell()
    ep = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(zenoh_config(cell.zenoh, listen=[ep], connect=[]))
    keys = Keys.for_cell(cell.prefix, cell.cell_id)
    bus = Bus(session, keys, SimClock(), "test")
    world = TwinWorld(cell, load_robot(cell).urdf())
    m = Mirror(bus, TwinState(), world)
    m.start()
    try:
        yield m, ep, keys
    finally:
        m.stop()
        bus.close()
        session.close()
        world.close()


def test_plc_signal_appears_in_twin_state(mirror) -> None:
    m, ep, keys = mirror
    plc = raw_session(connect=[ep])
    got: list[dict] = []
    ev = threading.Event()

    def on_state(sample) -> None:
        st = json.loads(sample.payload.to_bytes())
        if st["io"].get("plc", {}).get("vendor.pressure_bar") == 6.5:
            got.append(st)
            ev.set()

    sub = plc.declare_subscriber(keys.twin_state, on_state)
    time.sleep(0.5)
    plc.put(keys.io("plc", "vendor.pressure_bar"), json.dumps({"value": 6.5, "ts": time.time()}))
    assert ev.wait(5.0), "the twin state never showed the PLC's new signal"
    assert got[0]["io"]["plc"]["vendor.pressure_bar"] == 6.5
    # the queryable answers with the same state
    states = get_json(plc, keys.twin_state)
    assert states and states[0]["io"]["plc"]["vendor.pressure_bar"] == 6.5
    sub.undeclare()
    plc.close()


def test_robot_joints_move_the_world_and_bad_signals_are_refused(mirror) -> None:
    m, ep, keys = mirror
    dev = raw_session(connect=[ep])
    events: list[dict] = []
    sub = dev.declare_subscriber(keys.events, lambda s: events.append(json.loads(s.payload.to_bytes())))
    time.sleep(0.5)
    q = [0.2, 0.1, -0.1, 0.3, 0.9, -0.4]
    dev.put(keys.io("robot", "joints"), json.dumps({"value": q, "ts": time.time()}))
    dev.put(keys.io("plc", "garbage"), b"not json at all")
    deadline = time.time() + 5
    while time.time() < deadline and (m.state.joints != q or not events):
        time.sleep(0.02)
    assert m.state.joints == pytest.approx(q)
    assert m.world_idle.wait(5.0)  # the world follows on its own thread
    assert m.world.joints() == pytest.approx(q, abs=1e-9)
    assert any("garbage" in e["message"] and e["severity"] == "warning" for e in events)
    assert m.signals_refused == 1
    sub.undeclare()
    dev.close()
