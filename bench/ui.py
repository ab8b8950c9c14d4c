"""Operators' page bench: the update rate a page receives during a busy simulated shift, and what it costs.

Starts `finishing-cell up --sim` with the page, keeps it busy with orders, then measures in
alternating phases (no page, page open, no page, page open ...): the service's CPU (from
/proc, user + system) and, with a page open, the frames a page receives per second (and
how many carried a new twin state) and the bytes per second.

Latency, measured by the client: a put on `P/io/plc/soft-brush.radius_mm` (a value only the
page's roller panel shows; nothing in the service acts on it) until the page's WebSocket frame
shows it, once with the cell idle and once while the shift runs; beside it, in the same run,
put -> `P/twin/state` seen by a Zenoh subscriber (what the page's feed starts from) and the raw
Zenoh round trip. Aim: p99 within two of the page's frame periods (15 frames/s at most).

    python bench/ui.py [--phase-s 5] [--phases 8] [--orders 8] [--time-scale 60] [--check]

The page here is a WebSocket client reading every frame as the browser does (JSON
decode); the browser's own drawing costs the service nothing.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import aiohttp

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from bench.aims import Figure, add_flags, finish  # noqa: E402
from bench.mirror import raw_round_trip  # noqa: E402
from tests.conftest import PREFIX, free_port, raw_session, wait_ready  # noqa: E402
from tests.test_service import order  # noqa: E402

LATENCY_SIGNAL = "soft-brush.radius_mm"
FRAME_RATE_HZ = 15.0  # the page's frames at most this often (plant_bridge.ui.hub.HubOptions)

CLK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK  # utime + stime


async def page_phase(url: str, seconds: float) -> dict[str, float]:
    frames = twins = nbytes = 0
    async with aiohttp.ClientSession() as http, http.ws_connect(url) as ws:
        t_end = time.monotonic() + seconds
        t0 = None
        while True:
            left = t_end - time.monotonic()
            if left <= 0:
                break
            try:
                msg = await asyncio.wait_for(ws.receive(), timeout=left)
            except TimeoutError:
                break
            if msg.type != aiohttp.WSMsgType.TEXT:
                break
            m = json.loads(msg.data)
            if m.get("type") != "frame":
                continue
            if t0 is None:  # the first (full) frame opens the count
                t0 = time.monotonic()
                continue
            frames += 1
            nbytes += len(msg.data)
            twins += "twin" in m
        span = max(1e-6, time.monotonic() - (t0 or time.monotonic()))
    return {"frames_hz": frames / span, "twin_hz": twins / span, "kbytes_s": nbytes / span / 1000}


async def latency_phase(url: str, mes: zenoh.Session, n: int) -> dict[str, list[float] | int]:
    """n puts of a marker value, one at a time: put -> the page's frame showing it, and put -> the
    twin state a Zenoh subscriber sees showing it (both on this process's clock)."""
    twin_seen: dict[float, float] = {}

    def on_state(sample: zenoh.Sample) -> None:
        v = (json.loads(sample.payload.to_bytes()).get("io", {}).get("plc", {})).get(LATENCY_SIGNAL)
        if isinstance(v, float) and v not in twin_seen:
            twin_seen[v] = time.perf_counter()

    sub = mes.declare_subscriber(f"{PREFIX}/twin/state", on_state)
    pub = mes.declare_publisher(f"{PREFIX}/io/plc/{LATENCY_SIGNAL}", encoding=zenoh.Encoding.APPLICATION_JSON)
    page: list[float] = []
    twin: list[float] = []
    lost = 0
    async with aiohttp.ClientSession() as http, http.ws_connect(url) as ws:
        await ws.receive()  # hello
        for k in range(n):
            marker = 90.0 + 0.001 * (k + 1) + 1e-7 * (os.getpid() % 1000)
            await asyncio.sleep(0.05 + 0.02 * (k % 5))  # not in step with the page's frames
            t0 = time.perf_counter()
            pub.put(json.dumps({"value": marker, "ts": time.time()}))
            t_page = None
            while t_page is None and time.perf_counter() - t0 < 1.0:
                try:
                    msg = await asyncio.wait_for(ws.receive(), timeout=1.0)
                except TimeoutError:
                    break
                if msg.type != aiohttp.WSMsgType.TEXT:
                    break
                m = json.loads(msg.data)
                rollers = (m.get("twin") or {}).get("rollers") or {}
                if (rollers.get("soft-brush") or {}).get("radius_mm") == marker:
                    t_page = time.perf_counter()
            if t_page is None:
                lost += 1
                continue
            page.append(t_page - t0)
            if marker in twin_seen:
                twin.append(twin_seen[marker] - t0)
    sub.undeclare()
    pub.undeclare()
    return {"page": page, "twin": twin, "lost": lost}


def _ms(a: list[float], p: float) -> float:
    return float(np.percentile(np.asarray(a) * 1e3, p)) if a else float("inf")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--phase-s", type=float, default=5.0)
    ap.add_argument("--phases", type=int, default=8, help="alternating phases (even: as many with as without)")
    ap.add_argument("--orders", type=int, default=20)
    ap.add_argument("--time-scale", type=float, default=60.0)
    ap.add_argument("--latency-n", type=int, default=60, help="puts timed to the page, idle and busy each")
    ap.add_argument("--quick", action="store_true", help="4 phases of 3 s, 8 orders, 30 puts")
    add_flags(ap)
    args = ap.parse_args()
    if args.quick:
        args.phase_s, args.phases, args.orders, args.latency_n = 3.0, 4, 8, 30

    tmp = Path(tempfile.mkdtemp(prefix="bench-ui-"))
    port, ui = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log = (tmp / "service.log").open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "plant_bridge.cli", "up", "--sim", "--listen", endpoint,
                             "--time-scale", str(args.time_scale), "--ui", str(ui), "--state", str(tmp / "state")],
                            cwd=tmp, stdout=log, stderr=subprocess.STDOUT)
    mes = raw_session(connect=[endpoint])
    results: dict[str, list[float]] = {"cpu_idle": [], "cpu_page": [], "frames_hz": [], "twin_hz": [], "kbytes_s": []}
    try:
        class _Svc:  # what wait_ready needs
            def alive(self) -> bool:
                return proc.poll() is None

            def log(self) -> str:
                return (tmp / "service.log").read_text(errors="replace")

        wait_ready(_Svc(), mes)  # type: ignore[arg-type]
        time.sleep(2.0)  # the service's start-up work
        idle_lat = asyncio.run(latency_phase(f"ws://127.0.0.1:{ui}/ws", mes, args.latency_n))
        states: dict[str, str] = {}
        sub = mes.declare_subscriber(f"{PREFIX}/orders/*/status",
                                     lambda s: states.__setitem__(*(lambda st: (st["order_id"], st["state"]))(
                                         json.loads(s.payload.to_bytes()))))
        time.sleep(0.3)
        for i in range(args.orders):
            mes.put(f"{PREFIX}/mes/orders/BENCH-{i}", json.dumps(order(f"BENCH-{i}")))
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (len(states) < args.orders or "accepted" in states.values()):
            time.sleep(0.2)  # planning costs CPU of its own: measure once every order is planned
        print(f"{args.orders} orders planned; the shift runs", flush=True)
        for k in range(args.phases):
            with_page = k % 2 == 1
            c0, t0 = cpu_s(proc.pid), time.monotonic()
            if with_page:
                r = asyncio.run(page_phase(f"ws://127.0.0.1:{ui}/ws", args.phase_s))
                for key in ("frames_hz", "twin_hz", "kbytes_s"):
                    results[key].append(r[key])
            else:
                time.sleep(args.phase_s)
            cpu = (cpu_s(proc.pid) - c0) / (time.monotonic() - t0) * 100
            results["cpu_page" if with_page else "cpu_idle"].append(cpu)
            print(f"phase {k + 1}: {'page open ' if with_page else 'no page   '} service CPU {cpu:5.1f} %"
                  + (f"  frames {r['frames_hz']:5.1f}/s (twin {r['twin_hz']:4.1f}/s), {r['kbytes_s']:6.1f} kB/s"
                     if with_page else ""), flush=True)
        busy_lat = asyncio.run(latency_phase(f"ws://127.0.0.1:{ui}/ws", mes, args.latency_n))
        busy = sum(1 for v in states.values() if v != "done")
        print(f"orders not yet done at the end of the bench: {busy} of {args.orders}", flush=True)
        sub.undeclare()
    finally:
        mes.close()
        proc.send_signal(2)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
    raw = raw_round_trip(200)
    mean = statistics.fmean
    idle, page = mean(results["cpu_idle"]), mean(results["cpu_page"])
    print(f"\npage update rate: {mean(results['frames_hz']):.1f} frames/s, "
          f"twin state {mean(results['twin_hz']):.1f}/s, {mean(results['kbytes_s']):.1f} kB/s "
          f"(time scale {args.time_scale:g}, {args.orders} orders)")
    pairs = [p / max(i, 1e-6) for i, p in zip(results["cpu_idle"], results["cpu_page"], strict=False)]
    print(f"service CPU: {idle:.1f} % without a page, {page:.1f} % with one: ratio {page / max(idle, 1e-6):.2f} "
          f"(median of the {len(pairs)} adjacent pairs {statistics.median(pairs):.2f})")
    for name, lat in (("idle", idle_lat), ("busy shift", busy_lat)):
        print(f"put P/io -> page frame, {name}: p50 {_ms(lat['page'], 50):.1f} ms, p99 {_ms(lat['page'], 99):.1f} ms; "
              f"put -> P/twin/state p50 {_ms(lat['twin'], 50):.2f} ms, p99 {_ms(lat['twin'], 99):.2f} ms "
              f"({len(lat['page'])} timed, {lat['lost']} never shown)")
    print(f"raw Zenoh round trip: p50 {_ms(raw, 50):.3f} ms, p99 {_ms(raw, 99):.3f} ms")
    aim_ms = 2000.0 / FRAME_RATE_HZ
    figures = [Figure("ui", "page frames a second (busy shift)", mean(results["frames_hz"]), "1/s", "info"),
               Figure("ui", "service CPU with a page", page, "%", "info", baseline=idle, baseline_name="no page")]
    for name, lat in (("idle", idle_lat), ("busy", busy_lat)):
        figures += [
            Figure("ui", f"put -> page p50 ({name})", _ms(lat["page"], 50), "ms", "info",
                   baseline=_ms(lat["twin"], 50), baseline_name="put -> twin/state p50"),
            Figure("ui", f"put -> page p99 ({name})", _ms(lat["page"], 99), "ms", "<", aim_ms,
                   baseline=_ms(raw, 99), baseline_name="raw Zenoh round trip p99"),
            Figure("ui", f"puts never shown ({name})", float(lat["lost"]), "puts", "==", 0),
        ]
    finish(figures, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
