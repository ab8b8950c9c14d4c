"""Mirror latency and throughput against raw Zenoh on the same machine (issue 2).

Prints, in one run:
- latency from a put on `P/io/plc/...` to the `P/twin/state` that shows it (p50, p99),
  beside the raw Zenoh round trip (put -> echo -> back) as the baseline, and their ratio;
- signals a second mirrored from a paced burst, and how many were lost;
- messages a second the MCAP recorder writes, and how many it dropped.

With `--under-load`, against the whole service instead (`finishing-cell up --sim`, its own
process): an outside client's put `P/io/plc/...` -> the `P/twin/state` showing it, p50 and p99,
with the cell idle and then while 20 orders plan (distinct sizes 35 to 44.5, sides and plans, so
none is served from a cache; submitted over raw Zenoh as an MES does), counted only while
`get P/orders/**` shows orders still `accepted` before and after each batch; beside the raw
Zenoh round trip. Aim (issue 2, issue 13): p99 under 2 ms, idle and under load.

Run: python bench/mirror.py [--n 500] [--rate 10000] [--burst 20000] [--record 50000] [--check]
     python bench/mirror.py --under-load [--orders 20] [--check]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import zenoh

from plant_bridge.clock import SimClock
from plant_bridge.keys import Keys
from plant_bridge.mirror import Mirror
from plant_bridge.recorder import Recorder
from plant_bridge.session import Bus, open_session, zenoh_config

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.aims import NAN, Figure, add_flags, finish  # noqa: E402
from tests.conftest import (  # noqa: E402
    PREFIX,
    free_port,
    get_json,
    raw_session,
    start_service,
    stop_service,
    wait_ready,
)
from twin.cell import load_cell
from twin.robot import load_robot
from twin.state import TwinState
from twin.world import TwinWorld


class _Io(msgspec.Struct):
    plc: dict = {}


class _State(msgspec.Struct):
    io: _Io


def pct(a: list[float], p: float) -> float:
    return float(np.percentile(np.asarray(a) * 1e3, p))


def raw_round_trip(n: int) -> list[float]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = raw_session(listen=[ep])
    b = raw_session(connect=[ep])
    echo = b.declare_publisher("bench/echo/back")
    sub_b = b.declare_subscriber("bench/echo/out", lambda s: echo.put(s.payload.to_bytes()))
    got = threading.Event()
    sub_a = a.declare_subscriber("bench/echo/back", lambda s: got.set())
    pub = a.declare_publisher("bench/echo/out")
    time.sleep(0.5)
    lat = []
    for i in range(n + 20):
        got.clear()
        t0 = time.perf_counter()
        pub.put(json.dumps({"value": i, "ts": time.time()}).encode())
        if not got.wait(2.0):
            continue
        if i >= 20:
            lat.append(time.perf_counter() - t0)
    for e in (sub_a, sub_b, pub, echo):
        e.undeclare()
    a.close()
    b.close()
    return lat


AIM_P99_MS = 2.0
_PLANS = (("classic-gloss", "leather"), ("quick-shine", "leather"), ("full-gloss", "leather"),
          ("fabric-care", "fabric"), ("suede-refresh", "suede"))


class _Latency:
    """put `P/io/plc/<signal>` -> the `P/twin/state` that shows it, one put at a time, from a client."""

    def __init__(self, session: zenoh.Session, keys: Keys, signal: str = "bench.lat") -> None:
        self.signal = signal
        self.decoder = msgspec.json.Decoder(_State)
        self.seen = -1
        self.cond = threading.Condition()
        self.sub = session.declare_subscriber(keys.twin_state, self._on_state)
        self.pub = session.declare_publisher(keys.io("plc", signal), encoding=zenoh.Encoding.APPLICATION_JSON)
        self.k = 0

    def _on_state(self, sample: zenoh.Sample) -> None:
        v = self.decoder.decode(sample.payload.to_bytes()).io.plc.get(self.signal, -1)
        with self.cond:
            if isinstance(v, int) and v > self.seen:
                self.seen = v
                self.cond.notify_all()

    def measure(self, n: int, timeout_s: float = 2.0) -> list[float]:
        out = []
        for _ in range(n):
            self.k += 1
            k = self.k
            t0 = time.perf_counter()
            self.pub.put(json.dumps({"value": k, "ts": time.time()}).encode())
            with self.cond:
                ok = self.cond.wait_for(lambda k=k: self.seen >= k, timeout=timeout_s)
            out.append(time.perf_counter() - t0 if ok else float("inf"))
            time.sleep(0.002)
        return out

    def close(self) -> None:
        self.sub.undeclare()
        self.pub.undeclare()


def _orders(n: int) -> list[dict]:
    out = []
    for i in range(n):
        plan, upper = _PLANS[i % len(_PLANS)]
        size = 35.0 + 0.5 * i  # distinct: nothing to take from a cache
        pair = i % 3 != 2  # pairs, and single right shoes
        out.append({"order_id": f"LOAD-MIRROR-{i:02d}", "shoe": {"model": "oxford", "size_eu": size, "upper": upper,
                    "colour": "black"}, "pair": pair, "plan": plan, "plan_text": None, "mesh": None, "priority": 0})
    return out


def _accepted(session: zenoh.Session) -> int:
    """Orders of this bench still `accepted` (being planned), per `get P/orders/**`."""
    return sum(1 for r in get_json(session, f"{PREFIX}/orders/**", timeout=5.0)
               if str(r.get("order_id", "")).startswith("LOAD-MIRROR-") and r.get("state") == "accepted")


def under_load(n_orders: int, idle_n: int, batch: int, max_s: float, time_scale: float) -> dict:
    """The service's own mirror from outside: idle, then while n orders plan; the raw round trip."""
    keys = Keys(PREFIX)
    with tempfile.TemporaryDirectory() as tmp:
        svc = start_service(Path(tmp), time_scale=time_scale)
        mes = raw_session(connect=[svc.endpoint])
        try:
            wait_ready(svc, mes)
            time.sleep(4.0)  # the service's start-up work
            probe = _Latency(mes, keys)
            time.sleep(0.3)
            probe.measure(20)  # warm-up
            idle = probe.measure(idle_n)
            for o in _orders(n_orders):
                mes.put(keys.mes_order(o["order_id"]), json.dumps(o).encode(), encoding=zenoh.Encoding.APPLICATION_JSON)
            loaded: list[float] = []
            batches = dropped = 0
            t_end = time.monotonic() + max_s
            planning_seen = False
            while time.monotonic() < t_end:
                before = _accepted(mes)
                if before == 0 and planning_seen:
                    break
                if before == 0:
                    time.sleep(0.1)  # not yet accepted
                    continue
                planning_seen = True
                lat = probe.measure(batch)
                if _accepted(mes) > 0:  # planning went on for the whole batch
                    loaded += lat
                    batches += 1
                else:
                    dropped += 1
            probe.close()
            alive = svc.alive()
        finally:
            mes.close()
            code = stop_service(svc, timeout=60)
    raw = raw_round_trip(idle_n)
    return {"idle": idle, "loaded": loaded, "raw": raw, "batches": batches, "dropped_batches": dropped,
            "alive": alive, "exit_code": code}


