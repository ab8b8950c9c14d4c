"""The `Device` contract that the simulated and the live PLC, robot and SCADA all implement.

A device (or its adapter) owns `P/io/<name>/**` and listens on `P/cmd/<name>/*`. Each
command carries a `cmd_id`; when the device has carried it out (or failed to) it puts
`P/io/<name>/ack` = `{"cmd_id", "command", "ok", "error", "applied"}`, where `applied`
is what was actually done (a clipped set point, the storage used ...).
Commands run one at a time in arrival order; a command for an unknown verb is refused.

Exactly once: the `cmd_id` is the cell controller's name for one action of one shoe and
stays the same when the command is sent again (a retry, or a restarted cell resuming its
work). A device keeps a retentive journal of the ids it executed and answers a repeated id
with the earlier result instead of acting again; a protocol adapter (`devices.live`) carries
the id to its device unchanged (the robot line's `<id>`, the OPC UA request's `seq`), and
`self.cmd_id` names the command an adapter's `execute` is carrying out.
"""

from __future__ import annotations

import asyncio
import logging
from abc import ABC, abstractmethod
from typing import Any

import msgspec
import zenoh

from plant_bridge.errors import DeviceError
from plant_bridge.messages import Command
from plant_bridge.session import Bus, undeclare
from plant_bridge.tasks import cancel_and_wait

__all__ = ["Device"]

log = logging.getLogger(__name__)


class Device(ABC):
    """One device of the plant. Subclasses implement `execute` and publish their signals."""

    name: str = "device"

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.clock = bus.clock
        self._queue: asyncio.Queue[tuple[str, Command]] = asyncio.Queue()
        self._sub: zenoh.Subscriber | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self.commands_done = 0
        self.cmd_id: str | None = None  # the command `execute` is carrying out

    # ------------------------------------------------------------------ contract
    @abstractmethod
    async def execute(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        """Carry out one command; return what was applied. Raise DeviceError to refuse it."""

    async def run(self) -> None:
        """The device's own activity besides commands (signal publishing, physics)."""
        await asyncio.Event().wait()

    def publish(self, signal: str, value: Any, ts: float | None = None) -> None:
        """Put one signal's value on `P/io/<device>/<signal>`; `ts` the device's own time of it (an OPC UA
        value's SourceTimestamp), else the time it arrived."""
        self.bus.put_io(self.name, signal, value, ts)

    # ------------------------------------------------------------------ life cycle
    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._sub = self.bus.subscribe_async(self.bus.keys.cmd_device(self.name), loop, self._on_command)
        self._tasks = [
            asyncio.create_task(self._command_loop(), name=f"{self.name}-commands"),
            asyncio.create_task(self.run(), name=f"{self.name}-run"),
        ]

    async def stop(self) -> None:
        await cancel_and_wait(self._tasks)
        undeclare(self._sub)

    def _parse_command(self, key: str, kind: str, payload: bytes) -> tuple[str, Command] | None:
        """(command, message) of a put on `P/cmd/<name>/<command>`; a malformed one is refused with an event."""
        if kind != "put":
            return None
        parts = self.bus.keys.split_cmd(key)
        if parts is None:
            return None
        _, command = parts
        try:
            return command, msgspec.json.decode(payload, type=Command)
        except (msgspec.DecodeError, msgspec.ValidationError) as e:
            self.bus.event("warning", f"{self.name}: command {command} refused: {e}", code="bad-command",
                           source=self.name)
            return None

    def _on_command(self, key: str, kind: str, payload: bytes) -> None:
        parsed = self._parse_command(key, kind, payload)
        if parsed is not None:
            self._queue.put_nowait(parsed)

    async def _command_loop(self) -> None:
        while True:
            command, cmd = await self._queue.get()
            self.publish("command", command)
            self.cmd_id = cmd.cmd_id
            try:
                applied = await self.execute(command, dict(cmd.args))
                ok, error = True, None
            except DeviceError as e:
                applied, ok, error = {}, False, e.message
            except asyncio.CancelledError:
                raise
            except Exception as e:  # noqa: BLE001 - a device never dies on one command
                log.exception("%s %s", self.name, command)
                applied, ok, error = {}, False, f"internal error: {e}"
            finally:
                self.cmd_id = None
            self.commands_done += 1
            self.publish("ack", {"cmd_id": cmd.cmd_id, "command": command, "ok": ok, "error": error,
                                 "applied": applied})
            self.publish("command", None)

    def refuse(self, command: str, message: str) -> DeviceError:
        return DeviceError(self.name, command, message)
