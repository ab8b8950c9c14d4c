"""The plant as the service meets it: `sim` or `live`, each with `await start()` and `await stop()`.

`live` is the plant bridge against `<config>/plant.toml`; `sim` is the simulated plant's own
process, started and supervised by the service, behind the very same bridge.
"""

from __future__ import annotations

from pathlib import Path

import zenoh

from plant_bridge.clock import SimClock
from plant_bridge.devices.live.bridge import PlantBridge
from plant_bridge.devices.live.config import load_plant_config
from plant_bridge.devices.sim.process import RunningPlant, SimPlantProcess
from plant_bridge.session import Bus
from twin.cell import Cell

__all__ = ["open_plant"]


def open_plant(mode: str, cell: Cell, clock: SimClock, connect: list[str], state_dir: Path | None = None,
               session: zenoh.Session | None = None, bus: Bus | None = None,
               adopt: RunningPlant | None = None) -> PlantBridge | SimPlantProcess:
    if mode == "sim":
        return SimPlantProcess(cell, clock, connect, state_dir, session=session, bus=bus, adopt=adopt)
    if mode == "live":
        pki = state_dir / "pki" if state_dir is not None else None  # the cell's own, as its OPC UA server's
        return PlantBridge(cell, clock, connect, load_plant_config(cell.config_dir).with_pki(pki), session=session)
    raise ValueError(f"mode must be 'sim' or 'live', got {mode!r}")
