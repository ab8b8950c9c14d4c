"""The cell's OPC UA server with a real `CellOperation` (no service), in a thread of its own, for stock clients.

`CellRig(tmp, security)` starts `CellOpcUaServer` on a free port, the PackML machine ticking as in the service
(`op.step()` every 20 ms), every device link up, so the cell reaches Execute. Clients are asyncua's command-line
tools (`ua(...)`, as subprocesses) or asyncua's `Client` in the test's own event loop.
"""

from __future__ import annotations

import asyncio
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from plant_bridge.opcua_security import OpcUaSecuritySettings
from plant_bridge.opcua_server import CellOpcUaServer
from tests.conftest import free_port
from tests.test_packml import _cell, _link


def ua(tool: str, *args: str) -> subprocess.CompletedProcess:
    """One of asyncua's stock command-line clients (`uals`, `uaread`, `uacall`, `uawrite`) from the venv."""
    exe = shutil.which(tool) or str(Path(sys.executable).parent / tool)
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=60)


def wait_for(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


class CellRig:
    def __init__(self, state_dir: Path, security: OpcUaSecuritySettings, port: int | None = None) -> None:
        self.op, self.bus, self.ctl, self.twin = _cell()
        for dev in ("scada", "plc", "robot"):
            _link(self.op, dev, True)
        self.port = port or free_port()
        self.server = CellOpcUaServer(self.op, self.twin, "cell-1", port=self.port, security=security,
                                      state_dir=state_dir)
        self.url = f"opc.tcp://127.0.0.1:{self.port}/finishing-cell/"
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._run, name="opcua-rig", daemon=True)
        self._started = threading.Event()
        self._error: BaseException | None = None

    def _run(self) -> None:
        asyncio.set_event_loop(self.loop)
        try:
            self.loop.run_until_complete(self.server.start())
        except BaseException as e:  # noqa: BLE001 - handed to the test
            self._error = e
            self._started.set()
            return
        self._ticker = self.loop.create_task(self._tick())
        self._started.set()
        self.loop.run_forever()

    async def _tick(self) -> None:
        while True:
            self.op.step()
            await asyncio.sleep(0.02)

    def __enter__(self) -> CellRig:
        self._thread.start()
        self._started.wait(60)
        if self._error is not None:
            raise self._error
        wait_for(lambda: self.state == "Execute", 10, "Execute")
        return self

    def __exit__(self, *_: Any) -> None:
        async def stop() -> None:
            self._ticker.cancel()
            await self.server.stop()

        asyncio.run_coroutine_threadsafe(stop(), self.loop).result(30)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(10)

    def synced(self) -> None:
        """Wait until the server has published the cell's present state (it does every 0.1 s by itself)."""
        asyncio.run_coroutine_threadsafe(self.server.sync(), self.loop).result(10)

    @property
    def state(self) -> str:
        return self.op.machine.state.name

    @property
    def ns(self) -> int:
        return self.server.ns

    @property
    def pk(self) -> int:
        return self.server.pk
