"""The simulated plant's servers: PLC and SCADA over OPC UA, the robot's line and FTP.

One floor (the physical truth) and one physics (FMUs) behind them, as in the real cell.
Ports are free loopback ports unless given. `plant_config()` is `config/plant.toml` with
these endpoints, so the bridge that connects is configured exactly as for a real plant.
Fault injection for tests: `restart_plc(down_s)` (a power cycle: the server goes away and
comes back with its set points lost), `drop_robot_line(down_s)` (the line is cut).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

from plant_bridge.clock import SimClock
from plant_bridge.devices.live.config import OpcUaDeviceConfig, PlantConfig, RobotRwsConfig
from plant_bridge.devices.sim.floor import Floor
from plant_bridge.devices.sim.ftp_server import ModuleFtpServer
from plant_bridge.devices.sim.journal import CommandJournal
from plant_bridge.devices.sim.line_server import RobotLineServer
from plant_bridge.devices.sim.opcua_server import DeviceSecurity, OpcUaDeviceServer
from plant_bridge.devices.sim.plc import SimPlc
from plant_bridge.devices.sim.robot import SimRobot
from plant_bridge.devices.sim.rws_server import SimRwsServer
from plant_bridge.devices.sim.scada import SimScada
from twin.cell import Cell
from twin.fmu import PlantCommandError, PlantPhysics
from twin.robot import load_robot
from twin.taught import TaughtPositions

__all__ = ["SimServers", "SimPorts", "free_port"]

log = logging.getLogger(__name__)


def free_port(host: str = "127.0.0.1") -> int:
    return free_ports(1, host)[0]


def free_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """`n` distinct free ports: every socket is held until all are chosen (one at a time, the system may hand
    out a port it just released again: two servers of the plant then race for it)."""
    with contextlib.ExitStack() as stack:
        ports = []
        for _ in range(n):
            s = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_STREAM))
            s.bind((host, 0))
            ports.append(int(s.getsockname()[1]))
        return ports


@dataclass(frozen=True)
class SimPorts:
    plc: int = 0  # 0: a free port
    scada: int = 0
    robot_line: int = 0
    robot_ftp: int = 0
    robot_rws: int = 0  # the robot's Robot Web Services (served when plant.toml's [robot] protocol is "rws")

    def resolved(self) -> SimPorts:
        given = self.listed()
        fresh = iter(p for p in free_ports(2 * len(given)) if p not in given)
        return SimPorts(*(p or next(fresh) for p in given))

    def listed(self) -> list[int]:
        return [self.plc, self.scada, self.robot_line, self.robot_ftp, self.robot_rws]


def _pinned(cfg: OpcUaDeviceConfig, server: OpcUaDeviceServer | None) -> OpcUaDeviceConfig:
    """The bridge's config of a simulated device, pinned to its certificate when it has one."""
    if server is None or server.cert_path is None:
        return cfg
    return replace(cfg, server_certificate=server.cert_path)


