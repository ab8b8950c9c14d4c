"""The simulated plant as its own process: what `up --sim` starts and supervises, and what `up --live` can meet.

    python -m plant_bridge.devices.sim --write-config DIR [--config SRC] [--time-scale X] [--state DIR]
                                       [--ports PLC,SCADA,LINE,FTP] [--clock SCALE:T_SIM:T_MONO]
                                       [--orphan-grace S]

starts the PLC and SCADA OPC UA servers, the robot's line and FTP server on loopback (free
ports unless `--ports`), writes DIR (a copy of the cell's configuration whose `plant.toml`
names those endpoints), prints one line `ready <DIR>` and serves until its standard input
closes, `stop` arrives on it, or SIGTERM. With `--state` the plant keeps what a real plant
keeps there: the floor (`sim-floor.json`: where every shoe is, the PLC's retentive counters),
the robot's modules and the devices' command journal (`sim-journal.db`), and it describes
itself in `sim-plant.json` (pid, ports, clock) so a restarted cell service can find it.
`--clock` shares the cell's simulation clock (simulation seconds at a CLOCK_MONOTONIC
reading). With `--orphan-grace S` the plant outlives a cell service that died: after its
standard input closes it goes on while the robot line has a peer, and stops once it has had
none for S wall seconds (a restarted service adopts it within that time).
Lines on standard input inject faults: `restart plc [DOWN_S]`, `drop robot [DOWN_S]`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import shutil
import signal
import sys
import time
from pathlib import Path

from plant_bridge.clock import SimClock
from plant_bridge.devices.live.config import PLANT_FILE, PlantConfig, RobotLineConfig, RobotRwsConfig, load_plant_config
from plant_bridge.devices.sim.floor import Floor
from plant_bridge.devices.sim.journal import JOURNAL_FILE, CommandJournal
from plant_bridge.devices.sim.process import PLANT_DESCRIPTION
from plant_bridge.devices.sim.servers import SimPorts, SimServers
from twin.cell import default_config_dir, load_cell

log = logging.getLogger("plant_bridge.devices.sim")


def plant_toml(cfg: PlantConfig, template: str) -> str:
    """`template` (a plant.toml) with the endpoints of `cfg`."""
    out = []
    section = ""
    for line in template.splitlines():
        s = line.strip()
        if s.startswith("[") and s.endswith("]"):
            section = s.strip("[]")
        key = s.split("=", 1)[0].strip() if "=" in s and not s.startswith("#") else ""
        if section in ("plc", "scada") and key == "endpoint":
            line = f'endpoint = "{getattr(cfg, section).endpoint}"'
            pinned = getattr(cfg, section).server_certificate
            if pinned is not None:  # the simulated device's own certificate: the bridge trusts exactly it
                line += f'\nserver_certificate = "{pinned}"'
        elif section in ("plc", "scada") and key == "server_certificate" and getattr(cfg, section).server_certificate:
            continue
        elif section == "robot" and key == "url" and isinstance(cfg.robot, RobotRwsConfig):
            line = f'url = "{cfg.robot.url}"'
        elif section == "robot" and key == "endpoint" and isinstance(cfg.robot, RobotLineConfig):
            line = f'endpoint = "{cfg.robot.endpoint}"'
        elif section == "robot" and key == "ftp" and isinstance(cfg.robot, RobotLineConfig):
            line = f'ftp = "ftp://{cfg.robot.ftp_host}:{cfg.robot.ftp_port}{cfg.robot.ftp_dir}"'
        out.append(line)
    return "\n".join(out) + "\n"


def parse_clock(text: str | None, time_scale: float) -> SimClock:
    """`SCALE:T_SIM:T_MONO` (the cell's clock) as a SimClock; without it a clock starting now."""
    if not text:
        return SimClock(time_scale)
    scale, t_sim, t_mono = (float(x) for x in text.split(":"))
    return SimClock.at(scale, t_sim, t_mono)


def parse_ports(text: str | None) -> SimPorts:
    if not text:
        return SimPorts()
    values = [int(x) for x in text.split(",")]
    if len(values) not in (4, 5):
        raise ValueError(f"--ports wants PLC,SCADA,LINE,FTP[,RWS], got {text!r}")
    return SimPorts(*values)


async def serve(args: argparse.Namespace) -> int:
    src = Path(args.config) if args.config else default_config_dir()
    cell = load_cell(src)
    template = load_plant_config(src if (src / PLANT_FILE).exists() else default_config_dir())
    state = Path(args.state) if args.state else None
    if state is not None:
        state.mkdir(parents=True, exist_ok=True)
        floor = Floor.load(state / "sim-floor.json", len(cell.storages))
    else:
        floor = Floor(storage_count=len(cell.storages))
    clock = parse_clock(args.clock, args.time_scale)
    journal = CommandJournal(state / JOURNAL_FILE if state is not None else None)
    servers = SimServers(cell, clock, template, floor, modules_dir=state / "sim-robot-modules" if state else None,
                         ports=parse_ports(args.ports), journal=journal,
                         pki_dir=state / "sim-pki" if state is not None else None)
    await servers.start()
    out = Path(args.write_config)
    if out.resolve() != src.resolve():
        shutil.copytree(src, out, dirs_exist_ok=True)
    template_text = (template.path or src / PLANT_FILE).read_text(encoding="utf-8")
    (out / PLANT_FILE).write_text(plant_toml(servers.plant_config(), template_text), encoding="utf-8")
    if state is not None:
        describe(state / PLANT_DESCRIPTION, servers, clock, out)
    loop = asyncio.get_running_loop()
    stopping = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stopping.set)
    print(f"ready {out}", flush=True)
    stdin_task = asyncio.create_task(_read_faults(servers, stopping), name="faults")
    try:
        await _serve_until_stopped(servers, stopping, stdin_task, float(args.orphan_grace or 0.0))
    finally:
        stdin_task.cancel()
        await servers.stop()
        if state is not None:
            (state / PLANT_DESCRIPTION).unlink(missing_ok=True)
        journal.close()
    return 0


