"""An outside observer of a running cell: its own process, its own Zenoh session (client mode,
connected to the cell's endpoint only), so every sample it counts crossed the cell's process.

It counts, until its condition holds or its time is up, then prints one JSON line on stdout:
- `P/twin/state` (what the service's mirror re-publishes): how many states, the values of the io
  signal `plc/<signal>` they showed, whether those never went back, when the last one was seen;
- `P/io/plc/<signal>` with an advanced subscriber (miss detection, the publisher's heartbeat):
  samples the cell's Zenoh runtime routed from the PLC to this client, and the misses Zenoh found;
- `P/orders/*/status` (what the service's order book publishes): the first status of every order
  whose id starts with `--tag`.

Run: python -m bench.watcher --connect tcp/127.0.0.1:7447 [--until-seq N | --until-orders N] [--timeout S]
It prints `{"ready": true}` once its subscribers are declared, then the counts.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["WatcherArgs", "Watcher", "start_watcher", "finish_watcher"]

_GRACE_S = 0.8  # after the condition: more than a heartbeat period of the PLC's publisher (0.5 s)


@dataclass(frozen=True)
class WatcherArgs:
    connect: str
    prefix: str = "ipp/finishing/cell-1"
    signal: str = "load.seq"
    tag: str = "LOAD"
    until_seq: int | None = None  # stop once the twin state shows this value of the signal
    until_orders: int | None = None  # stop once this many orders of the tag have a status
    timeout_s: float = 120.0


@dataclass
class _Counts:
    twin_states: int = 0
    seq_seen: int = 0  # distinct values of the signal the twin state showed
    seq_in_order: bool = True  # the values the twin state showed never went back
    seq_last: int = -1
    seq_last_wall_s: float | None = None  # time.time() when the twin state first showed seq_last
    io_received: int = 0
    io_in_order: bool = True  # the io samples arrived as 0, 1, 2, ...
    io_misses: int = 0
    statuses: dict[str, str] = field(default_factory=dict)  # order id -> first state seen
    statuses_without_reason: int = 0  # rejected with no reason
    met: bool = False


class Watcher:
    def __init__(self, args: WatcherArgs) -> None:
        import zenoh
        import zenoh.ext as zext

        self.args = args
        self.c = _Counts()
        self.lock = threading.Lock()
        self.done = threading.Event()
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
        self.session = zenoh.open(conf)
        p = args.prefix
        self.subs: list[Any] = [
            self.session.declare_subscriber(f"{p}/twin/state", self._on_state),
            self.session.declare_subscriber(f"{p}/orders/*/status", self._on_status),
        ]
        self.io = zext.declare_advanced_subscriber(self.session, f"{p}/io/plc/{args.signal}", self._on_io,
                                                   recovery=zext.RecoveryConfig(heartbeat=True),
                                                   subscriber_detection=True)
        self.miss = self.io.sample_miss_listener(self._on_miss)

    def _on_state(self, sample: Any) -> None:
        v = json.loads(sample.payload.to_bytes()).get("io", {}).get("plc", {}).get(self.args.signal)
        with self.lock:
            c = self.c
            c.twin_states += 1
            if not isinstance(v, int) or isinstance(v, bool):
                return
            if v < c.seq_last:
                c.seq_in_order = False
            elif v > c.seq_last:
                c.seq_seen += 1
                c.seq_last, c.seq_last_wall_s = v, time.time()
            if self.args.until_seq is not None and v >= self.args.until_seq:
                self.done.set()

    def _on_io(self, sample: Any) -> None:
        v = int(json.loads(sample.payload.to_bytes())["value"])
        with self.lock:
            if v != self.c.io_received:
                self.c.io_in_order = False
            self.c.io_received += 1

    def _on_miss(self, miss: Any) -> None:
        with self.lock:
            self.c.io_misses += int(miss.nb)

    def _on_status(self, sample: Any) -> None:
        st = json.loads(sample.payload.to_bytes())
        oid = str(st.get("order_id", ""))
        if not oid.startswith(self.args.tag):
            return
        with self.lock:
            if oid not in self.c.statuses:
                self.c.statuses[oid] = str(st.get("state"))
                if st.get("state") == "rejected" and not st.get("reason"):
                    self.c.statuses_without_reason += 1
            if self.args.until_orders is not None and len(self.c.statuses) >= self.args.until_orders:
                self.done.set()

    def run(self) -> dict[str, Any]:
        print(json.dumps({"ready": True}), flush=True)
        met = self.done.wait(self.args.timeout_s)
        time.sleep(_GRACE_S)  # let miss detection and late samples speak
        with self.lock:
            self.c.met = met
            out = dict(self.c.__dict__)
            out["statuses"] = dict(self.c.statuses)
        self.miss.undeclare()
        self.io.undeclare()
        for s in self.subs:
            s.undeclare()
        self.session.close()
        return out


# ---------------------------------------------------------------------- used by the benches
def start_watcher(args: WatcherArgs, ready_timeout_s: float = 30.0) -> subprocess.Popen:
    """The watcher in a new process; returns once its subscribers are declared."""
    cmd = [sys.executable, "-m", "bench.watcher", "--connect", args.connect, "--prefix", args.prefix,
           "--signal", args.signal, "--tag", args.tag, "--timeout", str(args.timeout_s)]
    if args.until_seq is not None:
        cmd += ["--until-seq", str(args.until_seq)]
    if args.until_orders is not None:
        cmd += ["--until-orders", str(args.until_orders)]
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parent.parent, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    box: list[str] = []
    reader = threading.Thread(target=lambda: box.append(proc.stdout.readline()), daemon=True)  # type: ignore[union-attr]
    reader.start()
    reader.join(ready_timeout_s)
    if not box or not json.loads(box[0] or "{}").get("ready"):
        proc.kill()
        proc.wait()
        raise RuntimeError(f"the watcher did not start: {box!r}")
    time.sleep(0.3)  # the subscriptions reach the cell's router
    return proc


def finish_watcher(proc: subprocess.Popen, timeout_s: float) -> dict[str, Any]:
    """The watcher's counts (it stops by itself: its condition, or its time)."""
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise
    if proc.returncode != 0 or not out.strip():
        raise RuntimeError(f"the watcher failed (exit {proc.returncode}): {out!r}")
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", required=True)
    ap.add_argument("--prefix", default="ipp/finishing/cell-1")
    ap.add_argument("--signal", default="load.seq")
    ap.add_argument("--tag", default="LOAD")
    ap.add_argument("--until-seq", type=int)
    ap.add_argument("--until-orders", type=int)
    ap.add_argument("--timeout", type=float, default=120.0)
    a = ap.parse_args()
    w = Watcher(WatcherArgs(a.connect, a.prefix, a.signal, a.tag, a.until_seq, a.until_orders, a.timeout))
    print(json.dumps(w.run()), flush=True)


if __name__ == "__main__":
    main()
