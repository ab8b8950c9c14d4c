"""`up --sim`'s plant: the simulated plant in a process of its own, started and supervised by the service.

The service meets it exactly as it meets a real plant: the plant bridge (`devices.live`,
the same adapters `--live` uses) connects to its OPC UA servers, robot line and FTP across
the process boundary. The plant runs `python -m plant_bridge.devices.sim` (see its module
for the options) on the service's simulation clock, on fixed loopback ports chosen once,
with the service's state folder for what a real plant keeps: floor, modules, the devices'
command journal.

Supervision: a plant that dies is started again on the same ports and state (an alarm, then
info when it is back); the adapters reconnect by themselves. A plant that outlived a killed
service (`--orphan-grace`) is adopted by the next service on the same state folder: its
`sim-plant.json` names its pid, ports and clock, and the service takes that clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from plant_bridge.clock import SimClock
from plant_bridge.devices.live.bridge import PlantBridge
from plant_bridge.devices.live.config import load_plant_config
from plant_bridge.devices.sim.servers import SimPorts
from plant_bridge.errors import BridgeError
from plant_bridge.session import Bus
from twin.cell import Cell

__all__ = ["SimPlantProcess", "RunningPlant", "find_running_plant", "retire", "terminate", "pid_alive",
           "PLANT_DESCRIPTION"]

log = logging.getLogger(__name__)
PLANT_DESCRIPTION = "sim-plant.json"
ORPHAN_GRACE_S = 20.0  # a plant whose service died waits this long (wall) for a new one
READY_TIMEOUT_S = 120.0  # the first start builds the FMUs
# The real plant is other machines; on one machine the simulated plant must not take the service's CPU
# when both want it (the simulation follows the clock, so a late step is coarser, not wrong).
PLANT_NICE = 5


class PlantProcessError(BridgeError):
    """The simulated plant's process could not be started."""


@dataclass(frozen=True)
class RunningPlant:
    """A simulated plant process found on the state folder (left by a service that died)."""

    pid: int
    ports: SimPorts
    clock: tuple[float, float, float]
    config_dir: Path


def pid_alive(pid: int) -> bool:
    """The process `pid` runs (a zombie does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie is dead
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return True


def _is_plant(pid: int) -> bool:
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    return b"plant_bridge.devices.sim" in cmdline


def find_running_plant(state_dir: Path) -> RunningPlant | None:
    """The plant a dead service left running on `state_dir`, if it is still alive."""
    path = Path(state_dir) / PLANT_DESCRIPTION
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
        plant = RunningPlant(int(d["pid"]), SimPorts(*(int(p) for p in d["ports"])),
                             tuple(float(x) for x in d["clock"]), Path(d["config"]))  # type: ignore[arg-type]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if plant.pid == os.getpid() or not pid_alive(plant.pid) or not _is_plant(plant.pid):
        return None
    return plant


def terminate(pid: int, timeout_s: float = 15.0) -> None:
    """SIGTERM, wait up to `timeout_s` for the process to go, then SIGKILL (blocking)."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    while pid_alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    if pid_alive(pid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def retire(plant: RunningPlant, timeout_s: float = 15.0) -> None:
    """Stop a plant left running that this service will not adopt."""
    terminate(plant.pid, timeout_s)


