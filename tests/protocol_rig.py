"""A rig for the protocol tests: the simulated servers, the plant bridge and a raw Zenoh peer."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Callable
from typing import Any

from plant_bridge.clock import SimClock
from plant_bridge.devices.client import DeviceClient
from plant_bridge.devices.live.bridge import PlantBridge
from plant_bridge.devices.live.config import PlantConfig, load_plant_config
from plant_bridge.devices.sim.floor import Floor
from plant_bridge.devices.sim.servers import SimServers
from plant_bridge.keys import Keys
from plant_bridge.session import Bus
from tests.conftest import PREFIX, free_port, raw_session
from twin.cell import default_config_dir, load_cell


class Rig:
    """`async with Rig(time_scale) as rig`: servers on loopback, the bridge, a client, and what Zenoh saw."""

    def __init__(self, time_scale: float = 200.0, template: PlantConfig | None = None) -> None:
        self.template = template
        self.cell = load_cell()
        self.clock = SimClock(time_scale)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.signals: dict[str, list[Any]] = {}
        self.stamps: dict[str, list[float]] = {}  # the `ts` of every value in `signals`
        self.events: list[dict] = []
        self.lock = threading.Lock()

    async def __aenter__(self) -> Rig:
        self.session = raw_session(listen=[self.endpoint])
        self.subs = [self.session.declare_subscriber(f"{PREFIX}/io/**", self._on_io),
                     self.session.declare_subscriber(f"{PREFIX}/events", self._on_event)]
        self.bus = Bus(self.session, Keys.for_cell(self.cell.prefix, self.cell.cell_id), self.clock, "test")
        self.floor = Floor(storage_count=len(self.cell.storages))
        self.servers = SimServers(self.cell, self.clock, self.template or load_plant_config(default_config_dir()),
                                  self.floor)
        await self.servers.start()
        self.bridge = PlantBridge(self.cell, self.clock, [self.endpoint], self.servers.plant_config())
        await self.bridge.start()
        self.client = DeviceClient(self.bus)
        self.client.start()
        await self.until(lambda: all(self.last(d, "connected") for d in ("robot", "plc", "scada")), 20.0)
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.client.stop()
        await self.bridge.stop()
        await self.servers.stop()
        for s in self.subs:
            s.undeclare()
        self.bus.close()
        self.session.close()

    def _on_io(self, sample: Any) -> None:
        key = str(sample.key_expr)[len(PREFIX) + 4:]
        message = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.signals.setdefault(key, []).append(message["value"])
            self.stamps.setdefault(key, []).append(float(message["ts"]))

    def _on_event(self, sample: Any) -> None:
        with self.lock:
            self.events.append(json.loads(sample.payload.to_bytes()))

    def seen(self, device: str, signal: str) -> list[Any]:
        with self.lock:
            return list(self.signals.get(f"{device}/{signal}", []))

    def last(self, device: str, signal: str, default: Any = None) -> Any:
        values = self.seen(device, signal)
        return values[-1] if values else default

    def codes(self, code: str) -> list[dict]:
        with self.lock:
            return [e for e in self.events if e.get("code") == code]

    async def until(self, cond: Callable[[], bool], timeout: float = 10.0, what: str = "") -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what or cond}")
            await asyncio.sleep(0.02)
