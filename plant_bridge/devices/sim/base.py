"""The logic of one simulated device, apart from the protocol that reaches it.

A `SimDevice` executes commands (`execute`) and keeps its signals up to date (`run`);
every signal it publishes goes to its sinks (the protocol server in front of it: OPC UA
for the PLC and the SCADA, the line protocol for the robot). The server runs commands
one at a time, in arrival order, as a real controller does, each through `run_command`:
the device's retentive journal (`devices.sim.journal`) answers an id it has finished
with the earlier result, and resumes one a dead plant left running (`self.resume` holds
the progress it reached; `self.cmd_id` names the command being executed).
"""

from __future__ import annotations

import asyncio
import logging
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

from plant_bridge.clock import SimClock
from plant_bridge.devices.sim.journal import CommandJournal
from plant_bridge.errors import DeviceError

__all__ = ["SimDevice", "SignalSink"]

SignalSink = Callable[[str, Any, float], None]  # (signal, value, when: simulation unix seconds)
log = logging.getLogger(__name__)


class SimDevice(ABC):
    name: str = "device"

    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self.sinks: list[SignalSink] = []
        self.values: dict[str, Any] = {}  # the latest value of every signal, for a client that syncs
        self.commands_done = 0
        self.executing: str | None = None
        self.journal = CommandJournal()  # the plant's servers give every device the retentive one
        self.cmd_id: str | None = None  # the command being executed
        self.resume: dict[str, Any] | None = None  # its progress before the plant died (None: a fresh start)

    @abstractmethod
    async def execute(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        """Carry out one command; return what was applied. Raise DeviceError to refuse it."""

    async def run(self) -> None:
        """The device's own activity besides commands (signal publishing, physics)."""
        await asyncio.Event().wait()

    async def run_command(self, cmd_id: str, verb: str, args: dict[str, Any]) -> tuple[bool, Any]:
        """(ok, applied or reason) of one command, executed at most once for its id."""
        entry = self.journal.lookup(self.name, cmd_id)
        if entry is not None and entry.state != "running":
            return entry.state == "done", entry.result
        resume = (entry.progress or {}) if entry is not None else None
        self.journal.begin(self.name, cmd_id, verb, args)
        self.cmd_id, self.resume, self.executing = cmd_id, resume, verb
        try:
            applied = await self.execute(verb, args)
            ok, result = True, applied
        except DeviceError as e:
            ok, result = False, e.message
        except Exception as e:  # noqa: BLE001 - a controller never dies on one command
            log.exception("%s %s", self.name, verb)
            ok, result = False, f"internal error: {e}"
        finally:
            self.cmd_id, self.resume, self.executing = None, None, None
        self.commands_done += 1
        self.journal.finish(self.name, cmd_id, ok, result)
        return ok, result

    def note_progress(self, progress: dict[str, Any]) -> None:
        """Keep how far the running command got (retentive: a restarted plant resumes from here)."""
        if self.cmd_id is not None:
            self.journal.progress(self.name, self.cmd_id, progress)

    def record(self, kind: str, shoe_id: str | None, detail: str | None = None, amount: float | None = None) -> None:
        """Count something the device physically did to a shoe, in its own journal."""
        self.journal.record(self.name, kind, shoe_id, self.cmd_id, detail, amount)

    def publish(self, signal: str, value: Any, ts: float | None = None) -> None:
        """Send one signal's value to the sinks, stamped `ts` (the time it was sampled; now if not given: a
        scan stamps all it sends with its one time, so that a client pairs the values of one scan)."""
        self.values[signal] = value
        when = self.clock.now() if ts is None else float(ts)
        for sink in list(self.sinks):
            sink(signal, value, when)

    def refuse(self, command: str, message: str) -> DeviceError:
        return DeviceError(self.name, command, message)

    def close(self) -> None:
        """Detach from shared state (the floor) before the device is dropped."""
        self.sinks.clear()
