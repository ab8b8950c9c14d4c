"""OPC UA application security: the own certificate, the trust lists, users and roles, from `[opcua.security]`.

Reusable by any OPC UA application of the cell, server or client (the cell's own server today, the PLC
and SCADA links later); nothing here knows the cell's address space.

The PKI folder (`<state>/pki` unless `pki_dir` says otherwise) holds, as OPC 10000-12's file layout does:

    pki/own/cert.der      this application's certificate, self-signed, made on first start (DER)
    pki/own/key.pem       its RSA 2048 private key (PEM, unencrypted, mode 0600)
    pki/trusted/          certificates (DER or PEM) of trusted peers or of the CAs that signed them
    pki/crl/              revocation lists (DER or PEM) of those CAs
    pki/rejected/         every peer certificate that was refused, `<sha1 thumbprint>.der`: an administrator
                          who trusts one moves it to `trusted/` (read again on the next connection)

API:

- `OpcUaSettings.from_dict(cell.raw.get("opcua"), cell.config_dir)`: the `[opcua]` table (`host`) with
  `OpcUaSecuritySettings` for `[opcua.security]`, checked (unknown keys and bad values raise `OpcUaConfigError`,
  a `ConfigError`, naming the key); `.policy_types()` the asyncua endpoint policies; `.pki(state_dir)` its folder.
- `Pki(root)`: the folders above; `ensure_own_certificate(pki, app_uri, hosts)` -> `(cert_path, key_path)` makes the
  certificate once and reuses it while it is valid for `app_uri`; `thumbprint(cert_path)`.
- `await load_trust_store(pki)`: an asyncua `TrustStore` over `trusted/` and `crl/`.
- `TrustListValidator(pki, peer="client"|"server")`: an asyncua certificate validator (time, application URI, key
  usage, trusted chain, not revoked) that re-reads the trust list each time and files refusals in `rejected/`.
- `OpcUaUserManager` and `OperatorRuleset`: who is who and what each role may do (server side).
- `hash_password(password)`: the `pbkdf2_sha256$...` form a users file may hold instead of a plain password
  (`python -m plant_bridge.opcua_security hash-password` asks for one and prints it).

Roles (server side): an *operator* (asyncua `UserRole.User`) may read, write and call methods; *anonymous*
(`UserRole.Anonymous`) may browse, read and subscribe, and nothing else: a write or a call answers
BadUserAccessDenied. An operator is a user name with its password over a signed channel, or a client whose
certificate (the channel's, or an X509 user token) the trust list accepts (`trusted_certificates_operate`).
A password over an unsecured channel is refused (BadUserAccessDenied): it could be replayed.
"""

from __future__ import annotations

import argparse
import base64
import datetime as dt
import getpass
import hashlib
import hmac
import ipaddress
import logging
import os
import secrets
import socket
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from asyncua import ua
from asyncua.common.utils import ServiceError
from asyncua.crypto import cert_gen, uacrypto
from asyncua.crypto.permission_rules import ADMIN_TYPES, USER_TYPES, PermissionRuleset, User, UserRole
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.x509.oid import ExtendedKeyUsageOID

from twin.errors import ConfigError

__all__ = [
    "cell_application_uri", "OpcUaConfigError", "OpcUaSettings", "OpcUaSecuritySettings", "Pki",
    "ensure_own_certificate", "thumbprint",
    "load_trust_store", "TrustListValidator", "OpcUaUserManager", "OperatorRuleset", "hash_password", "verify_password",
    "read_users_file", "POLICIES",
]

log = logging.getLogger(__name__)

_WHERE = "[opcua.security]"
# the endpoint policies a config may name, and asyncua's names for them
POLICIES: dict[str, ua.SecurityPolicyType] = {
    "Basic256Sha256_Sign": ua.SecurityPolicyType.Basic256Sha256_Sign,
    "Basic256Sha256_SignAndEncrypt": ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt,
}
_KNOWN = {"anonymous", "policies", "pki_dir", "users_file", "users", "trusted_certificates_operate",
          "certificate_days"}
_HASH = "pbkdf2_sha256"
_ITERATIONS = 200_000


