"""Load, bounded: 1,000 orders at once and a 10,000 signals/s burst into a running, recording service.

Runs bench/load.py's `run` with the issue's numbers and a one-second burst; asserts what must hold
whatever the machine's speed (no absolute times). Every count is made by bench/watcher.py, another
process with its own Zenoh session, a client of the service's endpoint only, so every counted sample
crossed the service: every order has a live status it published (accepted, or rejected with a
reason), none lost; every PLC sample the service's Zenoh runtime routed to the watcher, in order,
none missed by its advanced subscriber; the twin state it re-published showed the last value and
never went back; the service's own recording holds every signal in order; the service alive and
stopping cleanly.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from bench.load import run

pytestmark = pytest.mark.slow


def test_thousand_orders_and_a_burst_nothing_lost(tmp_path: Path) -> None:
    r = run(n_orders=1000, rate=10000.0, seconds=1.0, tmp=tmp_path, time_scale=1.0, settle_s=0.0)
    svc, raw = r["service"], r["raw_zenoh"]
    o, b = svc["orders"], svc["signals"]
    print(f"service: {o['per_s']:.0f} orders/s answered, {b['per_s']:.0f} signals/s mirrored; "
          f"raw zenoh: {raw['orders_per_s']:.0f} orders/s, {raw['signals']['per_s']:.0f} signals/s")

    assert o["sent"] == 1000 and o["lost"] == 0
    assert o["accepted"] == 900 and o["rejected"] == 100  # every 10th has a size the cell refuses
    assert o["live_statuses_missed"] == 0  # the watcher saw every first status live, none only by asking
    assert o["without_reason"] == 0

    assert b["sent"] == 10000 and math.isfinite(b["seconds"])  # the watcher saw the twin state show the last
    assert b["twin_in_order"] and 1 <= b["twin_values"] <= b["sent"] and b["twin_states"] >= b["twin_values"]
    assert b["misses"] == 0 and b["received"] == b["sent"] and b["received_in_order"]  # routed by the service
    assert svc["alive"] and svc["exit_code"] == 0, svc["log_tail"]
    assert svc["recording_error"] is None, (svc["recording_error"], svc["log_tail"])
    assert svc["recorded"] == 10000 and svc["recorded_in_order"]  # the recording kept up: every one, in order
    rb = raw["signals"]  # the same watcher through a bare Zenoh peer: the rig itself loses nothing
    assert rb["misses"] == 0 and rb["received"] == 10000 and rb["twin_values"] == 10000
