"""Crash recovery: kill -9 the service, the simulated plant, or both, at random moments of a shift.

Four crashes in two shifts: the service alone (the plant lives on and is adopted), the plant
alone (the service's supervisor starts it again), both together; the first of each shift in
the middle of a cream pass. The oracle is the simulated devices' own journal (`sim-journal.db`,
table `physical`): what the PLC and the robot physically did to each shoe, counted by them,
not by the controller, against what the plan asks. After every crash and restart each shoe
must have had its cream dose once, each path pass once (one completed pass a module, never a
path pressed again from its start), one put into a storage and one on the line, and every
order must be `done`.
"""

from __future__ import annotations

import json
import os
import random
import signal
import sqlite3
import threading
import time
from collections import Counter
from pathlib import Path

import pytest

from tests.conftest import PREFIX, get_json, raw_session, start_service, stop_service, wait_ready
from tests.test_service import order

pytestmark = pytest.mark.slow

ORDERS = ["SHIFT-1", "SHIFT-2", "SHIFT-3"]
TIME_SCALE = 150


def _push_all(endpoint: str) -> None:
    mes = raw_session(connect=[endpoint])
    time.sleep(0.3)
    for oid in ORDERS:
        mes.put(f"{PREFIX}/mes/orders/{oid}", json.dumps(order(oid)).encode())
    time.sleep(0.3)
    mes.close()


def _states(endpoint: str) -> dict[str, str]:
    s = raw_session(connect=[endpoint])
    try:
        return {r["order_id"]: r["state"] for r in get_json(s, f"{PREFIX}/orders/**", timeout=2.0)}
    finally:
        s.close()


def _wait_all_done(svc, endpoint: str, timeout: float) -> dict[str, str]:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    states: dict[str, str] = {}
    while time.monotonic() < deadline:
        assert svc.alive(), svc.log()
        states = _states(endpoint)
        if len(states) == len(ORDERS) and all(states.get(o) in ("done", "failed") for o in ORDERS):
            return states
        time.sleep(0.3)
    raise AssertionError(f"orders not done in {timeout} s: {states}\n{svc.log()[-3000:]}")


def _physical(state_dir: Path) -> list[tuple]:
    db = sqlite3.connect(state_dir / "sim-journal.db")
    try:
        return db.execute("SELECT device, kind, shoe_id, detail, amount FROM physical ORDER BY seq").fetchall()
    finally:
        db.close()


def _plant_pid(state_dir: Path) -> int:
    return int(json.loads((state_dir / "sim-plant.json").read_text())["pid"])


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] == "Z")


