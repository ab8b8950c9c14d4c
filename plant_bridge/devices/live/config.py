"""The plant's endpoints and node-id maps (`config/plant.toml`), as immutable data."""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from twin.errors import ConfigError

__all__ = ["OpcUaDeviceConfig", "RobotLineConfig", "RobotRwsConfig", "BridgeTiming", "PlantConfig", "load_plant_config",
           "PLANT_FILE", "SECURITY_MODES"]

PLANT_FILE = "plant.toml"
SECURITY_MODES = ("none", "sign", "sign-and-encrypt")


@dataclass(frozen=True)
class BridgeTiming:
    reconnect_min_s: float = 0.1
    reconnect_max_s: float = 2.0
    connect_timeout_s: float = 3.0
    request_timeout_s: float = 4.0


@dataclass(frozen=True)
class OpcUaDeviceConfig:
    name: str
    endpoint: str
    namespace: str
    request: str
    ack: str
    signals_folder: str | None = None
    model_version: str | None = None
    signals: Mapping[str, str] = field(default_factory=dict)  # signal -> node id
    latched: tuple[str, ...] = ()
    publishing_interval_ms: float = 50.0
    # the session's security (README, "OPC UA security"): "none", or Basic256Sha256 "sign" / "sign-and-encrypt"
    security: str = "none"
    user: str | None = None  # a user name for the session (None: anonymous); its password below
    password: str = ""
    server_certificate: Path | None = None  # the device's certificate, pinned; None: the trust list decides
    pki: Path | None = None  # the bridge's own PKI folder (own certificate, trusted/, rejected/): <state>/pki

    def with_endpoint(self, endpoint: str) -> OpcUaDeviceConfig:
        return replace(self, endpoint=endpoint)

    def with_pki(self, pki: Path | None) -> OpcUaDeviceConfig:
        """This config with the bridge's PKI folder, unless plant.toml names one already."""
        return self if self.pki is not None or pki is None else replace(self, pki=Path(pki))


@dataclass(frozen=True)
class RobotLineConfig:
    host: str
    port: int
    ftp_host: str
    ftp_port: int
    ftp_user: str
    ftp_password: str
    ftp_dir: str = "/"
    ping_s: float = 1.0
    name: str = "robot"

    @property
    def endpoint(self) -> str:
        return f"tcp://{self.host}:{self.port}"

    def with_ports(self, port: int, ftp_port: int, host: str = "127.0.0.1") -> RobotLineConfig:
        return replace(self, host=host, port=port, ftp_host=host, ftp_port=ftp_port)


@dataclass(frozen=True)
class RobotRwsConfig:
    """`[robot] protocol = "rws"`: ABB Robot Web Services (`rws_version` 1: RobotWare 6; 2: OmniCore)."""

    url: str
    user: str
    password: str
    rws_version: int = 1
    task: str = "T_ROB1"
    poll_s: float = 0.2
    timeout_s: float = 10.0
    name: str = "robot"

    @property
    def endpoint(self) -> str:
        return self.url

    def with_url(self, url: str) -> RobotRwsConfig:
        return replace(self, url=url)


@dataclass(frozen=True)
class PlantConfig:
    plc: OpcUaDeviceConfig
    scada: OpcUaDeviceConfig
    robot: RobotLineConfig | RobotRwsConfig
    timing: BridgeTiming = BridgeTiming()
    path: Path | None = None

    def with_pki(self, pki: Path | None) -> PlantConfig:
        """The bridge's PKI folder (its own certificate, trusted devices) on both OPC UA links."""
        return replace(self, plc=self.plc.with_pki(pki), scada=self.scada.with_pki(pki))


def _str(d: Mapping[str, Any], key: str, where: str, default: str | None = None) -> str:
    v = d.get(key, default)
    if not isinstance(v, str) or not v:
        raise ConfigError(where, f"`{key}` must be a non-empty string, got {v!r}")
    return v


def _num(d: Mapping[str, Any], key: str, where: str, default: float) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
        raise ConfigError(where, f"`{key}` must be a positive number, got {v!r}")
    return float(v)


