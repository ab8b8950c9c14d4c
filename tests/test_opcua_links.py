"""The bridge's OPC UA links to the PLC and the SCADA, signed and encrypted when plant.toml says so.

A simulated device behind a real asyncua server that offers *only* a Basic256Sha256 SignAndEncrypt
endpoint and wants a user name: the link works (signals reach Zenoh, a command is acknowledged)
only if the bridge really opens such a session. Oracles: the server's own endpoint list (read by a
stock asyncua client), a stock client refused without security, the device's own command count,
and the certificate files (thumbprints computed by `cryptography`, not by the bridge).
"""

from __future__ import annotations

import asyncio
import json
import shutil
import tomllib
from pathlib import Path
from typing import Any

import pytest
import zenoh
from asyncua import Client, ua
from cryptography import x509
from cryptography.hazmat.primitives import hashes

from plant_bridge.clock import SimClock
from plant_bridge.devices.live.config import BridgeTiming, OpcUaDeviceConfig, load_plant_config
from plant_bridge.devices.live.opcua_adapter import OpcUaAdapter
from plant_bridge.devices.sim.base import SimDevice
from plant_bridge.devices.sim.opcua_server import DeviceSecurity, OpcUaDeviceServer, namespace_uri
from plant_bridge.devices.sim.servers import free_port
from plant_bridge.keys import Keys
from plant_bridge.session import Bus, open_session, zenoh_config
from twin.cell import default_config_dir, load_cell
from twin.errors import ConfigError

USER, PASSWORD = "cell", "brush-and-polish"


