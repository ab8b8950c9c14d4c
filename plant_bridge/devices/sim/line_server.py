"""The simulated robot controller's line: macro commands in, status out, one line a message.

The paper's cell controller talks to the robot over a serial line; here the line is TCP, as
behind a serial device server (one peer at a time: a new connection takes the line over).
ASCII, one message per line ending in `\\n`; the payload after the keyword is JSON.

    bridge -> robot                         robot -> bridge
    CMD <id> <verb> <json args>             ACK <id>                 queued
                                            DONE <id> <json applied> carried out
                                            FAIL <id> <json reason>  refused or failed
    QUERY <id>                              DONE / FAIL as above, BUSY <id> (queued or running),
                                            or UNKNOWN <id> (never received: send it again)
    SYNC                                    STAT <signal> <json value> for every signal, then SYNCED
    PING                                    PONG
                                            STAT <signal> <json value>  whenever a status changes
                                            ERR <json reason>        a line it could not read

`<id>` is the cell's id for one command ([A-Za-z0-9._-]{1,128}; the cell controller's `cmd_id`).
The controller keeps running a command when the line drops, and keeps every result in its
retentive journal (`devices.sim.journal`), so a bridge that reconnects asks QUERY for what it
was waiting for, and a command sent again under the same id (by a restarted cell) is answered
with its first result instead of being carried out twice. A command the controller was running
when it lost power is UNKNOWN to QUERY (send it again) and is resumed where it stopped.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import time
from typing import Any

from plant_bridge.devices.sim.base import SimDevice
from plant_bridge.tasks import cancel_and_wait

__all__ = ["RobotLineServer", "ID_RE"]

log = logging.getLogger(__name__)
ID_RE = re.compile(r"[A-Za-z0-9._-]{1,128}")


class RobotLineServer:
    def __init__(self, device: SimDevice, host: str, port: int) -> None:
        self.device = device
        self.host = host
        self.port = port
        self.url = f"tcp://{host}:{port}"
        self._server: asyncio.base_events.Server | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._queue: asyncio.Queue[tuple[str, str, dict[str, Any]]] = asyncio.Queue()
        self._known: set[str] = set()  # queued or running in this power cycle
        self._tasks: list[asyncio.Task[None]] = []
        self._refuse_until = 0.0
        self.connections = 0

    async def start(self) -> None:
        self.device.sinks.append(self._on_signal)
        self._server = await asyncio.start_server(self._serve, self.host, self.port, reuse_address=True)
        self._tasks = [
            asyncio.create_task(self._commands(), name="robot-line-commands"),
            asyncio.create_task(self.device.run(), name="sim-robot"),
        ]
        log.info("simulated robot line on %s", self.url)

    async def stop(self) -> None:
        if self._on_signal in self.device.sinks:
            self.device.sinks.remove(self._on_signal)
        await cancel_and_wait(self._tasks)
        self._drop_peer()
        if self._server is not None:
            self._server.close()
            try:
                await asyncio.wait_for(self._server.wait_closed(), 2.0)
            except (TimeoutError, Exception):  # noqa: BLE001
                pass
            self._server = None

    def has_peer(self) -> bool:
        return self._writer is not None and not self._writer.is_closing()

    def drop(self, down_s: float) -> None:
        """Cut the line (fault injection): the peer is disconnected and refused for `down_s` wall seconds."""
        self._refuse_until = time.monotonic() + down_s
        self._drop_peer()

    def _drop_peer(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    # ------------------------------------------------------------------ the line
    def _send(self, line: str) -> None:
        w = self._writer
        if w is None or w.is_closing():
            return
        w.write(line.encode() + b"\n")

    def _on_signal(self, signal: str, value: Any, _ts: float) -> None:
        self._send(f"STAT {signal} {json.dumps(value)}")

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if time.monotonic() < self._refuse_until:
            writer.close()
            return
        self._drop_peer()  # one peer a line
        self._writer = writer
        self.connections += 1
        try:
            while True:
                raw = await reader.readline()
                if not raw:
                    break
                if writer is not self._writer:
                    break
                self._handle(raw.decode(errors="replace").strip())
                await writer.drain()
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            if self._writer is writer:
                self._writer = None
            writer.close()

    def _handle(self, line: str) -> None:
        if not line:
            return
        word, _, rest = line.partition(" ")
        if word == "PING":
            self._send("PONG")
        elif word == "SYNC":
            for signal, value in list(self.device.values.items()):
                self._send(f"STAT {signal} {json.dumps(value)}")
            self._send("SYNCED")
        elif word == "QUERY":
            cid = rest.strip()
            done = self._result_line(cid)
            if done is not None:
                self._send(done)
            elif cid in self._known:
                self._send(f"BUSY {cid}")
            else:
                self._send(f"UNKNOWN {cid}")
        elif word == "CMD":
            self._command(rest)
        else:
            self._send(f"ERR {json.dumps(f'unknown message {word!r}; known: CMD, QUERY, SYNC, PING')}")

    def _command(self, rest: str) -> None:
        parts = rest.split(" ", 2)
        if len(parts) < 2 or not ID_RE.fullmatch(parts[0]):
            self._send(f"ERR {json.dumps('a command is: CMD <id> <verb> <json args>')}")
            return
        cid, verb = parts[0], parts[1]
        try:
            args = json.loads(parts[2]) if len(parts) > 2 and parts[2].strip() else {}
            if not isinstance(args, dict):
                raise ValueError("the arguments must be a JSON object")
        except ValueError as e:
            self._finish(cid, f"FAIL {cid} {json.dumps(f'bad arguments: {e}')}")
            return
        done = self._result_line(cid)
        if done is not None:
            self._send(done)  # sent twice: answer again, run once
            return
        if cid in self._known:
            self._send(f"BUSY {cid}")
            return
        self._known.add(cid)
        self._queue.put_nowait((cid, verb, args))
        self._send(f"ACK {cid}")

    async def _commands(self) -> None:
        while True:
            cid, verb, args = await self._queue.get()
            ok, result = await self.device.run_command(cid, verb, args)
            self._finish(cid, _line(cid, ok, result))

    def _result_line(self, cid: str) -> str | None:
        """The DONE/FAIL line of a command the journal holds as finished, else None."""
        entry = self.device.journal.finished(self.device.name, cid)
        if entry is None:
            return None
        return _line(cid, entry.state == "done", entry.result)

    def _finish(self, cid: str, line: str) -> None:
        self._known.discard(cid)
        self._send(line)


def _line(cid: str, ok: bool, result: Any) -> str:
    return f"{'DONE' if ok else 'FAIL'} {cid} {json.dumps(result)}"