def cell_application_uri(cell_id: str) -> str:
    """The cell's OPC UA application URI (in its certificate): its server's, and its links' to the PLC and the
    SCADA, which open their sessions as the same application with the same certificate."""
    return f"urn:finishing-cell:{cell_id}:opcua-server"


class OpcUaConfigError(ConfigError):
    """`[opcua.security]` (or a users file it names) is malformed."""

    def __init__(self, message: str, where: str = _WHERE) -> None:
        super().__init__(where, message)


def _bool(raw: Mapping[str, Any], key: str, default: bool) -> bool:
    v = raw.get(key, default)
    if not isinstance(v, bool):
        raise OpcUaConfigError(f"{key!r} must be true or false, not {v!r}")
    return v


@dataclass(frozen=True)
class OpcUaSecuritySettings:
    """`[opcua.security]`. The defaults: Basic256Sha256 Sign and SignAndEncrypt, anonymous read-only on NoSecurity."""

    anonymous: bool = True  # the NoSecurity endpoint and anonymous (read-only) sessions
    policies: tuple[str, ...] = tuple(POLICIES)
    pki_dir: Path | None = None  # None: <state>/pki; a relative path starts in the state folder
    users: Mapping[str, str] = field(default_factory=dict)  # user name -> password or pbkdf2_sha256 hash
    trusted_certificates_operate: bool = True  # a trusted client certificate may operate without a user name
    certificate_days: int = 1825  # [days] validity of the certificate made on first start

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any] | None, config_dir: Path | None = None) -> OpcUaSecuritySettings:
        raw = dict(raw or {})
        unknown = sorted(set(raw) - _KNOWN)
        if unknown:
            raise OpcUaConfigError(f"unknown key {unknown[0]!r}; known: {', '.join(sorted(_KNOWN))}")
        pol = raw.get("policies", list(POLICIES))
        if not isinstance(pol, list) or not pol or not all(isinstance(p, str) and p in POLICIES for p in pol):
            raise OpcUaConfigError(f"'policies' must be a non-empty list of {', '.join(POLICIES)}; got {pol!r}")
        pki = raw.get("pki_dir", "")
        if not isinstance(pki, str):
            raise OpcUaConfigError(f"'pki_dir' must be a folder path (\"\": <state>/pki), not {pki!r}")
        days = raw.get("certificate_days", 1825)
        if not isinstance(days, int) or isinstance(days, bool) or not 1 <= days <= 36500:
            raise OpcUaConfigError(f"'certificate_days' must be a whole number of days, 1 to 36500, not {days!r}")
        users: dict[str, str] = {}
        inline = raw.get("users", {})
        if not isinstance(inline, Mapping) or not all(isinstance(k, str) and k and isinstance(v, str) and v
                                                      for k, v in inline.items()):
            raise OpcUaConfigError("'users' must be a table of user name = \"password\" (or a pbkdf2_sha256 hash)")
        users.update(inline)
        ufile = raw.get("users_file", "")
        if not isinstance(ufile, str):
            raise OpcUaConfigError(f"'users_file' must be a file path (\"\": none), not {ufile!r}")
        if ufile:
            path = Path(ufile)
            if not path.is_absolute() and config_dir is not None:
                path = Path(config_dir) / path
            for name, secret in read_users_file(path).items():
                if name in users:
                    raise OpcUaConfigError(f"user {name!r} is both in 'users' and in users_file {path}")
                users[name] = secret
        return cls(anonymous=_bool(raw, "anonymous", True), policies=tuple(pol), pki_dir=Path(pki) if pki else None,
                   users=users, trusted_certificates_operate=_bool(raw, "trusted_certificates_operate", True),
                   certificate_days=days)

    def policy_types(self) -> list[ua.SecurityPolicyType]:
        """The endpoints to offer: NoSecurity first when anonymous reading is on, then the signed ones."""
        out = [ua.SecurityPolicyType.NoSecurity] if self.anonymous else []
        return out + [POLICIES[p] for p in self.policies]

    def pki(self, state_dir: Path) -> Pki:
        if self.pki_dir is None:
            return Pki(Path(state_dir) / "pki")
        return Pki(self.pki_dir if self.pki_dir.is_absolute() else Path(state_dir) / self.pki_dir)