def _wait_dead(pid: int, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while _alive(pid):
        assert time.monotonic() < deadline, f"pid {pid} did not die"
        time.sleep(0.05)


class _Watch:
    """A raw subscriber on the robot's `tool` signal: knows when the sponge presses a shoe."""

    def __init__(self, endpoint: str) -> None:
        self.session = raw_session(connect=[endpoint])
        self.sponge = threading.Event()
        self.sub = self.session.declare_subscriber(f"{PREFIX}/io/robot/tool", self._on)

    def _on(self, sample) -> None:  # noqa: ANN001
        try:
            value = json.loads(sample.payload.to_bytes()).get("value")
        except ValueError:
            return
        if value == "sponge":
            self.sponge.set()

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def _kill(tmp: Path, svc, what: str):  # noqa: ANN001, ANN202
    """kill -9 `what` ("service", "plant" or "both"); the cell going on afterwards (a restarted service)."""
    state = tmp / "state"
    plant = _plant_pid(state)
    endpoint = svc.endpoint
    if what in ("plant", "both"):
        os.kill(plant, signal.SIGKILL)
    if what in ("service", "both"):
        svc.proc.send_signal(signal.SIGKILL)
        svc.proc.wait()
    if what == "plant":
        _wait_dead(plant)
        deadline = time.monotonic() + 60  # the service's supervisor starts it again
        while _plant_pid(state) == plant if (state / "sim-plant.json").exists() else True:
            assert time.monotonic() < deadline, f"the plant was not restarted:\n{svc.log()[-3000:]}"
            assert svc.alive(), svc.log()
            time.sleep(0.1)
        assert "plant-died" in svc.log() or "stopped (exit code" in svc.log()
        return svc
    if what == "both":
        _wait_dead(plant)
    port = int(endpoint.rsplit(":", 1)[1])
    svc = start_service(tmp, time_scale=TIME_SCALE, listen_port=port)
    s = raw_session(connect=[endpoint])
    wait_ready(svc, s)
    s.close()
    if what == "service":  # the plant lived on and was adopted, not started again
        assert _plant_pid(state) == plant and _alive(plant), "the surviving plant was not adopted"
    return svc


def _run(tmp: Path, kills: list[str], seed: int) -> tuple[dict[str, str], list[tuple], dict]:
    tmp.mkdir(parents=True, exist_ok=True)
    svc = start_service(tmp, time_scale=TIME_SCALE)
    endpoint = svc.endpoint
    mes = raw_session(connect=[endpoint])
    wait_ready(svc, mes)
    mes.close()
    watch = _Watch(endpoint)
    _push_all(endpoint)
    rng = random.Random(seed)
    try:
        for n, what in enumerate(kills):
            if n == 0:  # the first crash in the middle of a cream pass: the case a double dose would come from
                assert watch.sponge.wait(120), svc.log()[-3000:]
                time.sleep(rng.uniform(0.0, 0.15))
            else:
                time.sleep(rng.uniform(0.5, 3.0))
            if len(_states(endpoint)) == len(ORDERS) and all(s == "done" for s in _states(endpoint).values()):
                raise AssertionError(f"the shift ended before kill {n + 1} ({what}): the test killed nothing")
            svc = _kill(tmp, svc, what)
        states = _wait_all_done(svc, endpoint, 180)
    finally:
        watch.close()
        assert stop_service(svc) == 0, svc.log()
    floor = json.loads((tmp / "state" / "sim-floor.json").read_text())
    return states, _physical(tmp / "state"), floor


def _per_shoe(rows: list[tuple]) -> tuple[Counter, dict[str, float], Counter]:
    passes = Counter((shoe, detail) for _, kind, shoe, detail, _ in rows if kind == "pass")
    cream: dict[str, float] = {}
    for _, kind, shoe, _, amount in rows:
        if kind == "cream_ml":
            cream[shoe] = round(cream.get(shoe, 0.0) + float(amount), 6)
    puts = Counter((shoe, detail) for _, kind, shoe, detail, _ in rows if kind == "put")
    return passes, cream, puts


@pytest.mark.parametrize("seed,kills", [(1, ["service", "plant"]), (2, ["both", "service"])])
def test_kill_service_plant_or_both_at_random_moments(tmp_path: Path, seed: int, kills: list[str]) -> None:
    states, rows, floor = _run(tmp_path, kills, seed)
    assert states == {o: "done" for o in ORDERS}, states
    shoes = sorted(f"{o}-{s}" for o in ORDERS for s in "RL")
    passes, cream, puts = _per_shoe(rows)
    # the plan is the oracle (tests.test_service.TOE_PLAN): 1.0 ml of cream a shoe, one toe pass with the
    # sponge and one with the hard brush (a module each), one put into a storage and one on the line
    assert cream == {s: 1.0 for s in shoes}, cream
    assert all(n == 1 for n in passes.values()), passes
    assert Counter(shoe for shoe, _ in passes) == Counter({s: 2 for s in shoes}), passes
    assert all(n == 1 for n in puts.values()), puts
    assert Counter(shoe for shoe, place in puts if place == "transfer") == Counter(shoes), puts
    assert Counter(shoe for shoe, place in puts if place.startswith("storage:")) == Counter(shoes), puts
    assert sorted(floor["finished"]) == shoes
    assert all(v is None for v in floor["storages"].values()), floor
    assert floor["gripper"] is None


def test_a_service_killed_as_the_robot_lifts_a_shoe_off_the_line_finishes_it(tmp_path: Path) -> None:
    """The robot has gripped the pair's first shoe at the transfer, the service dies before the take is written:
    the restarted service finds the shoe in the gripper (not at the transfer, where it will never come again),
    skips the take and finishes the order. (At time scale 10 the lift after the grip takes ~20 ms of wall time;
    the test checks that its kill landed there: the take not in the service's store, the shoe in the gripper.)"""
    scale, oid = 10, "LIFT-1"
    svc = start_service(tmp_path, time_scale=scale)
    endpoint, state = svc.endpoint, tmp_path / "state"
    port = int(endpoint.rsplit(":", 1)[1])
    mes = raw_session(connect=[endpoint])
    gripped = threading.Event()

    def on_holding(sample) -> None:  # noqa: ANN001
        if json.loads(sample.payload.to_bytes()).get("value") == f"{oid}-R" and not gripped.is_set():
            svc.proc.send_signal(signal.SIGKILL)
            gripped.set()

    try:
        wait_ready(svc, mes)
        sub = mes.declare_subscriber(f"{PREFIX}/io/robot/holding", on_holding)
        mes.put(f"{PREFIX}/mes/orders/{oid}", json.dumps(order(oid)).encode())
        assert gripped.wait(120), svc.log()[-3000:]
        svc.proc.wait()
        sub.undeclare()
        db = sqlite3.connect(state / "cell.db")
        try:
            taken = db.execute("SELECT COUNT(*) FROM actions_done WHERE shoe_id = ? AND command = 'take'",
                               (f"{oid}-R",)).fetchone()[0]
        finally:
            db.close()
        floor = json.loads((state / "sim-floor.json").read_text())
        assert taken == 0 and floor["gripper"] == f"{oid}-R", (taken, floor["gripper"])  # the case, as meant
        svc = start_service(tmp_path, time_scale=scale, listen_port=port)
        wait_ready(svc, mes)
        deadline = time.monotonic() + 240
        while (st := _states(endpoint).get(oid)) not in ("done", "failed"):
            assert time.monotonic() < deadline and svc.alive(), (st, svc.log()[-3000:])
            time.sleep(0.3)
        assert st == "done", svc.log()[-3000:]
    finally:
        mes.close()
        assert stop_service(svc) == 0, svc.log()
    passes, cream, puts = _per_shoe(_physical(state))
    assert cream == {f"{oid}-R": 1.0, f"{oid}-L": 1.0}, cream  # each pass once, after the crash as before it
    assert all(n == 1 for n in passes.values()) and len(passes) == 4, passes
    assert Counter(shoe for shoe, place in puts if place == "transfer") == Counter([f"{oid}-R", f"{oid}-L"]), puts
