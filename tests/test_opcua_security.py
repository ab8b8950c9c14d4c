"""OPC UA security of the cell's server: who may change the cell, which certificates it trusts, its own certificate.

Real server (`CellOpcUaServer` with a real `CellOperation`), real clients (asyncua's `uacall`, `uaread`, `uawrite`
as subprocesses, asyncua's `Client`), certificate authorities made here with `cryptography`. The oracles: the
cell's own PackML state, the status codes the stock clients print, SHA-1 thumbprints computed here.
"""

from __future__ import annotations

import ast
import asyncio
from collections.abc import Iterator
from pathlib import Path

import pytest
from asyncua import Client, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from cryptography import x509
from cryptography.hazmat.primitives import hashes

from plant_bridge.opcua_security import OpcUaSecuritySettings, OpcUaSettings, hash_password
from tests.opcua_pki import CertificateAuthority
from tests.opcua_rig import CellRig, wait_for
from tests.opcua_rig import ua as ua_tool
from twin.cell import load_cell
from twin.errors import ConfigError

USER, PASSWORD = "operator", "buff-the-heel"
CELL_URI = "urn:finishing-cell:cell-1"
PACKML_URI = "http://opcfoundation.org/UA/PackML/"
NONE_URI = "http://opcfoundation.org/UA/SecurityPolicy#None"
B256_URI = "http://opcfoundation.org/UA/SecurityPolicy#Basic256Sha256"


def sha1(der: bytes) -> str:
    return x509.load_der_x509_certificate(der).fingerprint(hashes.SHA1()).hex()  # noqa: S303 - OPC UA thumbprint


