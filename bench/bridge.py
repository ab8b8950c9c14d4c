"""Bench: changed values a second OPC UA -> Zenoh -> twin, none lost, against asyncua's own subscription client.

A simulated device server (the one the PLC uses) runs in a process of its own, as a PLC is a
machine of its own: it changes `--signals` variables every `--period-ms`, each new value
being the wall time of its write, so every written value is unique and its age is known.
The server counts what it really wrote (its own count, the oracle of "none lost").

- **bridge**: the plant bridge's OPC UA adapter subscribes to the signals and puts each change
  on `P/io/plc/<signal>`; a second Zenoh session (over loopback TCP) runs the twin's mirror.
  Counted: the distinct (signal, value) pairs the mirror applied that the server wrote in the
  window; latency is the mirror's apply time minus the value (the write time).
- **baseline, like for like**: asyncua's own subscription client (a handler counting
  `datachange_notification`s, the same publishing interval and queue size) on the same server,
  counting changed values only, in a window of the same length.

Lost = written in the window - received in it (both counted per distinct value).

    python bench/bridge.py [--seconds 3] [--signals 120] [--period-ms 10] [--quick] [--check]

Aim (issue 16): at least 10,000 changed values a second reach the twin, none lost.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from asyncua import Client, ua  # noqa: E402

from bench.aims import NAN, Figure, add_flags, finish  # noqa: E402
from plant_bridge.clock import SimClock  # noqa: E402
from plant_bridge.devices.live.config import BridgeTiming, OpcUaDeviceConfig  # noqa: E402
from plant_bridge.devices.live.opcua_adapter import SIGNAL_QUEUE, OpcUaAdapter  # noqa: E402
from plant_bridge.devices.sim.base import SimDevice  # noqa: E402
from plant_bridge.devices.sim.opcua_server import OpcUaDeviceServer, namespace_uri  # noqa: E402
from plant_bridge.devices.sim.servers import free_port  # noqa: E402
from plant_bridge.keys import Keys  # noqa: E402
from plant_bridge.mirror import Mirror  # noqa: E402
from plant_bridge.session import Bus, open_session, zenoh_config  # noqa: E402
from twin.cell import load_cell  # noqa: E402
from twin.state import TwinState  # noqa: E402

AIM_RATE = 10_000.0  # changed values a second (issue 16)


class Ticker(SimDevice):
    """Every period, while `running`, a new value (the wall time) on every signal."""

    name = "plc"

    def __init__(self, clock: SimClock, signals: int, period_s: float, running: Any) -> None:
        super().__init__(clock)
        self.n = signals
        self.period_s = period_s
        self.running = running

    async def execute(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        raise self.refuse(command, "a bench device takes no commands")

    async def run(self) -> None:
        for i in range(self.n):
            self.publish(f"sig.{i:03d}", 0.0)
        nxt = time.monotonic()
        while True:
            nxt += self.period_s
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
            if self.running.is_set():
                now = time.time()
                for i in range(self.n):
                    self.publish(f"sig.{i:03d}", now)


class CountingServer(OpcUaDeviceServer):
    """The device server, counting the signal values it really wrote (and the window they span)."""

    def __init__(self, *args: Any, written: Any) -> None:
        super().__init__(*args)
        self.written = written  # mp.Array("d", 3): count, first value, last value

    async def _write(self, signal: str, value: Any, ts: float | None = None) -> bool:
        added = await super()._write(signal, value, ts)
        if isinstance(value, float) and value > 0:
            w = self.written
            w[0] += 1
            w[1] = value if w[1] == 0 else min(w[1], value)
            w[2] = max(w[2], value)
        return added


def serve(port: int, signals: int, period_s: float, running: Any, stop: Any, ready: Any, written: Any) -> None:
    """The device's process: its OPC UA server until `stop` is set."""

    async def main() -> None:
        dev = Ticker(SimClock(1.0), signals, period_s, running)
        server = CountingServer(dev, "127.0.0.1", port, "BenchPLC", written=written)
        await server.start()
        ready.set()
        while not stop.is_set():
            await asyncio.sleep(0.05)
        await server.stop()

    asyncio.run(main())


