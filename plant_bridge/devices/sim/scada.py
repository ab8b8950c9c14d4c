"""The simulated IPP SCADA: the line that brings shoes to the transfer and takes them away.

Commands: `request_shoe` {"shoe_id"} (the line brings it after `line_delay_s`),
`shoe_done` {"shoe_id"} (the finished shoe leaves on the line), `stop_line`, `start_line`.
Signals: `line_running`, `shoe_at_transfer` (shoe id or null), `ready_to_receive`,
`shoes_in`, `shoes_out`, `last_finished`.
"""

from __future__ import annotations

import asyncio
from typing import Any

from plant_bridge.clock import SimClock
from plant_bridge.devices.sim.base import SimDevice
from plant_bridge.devices.sim.floor import Floor

__all__ = ["SimScada"]


class SimScada(SimDevice):
    name = "scada"

    def __init__(self, clock: SimClock, floor: Floor, line_delay_s: float = 4.0) -> None:
        super().__init__(clock)
        self.floor = floor
        self.line_delay_s = line_delay_s
        self.line_running = True
        # the line's queue is physical (the shoes ride on it): kept with the floor, so a restarted plant
        # still brings every shoe the cell asked for (and its counters go on)
        kept = floor.retained.get("scada", {})
        self.shoes_in = int(kept.get("shoes_in", 0))
        self.shoes_out = int(kept.get("shoes_out", 0))
        placed = {floor.transfer, floor.gripper, *floor.finished, *floor.storages.values()}
        self._requested: list[str] = [str(s) for s in kept.get("requested", []) if s not in placed]
        self._wake = asyncio.Event()
        floor.listeners.append(self._on_floor)

    def _retain(self) -> None:
        self.floor.retained["scada"] = {"requested": list(self._requested), "shoes_in": self.shoes_in,
                                        "shoes_out": self.shoes_out}

    def _keep(self) -> None:
        self._retain()
        self.floor.save()

    def close(self) -> None:
        if self._on_floor in self.floor.listeners:
            self.floor.listeners.remove(self._on_floor)

    def _on_floor(self, what: str) -> None:
        if what == "transfer":
            self._wake.set()

    async def execute(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        if command == "request_shoe":
            shoe_id = args.get("shoe_id")
            if not isinstance(shoe_id, str) or not shoe_id:
                raise self.refuse(command, "shoe_id (a string) is required")
            if shoe_id not in self._requested and self.floor.transfer != shoe_id:
                self._requested.append(shoe_id)
                self._keep()
            self._wake.set()
            return {"shoe_id": shoe_id, "queued": len(self._requested)}
        if command == "shoe_done":
            shoe_id = args.get("shoe_id")
            self.shoes_out += 1
            self._keep()
            self.publish("shoes_out", self.shoes_out)
            self.publish("last_finished", shoe_id)
            return {"shoe_id": shoe_id}
        if command in ("stop_line", "start_line"):
            self.line_running = command == "start_line"
            self.publish("line_running", self.line_running)
            self._wake.set()
            return {"line_running": self.line_running}
        raise self.refuse(command, "unknown command; known: request_shoe, shoe_done, stop_line, start_line")

    async def run(self) -> None:
        self.publish("line_running", self.line_running)
        self.publish("shoe_at_transfer", None)
        self.publish("ready_to_receive", True)
        last_at_transfer: str | None = None
        while True:
            if self.floor.transfer != last_at_transfer:
                last_at_transfer = self.floor.transfer
                self.publish("shoe_at_transfer", last_at_transfer)
                self.publish("ready_to_receive", last_at_transfer is None)
            if self.line_running and self.floor.transfer is None and self._requested:
                shoe_id = self._requested[0]  # it stays in the queue until it is at the transfer
                await self.clock.sleep(self.line_delay_s)
                if self._requested and self._requested[0] == shoe_id:
                    self._requested.pop(0)
                self.floor.transfer = shoe_id
                self.shoes_in += 1
                self._retain()
                self.publish("shoes_in", self.shoes_in)
                self.floor.changed("transfer")  # saves the floor with the queue
                continue
            self._wake.clear()
            try:
                await asyncio.wait_for(self._wake.wait(), timeout=1.0)
            except TimeoutError:
                pass
