"""Bench: signals per second and latency OPC UA -> Zenoh -> twin, against asyncua's own read loop.

A simulated device server (the one the PLC uses) changes `--signals` variables every
`--period-ms`, each value being the wall time it was written. The plant bridge's OPC UA
adapter subscribes to them and puts them on Zenoh; a second Zenoh session (over loopback
TCP) runs the twin's mirror; latency is the mirror's apply time minus the written time.
Baseline, measured in the same run on the same server: a plain asyncua client reading
the same variables in a loop (`read_values`, as fast as it can), where latency is how old
each value is when it is read.

    python bench/bridge.py [--seconds 3] [--signals 40] [--period-ms 10] [--quick] [--check]

Issue 8 sets no figure to reach: `--check` fails only when no change reaches the twin.
"""

from __future__ import annotations

import argparse
import asyncio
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
from plant_bridge.devices.live.opcua_adapter import OpcUaAdapter  # noqa: E402
from plant_bridge.devices.sim.base import SimDevice  # noqa: E402
from plant_bridge.devices.sim.opcua_server import OpcUaDeviceServer, namespace_uri  # noqa: E402
from plant_bridge.devices.sim.servers import free_port  # noqa: E402
from plant_bridge.keys import Keys  # noqa: E402
from plant_bridge.mirror import Mirror  # noqa: E402
from plant_bridge.session import Bus, open_session, zenoh_config  # noqa: E402
from twin.cell import load_cell  # noqa: E402
from twin.state import TwinState  # noqa: E402


class Ticker(SimDevice):
    name = "plc"

    def __init__(self, clock: SimClock, signals: int, period_s: float) -> None:
        super().__init__(clock)
        self.n = signals
        self.period_s = period_s
        self.written = 0
        self.running = False

    async def execute(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        raise self.refuse(command, "a bench device takes no commands")

    async def run(self) -> None:
        for i in range(self.n):
            self.publish(f"sig.{i:03d}", 0.0)
        while True:
            await asyncio.sleep(self.period_s)
            if self.running:
                now = time.time()
                for i in range(self.n):
                    self.publish(f"sig.{i:03d}", now)
                self.written += self.n


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


async def baseline(url: str, signals: int, seconds: float, dev: Ticker) -> tuple[float, list[float]]:
    async with Client(url) as client:
        ns = await client.get_namespace_index(namespace_uri("plc"))
        nodes = [client.get_node(ua.NodeId(f"plc.Signals.sig.{i:03d}", ns)) for i in range(signals)]
        ages: list[float] = []
        reads = 0
        dev.running = True
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            values = await client.read_values(nodes)
            now = time.time()
            reads += len(values)
            ages.extend(now - v for v in values if v)
        dev.running = False
        return reads / seconds, ages


async def bridged(url: str, signals: int, seconds: float, dev: Ticker, period_ms: float) -> tuple[float, list[float]]:
    cell = load_cell()
    clock = SimClock(1.0)
    keys = Keys.for_cell(cell.prefix, cell.cell_id)
    ep = f"tcp/127.0.0.1:{free_port()}"
    s_bridge = open_session(zenoh_config(cell.zenoh, listen=[ep], connect=[]))
    s_twin = open_session(zenoh_config(cell.zenoh, listen=[], connect=[ep]))
    state = TwinState()
    latencies: list[float] = []
    applied = 0
    original = state.apply_io

    def apply_io(device: str, signal: str, value: Any, ts: float) -> list:
        nonlocal applied
        if signal.startswith("sig.") and isinstance(value, float) and value and dev.running:
            latencies.append(time.time() - value)
            applied += 1
        return original(device, signal, value, ts)

    state.apply_io = apply_io  # type: ignore[method-assign]
    mirror = Mirror(Bus(s_twin, keys, clock, "bench-twin"), state, None)
    mirror.start()
    cfg = OpcUaDeviceConfig(name="plc", endpoint=url, namespace=namespace_uri("plc"),
                            request="ns={ns};s=plc.Command.Request", ack="ns={ns};s=plc.Command.Ack",
                            signals_folder="ns={ns};s=plc.Signals", publishing_interval_ms=period_ms)
    adapter = OpcUaAdapter(Bus(s_bridge, keys, clock, "bench-bridge"), cfg, BridgeTiming())
    await adapter.start()
    while not adapter.link_up.is_set():
        await asyncio.sleep(0.02)
    await asyncio.sleep(0.5)
    dev.running = True
    await asyncio.sleep(seconds)
    dev.running = False
    await asyncio.sleep(0.2)
    await adapter.stop()
    mirror.stop()
    s_bridge.close()
    s_twin.close()
    return applied / seconds, latencies


async def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--signals", type=int, default=40)
    p.add_argument("--period-ms", type=float, default=10.0, help="how often every signal changes")
    p.add_argument("--quick", action="store_true", help="two seconds")
    add_flags(p)
    a = p.parse_args()
    if a.quick:
        a.seconds = 2.0
    dev = Ticker(SimClock(1.0), a.signals, a.period_ms / 1000.0)
    server = OpcUaDeviceServer(dev, "127.0.0.1", free_port(), "BenchPLC")
    await server.start()
    await asyncio.sleep(0.3)
    try:
        base_rate, base_age = await baseline(server.url, a.signals, a.seconds, dev)
        rate, lat = await bridged(server.url, a.signals, a.seconds, dev, a.period_ms)
    finally:
        await server.stop()
    offered = a.signals / (a.period_ms / 1000.0)
    print(f"{a.signals} signals changing every {a.period_ms:g} ms: {offered:,.0f} changes/s offered")
    print(f"bridge  OPC UA subscription -> Zenoh -> twin: {rate:8,.0f} signals/s   latency p50 "
          f"{1000 * statistics.median(lat):6.1f} ms  p95 {1000 * pct(lat, 0.95):6.1f} ms  ({len(lat)} samples)")
    print(f"baseline asyncua read loop (read_values):      {base_rate:8,.0f} values/s    age     p50 "
          f"{1000 * statistics.median(base_age):6.1f} ms  p95 {1000 * pct(base_age, 0.95):6.1f} ms")
    finish([Figure("bridge", "signal changes that reached the twin", float(len(lat)), "samples", ">", 0),
            Figure("bridge", "signals a second, OPC UA -> Zenoh -> twin", rate, "1/s", "info",
                   baseline=base_rate, baseline_name="asyncua read loop, values (repeats included)"),
            Figure("bridge", "changes offered a second", offered, "1/s", "info"),
            Figure("bridge", "latency p50, OPC UA -> twin", 1000 * statistics.median(lat) if lat else float("inf"),
                   "ms", "info", NAN, 1000 * statistics.median(base_age), "age of a read value p50")], a)


if __name__ == "__main__":
    asyncio.run(main())
