"""The simulated SCADA's line queue is physical: a plant that restarts still brings every shoe asked for."""

from __future__ import annotations

import asyncio
from pathlib import Path

from plant_bridge.clock import SimClock
from plant_bridge.devices.sim.floor import Floor
from plant_bridge.devices.sim.scada import SimScada


async def _until(cond, timeout_s: float = 5.0) -> None:  # noqa: ANN001
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not cond():
        assert asyncio.get_running_loop().time() < deadline, "timed out"
        await asyncio.sleep(0.01)


def test_requested_shoes_survive_a_restart_of_the_plant(tmp_path: Path) -> None:
    path = tmp_path / "sim-floor.json"

    async def first() -> None:
        floor = Floor.load(path, 18)
        scada = SimScada(SimClock(1.0), floor, line_delay_s=3600.0)  # the line takes an hour: nothing arrives
        task = asyncio.create_task(scada.run())
        await scada.execute("request_shoe", {"shoe_id": "A-R"})
        await scada.execute("request_shoe", {"shoe_id": "B-R"})
        await asyncio.sleep(0.05)
        task.cancel()  # the plant dies with both shoes on the line, one of them on its way
        assert floor.transfer is None

    async def second() -> list[str]:
        floor = Floor.load(path, 18)  # what the restarted plant finds
        scada = SimScada(SimClock(1000.0), floor, line_delay_s=4.0)
        arrived: list[str] = []
        task = asyncio.create_task(scada.run())
        try:
            for _ in range(2):
                await _until(lambda: floor.transfer is not None)
                arrived.append(floor.transfer)
                floor.transfer = None  # the robot takes it
                floor.changed("transfer")
        finally:
            task.cancel()
        assert scada.shoes_in == 2
        return arrived

    asyncio.run(first())
    assert asyncio.run(second()) == ["A-R", "B-R"]