@dataclass(frozen=True)
class OpcUaSettings:
    """`[opcua]`: where the cell's server listens (`host`; the port is `up --opcua-port`) and its security."""

    host: str = "127.0.0.1"
    security: OpcUaSecuritySettings = field(default_factory=OpcUaSecuritySettings)

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any] | None, config_dir: Path | None = None) -> OpcUaSettings:
        raw = dict(raw or {})
        unknown = sorted(set(raw) - {"host", "security"})
        if unknown:
            raise OpcUaConfigError(f"unknown key {unknown[0]!r}; known: host, security", where="[opcua]")
        host = raw.get("host", "127.0.0.1")
        if not isinstance(host, str) or not host or any(c in host for c in "/: "):
            raise OpcUaConfigError(f"'host' must be a host name or IPv4 address, not {host!r}", where="[opcua]")
        sec = raw.get("security", {})
        if not isinstance(sec, Mapping):
            raise OpcUaConfigError("'security' must be a table ([opcua.security])", where="[opcua]")
        return cls(host=host, security=OpcUaSecuritySettings.from_dict(sec, config_dir))


def read_users_file(path: Path) -> dict[str, str]:
    """`name:password` or `name:pbkdf2_sha256$...` lines; `#` starts a comment."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise OpcUaConfigError(f"users_file cannot be read: {e}") from None
    users: dict[str, str] = {}
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        name, sep, secret = line.partition(":")
        if not sep or not name.strip() or not secret:
            raise OpcUaConfigError("expected `user:password` (or `user:pbkdf2_sha256$...`)", where=f"{path}:{n}")
        if name.strip() in users:
            raise OpcUaConfigError(f"user {name.strip()!r} is listed twice", where=f"{path}:{n}")
        users[name.strip()] = secret
    return users


# ---------------------------------------------------------------------- passwords
def hash_password(password: str, iterations: int = _ITERATIONS) -> str:
    """`pbkdf2_sha256$<iterations>$<salt>$<hash>` (base64), for a users file."""
    salt = secrets.token_bytes(16)
    digest = hashlib.pbkdf2_hmac("sha256", password.encode(), salt, iterations)
    return f"{_HASH}${iterations}${base64.b64encode(salt).decode()}${base64.b64encode(digest).decode()}"


def verify_password(stored: str, given: str) -> bool:
    """True when `given` is the password `stored` holds (plain or hashed), in constant time."""
    if stored.startswith(_HASH + "$"):
        try:
            _, iterations, salt, digest = stored.split("$")
            want = base64.b64decode(digest)
            got = hashlib.pbkdf2_hmac("sha256", given.encode(), base64.b64decode(salt), int(iterations))
        except (ValueError, TypeError):
            log.warning("a malformed %s hash in the OPC UA users never matches", _HASH)
            return False
        return hmac.compare_digest(want, got)
    return hmac.compare_digest(stored.encode(), given.encode())


# ---------------------------------------------------------------------- certificates
@dataclass(frozen=True)
class Pki:
    """The PKI folder of one application (module docstring)."""

    root: Path

    @property
    def own(self) -> Path:
        return self.root / "own"

    @property
    def trusted(self) -> Path:
        return self.root / "trusted"

    @property
    def crl(self) -> Path:
        return self.root / "crl"

    @property
    def rejected(self) -> Path:
        return self.root / "rejected"

    @property
    def cert_path(self) -> Path:
        return self.own / "cert.der"

    @property
    def key_path(self) -> Path:
        return self.own / "key.pem"

    def create(self) -> Pki:
        for d in (self.own, self.trusted, self.crl, self.rejected):
            d.mkdir(parents=True, exist_ok=True)
        return self


def thumbprint(cert: Path | bytes | x509.Certificate) -> str:
    """The SHA-1 thumbprint OPC UA names a certificate by (hex, lower case)."""
    if isinstance(cert, Path):
        cert = _load_cert(cert.read_bytes())
    elif isinstance(cert, bytes):
        cert = _load_cert(cert)
    return cert.fingerprint(hashes.SHA1()).hex()  # noqa: S303 - OPC UA's thumbprint is SHA-1 by definition


def _load_cert(data: bytes) -> x509.Certificate:
    return x509.load_pem_x509_certificate(data) if data.lstrip().startswith(b"-----") else \
        x509.load_der_x509_certificate(data)


def _usable(cert_path: Path, key_path: Path, app_uri: str) -> bool:
    try:
        cert = _load_cert(cert_path.read_bytes())
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except (OSError, ValueError, TypeError):
        return False
    if key.public_key().public_numbers() != cert.public_key().public_numbers():  # type: ignore[union-attr]
        return False
    now = dt.datetime.now(dt.UTC)
    if not cert.not_valid_before_utc <= now < cert.not_valid_after_utc:
        return False
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return False
    return app_uri in san.get_values_for_type(x509.UniformResourceIdentifier)


def ensure_own_certificate(pki: Pki | Path, app_uri: str, hosts: Sequence[str] = ("127.0.0.1",),
                           common_name: str | None = None, days: int = 1825) -> tuple[Path, Path]:
    """This application's certificate and key, made once (self-signed, client and server use) and then reused.

    A certificate that has expired, or was made for another application URI, is renamed `*.old` and made anew.
    """
    if isinstance(pki, Path):
        pki = Pki(pki)
    pki.create()
    cert_path, key_path = pki.cert_path, pki.key_path
    if _usable(cert_path, key_path, app_uri):
        return cert_path, key_path
    for p in (cert_path, key_path):
        if p.exists():
            p.replace(p.with_name(p.name + ".old"))
            log.warning("OPC UA certificate %s no longer fits %s: kept as %s.old, making a new one", p, app_uri, p.name)
    names: list[x509.GeneralName] = [x509.UniformResourceIdentifier(app_uri)]
    for h in dict.fromkeys([*hosts, socket.gethostname()]):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    key = cert_gen.generate_private_key()
    cert = cert_gen.generate_self_signed_app_certificate(
        key, common_name or app_uri, {}, names,
        extended=[ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH], days=days)
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(cert_gen.dump_private_key_as_pem(key))
    cert_path.write_bytes(uacrypto.der_from_x509(cert))
    log.info("made the OPC UA certificate %s (thumbprint %s) for %s", cert_path, thumbprint(cert), app_uri)
    return cert_path, key_path


async def load_trust_store(pki: Pki | Path) -> TrustStore:
    """asyncua's trust store over `trusted/` (certificates, CAs) and `crl/` (revocation lists)."""
    if isinstance(pki, Path):
        pki = Pki(pki)
    pki.create()
    store = TrustStore([pki.trusted], [pki.crl])
    await store.load()
    return store


