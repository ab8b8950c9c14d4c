"""The simulated robot controller's Robot Web Services (RWS): the HTTP interface of an ABB controller.

What the cell's RWS adapter (`plant_bridge.devices.live.robot_rws`) uses, on aiohttp, in RobotWare
6's form (`version=1`: actions as `?action=`, JSON as `?json=1` with `_embedded._state`) or
OmniCore's RWS 2.0 (`version=2`: actions as path segments, `application/hal+json;v=2.0` with
`state`), behind HTTP Basic authentication:

- `PUT /fileservice/$HOME/<file>`, `GET` the same: the controller's files (`modules_dir`);
- `POST /rw/rapid/tasks/T_ROB1?action=loadmod` | `/rw/rapid/tasks/T_ROB1/loadmod` (`modulepath`,
  `replace`): the module checked and linked (`SimRobot.execute("load")`);
- `POST /rw/rapid/symbol/data/RAPID/T_ROB1/<module>/<name>?action=set` |
  `/rw/rapid/symbol/RAPID/T_ROB1/<module>/<name>/data` (`value`), and `GET`: RAPID data. A
  `tooldata` of the system module `cell_tools` is the robot's `tooldata` command; the data of the
  module `cell_macros` are a macro's arguments (`a_<key>`, `a_<key>__<field>`) and its result
  (`result`, JSON);
- `POST /rw/rapid/tasks/T_ROB1/pcp?action=set-pp-routine` | `/rw/rapid/tasks/T_ROB1/pcp/routine`
  (`module`, `routine`): the program pointer; `POST /rw/rapid/execution?action=start|stop` |
  `/rw/rapid/execution/start|stop`, `GET /rw/rapid/execution`: `ctrlexecstate` running or stopped.
  Started at a path module's procedure the robot runs it (`run`); at `cell_macros`' `take`, `put`,
  `home` or `probe`, that macro with the arguments set;
- `GET /rw/motionsystem/mechunits/ROB_1/jointtarget`: `rax_1` ... `rax_6` [deg];
- `GET /rw/iosystem/signals/Local/DRV_1/<signal>`, set by `?action=set` | `/set-value` (`lvalue`):
  `diShoeHeld` (the gripper holds a shoe), `diBusy`, and any digital output the cell sets.
"""

from __future__ import annotations

import asyncio
import base64
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
from aiohttp import web

from plant_bridge.devices.sim.robot import SimRobot
from plant_bridge.errors import DeviceError

__all__ = ["SimRwsServer"]

log = logging.getLogger(__name__)
MACROS = "cell_macros"
_MACRO_VERBS = ("take", "put", "home", "probe")