class Window:
    """The distinct values received, and their ages, of a measurement window."""

    def __init__(self) -> None:
        self.seen: set[tuple[str, float]] = set()
        self.ages: list[float] = []
        self.open = False
        self.cpu_s = 0.0  # this process's CPU time over the window (the receiving side's cost)

    def add(self, signal: str, value: Any) -> None:
        if self.open and isinstance(value, float) and value > 0:
            key = (signal, value)
            if key not in self.seen:
                self.seen.add(key)
                self.ages.append(time.time() - value)

    def received(self, first: float, last: float) -> int:
        return sum(1 for _, v in self.seen if first <= v <= last)


class Device:
    """The server's process, and the window of what it wrote."""

    def __init__(self, signals: int, period_s: float) -> None:
        ctx = mp.get_context("spawn")
        self.port = free_port()
        self.url = f"opc.tcp://127.0.0.1:{self.port}/plc/"
        self.running, self.stop, self.ready = ctx.Event(), ctx.Event(), ctx.Event()
        self.written = ctx.Array("d", 3)
        self.proc = ctx.Process(target=serve, args=(self.port, signals, period_s, self.running, self.stop,
                                                    self.ready, self.written), daemon=True)

    def start(self) -> None:
        self.proc.start()
        if not self.ready.wait(30):
            raise RuntimeError("the bench device's server did not start in 30 s")

    def close(self) -> None:
        self.stop.set()
        self.proc.join(10)
        if self.proc.is_alive():
            self.proc.kill()

    async def window(self, seconds: float, win: Window) -> tuple[int, float, float]:
        """Run the device for `seconds` with `win` open; (values written, first, last)."""
        with self.written.get_lock():
            self.written[0] = self.written[1] = self.written[2] = 0.0
        win.open = True
        cpu = time.process_time()
        self.running.set()
        await asyncio.sleep(seconds)
        self.running.clear()
        await asyncio.sleep(1.0)  # what is on its way arrives
        win.open = False
        win.cpu_s = time.process_time() - cpu
        w = list(self.written)
        return int(w[0]), w[1], w[2]


async def baseline(dev: Device, signals: int, seconds: float, period_ms: float) -> tuple[Window, int, float, float]:
    """asyncua's own subscription client: a handler counting data changes."""
    win = Window()

    class Handler:
        def datachange_notification(self, node: Any, val: Any, data: Any) -> None:
            win.add(node.nodeid.Identifier, val)

    async with Client(dev.url) as client:
        ns = await client.get_namespace_index(namespace_uri("plc"))
        sub = await client.create_subscription(period_ms, Handler())
        nodes = [client.get_node(ua.NodeId(f"plc.Signals.sig.{i:03d}", ns)) for i in range(signals)]
        await sub.subscribe_data_change(nodes, queuesize=SIGNAL_QUEUE)
        await asyncio.sleep(0.5)
        written = await dev.window(seconds, win)
    return (win, *written)