class TrustListValidator:
    """A certificate validator for asyncua (`server.set_certificate_validator`, or a client's) over a PKI folder.

    Checks time range, application URI, key usage and extended key usage (client or server, `peer`), a chain to
    `trusted/` and the revocation lists, re-reading the folder on each call; a refused certificate is filed in
    `rejected/` and the refusal (BadCertificateUntrusted, ...) goes back to the peer.
    """

    def __init__(self, pki: Pki | Path, peer: str = "client") -> None:
        if peer not in ("client", "server"):
            raise ValueError(f"peer must be 'client' or 'server', not {peer!r}")
        self.pki = Pki(pki) if isinstance(pki, Path) else pki
        self.store = TrustStore([self.pki.trusted], [self.pki.crl])
        role = CertificateValidatorOptions.PEER_CLIENT if peer == "client" else CertificateValidatorOptions.PEER_SERVER
        self.validator = CertificateValidator(CertificateValidatorOptions.TRUSTED_VALIDATION | role, self.store)
        self.refused = 0

    async def __call__(self, cert: x509.Certificate, app_description: ua.ApplicationDescription) -> None:
        self.pki.create()
        if not any(p.is_file() for p in self.pki.trusted.iterdir()):  # asyncua's store cannot be empty
            self.reject(cert, f"nothing in {self.pki.trusted} is trusted yet")
            raise ServiceError(ua.StatusCodes.BadCertificateUntrusted)
        await self.store.load()
        try:
            await self.validator.validate(cert, app_description)
        except ServiceError as e:
            self.reject(cert, ua.StatusCode(e.code).name)
            raise

    def is_trusted(self, cert: x509.Certificate) -> bool:
        """The chain and revocation check alone (for user certificates), on the trust list as last loaded."""
        return self.store.validate(cert)

    def reject(self, cert: x509.Certificate, why: str) -> Path:
        self.refused += 1
        self.pki.create()
        path = self.pki.rejected / f"{thumbprint(cert)}.der"
        path.write_bytes(uacrypto.der_from_x509(cert))
        cn = cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)
        log.warning("OPC UA certificate %r refused (%s): filed as %s; move it to %s to trust it",
                    cn[0].value if cn else "?", why, path, self.pki.trusted)
        return path