class SimPlantProcess:
    """`await plant.start()` / `await plant.stop()`; `inject(line)` sends a fault line to the plant."""

    def __init__(self, cell: Cell, clock: SimClock, connect: list[str], state_dir: Path | None,
                 session: zenoh.Session | None = None, bus: Bus | None = None,
                 adopt: RunningPlant | None = None) -> None:
        self.cell = cell
        self.clock = clock
        self.connect = connect
        self.state_dir = Path(state_dir) if state_dir is not None else None
        self.session = session
        self.bus = bus
        self.adopted = adopt
        self.ports = adopt.ports if adopt is not None else SimPorts().resolved()
        self.bridge: PlantBridge | None = None
        self.proc: asyncio.subprocess.Process | None = None
        self.pid: int | None = adopt.pid if adopt is not None else None
        self.starts = 0
        self._config_dir = adopt.config_dir if adopt is not None else None
        self._watch: asyncio.Task[None] | None = None
        self._drain: asyncio.Task[None] | None = None
        self._stopping = False
        self._tmp: Path | None = None

    # ------------------------------------------------------------------ life cycle
    async def start(self) -> None:
        if self.adopted is None:
            await self._spawn()
        else:
            log.info("simulated plant: adopting pid %d on ports %s", self.adopted.pid, self.ports)
            self._event("info", f"the simulated plant (pid {self.adopted.pid}) outlived the last service: adopted",
                        "plant-adopted")
        assert self._config_dir is not None
        pki = self.state_dir / "pki" if self.state_dir is not None else None  # the cell's own certificate
        self.bridge = PlantBridge(self.cell, self.clock, self.connect,
                                  load_plant_config(self._config_dir).with_pki(pki), session=self.session)
        await self.bridge.start()
        self._watch = asyncio.create_task(self._supervise(), name="sim-plant-supervisor")

    async def stop(self) -> None:
        self._stopping = True
        if self._watch is not None:
            self._watch.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._watch
        if self.bridge is not None:
            await self.bridge.stop()
            self.bridge = None
        await self._stop_process()
        if self._drain is not None:
            self._drain.cancel()

    def inject(self, line: str) -> None:
        """A fault line for the plant (`restart plc 2`, `drop robot 1`); only for a plant this service started."""
        if self.proc is None or self.proc.stdin is None:
            raise PlantProcessError("this service did not start the simulated plant (adopted): no fault line")
        self.proc.stdin.write(line.encode() + b"\n")

    # ------------------------------------------------------------------ the process
    def _command(self) -> list[str]:
        state = self.state_dir
        if state is None:  # no state folder: one temporary one for the service's life, kept across restarts
            if self._tmp is None:
                import tempfile

                self._tmp = Path(tempfile.mkdtemp(prefix="sim-plant-"))
            state = self._tmp / "state"
        out = state / "sim-plant-config"
        p = self.ports
        cmd = [sys.executable, "-m", "plant_bridge.devices.sim", "--write-config", str(out),
               "--config", str(self.cell.config_dir), "--time-scale", repr(self.clock.time_scale),
               "--state", str(state), "--ports", ",".join(str(x) for x in p.listed()),
               "--clock", ":".join(repr(x) for x in self.clock.reference()),
               "--orphan-grace", repr(ORPHAN_GRACE_S), "--nice", str(PLANT_NICE),
               "--log-level", logging.getLevelName(logging.getLogger().getEffectiveLevel())]
        return cmd

    async def _spawn(self) -> None:
        cmd = self._command()
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"
        self.proc = await asyncio.create_subprocess_exec(
            *cmd, stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, stderr=None, env=env,
            start_new_session=True)  # a Ctrl-C reaches the service, which stops the plant in order
        self.pid = self.proc.pid
        self.starts += 1
        assert self.proc.stdout is not None
        try:
            line = await asyncio.wait_for(self.proc.stdout.readline(), timeout=READY_TIMEOUT_S)
        except TimeoutError:
            line = b""
        text = line.decode(errors="replace").strip()
        if not text.startswith("ready "):
            await self._stop_process()
            raise PlantProcessError(f"the simulated plant did not start (said {text!r}; its log is above)")
        self._config_dir = Path(text.split(" ", 1)[1])
        self._drain = asyncio.create_task(self._drain_stdout(self.proc), name="sim-plant-stdout")
        log.info("simulated plant: pid %d, ports %s", self.proc.pid, self.ports)

    async def _drain_stdout(self, proc: asyncio.subprocess.Process) -> None:
        assert proc.stdout is not None
        while True:
            line = await proc.stdout.readline()
            if not line:
                return
            log.info("simulated plant: %s", line.decode(errors="replace").rstrip())

    async def _wait_exit(self) -> int | None:
        if self.proc is not None:
            return await self.proc.wait()
        while self.pid is not None and pid_alive(self.pid):  # adopted: not our child, so poll
            await asyncio.sleep(0.2)
        return None

    async def _supervise(self) -> None:
        while not self._stopping:
            code = await self._wait_exit()
            if self._stopping:
                return
            self._event("alarm", f"the simulated plant (pid {self.pid}) stopped (exit code {code}); starting it "
                                 "again on its state", "plant-died")
            self.proc, self.adopted = None, None
            delay = 0.5
            while not self._stopping:
                try:
                    await self._spawn()
                    break
                except (PlantProcessError, OSError) as e:
                    self._event("alarm", f"the simulated plant does not start again: {e}; retrying",
                                "plant-restart-failed")
                    await asyncio.sleep(delay)
                    delay = min(delay * 2.0, 10.0)
            self._event("info", f"the simulated plant is back (pid {self.pid})", "plant-restarted")

    async def _stop_process(self) -> None:
        proc = self.proc
        if proc is not None and proc.returncode is None:
            try:
                if proc.stdin is not None:
                    proc.stdin.write(b"stop\n")
                    await proc.stdin.drain()
                    proc.stdin.close()
            except (ConnectionError, RuntimeError):
                pass
            try:
                await asyncio.wait_for(proc.wait(), timeout=15.0)
            except TimeoutError:
                log.warning("simulated plant: no clean stop in 15 s; killing it")
                proc.kill()
                await proc.wait()
        elif proc is None and self.pid is not None and pid_alive(self.pid):  # adopted: not our child
            await asyncio.to_thread(terminate, self.pid, 15.0)
        if self._tmp is not None:
            import shutil

            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def _event(self, level: str, message: str, code: str) -> None:
        log.log(logging.WARNING if level != "info" else logging.INFO, "%s", message)
        if self.bus is not None:
            try:
                self.bus.event(level, message, code=code, source="sim-plant")
            except Exception:  # noqa: BLE001 - a closing session: the log has it
                pass