@pytest.fixture(scope="module")
def plant(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A state folder trusting the plant's CA; one client of that CA, one of a second CA nobody trusts."""
    tmp = tmp_path_factory.mktemp("opcua-security")
    trusted, rogue = CertificateAuthority("plant CA"), CertificateAuthority("second CA")
    trusted.write_cert(tmp / "state" / "pki" / "trusted" / "plant-ca.der")
    good_cert, good_key = trusted.issue_client(tmp / "clients", name="scada")
    bad_cert, bad_key = rogue.issue_client(tmp / "clients", name="rogue")
    return {"tmp": tmp, "state": tmp / "state", "good_cert": good_cert, "good_key": good_key, "bad_cert": bad_cert,
            "bad_key": bad_key}


@pytest.fixture(scope="module")
def rig(plant: dict[str, Path]) -> Iterator[CellRig]:
    with CellRig(plant["state"], OpcUaSecuritySettings(users={USER: hash_password(PASSWORD)})) as r:
        yield r


def ids(url: str) -> tuple[int, int]:
    out = ua_tool("uaread", "-u", url, "-n", "i=2255")
    assert out.returncode == 0, out.stderr
    names = ast.literal_eval(out.stdout.strip())
    return names.index(PACKML_URI), names.index(CELL_URI)


def hold(url: str, *auth: str) -> str:
    pk, ns = ids(url)
    out = ua_tool("uacall", "-u", url, "-n", f"ns={ns};s=Cell.BaseStateMachine.MachineState.ExecuteState",
                  "-m", f"{pk}:Hold", *auth)
    return f"rc={out.returncode}\n{out.stdout}{out.stderr}"


def with_cert(cert: Path, key: Path, user: str | None = USER, password: str = PASSWORD) -> list[str]:
    auth = ["--user", user, "--password", password] if user else []
    return [*auth, "--security", f"Basic256Sha256,SignAndEncrypt,{cert},{key}"]


def test_anonymous_may_read_but_a_call_or_a_write_is_refused(rig: CellRig) -> None:
    _, ns = ids(rig.url)
    assert ua_tool("uaread", "-u", rig.url, "-n", f"ns={ns};s=Cell.PackML.Status.StateCurrent").stdout.strip() == "6"
    out = hold(rig.url)
    assert out.startswith("rc=1") and "BadUserAccessDenied" in out, out
    alias = ua_tool("uacall", "-u", rig.url, "-n", f"ns={ns};s=Cell.PackML", "-m", f"{ns}:Hold")
    assert alias.returncode != 0 and "BadUserAccessDenied" in alias.stdout + alias.stderr
    write = ua_tool("uawrite", "-u", rig.url, "-n", f"ns={ns};s=Cell.PackML.Command.CntrlCmd", "-t", "int32", "4")
    assert "BadUserAccessDenied" in write.stdout + write.stderr, write.stdout + write.stderr
    assert rig.state == "Execute" and rig.server.commands == 0


def test_a_certificate_of_a_second_ca_is_refused_and_filed_in_rejected(rig: CellRig, plant: dict[str, Path]) -> None:
    out = hold(rig.url, *with_cert(plant["bad_cert"], plant["bad_key"]))  # the right password does not help
    assert out.startswith("rc=1") and "BadCertificateUntrusted" in out, out
    assert rig.state == "Execute"
    filed = plant["state"] / "pki" / "rejected" / f"{sha1(plant['bad_cert'].read_bytes())}.der"
    assert filed.read_bytes() == plant["bad_cert"].read_bytes()


def test_a_wrong_password_is_refused(rig: CellRig, plant: dict[str, Path]) -> None:
    out = hold(rig.url, *with_cert(plant["good_cert"], plant["good_key"], password="not-it"))
    assert out.startswith("rc=1") and "BadUserAccessDenied" in out, out
    assert rig.state == "Execute"


def test_a_password_over_the_unsecured_endpoint_is_refused(rig: CellRig) -> None:
    out = hold(rig.url, "--user", USER, "--password", PASSWORD)
    assert out.startswith("rc=1") and "BadUserAccessDenied" in out, out
    assert rig.state == "Execute"


def test_the_user_over_signandencrypt_and_a_trusted_certificate_alone_operate(rig: CellRig,
                                                                              plant: dict[str, Path]) -> None:
    out = hold(rig.url, *with_cert(plant["good_cert"], plant["good_key"]))
    assert out.startswith("rc=0"), out
    wait_for(lambda: rig.state == "Held", 10, "Held")
    pk, ns = ids(rig.url)

    async def unhold_by_certificate() -> None:
        c = Client(rig.url)  # no user name: the trusted application certificate is the identity
        await c.set_security(SecurityPolicyBasic256Sha256, str(plant["good_cert"]), str(plant["good_key"]),
                             mode=ua.MessageSecurityMode.SignAndEncrypt)
        async with c:
            node = c.get_node(ua.NodeId("Cell.BaseStateMachine.MachineState.ExecuteState", ns))
            await node.call_method(f"{pk}:Unhold")

    asyncio.run(unhold_by_certificate())
    wait_for(lambda: rig.state == "Execute", 10, "Execute")

    async def untrusted_user_certificate() -> None:
        c = Client(rig.url)  # a trusted channel, but an X509 user token of the second CA
        await c.set_security(SecurityPolicyBasic256Sha256, str(plant["good_cert"]), str(plant["good_key"]),
                             mode=ua.MessageSecurityMode.SignAndEncrypt)
        await c.load_client_certificate(str(plant["bad_cert"]))
        await c.load_private_key(str(plant["bad_key"]))
        await c.connect()

    with pytest.raises(ua.UaStatusCodeError) as refused:
        asyncio.run(untrusted_user_certificate())
    assert refused.value.code == ua.StatusCodes.BadUserAccessDenied
    assert rig.state == "Execute"


async def _endpoints(url: str) -> list[ua.EndpointDescription]:
    return await Client(url).connect_and_get_server_endpoints()


def test_the_certificate_is_made_on_first_start_and_reused(tmp_path: Path) -> None:
    own = tmp_path / "state" / "pki" / "own" / "cert.der"
    assert not own.exists()
    thumbprints = []
    for _ in range(2):
        with CellRig(tmp_path / "state", OpcUaSecuritySettings()) as r:
            served = asyncio.run(_endpoints(r.url))
            assert {(e.SecurityPolicyUri, e.SecurityMode) for e in served} == {
                (NONE_URI, ua.MessageSecurityMode.None_), (B256_URI, ua.MessageSecurityMode.Sign),
                (B256_URI, ua.MessageSecurityMode.SignAndEncrypt)}
            certs = {sha1(e.ServerCertificate) for e in served}
            assert certs == {sha1(own.read_bytes())}
            thumbprints.append(certs.pop())
            san = x509.load_der_x509_certificate(own.read_bytes()).extensions.get_extension_for_class(
                x509.SubjectAlternativeName).value
            assert {e.Server.ApplicationUri for e in served} <= set(san.get_values_for_type(
                x509.UniformResourceIdentifier))  # the certificate names the application the server says it is
    assert thumbprints[0] == thumbprints[1]
    assert (tmp_path / "state" / "pki" / "own" / "key.pem").stat().st_mode & 0o077 == 0
    assert {p.name for p in (tmp_path / "state" / "pki").iterdir()} >= {"own", "trusted", "rejected", "crl"}


async def _anonymous_session(url: str) -> None:
    """CreateSession and ActivateSession over SecurityPolicy None, whatever the endpoints say."""
    c = Client(url)
    await c.connect_socket()
    try:
        await c.send_hello()
        await c.open_secure_channel()
        params = ua.CreateSessionParameters()
        params.ClientDescription = ua.ApplicationDescription(ApplicationUri=c.application_uri,
                                                             ApplicationName=ua.LocalizedText("probe"),
                                                             ApplicationType=ua.ApplicationType.Client)
        params.EndpointUrl, params.SessionName, params.RequestedSessionTimeout = url, "probe", 60000
        params.ClientNonce = bytes(32)
        await c.uaclient.create_session(params)
        activate = ua.ActivateSessionParameters()
        activate.LocaleIds = ["en"]
        activate.UserIdentityToken = ua.AnonymousIdentityToken(PolicyId="anonymous")
        await c.uaclient.activate_session(activate)
    finally:
        c.disconnect_socket()


def test_the_anonymous_endpoint_switched_off_refuses_anonymous_clients(tmp_path: Path) -> None:
    ca = CertificateAuthority("plant CA")
    ca.write_cert(tmp_path / "state" / "pki" / "trusted" / "ca.der")
    cert, key = ca.issue_client(tmp_path / "client")
    settings = OpcUaSettings.from_dict({"security": {"anonymous": False, "users": {USER: PASSWORD}}}).security
    with CellRig(tmp_path / "state", settings) as r:
        served = asyncio.run(_endpoints(r.url))
        assert NONE_URI not in {e.SecurityPolicyUri for e in served}
        assert all(ua.UserTokenType.Anonymous not in {t.TokenType for t in e.UserIdentityTokens} or
                   e.SecurityMode != ua.MessageSecurityMode.None_ for e in served)
        anon = ua_tool("uaread", "-u", r.url, "-n", "i=2255")  # the stock client finds no endpoint for it
        assert anon.returncode != 0, anon.stdout
        # a client that insists: an unsecured channel (open for discovery), a session, an anonymous token
        with pytest.raises(ua.UaStatusCodeError) as refused:
            asyncio.run(_anonymous_session(r.url))
        assert refused.value.code in (ua.StatusCodes.BadUserAccessDenied, ua.StatusCodes.BadIdentityTokenRejected)
        out = ua_tool("uaread", "-u", r.url, "-n", "i=2255", *with_cert(cert, key))
        assert out.returncode == 0 and CELL_URI in out.stdout, out.stdout + out.stderr
        assert r.state == "Execute"


def test_the_default_config_and_what_it_refuses(tmp_path: Path) -> None:
    cell = load_cell()
    s = OpcUaSettings.from_dict(cell.raw.get("opcua"), cell.config_dir)
    assert s.host == "127.0.0.1" and s.security.anonymous and s.security.users == {}
    assert [p.name for p in s.security.policy_types()] == ["NoSecurity", "Basic256Sha256_Sign",
                                                            "Basic256Sha256_SignAndEncrypt"]
    assert s.security.pki(tmp_path).root == tmp_path / "pki"
    with pytest.raises(ConfigError, match="'anonymus'"):
        OpcUaSettings.from_dict({"security": {"anonymus": False}})
    with pytest.raises(ConfigError, match="'policies'"):
        OpcUaSettings.from_dict({"security": {"policies": ["Basic128Rsa15"]}})
    with pytest.raises(ConfigError, match="'anonymous'"):
        OpcUaSettings.from_dict({"security": {"anonymous": "yes"}})
    with pytest.raises(ConfigError, match="'port'"):
        OpcUaSettings.from_dict({"port": 4841})
    users = tmp_path / "users"
    users.write_text(f"# operators\n{USER}:{hash_password(PASSWORD)}\nbroken line\n")
    with pytest.raises(ConfigError, match=f"{users}:3"):
        OpcUaSettings.from_dict({"security": {"users_file": "users"}}, tmp_path)
    users.write_text(f"{USER}:{hash_password(PASSWORD)}\nviewer:plain-secret\n")
    got = OpcUaSettings.from_dict({"security": {"users_file": "users"}}, tmp_path).security.users
    assert set(got) == {USER, "viewer"} and got["viewer"] == "plain-secret"
