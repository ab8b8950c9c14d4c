"""Load on the running service (issue 10), against raw Zenoh on the same machine as the baseline.

Prints, in one run:
- orders a second accepted: N orders pushed at once by an MES to `finishing-cell up --sim`, until
  every one has a status (accepted or rejected with a reason), how many were lost; and raw Zenoh's
  rate for the same N payloads to a subscriber that decodes them and answers a status;
- signals a second mirrored: a burst paced at R signals a second from a PLC (an advanced publisher,
  reliable, blocking on congestion, with miss detection) until the twin state shows the last one,
  and how many the MCAP recording holds (sequence numbers checked); raw Zenoh's rate and misses
  for the same burst through a bare Zenoh peer standing in for the cell.

Every count is made by bench/watcher.py: another process, its own Zenoh session (a client of the
cell's endpoint only), so each sample it counts crossed the cell's process: the twin states the
mirror re-published, the PLC's samples the cell's Zenoh runtime routed (an advanced subscriber
with miss detection), the order statuses the order book published.

Run: python bench/load.py [--orders 1000] [--rate 10000] [--seconds 2] [--json]
The test suite calls these functions with smaller numbers (tests/test_load.py).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import zenoh
import zenoh.ext as zext
from mcap.reader import make_reader

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.aims import Figure, add_flags, finish  # noqa: E402
from bench.watcher import WatcherArgs, finish_watcher, start_watcher  # noqa: E402
from plant_bridge.keys import Keys  # noqa: E402
from tests.conftest import (  # noqa: E402
    PREFIX,
    ServiceProcess,
    free_port,
    get_json,
    raw_session,
    start_service,
    stop_service,
    wait_ready,
)
from tests.test_service import order  # noqa: E402

__all__ = ["OrdersResult", "BurstResult", "push_orders", "signal_burst", "recorded_sequence", "raw_orders",
           "raw_burst", "run", "aims"]

SIGNAL = "load.seq"


@dataclass(frozen=True)
class OrdersResult:
    sent: int
    accepted: int
    rejected: int
    lost: int  # no status at all, live or in the book
    live_statuses_missed: int  # orders the watcher saw no live status of, found in the book by a get
    without_reason: int  # rejected with no reason, as the watcher saw them
    seconds: float
    per_s: float


@dataclass(frozen=True)
class BurstResult:
    """A burst as the watcher (another process, a client of the cell) saw it."""

    sent: int
    seconds: float  # first put until the watcher saw the twin state show the last one
    per_s: float
    misses: int  # samples the watcher's advanced subscriber found missing
    received: int  # PLC samples routed by the cell to the watcher
    received_in_order: bool
    twin_states: int  # twin states the watcher received during the burst
    twin_values: int  # distinct values of the signal they showed (coalesced: at most `sent`)
    twin_in_order: bool  # the values shown never went back
    send_s: float  # how long the paced sending took


def _pace(pub: zext.AdvancedPublisher | zenoh.Publisher, n: int, rate: float, payload: Callable[[int], bytes]) -> float:
    """Put `payload(i)` for i in 0..n-1 at `rate` a second (in batches each millisecond); the seconds taken."""
    t0 = time.perf_counter()
    batch = max(1, int(rate / 1000))
    for start in range(0, n, batch):
        for i in range(start, min(n, start + batch)):
            pub.put(payload(i))
        delay = t0 + min(n, start + batch) / rate - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    return time.perf_counter() - t0


def _signal(i: int) -> bytes:
    return b'{"value":%d,"ts":%.6f}' % (i, time.time())


def _advanced_publisher(session: zenoh.Session, key: str) -> zext.AdvancedPublisher:
    return zext.declare_advanced_publisher(
        session, key, encoding=zenoh.Encoding.APPLICATION_JSON, congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE, sample_miss_detection=zext.MissDetectionConfig(heartbeat=0.5),
        publisher_detection=True)


# ---------------------------------------------------------------------- the service
def push_orders(session: zenoh.Session, keys: Keys, n: int, endpoint: str, tag: str = "LOAD",
                timeout: float = 120.0) -> OrdersResult:
    """Push n orders at once (a short cream-and-brush plan_text); the watcher, a client of `endpoint`
    in another process, waits until each has a status.

    Every 10th has a shoe size the cell refuses (rejected with a reason)."""
    watcher = start_watcher(WatcherArgs(endpoint, keys.prefix, tag=tag, until_orders=n, timeout_s=timeout))
    ids = [f"{tag}-{i:05d}" for i in range(n)]
    shoe = {"model": "oxford", "size_eu": 42, "upper": "leather"}
    payloads = [json.dumps(order(oid, pair=False, shoe=dict(shoe, size_eu=60) if i % 10 == 9 else shoe)).encode()
                for i, oid in enumerate(ids)]
    t0 = time.time()
    for oid, payload in zip(ids, payloads, strict=True):
        session.put(keys.mes_order(oid), payload, congestion_control=zenoh.CongestionControl.BLOCK)
    seen = finish_watcher(watcher, timeout + 30.0)
    seconds = time.time() - t0 - (0.8 if seen["met"] else 0.0)  # less the watcher's grace after the last
    live: dict[str, str] = seen["statuses"]
    book = {r["order_id"]: r["state"] for r in get_json(session, keys.orders_any, timeout=10.0)
            if r["order_id"].startswith(tag)}
    states = {oid: live.get(oid) or book.get(oid) for oid in ids}
    accepted = sum(1 for s in states.values() if s in ("accepted", "planned", "in_progress", "done"))
    rejected = sum(1 for s in states.values() if s == "rejected")
    lost = sum(1 for s in states.values() if s is None)
    return OrdersResult(sent=n, accepted=accepted, rejected=rejected, lost=lost,
                        live_statuses_missed=sum(1 for oid in ids if oid not in live),
                        without_reason=int(seen["statuses_without_reason"]), seconds=seconds,
                        per_s=len(live) / seconds if seconds > 0 else 0.0)


def signal_burst(session: zenoh.Session, keys: Keys, n: int, rate: float, endpoint: str,
                 timeout: float = 60.0) -> BurstResult:
    """A PLC's paced burst of `P/io/plc/load.seq` from `session`; the watcher, a client of `endpoint` in
    another process, counts until the twin state shows the last value."""
    key = keys.io("plc", SIGNAL)
    watcher = start_watcher(WatcherArgs(endpoint, keys.prefix, SIGNAL, until_seq=n - 1, timeout_s=timeout))
    pub = _advanced_publisher(session, key)
    time.sleep(0.5)
    t0 = time.time()
    send_s = _pace(pub, n, rate, _signal)
    try:
        seen = finish_watcher(watcher, timeout + 30.0)
    finally:
        pub.undeclare()
    return _burst_result(n, t0, send_s, seen)


def _burst_result(n: int, t0_wall: float, send_s: float, seen: dict) -> BurstResult:
    t_last = seen["seq_last_wall_s"]
    seconds = (t_last - t0_wall) if seen["met"] and t_last is not None else float("inf")
    return BurstResult(sent=n, seconds=seconds, per_s=n / seconds, misses=int(seen["io_misses"]),
                       received=int(seen["io_received"]), received_in_order=bool(seen["io_in_order"]),
                       twin_states=int(seen["twin_states"]), twin_values=int(seen["seq_seen"]),
                       twin_in_order=bool(seen["seq_in_order"]), send_s=send_s)


def recorded_sequence(mcap_path: Path, key: str) -> list[int]:
    """The values recorded on `key`, in recording order."""
    out = []
    with mcap_path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic == key:
                out.append(int(json.loads(message.data)["value"]))
    return out


# ---------------------------------------------------------------------- raw Zenoh baseline
def raw_orders(n: int) -> float:
    """Orders a second through raw Zenoh: put, a subscriber decodes and answers a status, the MES sees it."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    cell, mes = raw_session(listen=[ep]), raw_session(connect=[ep])
    keys = Keys(PREFIX)
    done = threading.Event()
    count = [0]

    def on_order(sample: zenoh.Sample) -> None:
        o = json.loads(sample.payload.to_bytes())
        cell.put(keys.order_status(o["order_id"]), json.dumps({"order_id": o["order_id"], "state": "accepted"}))

    def on_status(sample: zenoh.Sample) -> None:
        count[0] += 1
        if count[0] == n:
            done.set()

    subs = [cell.declare_subscriber(keys.mes_orders, on_order), mes.declare_subscriber(keys.order_status_all,
                                                                                        on_status)]
    time.sleep(0.5)
    payloads = [(keys.mes_order(f"RAW-{i}"), json.dumps(order(f"RAW-{i}")).encode()) for i in range(n)]
    t0 = time.perf_counter()
    for k, p in payloads:
        mes.put(k, p, congestion_control=zenoh.CongestionControl.BLOCK)
    done.wait(60)
    seconds = time.perf_counter() - t0
    for s in subs:
        s.undeclare()
    mes.close()
    cell.close()
    return count[0] / seconds


