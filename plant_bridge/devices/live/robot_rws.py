"""The robot controller over ABB Robot Web Services (RWS): RobotWare 6, or OmniCore's RWS 2.0.

Chosen with `[robot] protocol = "rws"` in `config/plant.toml` (`url`, `user`, `password` or
`FINISHING_CELL_ROBOT_PASSWORD`, `rws_version` 1 or 2, `poll_s`). Every robot command of the
cell goes over HTTP (aiohttp, one session with Basic authentication):

- `upload` {"module", "text"}: the file service stores `$HOME/<module>.mod`, reads it back and
  compares it, then the task loads it (`loadmod`, replacing an older one);
- `run` {"module", ...}: the program pointer set to the module's procedure, execution started,
  the execution state followed until it stops;
- `take`, `put`, `home`, `probe`: the cell's macro module `cell_macros` on the controller: each
  argument written as RAPID data (`a_<key>`, a record's fields `a_<key>__<field>`), the pointer
  set to the macro's routine, started and followed; its result read back (`result`);
- `tooldata` {"name", "value"}: the PERS tooldata of the system module `cell_tools` written;
- `load` {"module"}: `loadmod` of a file already on the controller.

While connected the adapter polls the joints (`joints`, rad), the execution state (`execution`,
`busy`) and the I/O (`holding` from `diShoeHeld`). A connection that fails (refused, reset, a
timeout) is the link lost: the bridge reconnects with backoff, and a command waiting for the
link goes out when it is back. The two versions differ only in their paths, their JSON and the
content type (`_Paths`).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import aiohttp

from plant_bridge.devices.live.config import BridgeTiming, RobotRwsConfig
from plant_bridge.devices.live.link import LinkedDevice, LinkLost
from plant_bridge.errors import DeviceError
from plant_bridge.session import Bus

__all__ = ["RobotRwsAdapter"]

log = logging.getLogger(__name__)
MACROS = "cell_macros"
TOOLS = "cell_tools"
_MACRO_VERBS = ("take", "put", "home", "probe")
_RAPID_STRING_MAX = 80  # RAPID's strings hold at most 80 characters


@dataclass(frozen=True)
class _Paths:
    version: int
    task: str

    def loadmod(self) -> tuple[str, dict[str, str]]:
        base = f"/rw/rapid/tasks/{self.task}"
        return (base, {"action": "loadmod"}) if self.version == 1 else (f"{base}/loadmod", {})

    def set_pp(self) -> tuple[str, dict[str, str]]:
        base = f"/rw/rapid/tasks/{self.task}/pcp"
        return (base, {"action": "set-pp-routine"}) if self.version == 1 else (f"{base}/routine", {})

    def execution(self, verb: str | None = None) -> tuple[str, dict[str, str]]:
        if verb is None:
            return "/rw/rapid/execution", {"json": "1"} if self.version == 1 else {}
        return ("/rw/rapid/execution", {"action": verb}) if self.version == 1 else (f"/rw/rapid/execution/{verb}", {})

    def symbol(self, module: str, name: str, write: bool) -> tuple[str, dict[str, str]]:
        if self.version == 1:
            return f"/rw/rapid/symbol/data/RAPID/{self.task}/{module}/{name}", {"action": "set"} if write else {
                "json": "1"}
        return f"/rw/rapid/symbol/RAPID/{self.task}/{module}/{name}/data", {}

    def joints(self) -> tuple[str, dict[str, str]]:
        return "/rw/motionsystem/mechunits/ROB_1/jointtarget", {"json": "1"} if self.version == 1 else {}

    def signal(self, name: str, write: bool = False) -> tuple[str, dict[str, str]]:
        base = f"/rw/iosystem/signals/Local/DRV_1/{name}"
        if self.version == 1:
            return base, {"action": "set"} if write else {"json": "1"}
        return (f"{base}/set-value", {}) if write else (base, {})

    def state(self, doc: Any) -> dict[str, Any]:
        """The first state record of an answer (`_embedded._state` in RWS 1, `state` in 2.0)."""
        items = doc.get("_embedded", {}).get("_state") if self.version == 1 else doc.get("state")
        if not items:
            raise ValueError(f"no state in {str(doc)[:200]}")
        return dict(items[0])


class RobotRwsAdapter(LinkedDevice):
    name = "robot"

    def __init__(self, bus: Bus, config: RobotRwsConfig, timing: BridgeTiming) -> None:
        super().__init__(bus, timing, config.url)
        self.config = config
        self.paths = _Paths(config.rws_version, config.task)
        self._http: aiohttp.ClientSession | None = None
        self._lock = asyncio.Lock()  # one RAPID execution at a time
        self.uploads = 0

    # ------------------------------------------------------------------ HTTP
    async def _request(self, method: str, where: tuple[str, dict[str, str]], form: dict[str, str] | None = None,
                       body: bytes | None = None) -> Any:
        if self._http is None:
            raise LinkLost("not connected")
        path, query = where
        headers = {} if self.config.rws_version == 1 else {"Accept": "application/hal+json;v=2.0"}
        try:
            async with self._http.request(method, self.config.url + path, params=query, data=form or body,
                                          headers=headers) as r:
                raw = await r.read()
                if r.status == 401:
                    raise DeviceError(self.name, "login", f"{self.config.url}: user {self.config.user!r} is refused")
                if r.status >= 400:
                    try:
                        msg = json.loads(raw)["status"]["msg"]
                    except (ValueError, KeyError, TypeError):
                        msg = raw.decode(errors="replace")[:200]
                    raise DeviceError(self.name, path.rsplit("/", 1)[-1], f"{method} {path}: {r.status} {msg}")
                if r.content_type.endswith("json"):
                    return json.loads(raw) if raw else None
                return raw
        except (aiohttp.ClientConnectionError, aiohttp.ServerTimeoutError, TimeoutError) as e:
            raise LinkLost(f"{self.config.url}: {e or type(e).__name__}") from None

    async def connect(self) -> None:
        self._http = aiohttp.ClientSession(
            headers={"Authorization": aiohttp.encode_basic_auth(self.config.user, self.config.password)},
            timeout=aiohttp.ClientTimeout(total=self.config.timeout_s))
        await self._poll()

    async def serve(self) -> None:
        while True:
            await asyncio.sleep(self.config.poll_s)
            await self._poll()

    async def disconnect(self) -> None:
        if self._http is not None:
            await self._http.close()
            self._http = None

    async def _poll(self) -> dict[str, Any]:
        joints = self.paths.state(await self._request("GET", self.paths.joints()))
        execution = self.paths.state(await self._request("GET", self.paths.execution()))
        held = self.paths.state(await self._request("GET", self.paths.signal("diShoeHeld")))
        q = [math.radians(float(joints[f"rax_{i}"])) for i in range(1, 7)]
        self.publish("joints", q)
        self.publish("execution", execution.get("ctrlexecstate"))
        self.publish("busy", execution.get("ctrlexecstate") == "running")
        self.publish("io", {"diShoeHeld": int(held.get("lvalue", 0))})
        return execution

    # ------------------------------------------------------------------ commands
    async def execute(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        await self.link_up.wait()
        if command == "upload":
            return await self._upload(args)
        if command == "load":
            await self._loadmod(str(args.get("module")))
            return {"module": args.get("module")}
        if command == "tooldata":
            name, value = args.get("name"), args.get("value")
            if not isinstance(name, str) or not isinstance(value, str):
                raise DeviceError(self.name, "tooldata", "needs 'name' and 'value' (RAPID text)")
            await self._request("POST", self.paths.symbol(TOOLS, name, True), {"value": value})
            return {"name": name, "module": TOOLS, "value": value}
        if command == "io":
            signal, value = str(args.get("signal")), int(args.get("value", 0))
            await self._request("POST", self.paths.signal(signal, True), {"lvalue": str(value)})
            return {"signal": signal, "value": value}
        if command == "run":
            module = args.get("module")
            if not isinstance(module, str):
                raise DeviceError(self.name, "run", "module is required")
            return await self._start(module, module, {k: v for k, v in args.items() if k != "module"}, command)
        if command in _MACRO_VERBS:
            return await self._start(MACROS, command, args, command)
        raise DeviceError(self.name, command, "unknown command; known: upload, load, run, tooldata, io, "
                                              + ", ".join(_MACRO_VERBS))

    async def _back(self) -> None:
        """Wait until the link is down and up again (the bridge's reconnect)."""
        await self.until_down()
        await self.link_up.wait()

    async def _upload(self, args: dict[str, Any]) -> dict[str, Any]:
        name, text = args.get("module"), args.get("text")
        if not isinstance(name, str) or not name.isidentifier() or not isinstance(text, str):
            raise DeviceError(self.name, "upload", "module (a RAPID identifier) and text (RAPID) are required")
        data = text.encode("utf-8")
        where = f"/fileservice/$HOME/{name}.mod"
        await self._request("PUT", (where, {}), body=data)
        back = await self._request("GET", (where, {}))
        if back != data:
            raise DeviceError(self.name, "upload", f"{name}.mod read back differs from what was sent")
        self.uploads += 1
        await self._loadmod(name)
        return {"module": name, "bytes": len(data), "verified": True}

    async def _loadmod(self, name: str) -> None:
        await self._request("POST", self.paths.loadmod(), {"modulepath": f"$HOME/{name}.mod", "replace": "true"})

    async def _start(self, module: str, routine: str, args: dict[str, Any], verb: str) -> dict[str, Any]:
        values = _flatten(args)
        async with self._lock:
            while True:  # until the start is taken: a link lost before it is a start not made, made again
                try:
                    for key, value in values:
                        await self._request("POST", self.paths.symbol(MACROS, key, True), {"value": value})
                    await self._request("POST", self.paths.set_pp(), {"module": module, "routine": routine})
                    await self._request("POST", self.paths.execution("start"),
                                        {"regain": "continue", "execmode": "continue", "cycle": "once",
                                         "condition": "none", "stopatbp": "disabled", "alltaskbytsp": "false"})
                    break
                except LinkLost:
                    await self._back()
            t0 = time.monotonic()
            while True:  # the execution state, until the routine has run; a lost link is waited out, not restarted
                await asyncio.sleep(self.config.poll_s / 4)
                try:
                    state = self.paths.state(await self._request("GET", self.paths.execution()))
                except LinkLost:
                    await self._back()
                    continue
                if state.get("ctrlexecstate") == "stopped":
                    break
            doc = self.paths.state(await self._request("GET", self.paths.symbol(MACROS, "result", False)))
            result = json.loads(doc.get("value") or "null") or {}
            if not result.get("ok"):
                raise DeviceError(self.name, verb, str(result.get("error") or "the routine stopped with no result"))
            applied = dict(result.get("applied") or {})
            applied.setdefault("wall_s", time.monotonic() - t0)
            return applied


def _flatten(args: dict[str, Any]) -> list[tuple[str, str]]:
    """(name, RAPID literal) of every argument: `a_<key>`, a record's fields `a_<key>__<field>`; None is left out."""
    out: list[tuple[str, str]] = []

    def literal(key: str, v: Any) -> str:
        if isinstance(v, bool):
            return "TRUE" if v else "FALSE"
        if isinstance(v, (int, float)):
            return repr(float(v)) if isinstance(v, float) else str(v)
        if isinstance(v, str):
            if len(v) > _RAPID_STRING_MAX or '"' in v:
                raise DeviceError("robot", key, f"{v[:40]!r}... is no RAPID string (80 characters, no quote)")
            return json.dumps(v)
        raise DeviceError("robot", key, f"{type(v).__name__} is no RAPID value")

    for key, value in args.items():
        if value is None:
            continue
        if isinstance(value, dict):
            out += [(f"a_{key}__{k}", literal(f"{key}.{k}", v)) for k, v in value.items() if v is not None]
        else:
            out.append((f"a_{key}", literal(key, value)))
    return out