# ---------------------------------------------------------------------- users and roles
class OpcUaUserManager:
    """asyncua's user manager (`Server(user_manager=...)`): operators and anonymous readers (module docstring)."""

    def __init__(self, users: Mapping[str, str], trust: TrustListValidator, anonymous: bool = True,
                 trusted_certificates_operate: bool = True) -> None:
        self.users = dict(users)
        self.trust = trust
        self.anonymous = anonymous
        self.certificates_operate = trusted_certificates_operate

    def get_user(self, iserver: Any, username: str | None = None, password: str | None = None,
                 certificate: Any = None) -> User | None:
        if not certificate:  # asyncua hands b"" for an unsecured channel
            certificate = None
        if username is not None:
            if certificate is None:
                log.warning("OPC UA user %r refused: a password needs a signed channel (Basic256Sha256)", username)
                return None
            stored = self.users.get(username)
            if stored is None or not verify_password(stored, password or ""):
                log.warning("OPC UA user %r refused: unknown user or wrong password", username)
                return None
            return User(role=UserRole.User, name=username)
        if certificate is not None:  # the channel's certificate (validated already) or an X509 user token's
            cert = x509.load_der_x509_certificate(certificate) if isinstance(certificate, bytes) else certificate
            if not self.trust.is_trusted(cert):
                self.trust.reject(cert, "user certificate untrusted")
                return None
            if self.certificates_operate:
                cn = cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)
                return User(role=UserRole.User, name=f"cert:{cn[0].value if cn else thumbprint(cert)}")
            return User(role=UserRole.Anonymous) if self.anonymous else None
        return User(role=UserRole.Anonymous) if self.anonymous else None


_WRITE_TYPES = {ua.NodeId(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary),
                ua.NodeId(ua.ObjectIds.CallRequest_Encoding_DefaultBinary)}


class OperatorRuleset(PermissionRuleset):
    """Operators read, write and call; anonymous sessions only browse, read and subscribe; nobody edits nodes."""

    def __init__(self) -> None:
        user = {ua.NodeId(t) for t in USER_TYPES}
        self._allowed = {UserRole.Admin: user | {ua.NodeId(t) for t in ADMIN_TYPES}, UserRole.User: user,
                         UserRole.Anonymous: user - _WRITE_TYPES}

    def check_validity(self, user: User, action_type_id: ua.NodeId, body: Any) -> bool:
        return action_type_id in self._allowed.get(user.role, set())


# ---------------------------------------------------------------------- command line
def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m plant_bridge.opcua_security",
                                description="helpers for the OPC UA users file and PKI folder")
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("hash-password", help="ask for a password, print its pbkdf2_sha256 hash for a users file")
    tp = sub.add_parser("thumbprint", help="print the SHA-1 thumbprint of a certificate (DER or PEM)")
    tp.add_argument("cert", type=Path)
    args = p.parse_args(argv)
    if args.cmd == "hash-password":
        pw = getpass.getpass("password: ") if sys.stdin.isatty() else sys.stdin.readline().rstrip("\n")
        if not pw:
            print("an empty password is not allowed", file=sys.stderr)
            return 2
        print(hash_password(pw))
        return 0
    print(thumbprint(args.cert))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
