"""The cell service end to end: a subprocess, an MES and a PLC written with the raw zenoh API only."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tests.conftest import PREFIX, get_json, raw_session, start_service, stop_service, wait_ready
from twin.cell import load_cell
from twin.shoes import shoe_mesh

pytestmark = pytest.mark.slow

TOE_PLAN = """plan toe-only
  upper leather
  cream   sponge  amount=1.0ml  paths=toe
  dry     2min
  brush   hard    speed=500rpm  wax=filling  force=20N  paths=toe
end
"""


def order(order_id: str, **kw) -> dict:
    o = {"order_id": order_id, "shoe": {"model": "oxford", "size_eu": 42, "upper": "leather", "colour": "black"},
         "pair": True, "plan": None, "plan_text": TOE_PLAN, "mesh": None, "priority": 0}
    o.update(kw)
    return o


class Mes:
    """An MES on the raw zenoh API: puts orders, collects statuses and events."""

    def __init__(self, endpoint: str) -> None:
        self.session = raw_session(connect=[endpoint])
        self.statuses: dict[str, list[dict]] = {}
        self.events: list[dict] = []
        self.lock = threading.Lock()
        self.subs = [
            self.session.declare_subscriber(f"{PREFIX}/orders/*/status", self._on_status),
            self.session.declare_subscriber(f"{PREFIX}/events", self._on_event),
        ]
        time.sleep(0.3)

    def _on_status(self, sample) -> None:
        st = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.statuses.setdefault(st["order_id"], []).append(st)

    def _on_event(self, sample) -> None:
        with self.lock:
            self.events.append(json.loads(sample.payload.to_bytes()))

    def put(self, order_id: str, payload: bytes | dict) -> None:
        data = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
        self.session.put(f"{PREFIX}/mes/orders/{order_id}", data)

    def states(self, order_id: str) -> list[str]:
        with self.lock:
            out: list[str] = []
            for st in self.statuses.get(order_id, []):
                if not out or out[-1] != st["state"]:
                    out.append(st["state"])
            return out

    def last(self, order_id: str) -> dict | None:
        with self.lock:
            sts = self.statuses.get(order_id)
            return sts[-1] if sts else None

    def wait_state(self, order_id: str, states: set[str], timeout: float = 90.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            last = self.last(order_id)
            if last is not None and last["state"] in states:
                return last
            time.sleep(0.05)
        raise AssertionError(f"{order_id} never reached {states}; saw {self.states(order_id)}")

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def _mesh_mass_kg(model: str, size_eu: float, side: str) -> float:
    """The shoe on its last: the mesh's volume by the divergence theorem (its own triangles) x the cell's density."""
    cell = load_cell()
    mesh = shoe_mesh(cell, model, size_eu, side, None)
    v = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    volume = float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)
    return abs(volume) * cell.gripper.load_density_kg_m3


def test_orders_good_duplicate_and_bad(tmp_path: Path) -> None:
    svc = start_service(tmp_path, time_scale=200)
    mes = None
    robot: list[tuple[str, object]] = []  # (signal, value) of the robot's holding and payload, in arrival order
    try:
        mes = Mes(svc.endpoint)
        wait_ready(svc, mes.session)
        mes.subs.append(mes.session.declare_subscriber(
            f"{PREFIX}/io/robot/*", lambda s: robot.append((str(s.key_expr).rsplit("/", 1)[-1],
                                                            json.loads(s.payload.to_bytes())["value"]))))

        mes.put("GOOD-1", order("GOOD-1"))
        mes.wait_state("GOOD-1", {"accepted", "planned", "in_progress"}, 30)
        mes.put("GOOD-1", order("GOOD-1"))  # the same content again: a no-op
        mes.put("BAD-JSON", b"{this is not json")
        mes.put("BAD-PLAN", order("BAD-PLAN", plan="no-such-plan", plan_text=None))
        mes.put("BAD-SIZE", order("BAD-SIZE", shoe={"model": "oxford", "size_eu": 52, "upper": "leather"}))
        missing = order("BAD-MISSING")
        del missing["shoe"]
        mes.put("BAD-MISSING", missing)
        mes.put("BAD-MODEL", order("BAD-MODEL", shoe={"model": "clog", "size_eu": 42, "upper": "leather"}))
        mes.put("BAD-BOTH", order("BAD-BOTH", plan="classic-gloss"))
        mes.put("BAD-UPPER", order("BAD-UPPER", shoe={"model": "oxford", "size_eu": 42, "upper": "suede"}))
        bad_plan_text = TOE_PLAN.replace("speed=500rpm", "speed=950rpm")
        mes.put("BAD-TEXT", order("BAD-TEXT", plan_text=bad_plan_text))
        mes.session.put(f"{PREFIX}/mes/orders/not/an/id", json.dumps(order("X")).encode())
        mes.put("MISMATCH", order("OTHER"))

        reasons = {}
        for oid in ("BAD-JSON", "BAD-PLAN", "BAD-SIZE", "BAD-MISSING", "BAD-MODEL", "BAD-BOTH", "BAD-UPPER",
                    "BAD-TEXT", "MISMATCH"):
            st = mes.wait_state(oid, {"rejected"}, 20)
            assert st["reason"], oid
            reasons[oid] = st["reason"]
        assert "JSON" in reasons["BAD-JSON"]
        assert "no-such-plan" in reasons["BAD-PLAN"] and "classic-gloss" in reasons["BAD-PLAN"]
        assert "35 to 48" in reasons["BAD-SIZE"]
        assert "shoe" in reasons["BAD-MISSING"]
        assert "clog" in reasons["BAD-MODEL"] and "oxford" in reasons["BAD-MODEL"]
        assert "exactly one" in reasons["BAD-BOTH"]
        assert "suede" in reasons["BAD-UPPER"]
        assert "950" in reasons["BAD-TEXT"] or "speed" in reasons["BAD-TEXT"]
        assert ":5:19:" in reasons["BAD-TEXT"]  # the plan's line and column
        assert "OTHER" in reasons["MISMATCH"]

        done = mes.wait_state("GOOD-1", {"done", "failed"}, 120)
        assert done["state"] == "done", done
        assert mes.states("GOOD-1") == ["accepted", "planned", "in_progress", "done"]
        assert {s["shoe_id"] for s in done["shoes"]} == {"GOOD-1-R", "GOOD-1-L"}
        assert done["plan_hash"] and len(done["plan_hash"]) == 64
        accepted_events = [e for e in mes.events if e.get("order_id") == "GOOD-1" and e.get("code") == "accepted"]
        assert len(accepted_events) == 1  # the duplicate changed nothing
        assert any("not/an/id" in e["message"] for e in mes.events)
        for e in mes.events:
            assert set(e) >= {"severity", "source", "message", "ts"}
            assert e["severity"] in ("info", "warning", "alarm")

        # the queryable answers one reply per known order
        replies = get_json(mes.session, f"{PREFIX}/orders/**")
        ids = sorted(r["order_id"] for r in replies)
        assert ids == sorted({"GOOD-1", "BAD-JSON", "BAD-PLAN", "BAD-SIZE", "BAD-MISSING", "BAD-MODEL", "BAD-BOTH",
                              "BAD-UPPER", "BAD-TEXT", "MISMATCH"})
        one = get_json(mes.session, f"{PREFIX}/orders/GOOD-1/status")
        assert len(one) == 1 and one[0]["state"] == "done"

        # the twin saw the shoes travel and answers get
        # GripLoad at the take and at the put: the robot carries the shoe's mass while it holds it, then none
        payloads = [v for k, v in robot if k == "payload_kg"]
        held = [float(v) for v in payloads if v]
        assert held and payloads[-1] == 0.0, payloads
        assert any(abs(m - _mesh_mass_kg("oxford", 42, side)) < 0.005 for side in ("right", "left") for m in held)
        assert all(min(abs(m - _mesh_mass_kg("oxford", 42, side)) for side in ("right", "left")) < 0.005
                   for m in held), (held, [_mesh_mass_kg("oxford", 42, s) for s in ("right", "left")])
        twin = get_json(mes.session, f"{PREFIX}/twin/state")[0]
        assert twin["orders"]["GOOD-1"] == "done"
        assert len(twin["storages"]) == 18
        assert len(twin["robot"]["joints"]) == 6
        assert twin["io"]["scada"]["shoes_out"] == 2
        assert "hard-brush.speed_rpm" in twin["io"]["plc"]
        assert svc.alive()
    finally:
        if mes is not None:
            mes.close()
        assert stop_service(svc) == 0, svc.log()


def test_amend_and_cancel_before_the_shoes_enter(tmp_path: Path) -> None:
    svc = start_service(tmp_path, time_scale=20)
    mes = None
    try:
        mes = Mes(svc.endpoint)
        wait_ready(svc, mes.session)
        # a first shoe keeps the next ones on the line: every storage but one is out of service, and the
        # first shoe dries in that one, so no other shoe can enter (it would have nowhere to dry) until it is out
        for i in range(2, 19):
            mes.session.put(f"{PREFIX}/cmd/cell/storage", json.dumps(
                {"cmd_id": f"op-{i}", "args": {"storage": i, "in_service": False}}).encode())
        time.sleep(0.3)
        mes.put("FIRST", order("FIRST", pair=False))
        mes.wait_state("FIRST", {"in_progress"}, 30)
        mes.put("AMEND", order("AMEND"))
        mes.wait_state("AMEND", {"planned"}, 30)
        mes.put("AMEND", order("AMEND", shoe={"model": "oxford", "size_eu": 40, "upper": "leather"}))
        mes.put("CANCEL", order("CANCEL"))
        mes.wait_state("CANCEL", {"planned"}, 30)
        mes.session.delete(f"{PREFIX}/mes/orders/CANCEL")
        assert mes.wait_state("CANCEL", {"cancelled"}, 10)["state"] == "cancelled"
        mes.session.delete(f"{PREFIX}/mes/orders/FIRST")  # its shoes are in the cell: refused
        time.sleep(0.5)
        assert mes.last("FIRST")["state"] == "in_progress"
        assert any(e.get("code") == "cancel-refused" and e.get("order_id") == "FIRST" for e in mes.events)
        amended = get_json(mes.session, f"{PREFIX}/orders/AMEND/status")[0]
        assert amended["state"] in ("accepted", "planned", "in_progress")
        assert any(e.get("code") == "amended" for e in mes.events)
        assert svc.alive()
    finally:
        if mes is not None:
            mes.close()
        assert stop_service(svc) == 0, svc.log()


def test_plc_signal_mirrored_and_recording(tmp_path: Path) -> None:
    rec = tmp_path / "shift.mcap"
    svc = start_service(tmp_path, "--record", str(rec), time_scale=200)
    mes = None
    try:
        mes = Mes(svc.endpoint)
        wait_ready(svc, mes.session)
        seen = threading.Event()

        def on_twin(sample) -> None:
            st = json.loads(sample.payload.to_bytes())
            if st["io"].get("plc", {}).get("test.new_signal") == {"bar": 2}:
                seen.set()

        sub = mes.session.declare_subscriber(f"{PREFIX}/twin/state", on_twin)
        time.sleep(0.2)
        mes.session.put(f"{PREFIX}/io/plc/test.new_signal", json.dumps({"value": {"bar": 2}, "ts": time.time()}))
        assert seen.wait(5.0), "the PLC's new signal never reached P/twin/state"
        sub.undeclare()
        mes.put("REC-1", order("REC-1", pair=False))
        assert mes.wait_state("REC-1", {"done", "failed"}, 90)["state"] == "done"
    finally:
        if mes is not None:
            mes.close()
        assert stop_service(svc) == 0, svc.log()

    with rec.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {ch.topic: ch for ch in summary.channels.values()}
        schemas = {s.id: s for s in summary.schemas.values()}
        assert f"{PREFIX}/mes/orders/REC-1" in topics
        assert f"{PREFIX}/orders/REC-1/status" in topics
        assert f"{PREFIX}/twin/state" in topics
        assert f"{PREFIX}/io/plc/test.new_signal" in topics
        for ch in topics.values():  # the cell's keys as JSON; the Foxglove channels beside them in protobuf
            if ch.topic.startswith(f"{PREFIX}/"):
                assert ch.message_encoding == "json"
                assert schemas[ch.schema_id].encoding == "jsonschema"
            else:
                assert ch.topic.startswith("/cell/")
                assert ch.message_encoding == "protobuf" and schemas[ch.schema_id].encoding == "protobuf"
        states = []
        twin_msgs = 0
        for _schema, channel, message in reader.iter_messages():
            if channel.topic == f"{PREFIX}/orders/REC-1/status":
                states.append(json.loads(message.data)["state"])
            elif channel.topic == f"{PREFIX}/twin/state":
                twin_msgs += 1
        assert states[0] == "accepted" and states[-1] == "done"
        assert twin_msgs > 5