def raw_burst(n: int, rate: float) -> BurstResult:
    """The same burst through a bare Zenoh peer standing in for the cell: it routes the PLC's samples to
    the watcher and re-puts each as a twin state showing it (no coalescing, no other work)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys(PREFIX)
    key = keys.io("plc", SIGNAL)
    cell, plc = raw_session(listen=[ep]), raw_session(connect=[ep])
    state = cell.declare_publisher(keys.twin_state, encoding=zenoh.Encoding.APPLICATION_JSON)

    def mirror(sample: zenoh.Sample) -> None:
        v = json.loads(sample.payload.to_bytes())["value"]
        state.put(json.dumps({"io": {"plc": {SIGNAL: v}}}))

    sub = cell.declare_subscriber(key, mirror)
    try:
        watcher = start_watcher(WatcherArgs(ep, PREFIX, SIGNAL, until_seq=n - 1, timeout_s=60.0))
        pub = _advanced_publisher(plc, key)
        time.sleep(0.5)
        t0 = time.time()
        send_s = _pace(pub, n, rate, _signal)
        seen = finish_watcher(watcher, 90.0)
        pub.undeclare()
    finally:
        sub.undeclare()
        state.undeclare()
        plc.close()
        cell.close()
    return _burst_result(n, t0, send_s, seen)


# ---------------------------------------------------------------------- one run
def run(n_orders: int, rate: float, seconds: float, tmp: Path, time_scale: float = 1.0, settle_s: float = 4.0) -> dict:
    """The whole bench. `settle_s`: wall seconds after the service answers before the burst (its start-up
    work, recorder and simulated plant, competes for the interpreter for the first few seconds)."""
    n_signals = int(rate * seconds)
    record = tmp / "load.mcap"
    svc: ServiceProcess = start_service(tmp, "--record", str(record), time_scale=time_scale)
    mes = raw_session(connect=[svc.endpoint])
    keys = Keys(PREFIX)
    try:
        wait_ready(svc, mes)
        time.sleep(settle_s)
        burst = signal_burst(mes, keys, n_signals, rate, svc.endpoint)
        orders = push_orders(mes, keys, n_orders, svc.endpoint)
        alive = svc.alive()
    finally:
        mes.close()
        code = stop_service(svc, timeout=60)
    try:
        seq, recording_error = recorded_sequence(record, keys.io("plc", SIGNAL)), None
    except Exception as e:  # noqa: BLE001 - an unfinished recording: say so with the service's log
        seq, recording_error = [], f"{type(e).__name__}: {e}"
    return {
        "service": {"orders": asdict(orders), "signals": asdict(burst), "alive": alive, "exit_code": code,
                    "recorded": len(seq), "recorded_in_order": seq == list(range(n_signals)),
                    "recording_error": recording_error,
                    "log_tail": svc.log()[-3000:] if code != 0 or recording_error else None},
        "raw_zenoh": {"orders_per_s": raw_orders(n_orders), "signals": asdict(raw_burst(n_signals, rate))},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--orders", type=int, default=1000)
    ap.add_argument("--rate", type=float, default=10000.0, help="signals a second in the burst")
    ap.add_argument("--seconds", type=float, default=2.0, help="length of the burst")
    ap.add_argument("--time-scale", type=float, default=1.0, help="the service's simulation clock speed-up")
    ap.add_argument("--settle", type=float, default=4.0, help="seconds between the service's start and the burst")
    ap.add_argument("--quick", action="store_true", help="300 orders, a half-second burst")
    ap.add_argument("--json", action="store_true")
    add_flags(ap)
    args = ap.parse_args()
    if args.quick:
        args.orders, args.seconds = 300, 0.5
    with tempfile.TemporaryDirectory() as tmp:
        r = run(args.orders, args.rate, args.seconds, Path(tmp), args.time_scale, args.settle)
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        s = r["service"]
        o, b = s["orders"], s["signals"]
        print(f"orders:  {o['sent']} pushed at once: {o['accepted']} accepted, {o['rejected']} rejected with a "
              f"reason, {o['lost']} lost ({o['live_statuses_missed']} live statuses missed by the watcher)")
        print(f"signals: {b['sent']} at {args.rate:.0f}/s (sent in {b['send_s']:.2f} s): the watcher saw "
              f"{b['twin_states']} twin states ({b['twin_values']} distinct values), {b['received']} PLC samples "
              f"routed by the cell, {b['misses']} missed; {s['recorded']} recorded "
              f"({'complete, in order' if s['recorded_in_order'] else 'INCOMPLETE'})")
        print(f"service: {'alive' if s['alive'] else 'DIED'}, exit code {s['exit_code']}")
    finish(aims(r), args)


def aims(r: dict) -> list[Figure]:
    """Issue 10's aim is "nothing lost where Zenoh's reliability promises it": every count below is the
    watcher's (another process) or the service's own recording; the rates stand beside raw Zenoh's."""
    s, raw = r["service"], r["raw_zenoh"]
    o, b, rb = s["orders"], s["signals"], raw["signals"]
    n = float(b["sent"])
    return [
        Figure("load", "orders with no status", o["lost"], "orders", "==", 0),
        Figure("load", "orders with no live status", o["live_statuses_missed"], "orders", "==", 0),
        Figure("load", "rejected with no reason", o["without_reason"], "orders", "==", 0),
        Figure("load", "orders a second answered", o["per_s"], "1/s", "info", baseline=raw["orders_per_s"],
               baseline_name="raw Zenoh"),
        Figure("load", "signals missed (watcher)", b["misses"], "samples", "==", 0, rb["misses"], "raw Zenoh"),
        Figure("load", "signals routed to the watcher", b["received"], "samples", "==", n, rb["received"],
               "raw Zenoh"),
        Figure("load", "signals recorded, in order", s["recorded"] if s["recorded_in_order"] else -1, "samples",
               "==", n),
        Figure("load", "twin state never went back", float(b["twin_in_order"]), "bool", "==", 1),
        Figure("load", "signals a second mirrored", b["per_s"], "1/s", "info", baseline=rb["per_s"],
               baseline_name="raw Zenoh peer"),
        Figure("load", "service alive, clean exit", float(s["alive"] and s["exit_code"] == 0), "bool", "==", 1),
    ]


if __name__ == "__main__":
    main()
