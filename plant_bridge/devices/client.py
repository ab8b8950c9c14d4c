"""The cell controller's side of the device contract: send a command, await its ack."""

from __future__ import annotations

import asyncio
import itertools
import logging
import secrets
from typing import Any

import msgspec

from plant_bridge.errors import DeviceError, DeviceTimeout
from plant_bridge.messages import Command
from plant_bridge.session import Bus, undeclare

__all__ = ["DeviceClient"]

log = logging.getLogger(__name__)


class _Ack(msgspec.Struct):
    cmd_id: str = ""
    command: str = ""
    ok: bool = False
    error: str | None = None
    applied: dict[str, Any] = {}


class _AckSignal(msgspec.Struct):
    value: _Ack
    ts: float = 0.0


class DeviceClient:
    """Commands to `P/cmd/<device>/<command>`; acks from `P/io/<device>/ack`."""

    def __init__(self, bus: Bus, devices: tuple[str, ...] = ("robot", "plc", "scada"), retries: int = 1) -> None:
        self.bus = bus
        self.devices = devices
        self.retries = retries
        self._ids = itertools.count(1)
        self._nonce = secrets.token_hex(4)  # generated ids never repeat one of an earlier run (device journals)
        self._pending: dict[str, asyncio.Future[_Ack]] = {}
        self._subs: list[Any] = []
        self._loop: asyncio.AbstractEventLoop | None = None

    def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        for dev in self.devices:
            self._subs.append(self.bus.subscribe_async(self.bus.keys.io(dev, "ack"), self._loop, self._on_ack))

    def stop(self) -> None:
        undeclare(*self._subs)
        for fut in self._pending.values():
            if not fut.done():
                fut.cancel()

    def _on_ack(self, key: str, kind: str, payload: bytes) -> None:
        try:
            ack = msgspec.json.decode(payload, type=_AckSignal).value
        except (msgspec.DecodeError, msgspec.ValidationError) as e:
            log.warning("bad ack on %s: %s", key, e)
            return
        fut = self._pending.pop(ack.cmd_id, None)
        if fut is not None and not fut.done():
            fut.set_result(ack)

    async def call(self, device: str, command: str, args: dict[str, Any] | None = None,
                   timeout_s: float = 60.0, retries: int | None = None, cmd_id: str | None = None) -> dict[str, Any]:
        """Send a command and wait (simulation clock) for its ack; retry once on time-out.

        `cmd_id` names the action (the same after a restart: the device carries it out once);
        without it a fresh id is made. A retry goes out under the same id. Returns what the
        device applied; raises DeviceError if it refused, DeviceTimeout if it never answered
        (after the retries): never silently dropped.
        """
        assert self._loop is not None, "DeviceClient.start() first"
        args = dict(args or {})
        retries = self.retries if retries is None else retries
        cmd_id = cmd_id or f"{device[:1]}{self._nonce}.{next(self._ids)}"
        for attempt in range(retries + 1):
            fut: asyncio.Future[_Ack] = self._loop.create_future()
            self._pending[cmd_id] = fut
            self.bus.put(self.bus.keys.cmd(device, command), Command(cmd_id=cmd_id, args=args, ts=self.bus.clock.now()))
            try:
                ack = await asyncio.wait_for(fut, timeout=self.bus.clock.wall(timeout_s) + 2.0)
            except TimeoutError:
                self._pending.pop(cmd_id, None)
                if attempt < retries:
                    self.bus.event("warning", f"{device} {command}: no answer, retrying", code="retry",
                                   source="controller")
                    continue
                raise DeviceTimeout(device, command, timeout_s) from None
            if not ack.ok:
                raise DeviceError(device, command, ack.error or "refused")
            return dict(ack.applied)
        raise DeviceTimeout(device, command, timeout_s)