async def _read_faults(servers: SimServers, stopping: asyncio.Event) -> None:
    """Fault lines from standard input until it closes (then return) or `stop` comes (then stop)."""
    loop = asyncio.get_running_loop()
    while True:
        line = await loop.run_in_executor(None, sys.stdin.readline)
        if not line:
            return
        words = line.split()
        down = float(words[2]) if len(words) > 2 else 1.0
        if words[:1] == ["stop"]:
            stopping.set()
            return
        if words[:2] == ["restart", "plc"]:
            servers.restart_plc(down)
        elif words[:2] == ["drop", "robot"]:
            servers.drop_robot_line(down)
        elif words:
            print(f"unknown fault {line.strip()!r}; known: restart plc [S], drop robot [S], stop", flush=True)


async def _serve_until_stopped(servers: SimServers, stopping: asyncio.Event, stdin_task: asyncio.Task,
                               grace_s: float) -> None:
    stop_wait = asyncio.ensure_future(stopping.wait())
    try:
        await asyncio.wait({stop_wait, stdin_task}, return_when=asyncio.FIRST_COMPLETED)
        if stopping.is_set() or grace_s <= 0:
            return
        # the service that started the plant is gone: go on while the line has a peer (a restarted service)
        log.warning("simulated plant: its cell service is gone; serving while the robot line has a peer "
                    "(alone for %.0f s it stops)", grace_s)
        alone_since = time.monotonic()
        while not stopping.is_set():
            if servers.line is not None and servers.line.has_peer():
                alone_since = time.monotonic()
            elif time.monotonic() - alone_since > grace_s:
                log.warning("simulated plant: no peer for %.0f s; stopping", grace_s)
                return
            try:
                await asyncio.wait_for(asyncio.shield(stop_wait), timeout=0.5)
            except TimeoutError:
                pass
    finally:
        stop_wait.cancel()


def describe(path: Path, servers: SimServers, clock: SimClock, config_dir: Path) -> None:
    """`sim-plant.json`: how a restarted cell service finds this plant (written atomically)."""
    p = servers.ports
    text = json.dumps({"pid": os.getpid(), "ports": p.listed(),
                       "clock": list(clock.reference()), "config": str(config_dir)})
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m plant_bridge.devices.sim", description=__doc__.split("\n\n")[0])
    p.add_argument("--write-config", required=True, metavar="DIR", help="where to write the cell's config for --live")
    p.add_argument("--config", default=None, metavar="DIR", help="the cell's configuration (default: config/)")
    p.add_argument("--time-scale", type=float, default=1.0, metavar="X")
    p.add_argument("--state", default=None, metavar="DIR",
                   help="keep the floor, the modules and the command journal here")
    p.add_argument("--ports", default=None, metavar="PLC,SCADA,LINE,FTP", help="fixed loopback ports (0: free)")
    p.add_argument("--clock", default=None, metavar="SCALE:T_SIM:T_MONO", help="the cell's simulation clock")
    p.add_argument("--orphan-grace", type=float, default=0.0, metavar="S",
                   help="outlive a dead cell service while the robot line has a peer (stop after S s alone)")
    p.add_argument("--log-level", default="WARNING")
    p.add_argument("--nice", type=int, default=0, metavar="N",
                   help="run at this niceness (up --sim: the plant stands for other machines; the service comes first)")
    args = p.parse_args()
    if args.nice:
        os.nice(args.nice)
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return asyncio.run(serve(args))


if __name__ == "__main__":
    sys.exit(main())
