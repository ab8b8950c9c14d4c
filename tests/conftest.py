"""Shared fixtures: free loopback ports, raw Zenoh sessions, the service as a subprocess."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from twin.cell import Cell, load_cell
from twin.robot import Robot, load_robot

REPO = Path(__file__).resolve().parent.parent
PREFIX = "ipp/finishing/cell-1"


_HANDED: set[int] = set()


def free_port() -> int:
    """A free port not handed out before in this run (the system may give a just-released port again)."""
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            port = int(s.getsockname()[1])
        if port not in _HANDED:
            _HANDED.add(port)
            return port


def raw_session(connect: list[str] | None = None, listen: list[str] | None = None) -> zenoh.Session:
    """A Zenoh session written with the raw API only (as an MES or a PLC would)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(listen or []))
    conf.insert_json5("connect/endpoints", json.dumps(connect or []))
    return zenoh.open(conf)


def get_json(session: zenoh.Session, selector: str, timeout: float = 2.0) -> list[dict]:
    out = []
    for reply in session.get(selector, timeout=timeout):
        if reply.ok is not None:
            out.append(json.loads(reply.ok.payload.to_bytes()))
    return out


class ServiceProcess:
    def __init__(self, proc: subprocess.Popen, endpoint: str, log_path: Path) -> None:
        self.proc = proc
        self.endpoint = endpoint
        self.log_path = log_path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def alive(self) -> bool:
        return self.proc.poll() is None


def start_service(tmp: Path, *extra: str, time_scale: float = 100.0, env: dict | None = None,
                  listen_port: int | None = None) -> ServiceProcess:
    port = listen_port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log_path = tmp / f"service-{port}.log"
    cmd = [sys.executable, "-m", "plant_bridge.cli", "up", "--sim", "--listen", endpoint,
           "--time-scale", str(time_scale), "--ui", "0", "--state", str(tmp / "state"), *extra]
    proc = subprocess.Popen(cmd, cwd=tmp, stdout=log_path.open("wb"), stderr=subprocess.STDOUT,
                            env={**os.environ, **(env or {})})
    return ServiceProcess(proc, endpoint, log_path)


def wait_ready(svc: ServiceProcess, session: zenoh.Session, timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not svc.alive():
            raise AssertionError(f"service died:\n{svc.log()}")
        states = get_json(session, f"{PREFIX}/twin/state", timeout=1.0)
        if states:
            return states[0]
        time.sleep(0.2)
    raise AssertionError(f"service not ready in {timeout} s:\n{svc.log()}")


def stop_service(svc: ServiceProcess, timeout: float = 20.0) -> int:
    if svc.alive():
        svc.proc.send_signal(2)  # SIGINT
        try:
            return svc.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            svc.proc.kill()
            svc.proc.wait()
            raise AssertionError(f"service did not stop on SIGINT:\n{svc.log()}") from None
    return int(svc.proc.returncode)


@pytest.fixture
def service(tmp_path: Path) -> Iterator[ServiceProcess]:
    svc = start_service(tmp_path)
    try:
        yield svc
    finally:
        if svc.alive():
            svc.proc.kill()
            svc.proc.wait()


@pytest.fixture(scope="module")
def cell() -> Cell:
    """The default cell (config/), once a test module."""
    return load_cell()


@pytest.fixture(scope="module")
def robot(cell: Cell) -> Robot:
    """The cell's IRB 2400/16, once a test module."""
    return load_robot(cell)
