"""The plant bridge: one adapter a device, on a Zenoh session of its own.

`--live` runs it against the endpoints of `config/plant.toml`; `--sim` runs the very same
adapters against the simulated plant's process (`devices.sim.process`). Either way every
signal and command crosses the device's own protocol.
"""

from __future__ import annotations

import logging

import zenoh

from plant_bridge.clock import SimClock
from plant_bridge.devices.live.config import PlantConfig, RobotRwsConfig
from plant_bridge.devices.live.link import LinkedDevice
from plant_bridge.devices.live.opcua_adapter import OpcUaPlcAdapter, OpcUaScadaAdapter
from plant_bridge.devices.live.robot_line import RobotLineAdapter
from plant_bridge.devices.live.robot_rws import RobotRwsAdapter
from plant_bridge.keys import Keys
from plant_bridge.session import Bus, open_session, zenoh_config
from twin.cell import Cell

__all__ = ["PlantBridge"]

log = logging.getLogger(__name__)


class PlantBridge:
    """`await bridge.start()` / `await bridge.stop()`."""

    def __init__(self, cell: Cell, clock: SimClock, connect: list[str], config: PlantConfig,
                 session: zenoh.Session | None = None) -> None:
        self.cell = cell
        self.clock = clock
        self.connect = connect
        self.config = config
        self.session = session  # the service's own, when given (so every peer of the service hears the bridge)
        self._own_session = session is None
        self.bus: Bus | None = None
        self.devices: list[LinkedDevice] = []

    def device(self, name: str) -> LinkedDevice:
        for d in self.devices:
            if d.name == name:
                return d
        raise KeyError(name)

    async def start(self) -> None:
        if self.session is None:
            self.session = open_session(zenoh_config(self.cell.zenoh, listen=[], connect=self.connect, mode="peer"))
        keys = Keys.for_cell(self.cell.prefix, self.cell.cell_id)
        self.bus = Bus(self.session, keys, self.clock, source="plant-bridge")
        cfg = self.config
        robot: LinkedDevice
        if isinstance(cfg.robot, RobotRwsConfig):
            robot = RobotRwsAdapter(self.bus, cfg.robot, cfg.timing)
        else:
            robot = RobotLineAdapter(self.bus, cfg.robot, cfg.timing)
        self.devices = [
            robot,
            OpcUaPlcAdapter(self.bus, cfg.plc, cfg.timing),
            OpcUaScadaAdapter(self.bus, cfg.scada, cfg.timing),
        ]
        for d in self.devices:
            await d.start()
        how = "RWS" if isinstance(cfg.robot, RobotRwsConfig) else \
            f"line, FTP {cfg.robot.ftp_host}:{cfg.robot.ftp_port}"
        log.info("plant bridge: robot %s (%s), plc %s, scada %s", cfg.robot.endpoint, how, cfg.plc.endpoint,
                 cfg.scada.endpoint)

    async def stop(self) -> None:
        for d in self.devices:
            await d.stop()
        self.devices = []
        if self.bus is not None:
            self.bus.close()
        if self.session is not None and self._own_session:
            self.session.close()
            self.session = None