def _p(a: list[float], q: float) -> float:
    return pct(a, q) if a else float("inf")


def main_under_load(args: argparse.Namespace) -> None:
    r = under_load(args.orders, args.n, 20, args.max_s, args.time_scale)
    idle, loaded, raw = r["idle"], r["loaded"], r["raw"]
    print(f"\nput P/io -> P/twin/state, the service idle (ms):        p50 {_p(idle, 50):.3f}  p99 {_p(idle, 99):.3f}  "
          f"(n={len(idle)})")
    print(f"put P/io -> P/twin/state, {args.orders} orders planning (ms): p50 {_p(loaded, 50):.3f}  "
          f"p99 {_p(loaded, 99):.3f}  (n={len(loaded)}, {r['batches']} batches while orders were accepted)")
    print(f"raw zenoh round trip (ms):                             p50 {_p(raw, 50):.3f}  p99 {_p(raw, 99):.3f}")
    print(f"service: {'alive' if r['alive'] else 'DIED'}, exit code {r['exit_code']}")
    finish([
        Figure("mirror", "put -> twin/state p50, idle service", _p(idle, 50), "ms", "info", NAN, _p(raw, 50),
               "raw round trip p50"),
        Figure("mirror", "put -> twin/state p99, idle service", _p(idle, 99), "ms", "<", AIM_P99_MS, _p(raw, 99),
               "raw round trip p99"),
        Figure("mirror", f"put -> twin/state p50, {args.orders} orders planning", _p(loaded, 50), "ms", "info", NAN,
               _p(idle, 50), "idle p50"),
        Figure("mirror", f"put -> twin/state p99, {args.orders} orders planning", _p(loaded, 99), "ms", "<",
               AIM_P99_MS, _p(idle, 99), "idle p99"),
        Figure("mirror", "samples taken while planning", float(len(loaded)), "puts", ">=", 100),
    ], args)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--rate", type=float, default=10000.0)
    ap.add_argument("--burst", type=int, default=20000)
    ap.add_argument("--record", type=int, default=50000)
    ap.add_argument("--quick", action="store_true", help="200 latency samples, a 5,000 burst, 10,000 recorded")
    ap.add_argument("--under-load", action="store_true", help="the whole service, idle and while orders plan")
    ap.add_argument("--orders", type=int, default=20, help="with --under-load: orders planning")
    ap.add_argument("--max-s", type=float, default=600.0, help="with --under-load: the longest to measure")
    ap.add_argument("--time-scale", type=float, default=100.0, help="with --under-load: the service's clock")
    add_flags(ap)
    args = ap.parse_args()
    if args.quick:
        args.n, args.burst, args.record = 200, 5000, 10000
    if args.under_load:
        main_under_load(args)
        return

    cell = load_cell()
    ep = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(zenoh_config(cell.zenoh, listen=[ep], connect=[]))
    keys = Keys.for_cell(cell.prefix, cell.cell_id)
    bus = Bus(session, keys, SimClock(), "bench")
    world = TwinWorld(cell, load_robot(cell).urdf())
    mirror = Mirror(bus, TwinState(), world)
    mirror.start()
    plc = raw_session(connect=[ep])
    decoder = msgspec.json.Decoder(_State)
    seen = {"v": -1}
    cond = threading.Condition()

    def on_state(sample: zenoh.Sample) -> None:
        v = decoder.decode(sample.payload.to_bytes()).io.plc.get("bench.seq", -1)
        with cond:
            if v > seen["v"]:
                seen["v"] = v
                cond.notify_all()

    sub = plc.declare_subscriber(keys.twin_state, on_state)
    pub = plc.declare_publisher(keys.io("plc", "bench.seq"))
    time.sleep(0.5)

    # latency, one signal at a time
    lat = []
    for i in range(args.n + 20):
        t0 = time.perf_counter()
        pub.put(json.dumps({"value": i, "ts": time.time()}).encode())
        with cond:
            cond.wait_for(lambda i=i: seen["v"] >= i, timeout=2.0)
        if i >= 20:
            lat.append(time.perf_counter() - t0)
    raw = raw_round_trip(args.n)

    # throughput: a paced burst of distinct signals
    applied0 = mirror.signals_applied
    t0 = time.perf_counter()
    for i in range(args.burst):
        pub.put(json.dumps({"value": 1000000 + i, "ts": time.time()}).encode())
        target = t0 + (i + 1) / args.rate
        while time.perf_counter() < target:
            pass
    deadline = time.perf_counter() + 10
    while mirror.signals_applied - applied0 < args.burst and time.perf_counter() < deadline:
        time.sleep(0.01)
    elapsed = time.perf_counter() - t0
    mirrored = mirror.signals_applied - applied0

    # recorder: as fast as Zenoh delivers
    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(session, keys, Path(tmp) / "bench.mcap", key_expr=keys.io("plc", "rec.x"))
        rec.start()
        rpub = plc.declare_publisher(keys.io("plc", "rec.x"))
        time.sleep(0.3)
        t1 = time.perf_counter()
        payload = json.dumps({"value": 1.0, "ts": time.time()}).encode()
        for _ in range(args.record):
            rpub.put(payload)
        deadline = time.perf_counter() + 20
        while rec.written < args.record and time.perf_counter() < deadline:
            time.sleep(0.005)
        rec_elapsed = time.perf_counter() - t1
        rec_written = rec.written
        rec.close()
        rpub.undeclare()

    print("\nmirror latency put P/io -> P/twin/state (ms): "
          f"p50 {pct(lat, 50):.3f}  p99 {pct(lat, 99):.3f}  (n={len(lat)})")
    print(f"raw zenoh round trip (ms):                   p50 {pct(raw, 50):.3f}  p99 {pct(raw, 99):.3f}")
    print(f"ratio mirror/raw: p50 {pct(lat, 50) / pct(raw, 50):.2f}  p99 {pct(lat, 99) / pct(raw, 99):.2f}")
    print(f"burst: {mirrored}/{args.burst} mirrored at {mirrored / elapsed:.0f} signals/s "
          f"(asked {args.rate:.0f}/s), lost {args.burst - mirrored}")
    print(f"recorder: {rec_written}/{args.record} written at {rec_written / rec_elapsed:.0f} msg/s, "
          f"lost {args.record - rec_written}")
    sub.undeclare()
    pub.undeclare()
    plc.close()
    mirror.stop()
    bus.close()
    session.close()
    world.close()
    finish([
        Figure("mirror", "put -> twin/state p50 (in-process mirror)", pct(lat, 50), "ms", "info", NAN, pct(raw, 50),
               "raw round trip p50"),
        Figure("mirror", "put -> twin/state p99 (in-process mirror)", pct(lat, 99), "ms", "<", AIM_P99_MS,
               pct(raw, 99), "raw round trip p99"),
        Figure("mirror", "burst signals lost", float(args.burst - mirrored), "signals", "==", 0),
        Figure("mirror", "burst signals a second mirrored", mirrored / elapsed, "1/s", "info", NAN, args.rate,
               "asked"),
        Figure("mirror", "recorder messages lost", float(args.record - rec_written), "messages", "==", 0),
    ], args)


if __name__ == "__main__":
    main()
