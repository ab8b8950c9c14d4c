"""A roller wears during a simulated shift: probes are scheduled, the TCP follows, the force stays on plan."""

from __future__ import annotations

import json
import re
import shutil
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import PREFIX, REPO, get_json, raw_session, start_service, stop_service, wait_ready
from tests.pressings import pressings
from tests.test_service import order

pytestmark = pytest.mark.slow

BRUSH_PLAN = """plan brush-toe
  upper leather
  brush   hard    speed=500rpm  wax=filling  force=40N  paths=toe
end
"""
PAIRS = 14  # a third measurement and more (here 5, about every 0.5 mm of wear; with 8, CI once saw 2)
WEAR_RATE = 0.07  # mm/kJ: a shift's wear in minutes (a 40 N pass on the toe does 0.25 to 1 kJ)


def _fast_wear_config(tmp: Path) -> Path:
    cfg = tmp / "config"
    shutil.copytree(REPO / "config", cfg)
    fmus = cfg / "fmus.toml"
    text = re.sub(r"wear_rate_mm_per_kj = [0-9.eE+-]+", f"wear_rate_mm_per_kj = {WEAR_RATE}", fmus.read_text())
    fmus.write_text(text)
    return cfg


def test_roller_wear_probe_and_force(tmp_path: Path) -> None:
    cfg = _fast_wear_config(tmp_path)
    svc = start_service(tmp_path, "--config", str(cfg), time_scale=200)
    s = raw_session(connect=[svc.endpoint])
    felt: list[tuple[float, str, float]] = []  # (ts, signal, value) of the hard brush's force and depth
    events: list[dict] = []
    lock = threading.Lock()

    def on_felt(sample) -> None:
        m = json.loads(sample.payload.to_bytes())
        if isinstance(m["value"], (int, float)):
            with lock:
                felt.append((float(m["ts"]), str(sample.key_expr).rsplit("/", 1)[-1], float(m["value"])))

    subs = [s.declare_subscriber(f"{PREFIX}/io/plc/hard-brush.force_n", on_felt),
            s.declare_subscriber(f"{PREFIX}/io/plc/hard-brush.pressing_depth_mm", on_felt),
            s.declare_subscriber(f"{PREFIX}/events", lambda x: events.append(json.loads(x.payload.to_bytes())))]
    try:
        wait_ready(svc, s)
        for i in range(PAIRS):
            s.put(f"{PREFIX}/mes/orders/W-{i}", json.dumps(order(f"W-{i}", plan_text=BRUSH_PLAN)).encode())
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline:
            states = {r["order_id"]: r["state"] for r in get_json(s, f"{PREFIX}/orders/**")}
            if len(states) == PAIRS and all(v in ("done", "failed") for v in states.values()):
                break
            time.sleep(0.5)
        assert all(v == "done" for v in states.values()), (states, svc.log()[-2000:])
        history = get_json(s, f"{PREFIX}/calibration/history?brush=hard-brush")[0]
    finally:
        for sub in subs:
            sub.undeclare()
        s.close()
        assert stop_service(svc) == 0, svc.log()

    radii = [h["radius_mm"] for h in history]
    assert len(radii) >= 3, history  # the first measurement, then every time the wear reached the tolerance
    assert all(b < a for a, b in zip(radii[1:], radii[2:], strict=False)), radii  # it wears
    assert radii[0] - radii[-1] > 0.5  # it wore by more than the tolerance (0.48 mm): the TCP had to follow
    positions = [h["contact_position"] for h in history]
    assert positions[0] != positions[-1]
    assert any(e.get("code") == "brush-measured" for e in events)
    # the pressing force stayed within 2 N of the plan's 40 N while the felt wore: on the path (a pressing's
    # samples but its first and last depth: the approach and retract ramp through every force) and at each
    # pressing's deepest (`tests.pressings`)
    runs, inside, deepest = pressings(felt)
    # passes pressed (the PLC scans every 20 ms of wall time, 4 s of the plant's at this time scale: a 3 s pass
    # may fall between two scans, so not every one of the pairs' passes is seen)
    assert len(deepest) >= PAIRS, (len(runs), len(deepest))
    off = [(round(f, 2), round(d, 2)) for f, d in inside + deepest if abs(f - 40.0) > 2.0]
    assert not off, (off[:10], len(off), len(inside), len(deepest))
