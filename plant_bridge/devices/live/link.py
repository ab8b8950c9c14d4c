"""What every protocol adapter shares: the link to its device, kept up with backoff.

A `LinkedDevice` is a `Device` on the Zenoh side whose `execute` talks a protocol. Its
`run` keeps the link: `connect()` then `serve()` until the link fails, then `disconnect()`
and a retry after a backoff that doubles from `reconnect_min_s` to `reconnect_max_s`.
Every change of the link is the signal `P/io/<name>/connected` and an event on `P/events`
(an alarm when it drops, info when it is back).

Commands are never dropped: `execute` waits through an outage and carries the command
over the next connection. A command that arrives again (same verb, same arguments) while
the first is still queued or running is a retry of the cell controller's: it is answered
with the first one's outcome, and carried out once.
"""

from __future__ import annotations

import asyncio
import json
import logging
from abc import abstractmethod

from plant_bridge.devices.base import Device
from plant_bridge.devices.live.config import BridgeTiming
from plant_bridge.session import Bus

__all__ = ["LinkedDevice", "LinkLost"]

log = logging.getLogger(__name__)


class LinkLost(ConnectionError):
    """The device's link failed (the reason is the message)."""


class LinkedDevice(Device):
    def __init__(self, bus: Bus, timing: BridgeTiming, endpoint: str) -> None:
        super().__init__(bus)
        self.timing = timing
        self.endpoint = endpoint
        self.link_up = asyncio.Event()
        self.connections = 0
        self.drops = 0
        self._open: dict[tuple[str, str], list[str]] = {}  # (command, args) -> every cmd_id waiting for it
        self._down: asyncio.Event = asyncio.Event()
        self._down.set()

    # ------------------------------------------------------------------ the protocol
    @abstractmethod
    async def connect(self) -> None:
        """Open the link and bring the device's signals up to date (a full re-read)."""

    async def after_connect(self) -> None:
        """Bring the device back to what the cell commanded, before any queued command goes out."""

    @abstractmethod
    async def serve(self) -> None:
        """Return or raise when the link fails."""

    @abstractmethod
    async def disconnect(self) -> None:
        """Close what `connect` opened; never raises."""

    # ------------------------------------------------------------------ the link
    async def run(self) -> None:
        self.publish("connected", False)
        delay = self.timing.reconnect_min_s
        failed_once = False
        while True:
            reason = ""
            try:
                await asyncio.wait_for(self.connect(), timeout=self.timing.connect_timeout_s)
                await self.after_connect()
            except asyncio.CancelledError:
                await self.disconnect()
                raise
            except Exception as e:  # noqa: BLE001 - any failure to connect is retried
                await self.disconnect()
                if not failed_once:
                    self.bus.event("warning", f"{self.name}: cannot reach {self.endpoint}: {_why(e)}; retrying",
                                   code="link-retry", source=self.name)
                    failed_once = True
                await asyncio.sleep(delay)
                delay = min(delay * 2.0, self.timing.reconnect_max_s)
                continue
            self.connections += 1
            delay, failed_once = self.timing.reconnect_min_s, False
            self._down.clear()
            self.link_up.set()
            self.publish("connected", True)
            if self.connections > 1:
                self.bus.event("info", f"{self.name}: link to {self.endpoint} is back", code="link-up",
                               source=self.name)
            try:
                await self.serve()
                reason = "the device closed the link"
            except asyncio.CancelledError:
                self._mark_down()
                await self.disconnect()
                raise
            except Exception as e:  # noqa: BLE001
                reason = _why(e)
            self._mark_down()
            self.drops += 1
            self.publish("connected", False)
            self.bus.event("alarm", f"{self.name}: link to {self.endpoint} lost: {reason}", code="link-down",
                           source=self.name)
            await self.disconnect()
            await asyncio.sleep(delay)

    def _mark_down(self) -> None:
        self.link_up.clear()
        self._down.set()

    async def until_down(self) -> None:
        await self._down.wait()

    # ------------------------------------------------------------------ commands: retries join the first
    def _on_command(self, key: str, kind: str, payload: bytes) -> None:
        parsed = self._parse_command(key, kind, payload)
        if parsed is None:
            return
        command, cmd = parsed
        sig = (command, json.dumps(cmd.args, sort_keys=True, default=str))
        waiting = self._open.get(sig)
        if waiting is not None:
            waiting.append(cmd.cmd_id)
            self.bus.event("info", f"{self.name} {command}: retry {cmd.cmd_id} joins the command in progress",
                           code="retry-joined", source=self.name)
            return
        self._open[sig] = [cmd.cmd_id]
        self._queue.put_nowait((command, cmd))

    async def _command_loop(self) -> None:
        while True:
            command, cmd = await self._queue.get()
            sig = (command, json.dumps(cmd.args, sort_keys=True, default=str))
            self.publish("command", command)
            self.cmd_id = cmd.cmd_id
            try:
                applied = await self.execute(command, dict(cmd.args))
                ok, error = True, None
            except asyncio.CancelledError:
                raise
            except Exception as e:  # noqa: BLE001 - DeviceError, or a failure the adapter could not classify
                message = getattr(e, "message", None) or f"internal error: {e}"
                if not hasattr(e, "message"):
                    log.exception("%s %s", self.name, command)
                applied, ok, error = {}, False, message
            finally:
                self.cmd_id = None
            self.commands_done += 1
            for cmd_id in self._open.pop(sig, [cmd.cmd_id]):
                self.publish("ack", {"cmd_id": cmd_id, "command": command, "ok": ok, "error": error,
                                     "applied": applied})
            self.publish("command", None)


def _why(e: BaseException) -> str:
    text = str(e).strip()
    return f"{type(e).__name__}: {text}" if text else type(e).__name__