class Counter(SimDevice):
    """A device with one signal and one command (`bump`), counting what it ran."""

    name = "plc"

    def __init__(self, clock: SimClock) -> None:
        super().__init__(clock)
        self.ran = 0

    async def execute(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        if command != "bump":
            raise self.refuse(command, "only bump")
        self.ran += 1
        self.publish("count", self.ran)
        return {"count": self.ran}

    async def run(self) -> None:
        self.publish("count", 0)
        await asyncio.Event().wait()


def _thumb(path: Path) -> str:
    return x509.load_der_x509_certificate(path.read_bytes()).fingerprint(hashes.SHA1()).hex()


class Link:
    """The device's server, and the bridge's adapter in front of a Zenoh session that records events and io."""

    def __init__(self, tmp: Path, **cfg: Any) -> None:
        self.tmp = tmp
        self.device = Counter(SimClock(1.0))
        self.server = OpcUaDeviceServer(self.device, "127.0.0.1", free_port(), "SecurePLC",
                                        DeviceSecurity(tmp / "device-pki", users={USER: PASSWORD}))
        self.cfg = cfg
        self.events: list[str] = []
        self.io: dict[str, Any] = {}

    async def __aenter__(self) -> Link:
        await self.server.start()
        cell = load_cell()
        ep = f"tcp/127.0.0.1:{free_port()}"
        self.session = open_session(zenoh_config(cell.zenoh, listen=[ep], connect=[]))
        keys = Keys.for_cell(cell.prefix, cell.cell_id)

        def on_event(s: zenoh.Sample) -> None:
            self.events.append(json.loads(s.payload.to_bytes())["message"])

        def on_io(s: zenoh.Sample) -> None:
            self.io[str(s.key_expr).rsplit("/", 1)[-1]] = json.loads(s.payload.to_bytes())["value"]

        self.subs = [self.session.declare_subscriber(keys.events, on_event),
                     self.session.declare_subscriber(keys.io_all, on_io)]
        cfg = OpcUaDeviceConfig(name="plc", endpoint=self.server.url, namespace=namespace_uri("plc"),
                                request="ns={ns};s=plc.Command.Request", ack="ns={ns};s=plc.Command.Ack",
                                signals_folder="ns={ns};s=plc.Signals", pki=self.tmp / "bridge-pki",
                                **self.cfg)
        self.adapter = OpcUaAdapter(Bus(self.session, keys, SimClock(1.0), "test-bridge"), cfg,
                                    BridgeTiming(reconnect_max_s=0.3))
        await self.adapter.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.adapter.stop()
        for s in self.subs:
            s.undeclare()
        self.session.close()
        await self.server.stop()

    async def up_within(self, seconds: float) -> bool:
        try:
            await asyncio.wait_for(self.adapter.link_up.wait(), seconds)
        except TimeoutError:
            return False
        return True


def _secure(tmp: Path, **over: Any) -> dict[str, Any]:
    cfg: dict[str, Any] = {"security": "sign-and-encrypt", "user": USER, "password": PASSWORD}
    cfg.update(over)
    return cfg


def test_a_signed_and_encrypted_link_carries_signals_and_commands(tmp_path: Path) -> None:
    async def endpoints() -> None:
        probe = OpcUaDeviceServer(Counter(SimClock(1.0)), "127.0.0.1", free_port(), "SecurePLC",
                                  DeviceSecurity(tmp_path / "device-pki"))
        await probe.start()
        try:
            c = Client(probe.url)
            eps = await c.connect_and_get_server_endpoints()
            assert {(e.SecurityPolicyUri.rsplit("#", 1)[-1], e.SecurityMode) for e in eps} == \
                {("Basic256Sha256", ua.MessageSecurityMode.SignAndEncrypt)}
            with pytest.raises(Exception):  # noqa: B017 - asyncua raises several kinds for a refused session
                async with Client(probe.url, timeout=3):
                    pass
        finally:
            await probe.stop()

    async def carried() -> None:
        cert = tmp_path / "device-pki" / "own" / "cert.der"
        async with Link(tmp_path, server_certificate=cert, **_secure(tmp_path)) as link:
            assert await link.up_within(15), f"the secured link did not come up: {link.events}"
            ack = await link.adapter.execute("bump", {})
            assert ack == {"count": 1} and link.device.ran == 1
            for _ in range(100):
                if link.io.get("count") == 1:
                    break
                await asyncio.sleep(0.05)
            assert link.io.get("count") == 1, link.io
            # the bridge's own certificate was made in its PKI folder, for the cell's application URI (its server's)
            own = tmp_path / "bridge-pki" / "own" / "cert.der"
            san = x509.load_der_x509_certificate(own.read_bytes()).extensions.get_extension_for_class(
                x509.SubjectAlternativeName).value
            assert "urn:finishing-cell:cell-1:opcua-server" in san.get_values_for_type(x509.UniformResourceIdentifier)

    asyncio.run(endpoints())
    asyncio.run(carried())


def test_a_wrong_password_or_certificate_keeps_the_link_down_with_the_reason(tmp_path: Path) -> None:
    async def scenario() -> None:
        cert = tmp_path / "device-pki" / "own" / "cert.der"
        async with Link(tmp_path, **_secure(tmp_path, password="wrong")) as link:
            # first start: no pin and nothing trusted -> the device's certificate is refused and filed
            assert not await link.up_within(3)
            rejected = tmp_path / "bridge-pki" / "rejected" / f"{_thumb(cert)}.der"
            assert rejected.is_file(), sorted((tmp_path / "bridge-pki").rglob("*"))
            assert any("BadCertificate" in e or "Untrusted" in e for e in link.events), link.events
            # the administrator trusts it (moves it to trusted/): now the password is what is wrong
            link.events.clear()
            shutil.move(rejected, tmp_path / "bridge-pki" / "trusted" / rejected.name)
            assert not await link.up_within(3)
            assert link.device.ran == 0
        async with Link(tmp_path, **_secure(tmp_path)) as link:  # the right password, the trusted certificate
            assert await link.up_within(15), link.events
        other = tmp_path / "other.der"
        shutil.copy(tmp_path / "bridge-pki" / "own" / "cert.der", other)  # a certificate that is not the device's
        async with Link(tmp_path, server_certificate=other, **_secure(tmp_path)) as link:
            assert not await link.up_within(3), "a pinned certificate that is not the device's must be refused"

    asyncio.run(scenario())


def test_plant_toml_security_keys_are_checked(tmp_path: Path) -> None:
    text = (default_config_dir() / "plant.toml").read_text(encoding="utf-8")
    raw = tomllib.loads(text)
    assert raw["plc"].get("security", "none") == "none"  # the default plant stays as it was

    def with_plc(extra: str) -> Path:
        d = tmp_path / f"cfg{len(list(tmp_path.iterdir()))}"
        d.mkdir()
        (d / "plant.toml").write_text(text.replace("[plc]\n", "[plc]\n" + extra + "\n", 1), encoding="utf-8")
        return d

    cfg = load_plant_config(with_plc('security = "sign-and-encrypt"\nuser = "cell"\npassword = "x"'))
    assert (cfg.plc.security, cfg.plc.user, cfg.plc.password) == ("sign-and-encrypt", "cell", "x")
    for bad, words in [('security = "tls"', "security must be one of"),
                       ('user = "cell"', "not sent over an unsecured session"),
                       ('security = "sign"\nserver_certificate = "missing.der"', "is not a file")]:
        with pytest.raises(ConfigError, match=words):
            load_plant_config(with_plc(bad))


@pytest.mark.slow
def test_the_simulated_cell_runs_its_links_signed_and_encrypted(tmp_path: Path) -> None:
    """`up --sim` with plant.toml securing both links: the simulated PLC and SCADA offer nothing but
    Basic256Sha256 SignAndEncrypt with a user, and the bridge's links to them come up."""
    from tests.conftest import PREFIX, get_json, raw_session, start_service, stop_service, wait_ready

    cfg = tmp_path / "config"
    shutil.copytree(default_config_dir(), cfg)
    text = (cfg / "plant.toml").read_text(encoding="utf-8")
    secured = f'security = "sign-and-encrypt"\nuser = "{USER}"\npassword = "{PASSWORD}"\n'
    text = text.replace("[plc]\n", "[plc]\n" + secured, 1).replace("[scada]\n", "[scada]\n" + secured, 1)
    (cfg / "plant.toml").write_text(text, encoding="utf-8")
    svc = start_service(tmp_path, "--config", str(cfg), "--opcua-port", "0")
    session = raw_session([svc.endpoint])
    try:
        wait_ready(svc, session)
        io: dict[str, Any] = {}
        for _ in range(150):
            io = get_json(session, f"{PREFIX}/twin/state")[0]["io"]
            if io.get("plc", {}).get("connected") and io.get("scada", {}).get("connected"):
                break
            asyncio.run(asyncio.sleep(0.2))
        assert io.get("plc", {}).get("connected") and io.get("scada", {}).get("connected"), (io, svc.log()[-3000:])
        plant = json.loads((tmp_path / "state" / "sim-plant.json").read_text(encoding="utf-8"))

        async def offered(url: str) -> set[tuple[str, Any]]:
            eps = await Client(url).connect_and_get_server_endpoints()
            return {(e.SecurityPolicyUri.rsplit("#", 1)[-1], e.SecurityMode) for e in eps}

        for port, dev in zip(plant["ports"][:2], ("plc", "scada"), strict=True):
            assert asyncio.run(offered(f"opc.tcp://127.0.0.1:{port}/{dev}/")) == \
                {("Basic256Sha256", ua.MessageSecurityMode.SignAndEncrypt)}, dev
        assert (tmp_path / "state" / "pki" / "own" / "cert.der").is_file()  # the bridge's: the cell's own
    finally:
        session.close()
        stop_service(svc)