class SimServers:
    def __init__(self, cell: Cell, clock: SimClock, template: PlantConfig, floor: Floor,
                 modules_dir: Path | None = None, ports: SimPorts | None = None, host: str = "127.0.0.1",
                 journal: CommandJournal | None = None, pki_dir: Path | None = None) -> None:
        self.cell = cell
        # the simulated devices' own certificates (`<pki_dir>/<device>/own/`), when plant.toml secures their links
        self.pki_dir = pki_dir
        self.journal = journal if journal is not None else CommandJournal()  # retentive when given a file
        self.clock = clock
        self.template = template
        self.floor = floor
        self.host = host
        self.ports = (ports or SimPorts()).resolved()
        self._tmp = tempfile.TemporaryDirectory(prefix="robot-modules-") if modules_dir is None else None
        self.modules_dir = Path(modules_dir) if modules_dir is not None else Path(self._tmp.name)  # type: ignore
        self.physics: PlantPhysics | None = None
        self.plc_server: OpcUaDeviceServer | None = None
        self.scada_server: OpcUaDeviceServer | None = None
        self.line: RobotLineServer | None = None
        self.ftp: ModuleFtpServer | None = None
        self.rws: SimRwsServer | None = None
        self.robot: SimRobot | None = None
        self.plc: SimPlc | None = None
        self.scada: SimScada | None = None
        self._faults: list[asyncio.Task[None]] = []

    def _security(self, cfg: OpcUaDeviceConfig) -> DeviceSecurity | None:
        """A device that plant.toml secures offers only that Basic256Sha256 endpoint, and wants its user."""
        if cfg.security == "none":
            return None
        if self.pki_dir is None:
            self._pki_tmp = tempfile.TemporaryDirectory(prefix="sim-pki-")
            self.pki_dir = Path(self._pki_tmp.name)
        pki = self.pki_dir
        return DeviceSecurity(pki / cfg.name, mode=cfg.security,
                              users={cfg.user: cfg.password} if cfg.user else {})

    def plant_config(self) -> PlantConfig:
        """`plant.toml`'s node-id maps with the endpoints of these servers."""
        t, p, h = self.template, self.ports, self.host
        robot = (t.robot.with_url(f"http://{h}:{p.robot_rws}") if isinstance(t.robot, RobotRwsConfig)
                 else t.robot.with_ports(p.robot_line, p.robot_ftp, host=h))
        return replace(t, plc=_pinned(t.plc.with_endpoint(f"opc.tcp://{h}:{p.plc}/plc/"), self.plc_server),
                       scada=_pinned(t.scada.with_endpoint(f"opc.tcp://{h}:{p.scada}/scada/"), self.scada_server),
                       robot=robot)

    async def start(self) -> None:
        self.physics = self._physics()  # builds the FMUs on first use (cached)
        robot = load_robot(self.cell)
        taught = TaughtPositions(self.cell, robot)
        self.robot = SimRobot(self.clock, self.floor, self.cell, robot, taught, self.modules_dir,
                              true_radius_mm=self._true_radius_mm)
        self.plc = SimPlc(self.clock, self.floor, self.cell, self.physics)
        self.scada = SimScada(self.clock, self.floor, line_delay_s=float(self.cell.sim.get("line_delay_s", 4.0)))
        for dev in (self.robot, self.plc, self.scada):
            dev.journal = self.journal
        rc = self.template.robot
        if isinstance(rc, RobotRwsConfig):  # the controller's Robot Web Services (its files, RAPID, I/O)
            self.rws = SimRwsServer(self.robot, self.host, self.ports.robot_rws, rc.user, rc.password,
                                    rc.rws_version)
            await self.rws.start()
        else:  # the controller's line and its FTP server
            self.ftp = ModuleFtpServer(self.modules_dir, self.host, self.ports.robot_ftp, rc.ftp_user,
                                       rc.ftp_password)
            self.ftp.start()
            self.line = RobotLineServer(self.robot, self.host, self.ports.robot_line)
            await self.line.start()
        self.plc_server = OpcUaDeviceServer(self.plc, self.host, self.ports.plc, "BrushingMachinePLC",
                                            self._security(self.template.plc))
        self.scada_server = OpcUaDeviceServer(self.scada, self.host, self.ports.scada, "IppScada",
                                              self._security(self.template.scada))
        await asyncio.gather(self.plc_server.start(), self.scada_server.start())
        robot = self.rws.url if self.rws is not None else f"line {self.line.url}, FTP {self.ftp.url}"  # type: ignore
        log.info("simulated plant: plc %s, scada %s, robot %s", self.plc_server.url, self.scada_server.url, robot)

    def _physics(self) -> PlantPhysics:
        """The plant's physics, from what the floor retained when there is such (a restarted plant).

        The shoes in the storages dry on for the simulation time the plant was down.
        """
        kept = self.floor.retained.get("physics")
        if not kept:
            return PlantPhysics(self.cell)
        try:
            physics = PlantPhysics(self.cell, retained=kept)
        except PlantCommandError as e:
            log.warning("simulated plant: its retained state is unusable (%s); starting from new", e)
            return PlantPhysics(self.cell)
        try:
            down_s = self.clock.now() - float(self.floor.retained.get("physics_ts", self.clock.now()))
        except (TypeError, ValueError):
            down_s = 0.0
        if 0.0 < down_s < math.inf:
            physics.rest(down_s)
        log.info("simulated plant: restored its physics at t=%.1f s, %.1f s after it was kept", physics.time_s,
                 max(0.0, down_s))
        return physics

    def _true_radius_mm(self, tool: str) -> float:
        """The felt's real radius, as the physics wears it (what a probe or a contact meets)."""
        assert self.physics is not None
        return float(self.physics.signals().get(f"{tool}.radius_mm", self.cell.tool(tool).radius_mm))

    async def stop(self) -> None:
        for t in self._faults:
            t.cancel()
        # an OPC UA server takes about a second to stop: stop them side by side
        await asyncio.gather(*(s.stop() for s in (self.plc_server, self.scada_server, self.line, self.rws)
                               if s is not None))
        if self.ftp is not None:
            self.ftp.stop()
        for dev in (self.robot, self.plc, self.scada):
            if dev is not None:
                dev.close()
        if self.physics is not None:
            self.physics.close()
        if self._tmp is not None:
            self._tmp.cleanup()

    # ------------------------------------------------------------------ faults
    def restart_plc(self, down_s: float = 1.0) -> None:
        """Power-cycle the PLC: its OPC UA server stops, and starts again after `down_s` wall seconds."""
        self._faults.append(asyncio.create_task(self._restart_plc(down_s), name="fault-plc-restart"))

    async def _restart_plc(self, down_s: float) -> None:
        assert self.plc_server is not None and self.plc is not None
        log.warning("fault: PLC restart (%.1f s down)", down_s)
        await self.plc_server.stop()
        self.plc = self.plc.restarted()
        self.plc.journal = self.journal  # retentive memory survives the power cycle
        await asyncio.sleep(down_s)
        self.plc_server = OpcUaDeviceServer(self.plc, self.host, self.ports.plc, "BrushingMachinePLC",
                                            self._security(self.template.plc))
        await self.plc_server.start()
        log.warning("fault: PLC back on %s", self.plc_server.url)

    def drop_robot_line(self, down_s: float = 1.0) -> None:
        """Cut the robot's line for `down_s` wall seconds (the controller goes on with its command)."""
        assert self.line is not None
        log.warning("fault: robot line cut (%.1f s)", down_s)
        self.line.drop(down_s)