def _opcua(name: str, d: Mapping[str, Any], where: str, base: Path = Path(".")) -> OpcUaDeviceConfig:
    if d.get("protocol", "opcua") != "opcua":
        raise ConfigError(where, f"[{name}] protocol must be \"opcua\", got {d.get('protocol')!r}")
    endpoint = _str(d, "endpoint", where)
    if not endpoint.startswith("opc.tcp://"):
        raise ConfigError(where, f"[{name}] endpoint must be an opc.tcp:// URL, got {endpoint!r}")
    signals = d.get("signals", {})
    if not isinstance(signals, Mapping) or not all(isinstance(v, str) for v in signals.values()):
        raise ConfigError(where, f"[{name}.signals] maps signal names to node ids (strings)")
    folder = d.get("signals_folder")
    if folder is None and not signals:
        raise ConfigError(where, f"[{name}] needs `signals_folder` or a [{name}.signals] table")
    latched = d.get("latched", [])
    if not isinstance(latched, list) or not all(isinstance(x, str) for x in latched):
        raise ConfigError(where, f"[{name}] latched must be a list of \"command\" or \"command:arg\"")
    security = d.get("security", "none")
    if security not in SECURITY_MODES:
        raise ConfigError(where, f"[{name}] security must be one of {', '.join(map(repr, SECURITY_MODES))}, "
                                 f"got {security!r}")
    user = d.get("user")
    if user is not None and (not isinstance(user, str) or not user):
        raise ConfigError(where, f"[{name}] user must be a user name (leave it out for an anonymous session)")
    if user is not None and security == "none":
        raise ConfigError(where, f"[{name}] a user's password is not sent over an unsecured session: set "
                                 "security = \"sign-and-encrypt\" (or \"sign\")")
    password = os.environ.get(f"FINISHING_CELL_{name.upper()}_OPCUA_PASSWORD", d.get("password", ""))
    if not isinstance(password, str):
        raise ConfigError(where, f"[{name}] password must be a string")
    paths: dict[str, Path | None] = {}
    for key in ("server_certificate", "pki_dir"):
        v = d.get(key, "")
        if not isinstance(v, str):
            raise ConfigError(where, f"[{name}] {key} must be a file path, got {v!r}")
        paths[key] = (Path(v) if Path(v).is_absolute() else base / v) if v else None
    cert = paths["server_certificate"]
    if cert is not None and not cert.is_file():
        raise ConfigError(where, f"[{name}] server_certificate {cert} is not a file")
    return OpcUaDeviceConfig(
        name=name, endpoint=endpoint, namespace=_str(d, "namespace", where), request=_str(d, "request", where),
        ack=_str(d, "ack", where), signals_folder=folder, model_version=d.get("model_version"),
        signals=dict(signals), latched=tuple(latched),
        publishing_interval_ms=_num(d, "publishing_interval_ms", where, 50.0),
        security=security, user=user, password=password, server_certificate=cert, pki=paths["pki_dir"])


def _robot(d: Mapping[str, Any], where: str) -> RobotLineConfig | RobotRwsConfig:
    protocol = d.get("protocol", "line")
    if protocol == "rws":
        url = urlparse(_str(d, "url", where))
        if url.scheme not in ("http", "https") or not url.hostname:
            raise ConfigError(where, f"[robot] url must be http[s]://HOST[:PORT], got {d.get('url')!r}")
        version = d.get("rws_version", 1)
        if version not in (1, 2):
            raise ConfigError(where, f"[robot] rws_version must be 1 (RobotWare 6) or 2 (OmniCore), got {version!r}")
        password = os.environ.get("FINISHING_CELL_ROBOT_PASSWORD", d.get("password", ""))
        return RobotRwsConfig(url=f"{url.scheme}://{url.netloc}", user=_str(d, "user", where, "Default User"),
                              password=str(password), rws_version=int(version), task=_str(d, "task", where, "T_ROB1"),
                              poll_s=_num(d, "poll_s", where, 0.2))
    if protocol != "line":
        raise ConfigError(where, f"[robot] protocol must be \"line\" (line + FTP) or \"rws\" (Robot Web Services), "
                                 f"got {protocol!r}")
    line = urlparse(_str(d, "endpoint", where))
    ftp = urlparse(_str(d, "ftp", where))
    if line.scheme != "tcp" or not line.hostname or not line.port:
        raise ConfigError(where, f"[robot] endpoint must be tcp://HOST:PORT, got {d.get('endpoint')!r}")
    if ftp.scheme != "ftp" or not ftp.hostname:
        raise ConfigError(where, f"[robot] ftp must be ftp://HOST[:PORT]/[DIR], got {d.get('ftp')!r}")
    password = os.environ.get("FINISHING_CELL_ROBOT_FTP_PASSWORD", d.get("ftp_password", ""))
    return RobotLineConfig(
        host=line.hostname, port=int(line.port), ftp_host=ftp.hostname, ftp_port=int(ftp.port or 21),
        ftp_user=_str(d, "ftp_user", where, "anonymous"), ftp_password=str(password), ftp_dir=ftp.path or "/",
        ping_s=_num(d, "ping_s", where, 1.0))


def load_plant_config(config_dir: str | Path) -> PlantConfig:
    """Read `<config_dir>/plant.toml`; every problem is a ConfigError naming the file and the key."""
    path = Path(config_dir) / PLANT_FILE
    where = str(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(where, "missing: the plant's endpoints and node ids live here (see config/plant.toml)") \
            from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(where, f"not valid TOML: {e}") from None
    for section in ("plc", "scada", "robot"):
        if not isinstance(raw.get(section), Mapping):
            raise ConfigError(where, f"a [{section}] section is required")
    b = raw.get("bridge", {})
    timing = BridgeTiming(
        reconnect_min_s=_num(b, "reconnect_min_s", where, 0.1), reconnect_max_s=_num(b, "reconnect_max_s", where, 2.0),
        connect_timeout_s=_num(b, "connect_timeout_s", where, 3.0),
        request_timeout_s=_num(b, "request_timeout_s", where, 4.0))
    return PlantConfig(plc=_opcua("plc", raw["plc"], where, path.parent),
                       scada=_opcua("scada", raw["scada"], where, path.parent),
                       robot=_robot(raw["robot"], where), timing=timing, path=path)
