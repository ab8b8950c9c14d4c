"""The robot controller on the cell's Zenoh side: macro commands over its line, modules by FTP.

Every robot command on `P/cmd/robot/<verb>` but `upload` is one `CMD <id> <verb> <json>`
line (the protocol is documented in `devices.sim.line_server`); every `STAT` line is put on
`P/io/robot/<signal>`. `upload` {"module", "text"} stores `<module>.mod` on the controller
by FTP, reads it back and compares it byte for byte, then has the controller `load` it.

A dropped line is reconnected with backoff; the controller keeps running, so after the
re-sync (`SYNC`, every status again) the adapter asks `QUERY <id>` for the command it was
waiting for, and sends it again only if the controller never received it.
"""

from __future__ import annotations

import asyncio
import ftplib
import io
import itertools
import json
import logging
import re
import secrets
import time
from dataclasses import dataclass
from typing import Any

from plant_bridge.devices.live.config import BridgeTiming, RobotLineConfig
from plant_bridge.devices.live.link import LinkedDevice, LinkLost
from plant_bridge.errors import DeviceError
from plant_bridge.session import Bus

__all__ = ["RobotLineAdapter", "ftp_upload"]

log = logging.getLogger(__name__)
_MODULE_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}")


@dataclass
class _Pending:
    verb: str
    args: dict[str, Any]
    future: asyncio.Future[tuple[bool, Any]]


def ftp_upload(cfg: RobotLineConfig, filename: str, data: bytes, timeout_s: float = 10.0) -> int:
    """Store `data` as `filename`, read it back and compare; return the bytes stored (blocking)."""
    with ftplib.FTP() as ftp:
        ftp.connect(cfg.ftp_host, cfg.ftp_port, timeout=timeout_s)
        ftp.login(cfg.ftp_user, cfg.ftp_password)
        if cfg.ftp_dir not in ("", "/"):
            ftp.cwd(cfg.ftp_dir)
        ftp.storbinary(f"STOR {filename}", io.BytesIO(data))
        back = io.BytesIO()
        ftp.retrbinary(f"RETR {filename}", back.write)
    if back.getvalue() != data:
        raise DeviceError("robot", "upload", f"{filename} read back differs from what was sent "
                                             f"({len(back.getvalue())} of {len(data)} bytes)")
    return len(data)