class SimRwsServer:
    def __init__(self, robot: SimRobot, host: str, port: int, user: str, password: str, version: int = 1) -> None:
        self.robot, self.host, self.port, self.version = robot, host, port, version
        self._auth = "Basic " + base64.b64encode(f"{user}:{password}".encode()).decode()
        self.state = "stopped"
        self.pp: tuple[str, str] | None = None  # (module, routine)
        self.data: dict[str, str] = {}  # cell_macros' data as last written (RAPID text)
        self.signals: dict[str, int] = {}
        self.result: dict[str, Any] | None = None
        self.error: str | None = None
        self._task: asyncio.Task[None] | None = None
        self._runner: web.AppRunner | None = None
        self.requests = 0

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        app = web.Application(middlewares=[self._authenticate])
        app.router.add_route("*", "/{tail:.*}", self._route)
        self._runner = web.AppRunner(app, access_log=None)
        await self._runner.setup()
        await web.TCPSite(self._runner, self.host, self.port).start()

    async def stop(self) -> None:
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    @web.middleware
    async def _authenticate(self, request: web.Request, handler: Any) -> web.StreamResponse:
        self.requests += 1
        if request.headers.get("Authorization") != self._auth:
            return web.Response(status=401, headers={"WWW-Authenticate": 'Basic realm="validusers@robapi.abb"'})
        return await handler(request)

    # ------------------------------------------------------------------ answers
    def _state_json(self, item: dict[str, Any]) -> web.Response:
        if self.version == 1:
            return web.json_response({"_embedded": {"_state": [item]}})
        return web.json_response({"state": [item]}, content_type="application/hal+json")

    @staticmethod
    def _fail(status: int, message: str) -> web.Response:
        return web.json_response({"status": {"code": -status, "msg": message}}, status=status)

    async def _route(self, request: web.Request) -> web.StreamResponse:  # noqa: C901 - one table of paths
        path, method = request.path, request.method
        action = request.query.get("action")
        v1 = self.version == 1  # RobotWare 6: ?action= and ?json=1; RWS 2.0: path segments, hal+json
        form = dict(await request.post()) if method == "POST" else {}
        if path.startswith("/fileservice/$HOME/"):
            return await self._file(request, Path(path[len("/fileservice/$HOME/"):]).name)
        if path.startswith("/rw/rapid/tasks/T_ROB1"):
            rest = path[len("/rw/rapid/tasks/T_ROB1"):]
            if (rest, action) == (("", "loadmod") if v1 else ("/loadmod", None)):
                return await self._loadmod(str(form.get("modulepath", "")))
            if (rest, action) == (("/pcp", "set-pp-routine") if v1 else ("/pcp/routine", None)):
                self.pp = (str(form.get("module", "")), str(form.get("routine", "")))
                return web.Response(status=204)
        if path.startswith("/rw/rapid/execution"):
            segment = path[len("/rw/rapid/execution"):].strip("/")
            if (v1 and segment) or (not v1 and action):
                return self._fail(400, f"{path}?action={action}: not RWS {self.version}'s form")
            verb = action or segment
            if method == "GET":
                return self._state_json({"ctrlexecstate": self.state, "cycle": "once"})
            if verb == "start":
                return self._start()
            if verb == "stop":
                return web.Response(status=204)
        if path.startswith("/rw/rapid/symbol/"):
            return self._symbol(path, method, action, form)
        if path == "/rw/motionsystem/mechunits/ROB_1/jointtarget":
            deg = np.degrees(self.robot.q)
            return self._state_json({f"rax_{i + 1}": f"{deg[i]:.4f}" for i in range(6)})
        if path.startswith("/rw/iosystem/signals/Local/DRV_1/"):
            name = path[len("/rw/iosystem/signals/Local/DRV_1/"):]
            if (not v1 and name.endswith("/set-value")) or (v1 and action == "set"):
                name = name.removesuffix("/set-value")
                self.signals[name] = int(str(form.get("lvalue", "0")))
                return web.Response(status=204)
            value = self._signal(name)
            if value is None:
                return self._fail(400, f"no signal {name}")
            return self._state_json({"name": name, "lvalue": str(value)})
        return self._fail(404, f"{method} {path} is not a resource of this controller")

    def _signal(self, name: str) -> int | None:
        if name == "diShoeHeld":
            return int(self.robot.floor.gripper is not None)
        if name == "diBusy":
            return int(self.state == "running")
        return self.signals.get(name)

    async def _file(self, request: web.Request, name: str) -> web.StreamResponse:
        target = self.robot.modules_dir / name
        if request.method == "PUT":
            self.robot.modules_dir.mkdir(parents=True, exist_ok=True)
            target.write_bytes(await request.read())
            return web.Response(status=201)
        if request.method == "GET":
            if not target.is_file():
                return self._fail(404, f"no file {name}")
            return web.Response(body=target.read_bytes(), content_type="application/octet-stream")
        return self._fail(405, f"{request.method} is not done on files here")

    async def _loadmod(self, modulepath: str) -> web.Response:
        name = Path(modulepath.replace("$HOME/", "")).stem
        try:
            loaded = await self.robot.execute("load", {"module": name})
        except DeviceError as e:
            return self._fail(400, e.message)
        self.data[f"loaded_{name}"] = json.dumps(loaded)
        return web.Response(status=204)

    def _symbol(self, path: str, method: str, action: str | None, form: dict[str, Any]) -> web.Response:
        parts = [p for p in path.split("/") if p]  # rw rapid symbol [data] RAPID T_ROB1 module name [data]
        if (self.version == 1) != (len(parts) > 3 and parts[3] == "data"):
            return self._fail(400, f"{path}: not RWS {self.version}'s form of a symbol")
        parts = [p for p in parts[3:] if p != "data"]
        if len(parts) != 4 or parts[:2] != ["RAPID", "T_ROB1"]:
            return self._fail(400, f"not a RAPID symbol: {path}")
        module, name = parts[2], parts[3]
        if method == "GET":
            if module == MACROS and name == "result":
                return self._state_json({"value": json.dumps(self.result)})
            return self._fail(400, f"{module}/{name} is not readable here")
        if method != "POST" or (self.version == 1 and action != "set"):
            return self._fail(405, "symbols are set with POST")
        value = str(form.get("value", ""))
        if module == MACROS:
            self.data[name] = value
            return web.Response(status=204)
        try:
            self.robot.write_tooldata({"name": name, "value": value})  # the system module's PERS, as SetDataVal does
        except DeviceError as e:
            return self._fail(400, e.message)
        return web.Response(status=204)

    # ------------------------------------------------------------------ execution
    def _start(self) -> web.Response:
        if self.state == "running":
            return self._fail(409, "the program is running")
        if self.pp is None:
            return self._fail(400, "no program pointer: set it to a routine first")
        module, routine = self.pp
        args = _unflatten(self.data)
        if module == MACROS and routine in _MACRO_VERBS:
            verb = routine
        elif module == routine:
            verb, args = "run", {**args, "module": module}
        else:
            return self._fail(400, f"{module}/{routine} is not a routine the cell starts")
        self.state, self.result, self.error = "running", None, None
        self._task = asyncio.create_task(self._execute(verb, args), name=f"rws-{verb}")
        return web.Response(status=204)

    async def _execute(self, verb: str, args: dict[str, Any]) -> None:
        try:
            self.result = {"ok": True, "applied": await self.robot.execute(verb, args)}
        except DeviceError as e:
            self.result = {"ok": False, "error": e.message}
        except Exception as e:  # noqa: BLE001 - the controller stops with an error, it does not die
            log.exception("rws %s", verb)
            self.result = {"ok": False, "error": f"internal error: {e}"}
        finally:
            self.state = "stopped"
            self.pp = None
            self.data = {k: v for k, v in self.data.items() if not k.startswith("a_")}


def _unflatten(data: dict[str, str]) -> dict[str, Any]:
    """The macro's arguments from cell_macros' data: `a_storage` 3, `a_shoe_model` "oxford" -> {shoe: {model}}."""
    out: dict[str, Any] = {}
    for key, text in data.items():
        if not key.startswith("a_"):
            continue
        value = {"TRUE": True, "FALSE": False}.get(text.upper()) if text.upper() in ("TRUE", "FALSE") \
            else json.loads(text)  # RAPID's literals of num and string are JSON's
        name, _, field = key[2:].partition("__")  # a_<key>__<field>: a field of a record argument
        if field:
            out.setdefault(name, {})[field] = value
        else:
            out[name] = value
    return out
