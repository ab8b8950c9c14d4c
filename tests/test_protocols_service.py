"""End to end across real protocols: the simulated plant in its own process, `up --live` against it.

A PLC restart and a robot line drop in the middle of a shoe: the cell holds with alarms,
goes on when the links are back, and the order reaches `done`. Then a stock OPC UA client
(asyncua's `uaread`, `uacall`, `uawrite` command-line tools, as subprocesses) reads the
cell's PackML state anonymously, is refused Hold anonymously, and drives it through Hold and Unhold as an
operator (user and password over Basic256Sha256 SignAndEncrypt, a client certificate the cell trusts).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import PREFIX, ServiceProcess, free_port, get_json, stop_service, wait_ready
from tests.opcua_pki import CertificateAuthority
from tests.test_service import Mes, order

pytestmark = pytest.mark.slow
SCALE = 100


class Plant:
    """`python -m plant_bridge.devices.sim` with faults on its standard input."""

    def __init__(self, tmp: Path) -> None:
        self.config = tmp / "live-config"
        self.log_path = tmp / "plant.log"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "plant_bridge.devices.sim", "--write-config", str(self.config),
             "--time-scale", str(SCALE), "--state", str(tmp / "plant")],
            cwd=tmp, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log_path.open("wb"), text=True)
        ready: list[str] = []
        reader = threading.Thread(target=lambda: ready.append(self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(90)
        if not ready or not ready[0].startswith("ready"):
            self.proc.kill()
            raise AssertionError(f"the simulated plant did not start: {self.log_path.read_text()}")

    def fault(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def close(self) -> int:
        self.proc.stdin.close()
        try:
            return self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return -9


def start_live(tmp: Path, config: Path, opcua_port: int) -> ServiceProcess:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log_path = tmp / f"service-{port}.log"
    cmd = [sys.executable, "-m", "plant_bridge.cli", "up", "--live", "--config", str(config), "--listen", endpoint,
           "--time-scale", str(SCALE), "--ui", "0", "--state", str(tmp / "state"), "--opcua-port", str(opcua_port)]
    proc = subprocess.Popen(cmd, cwd=tmp, stdout=log_path.open("wb"), stderr=subprocess.STDOUT, env=dict(os.environ))
    return ServiceProcess(proc, endpoint, log_path)


def operator(tmp: Path, config: Path) -> list[str]:
    """An operator of the cell's OPC UA server: a user in a users file, a client certificate its PKI trusts.

    Returns the arguments that make asyncua's stock tools log in as it over Basic256Sha256 SignAndEncrypt.
    """
    cell_toml = config / "cell.toml"
    text = cell_toml.read_text(encoding="utf-8")
    assert text.count('users_file = ""') == 2  # [zenoh.security]'s and then [opcua.security]'s
    head, _, tail = text.rpartition('users_file = ""')
    cell_toml.write_text(head + 'users_file = "opcua-users"' + tail, encoding="utf-8")
    (config / "opcua-users").write_text("operator:hold-the-line\n", encoding="utf-8")
    ca = CertificateAuthority("plant CA")
    ca.write_cert(tmp / "state" / "pki" / "trusted" / "plant-ca.der")
    cert, key = ca.issue_client(tmp / "scada")
    return ["--user", "operator", "--password", "hold-the-line", "--security",
            f"Basic256Sha256,SignAndEncrypt,{cert},{key}"]


def ua(tool: str, *args: str) -> subprocess.CompletedProcess:
    exe = shutil.which(tool) or str(Path(sys.executable).parent / tool)
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=60)


def wait_for(cond, timeout: float, what: str) -> None:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def test_plc_restart_and_robot_line_drop_mid_shoe_then_a_stock_client_holds_the_cell(tmp_path: Path) -> None:
    plant = Plant(tmp_path)
    opcua_port = free_port()
    auth = operator(tmp_path, plant.config)  # Hold and Unhold need an operator (README "OPC UA")
    svc = start_live(tmp_path, plant.config, opcua_port)
    mes = None
    try:
        mes = Mes(svc.endpoint)
        wait_ready(svc, mes.session)
        busy: list[bool] = []
        sub = mes.session.declare_subscriber(f"{PREFIX}/io/robot/busy",
                                             lambda s: busy.append(b"true" in s.payload.to_bytes()))

        def events(code: str, source: str | None = None) -> list[dict]:
            with mes.lock:
                return [e for e in mes.events if e.get("code") == code and source in (None, e.get("source"))]

        def at_tool() -> bool:
            last = mes.last("FAULT-1")
            return bool(last and any(str(s.get("location") or "").startswith("tool:") for s in last["shoes"]))

        mes.put("FAULT-1", order("FAULT-1", pair=False))
        wait_for(at_tool, 90, "the shoe at a tool")
        plant.fault("restart plc 0.5")  # in the middle of the shoe
        wait_for(lambda: events("link-down", "plc"), 20, "the PLC link alarm")
        wait_for(lambda: events("link-up", "plc"), 30, "the PLC back")
        n = len(busy)
        wait_for(lambda: any(busy[n:]), 60, "the robot moving again")
        plant.fault("drop robot 0.5")
        wait_for(lambda: events("link-down", "robot"), 20, "the robot line alarm")
        wait_for(lambda: events("link-up", "robot"), 30, "the robot line back")
        done = mes.wait_state("FAULT-1", {"done", "failed"}, 120)
        assert done["state"] == "done", (done, svc.log()[-3000:])
        assert [s["location"] for s in done["shoes"]] == ["out"]
        assert all(e["severity"] == "alarm" for e in events("link-down"))
        packml = [e["message"] for e in events("packml")]
        assert any("-> Holding" in m and "link:plc" in m for m in packml), packml
        assert any("-> Holding" in m and "link:robot" in m for m in packml), packml
        assert any("-> Held" in m for m in packml) and packml[-1].endswith("-> Execute")
        twin = get_json(mes.session, f"{PREFIX}/twin/state")[0]
        assert twin["orders"]["FAULT-1"] == "done" and twin["mode"] == "live"
        assert twin["shoes"]["FAULT-1-R"]["location"] == "out"
        assert twin["io"]["plc"]["connected"] is True and twin["io"]["robot"]["connected"] is True
        sub.undeclare()

        # a stock OPC UA client reads the PackML state and drives Hold / Unhold
        url = f"opc.tcp://127.0.0.1:{opcua_port}/finishing-cell/"
        ns_array = ua("uaread", "-u", url, "-n", "i=2255")
        assert ns_array.returncode == 0, ns_array.stderr
        ns = eval(ns_array.stdout.strip()).index("urn:finishing-cell:cell-1")  # noqa: S307 - a printed list
        state = f"ns={ns};s=Cell.PackML.Status.StateCurrent"
        assert ua("uaread", "-u", url, "-n", state).stdout.strip() == "6"  # Execute
        good = ua("uaread", "-u", url, "-n", f"ns={ns};s=Cell.PackML.Admin.GoodCount")
        assert good.stdout.strip() == "1"
        anonymous = ua("uacall", "-u", url, "-n", f"ns={ns};s=Cell.PackML", "-m", f"{ns}:Hold")
        assert anonymous.returncode != 0 and "BadUserAccessDenied" in anonymous.stdout + anonymous.stderr
        held = ua("uacall", "-u", url, "-n", f"ns={ns};s=Cell.PackML", "-m", f"{ns}:Hold", *auth)
        assert held.returncode == 0 and "Holding" in held.stdout, held.stdout + held.stderr
        wait_for(lambda: ua("uaread", "-u", url, "-n", state).stdout.strip() == "11", 30, "Held")
        assert get_json(mes.session, f"{PREFIX}/twin/state")[0]["packml_state"] == "Held"
        again = ua("uacall", "-u", url, "-n", f"ns={ns};s=Cell.PackML", "-m", f"{ns}:Start", *auth)
        assert again.returncode != 0 and "BadInvalidState" in again.stdout + again.stderr
        unheld = ua("uacall", "-u", url, "-n", f"ns={ns};s=Cell.PackML", "-m", f"{ns}:Unhold", *auth)
        assert unheld.returncode == 0, unheld.stdout + unheld.stderr
        wait_for(lambda: ua("uaread", "-u", url, "-n", state).stdout.strip() == "6", 30, "Execute")
        # the PackTags handshake with writes: CntrlCmd = 4 (Hold), then CmdChangeRequest = true
        assert ua("uawrite", "-u", url, "-n", f"ns={ns};s=Cell.PackML.Command.CntrlCmd", "-t", "int32", "4", *auth
                  ).returncode == 0
        assert ua("uawrite", "-u", url, "-n", f"ns={ns};s=Cell.PackML.Command.CmdChangeRequest", "-t", "bool",
                  "true", *auth).returncode == 0
        wait_for(lambda: ua("uaread", "-u", url, "-n", state).stdout.strip() == "11", 30, "Held by CntrlCmd")
        assert get_json(mes.session, f"{PREFIX}/twin/state")[0]["packml_state"] == "Held"
        assert svc.alive()
    finally:
        if mes is not None:
            mes.close()
        code = stop_service(svc)
        plant.close()
        assert code == 0, svc.log()[-3000:]