async def bridged(dev: Device, seconds: float, period_ms: float) -> tuple[Window, int, float, float]:
    """The plant bridge: its OPC UA adapter (publishing every `period_ms`) -> Zenoh -> the twin's mirror."""
    cell = load_cell()
    clock = SimClock(1.0)
    keys = Keys.for_cell(cell.prefix, cell.cell_id)
    ep = f"tcp/127.0.0.1:{free_port()}"
    s_bridge = open_session(zenoh_config(cell.zenoh, listen=[ep], connect=[]))
    s_twin = open_session(zenoh_config(cell.zenoh, listen=[], connect=[ep]))
    state = TwinState()
    win = Window()
    original = state.apply_io

    def apply_io(device: str, signal: str, value: Any, ts: float) -> list:
        win.add(signal, value)
        return original(device, signal, value, ts)

    state.apply_io = apply_io  # type: ignore[method-assign]
    mirror = Mirror(Bus(s_twin, keys, clock, "bench-twin"), state, None)
    mirror.start()
    cfg = OpcUaDeviceConfig(name="plc", endpoint=dev.url, namespace=namespace_uri("plc"),
                            request="ns={ns};s=plc.Command.Request", ack="ns={ns};s=plc.Command.Ack",
                            signals_folder="ns={ns};s=plc.Signals", publishing_interval_ms=period_ms)
    adapter = OpcUaAdapter(Bus(s_bridge, keys, clock, "bench-bridge"), cfg, BridgeTiming())
    await adapter.start()
    try:
        while not adapter.link_up.is_set():
            await asyncio.sleep(0.02)
        await asyncio.sleep(0.5)
        written = await dev.window(seconds, win)
    finally:
        await adapter.stop()
        mirror.stop()
        s_bridge.close()
        s_twin.close()
    return (win, *written)


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


def report(name: str, win: Window, written: int, first: float, last: float, seconds: float) -> dict[str, float]:
    received = win.received(first, last)
    span = max(last - first, 1e-9) if written else seconds
    rate = received / span
    lost = written - received
    p50, p99 = (1000 * statistics.median(win.ages), 1000 * pct(win.ages, 0.99)) if win.ages else (NAN, NAN)
    cpu_us = 1e6 * win.cpu_s / max(received, 1)
    print(f"{name:<40} {rate:8,.0f} values/s  written {written:7,d}  lost {lost:6,d}  "
          f"latency p50 {p50:6.1f} ms  p99 {p99:6.1f} ms  CPU {cpu_us:5.1f} us/value")
    return {"rate": rate, "lost": float(lost), "p50": p50, "p99": p99, "written": float(written), "cpu_us": cpu_us}


async def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--signals", type=int, default=120)
    p.add_argument("--period-ms", type=float, default=10.0, help="how often every signal changes")
    p.add_argument("--quick", action="store_true", help="two seconds")
    add_flags(p)
    a = p.parse_args()
    if a.quick:
        a.seconds = 2.0
    dev = Device(a.signals, a.period_ms / 1000.0)
    dev.start()
    try:
        base = await baseline(dev, a.signals, a.seconds, a.period_ms)
        bridge = await bridged(dev, a.seconds, a.period_ms)
    finally:
        dev.close()
    offered = a.signals / (a.period_ms / 1000.0)
    print(f"{a.signals} signals changing every {a.period_ms:g} ms: {offered:,.0f} changes/s offered; "
          f"device server in its own process")
    b = report("baseline asyncua subscription client", *base, a.seconds)
    r = report("bridge OPC UA -> Zenoh -> twin", *bridge, a.seconds)
    finish([Figure("bridge", "changed values a second, OPC UA -> Zenoh -> twin", r["rate"], "1/s", ">=", AIM_RATE,
                   baseline=b["rate"], baseline_name="asyncua subscription client, changed values"),
            Figure("bridge", "values lost, OPC UA -> Zenoh -> twin", r["lost"], "values", "==", 0,
                   baseline=b["lost"], baseline_name="asyncua subscription client"),
            Figure("bridge", "values written by the device", r["written"], "values", ">", 0),
            Figure("bridge", "receiving side's CPU a value (adapter, Zenoh, mirror)", r["cpu_us"], "us", "info",
                   NAN, b["cpu_us"], "asyncua subscription client's CPU a value"),
            Figure("bridge", "latency p50, OPC UA -> twin", r["p50"], "ms", "info", NAN, b["p50"],
                   "asyncua subscription client p50"),
            Figure("bridge", "latency p99, OPC UA -> twin", r["p99"], "ms", "info", NAN, b["p99"],
                   "asyncua subscription client p99")], a)


if __name__ == "__main__":
    asyncio.run(main())