class RobotLineAdapter(LinkedDevice):
    name = "robot"

    def __init__(self, bus: Bus, config: RobotLineConfig, timing: BridgeTiming) -> None:
        super().__init__(bus, timing, config.endpoint)
        self.config = config
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._pending: dict[str, _Pending] = {}
        self._ids = itertools.count(1)
        self._nonce = secrets.token_hex(3)
        self._synced = asyncio.Event()
        self._last_rx = 0.0
        self._read_task: asyncio.Task[None] | None = None
        self.uploads = 0
        self.resent = 0

    # ------------------------------------------------------------------ the line
    async def connect(self) -> None:
        self._reader, self._writer = await asyncio.open_connection(self.config.host, self.config.port)
        self._synced.clear()
        self._last_rx = time.monotonic()
        self._read_task = asyncio.create_task(self._read_loop(self._reader), name="robot-line-reader")
        self._send("SYNC")
        synced = asyncio.ensure_future(self._synced.wait())
        try:
            await asyncio.wait({self._read_task, synced}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            synced.cancel()
        if not self._synced.is_set():
            raise LinkLost("the controller closed the line during the re-sync")
        for cid in list(self._pending):
            self._send(f"QUERY {cid}")  # what became of the command the bridge waited for?

    async def serve(self) -> None:
        assert self._read_task is not None
        while True:
            try:
                await asyncio.wait_for(asyncio.shield(self._read_task), timeout=self.config.ping_s)
            except TimeoutError:
                pass
            if self._read_task.done():
                exc = self._read_task.exception()
                raise LinkLost(str(exc) if exc else "the controller closed the line")
            if time.monotonic() - self._last_rx > 3.0 * self.config.ping_s:
                raise LinkLost(f"no answer to PING for {3.0 * self.config.ping_s:.1f} s")
            self._send("PING")

    async def disconnect(self) -> None:
        if self._read_task is not None:
            self._read_task.cancel()
            try:
                await self._read_task
            except (asyncio.CancelledError, Exception):  # noqa: BLE001
                pass
            self._read_task = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        self._synced.clear()

    def _send(self, line: str) -> None:
        if self._writer is None or self._writer.is_closing():
            return
        self._writer.write(line.encode() + b"\n")

    async def _read_loop(self, reader: asyncio.StreamReader) -> None:
        while True:
            raw = await reader.readline()
            if not raw:
                return
            self._last_rx = time.monotonic()
            self._handle(raw.decode(errors="replace").rstrip("\r\n"))

    def _handle(self, line: str) -> None:
        word, _, rest = line.partition(" ")
        if word == "STAT":
            signal, _, value = rest.partition(" ")
            try:
                self.publish(signal, json.loads(value) if value else None)
            except ValueError:
                log.warning("robot: bad status line %r", line)
        elif word in ("DONE", "FAIL"):
            cid, _, payload = rest.partition(" ")
            p = self._pending.get(cid)
            if p is not None and not p.future.done():
                try:
                    result = json.loads(payload) if payload else None
                except ValueError:
                    result = payload
                p.future.set_result((word == "DONE", result))
        elif word == "UNKNOWN":
            p = self._pending.get(rest.strip())
            if p is not None:
                self.resent += 1
                self._send(f"CMD {rest.strip()} {p.verb} {json.dumps(p.args)}")
        elif word == "SYNCED":
            self._synced.set()
        elif word == "ERR":
            self.bus.event("warning", f"robot line: {rest}", code="line-error", source=self.name)
        # ACK, BUSY, PONG: the line is alive (_last_rx), nothing else to do

    # ------------------------------------------------------------------ commands
    async def _line_command(self, verb: str, args: dict[str, Any], cid: str | None = None) -> Any:
        """One command over the line under `cid` (the cell's cmd_id: the controller runs an id once)."""
        cid = cid or f"{self._nonce}.{next(self._ids)}"
        fut: asyncio.Future[tuple[bool, Any]] = asyncio.get_running_loop().create_future()
        self._pending[cid] = _Pending(verb, args, fut)
        try:
            if self._writer is not None and self._synced.is_set():
                self._send(f"CMD {cid} {verb} {json.dumps(args)}")
            # else: the next connection's QUERY finds it UNKNOWN and sends it
            ok, result = await fut
        finally:
            self._pending.pop(cid, None)
        if not ok:
            raise DeviceError(self.name, verb, str(result))
        return result

    async def execute(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        if command == "upload":
            return await self._upload(args)
        result = await self._line_command(command, args, self.cmd_id)
        return dict(result) if isinstance(result, dict) else {"value": result}

    async def _upload(self, args: dict[str, Any]) -> dict[str, Any]:
        name, text = args.get("module"), args.get("text")
        if not isinstance(name, str) or not _MODULE_NAME.fullmatch(name) or not isinstance(text, str):
            raise DeviceError(self.name, "upload", "module (a RAPID identifier) and text (RAPID) are required")
        data = text.encode("utf-8")
        attempt = 0
        while True:
            try:
                size = await asyncio.to_thread(ftp_upload, self.config, f"{name}.mod", data)
                break
            except (OSError, EOFError, ftplib.Error) as e:
                if not self.link_up.is_set():  # the controller is down (restarting, its line lost): the upload
                    await self.link_up.wait()  # waits for it, as a command over the line does, and is not counted
                    continue
                attempt += 1
                if attempt >= 3:
                    raise DeviceError(self.name, "upload", f"FTP to {self.config.ftp_host}:{self.config.ftp_port} "
                                                           f"failed {attempt} times: {e}") from None
                self.bus.event("warning", f"robot upload {name}.mod: FTP failed ({e}); retrying", code="ftp-retry",
                               source=self.name)
                await asyncio.sleep(self.timing.reconnect_min_s * 2 ** attempt)
        self.uploads += 1
        loaded = await self._line_command("load", {"module": name})
        points = loaded.get("points") if isinstance(loaded, dict) else None
        return {"module": name, "bytes": size, "verified": True, "points": points}
