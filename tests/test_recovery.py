"""Crash recovery: kill -9 the service, the simulated plant, or both, at random moments of a shift.

The oracle is the simulated devices' own journal (`sim-journal.db`, table `physical`): what
the PLC and the robot physically did to each shoe, counted by them, not by the controller.
After every crash and restart each shoe must have had each cream dose once (the same ml as
in a clean run), each path pass once (one completed pass a module, never a path pressed
again from its start), one put on the line, and every order must be `done`.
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


def test_kill_service_plant_or_both_at_random_moments(tmp_path: Path) -> None:
    clean_states, clean_rows, clean_floor = _run(tmp_path / "clean", [], 0)
    assert all(s == "done" for s in clean_states.values()), clean_states
    shoes = sorted(f"{o}-{s}" for o in ORDERS for s in "RL")
    assert sorted(clean_floor["finished"]) == shoes
    clean_passes, clean_cream, clean_puts = _per_shoe(clean_rows)
    # the clean run is an oracle only where the plan says so: one dose of 1.0 ml and one toe pass a tool
    assert clean_cream == {s: 1.0 for s in shoes}, clean_cream
    assert all(n == 1 for n in clean_passes.values()) and len(clean_passes) == 2 * len(shoes), clean_passes
    for seed, kills in ((1, ["service"]), (2, ["plant"]), (3, ["both", "service"])):
        states, rows, floor = _run(tmp_path / f"seed{seed}", kills, seed)
        assert states == clean_states, (seed, states)
        passes, cream, puts = _per_shoe(rows)
        # from the devices' own journal: every dose once, every pass once, one put on the line a shoe
        assert cream == clean_cream, (seed, cream)
        assert passes == clean_passes, (seed, passes)
        assert Counter(s for (s, place) in puts.elements() if place == "transfer") == Counter(shoes), (seed, puts)
        assert all(n == 1 for n in puts.values()), (seed, puts)
        assert sorted(floor["finished"]) == shoes, seed
        assert all(v is None for v in floor["storages"].values()), floor
        assert floor["gripper"] is None
