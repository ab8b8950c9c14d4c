"""A simulated device (the brushing-machine PLC, the IPP SCADA) behind its own OPC UA server.

Address space, in the namespace `urn:finishing-cell:sim:<device>` (string node ids):

    Objects/<Device>                     s=<device>
      Signals/                           s=<device>.Signals
        <signal>  (read-only variable)   s=<device>.Signals.<signal>   Boolean, Int64, Double or String
      Command/                           s=<device>.Command
        Request   (String, writable)     s=<device>.Command.Request    {"seq", "command", "args"}
        Ack       (String)               s=<device>.Command.Ack        {"seq", "command", "ok", "error", "applied", "n"}
        Busy      (Boolean)              s=<device>.Command.Busy
      ModelVersion (UInt32)              s=<device>.ModelVersion       bumped when a signal variable is added

The handshake: the client writes a request with a new `seq`; the device runs requests one
at a time in arrival order and writes the ack with the same `seq` when done. A request
whose `seq` it is already running, or has ever acknowledged (its retentive journal,
`devices.sim.journal`, survives a power cycle), is not run again: a client that reconnects
simply writes its pending request once more, and a restarted cell that sends a command again
under the same `seq` (its `cmd_id`) gets the first ack. As in a PLC there are no
nulls: a null signal (no shoe at the transfer, no wax) is the empty String. A value that
is neither a number, a boolean nor a string is JSON in a String.
"""

from __future__ import annotations

import asyncio
import datetime
import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from asyncua import Server, ua
from asyncua.common.callback import CallbackType, ServerItemCallback

from plant_bridge.devices.sim.base import SimDevice
from plant_bridge.opcua_security import POLICIES, OpcUaUserManager, Pki, TrustListValidator, ensure_own_certificate
from plant_bridge.tasks import cancel_and_wait

__all__ = ["OpcUaDeviceServer", "DeviceSecurity", "to_variant", "namespace_uri"]

_MODES = {"sign": "Basic256Sha256_Sign", "sign-and-encrypt": "Basic256Sha256_SignAndEncrypt"}


@dataclass(frozen=True)
class DeviceSecurity:
    """A simulated device that offers only a Basic256Sha256 endpoint, as a locked-down PLC does.

    Its certificate is made once in `pki` (`own/`). Client certificates: any is accepted unless
    `trust_clients` (then only those that chain to `pki/trusted/`; refused ones go to `rejected/`).
    With `users`, a session needs one of them and its password; without, anonymous sessions (over the
    secured channel) are allowed.
    """

    pki: Path
    mode: str = "sign-and-encrypt"  # or "sign"
    users: Mapping[str, str] = field(default_factory=dict)
    trust_clients: bool = False

    def __post_init__(self) -> None:
        if self.mode not in _MODES:
            raise ValueError(f"a device's security mode is one of {', '.join(_MODES)}, not {self.mode!r}")

log = logging.getLogger(__name__)
logging.getLogger("asyncua").setLevel(logging.WARNING)


def namespace_uri(device: str) -> str:
    return f"urn:finishing-cell:sim:{device}"


def to_variant(value: Any) -> ua.Variant:
    """The OPC UA value of one signal (see the module's docstring)."""
    if value is None:
        return ua.Variant("", ua.VariantType.String)
    if isinstance(value, bool):
        return ua.Variant(value, ua.VariantType.Boolean)
    if isinstance(value, int):
        return ua.Variant(value, ua.VariantType.Int64)
    if isinstance(value, float):
        return ua.Variant(value, ua.VariantType.Double)
    if isinstance(value, str):
        return ua.Variant(value, ua.VariantType.String)
    return ua.Variant(json.dumps(value), ua.VariantType.String)


class OpcUaDeviceServer:
    """`await start()` / `await stop()`; the device's logic runs while the server is up."""

    def __init__(self, device: SimDevice, host: str, port: int, object_name: str,
                 security: DeviceSecurity | None = None) -> None:
        self.device = device
        self.security = security
        self.cert_path: Path | None = None  # its certificate, when it has security
        self.host = host
        self.port = port
        self.object_name = object_name
        self.name = device.name
        self.url = f"opc.tcp://{host}:{port}/{device.name}/"
        self.server: Server | None = None
        self.ns = 0
        self._vars: dict[str, ua.NodeId] = {}
        self._vtypes: dict[str, ua.VariantType] = {}
        self._pending: dict[str, Any] = {}
        self._dirty = asyncio.Event()
        self._requests: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
        self._running_seq: str | None = None
        self._queued: set[str] = set()
        self._acks_written = 0
        self._tasks: list[asyncio.Task[None]] = []
        self.requests_seen = 0

    def _nid(self, path: str) -> ua.NodeId:
        return ua.NodeId(f"{self.name}.{path}" if path else self.name, self.ns)

    async def start(self) -> None:
        server = Server()
        await server.init()
        server.set_endpoint(self.url)
        server.set_server_name(f"finishing-cell simulated {self.object_name}")
        if self.security is None:
            server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
        else:
            await self._secure(server)
        self.ns = await server.register_namespace(namespace_uri(self.name))
        objects = server.nodes.objects
        obj = await objects.add_object(self._nid(""), ua.QualifiedName(self.object_name, self.ns))
        self._signals = await obj.add_folder(self._nid("Signals"), ua.QualifiedName("Signals", self.ns))
        cmd = await obj.add_object(self._nid("Command"), ua.QualifiedName("Command", self.ns))
        self._request = await cmd.add_variable(self._nid("Command.Request"), ua.QualifiedName("Request", self.ns),
                                               "", ua.VariantType.String)
        await self._request.set_writable(True)
        self._ack = await cmd.add_variable(self._nid("Command.Ack"), ua.QualifiedName("Ack", self.ns), "",
                                           ua.VariantType.String)
        self._busy = await cmd.add_variable(self._nid("Command.Busy"), ua.QualifiedName("Busy", self.ns), False,
                                            ua.VariantType.Boolean)
        self._model = await obj.add_variable(self._nid("ModelVersion"), ua.QualifiedName("ModelVersion", self.ns),
                                             0, ua.VariantType.UInt32)
        self.server = server
        server.subscribe_server_callback(CallbackType.PostWrite, self._on_write)
        self.device.sinks.append(self._on_signal)
        for signal, value in list(self.device.values.items()):  # a restarted server shows the last values
            self._pending[signal] = value
        await self._flush()
        await server.start()
        self._tasks = [
            asyncio.create_task(self._writer(), name=f"opcua-{self.name}-signals"),
            asyncio.create_task(self._commands(), name=f"opcua-{self.name}-commands"),
            asyncio.create_task(self.device.run(), name=f"sim-{self.name}"),
        ]
        log.info("simulated %s on %s", self.name, self.url)

    async def _secure(self, server: Server) -> None:
        sec = self.security
        assert sec is not None
        uri = namespace_uri(self.name)
        await server.set_application_uri(uri)
        pki = Pki(sec.pki)
        self.cert_path, key = ensure_own_certificate(pki, uri, [self.host], common_name=f"simulated {self.name}")
        await server.load_certificate(str(self.cert_path))
        await server.load_private_key(str(key))
        validator = TrustListValidator(pki, peer="client")
        if sec.trust_clients:
            server.set_certificate_validator(validator)  # type: ignore[arg-type]
        server.set_security_policy([POLICIES[_MODES[sec.mode]]])
        if sec.users:
            server.iserver.set_user_manager(OpcUaUserManager(sec.users, validator, anonymous=False,  # type: ignore[arg-type]
                                                             trusted_certificates_operate=False))
            server.set_identity_tokens([ua.UserNameIdentityToken])

    async def stop(self) -> None:
        if self._on_signal in self.device.sinks:
            self.device.sinks.remove(self._on_signal)
        await cancel_and_wait(self._tasks)
        self._tasks = []
        if self.server is not None:
            try:
                await self.server.stop()
            except Exception as e:  # noqa: BLE001 - stopping anyway
                log.debug("%s server stop: %s", self.name, e)
            self.server = None

    # ------------------------------------------------------------------ signals
    def _on_signal(self, signal: str, value: Any, ts: float) -> None:
        self._pending[signal] = (value, ts)
        self._dirty.set()

    async def _writer(self) -> None:
        while True:
            await self._dirty.wait()
            self._dirty.clear()
            await self._flush()

    async def _flush(self) -> None:
        pending, self._pending = self._pending, {}
        added = False
        for signal, (value, ts) in pending.items():
            added = await self._write(signal, value, ts) or added
        if added:
            version = int(await self._model.read_value()) + 1
            await self._model.write_value(ua.Variant(version, ua.VariantType.UInt32))

    async def _write(self, signal: str, value: Any, ts: float | None = None) -> bool:
        """Write one signal, with `ts` (unix seconds) as its SourceTimestamp; create its variable first if it
        is new (True then)."""
        variant = to_variant(value)
        vtype = self._vtypes.get(signal)
        if vtype == ua.VariantType.Double and variant.VariantType == ua.VariantType.Int64:
            variant = ua.Variant(float(value), ua.VariantType.Double)
        elif vtype == ua.VariantType.Int64 and isinstance(value, float) and value.is_integer():
            variant = ua.Variant(int(value), ua.VariantType.Int64)
        stamp = None if ts is None else datetime.datetime.fromtimestamp(ts, datetime.UTC)
        nid = self._vars.get(signal)
        assert self.server is not None
        if nid is None:
            vtype = variant.VariantType
            nid = self._nid(f"Signals.{signal}")
            await self._signals.add_variable(nid, ua.QualifiedName(signal, self.ns), variant,
                                             datatype=ua.NodeId(vtype.value))
            self._vars[signal], self._vtypes[signal] = nid, vtype
            # its first value with its time too (a new variable's is the server's wall clock)
            await self.server.write_attribute_value(nid, ua.DataValue(variant, SourceTimestamp=stamp))
            return True
        if variant.VariantType != vtype:
            log.warning("%s: signal %s changed type (%s to %s); the value is sent as text", self.name, signal,
                        vtype, variant.VariantType)
            variant = ua.Variant(json.dumps(value), ua.VariantType.String) if vtype == ua.VariantType.String \
                else variant
        await self.server.write_attribute_value(nid, ua.DataValue(variant, SourceTimestamp=stamp))
        return False

    # ------------------------------------------------------------------ commands
    async def _on_write(self, event: ServerItemCallback, _dispatcher: Any) -> None:
        if not event.is_external:
            return
        for wv, status in zip(event.request_params.NodesToWrite, event.response_params or [], strict=False):
            if wv.NodeId != self._request.nodeid or not status.is_good():
                continue
            text = wv.Value.Value.Value if wv.Value is not None and wv.Value.Value is not None else None
            try:
                req = json.loads(text) if isinstance(text, str) and text else None
                if not isinstance(req, dict) or "seq" not in req or not isinstance(req.get("command"), str):
                    raise ValueError('a request is {"seq": ..., "command": "...", "args": {...}}')
            except ValueError as e:
                await self._write_ack({"seq": None, "command": None, "ok": False, "error": f"bad request: {e}",
                                       "applied": {}})
                continue
            self.requests_seen += 1
            if str(req["seq"]) == self._running_seq or str(req["seq"]) in self._queued:
                continue  # already running or queued: its ack will come
            done = self._journaled_ack(req)
            if done is not None:
                await self._write_ack(done)  # done already (this power cycle or before): the same ack again
                continue
            self._queued.add(str(req["seq"]))
            self._requests.put_nowait(req)

    async def _commands(self) -> None:
        while True:
            req = await self._requests.get()
            seq = str(req["seq"])  # its journal was asked in _on_write; run_command asks it again
            self._queued.discard(seq)
            self._running_seq = seq
            await self._busy.write_value(True)
            command, args = req["command"], req.get("args") or {}
            ok, result = await self.device.run_command(seq, command, dict(args) if isinstance(args, dict) else {})
            await self._flush()  # the signals the command changed go out before its ack
            self._running_seq = None
            await self._write_ack(_ack(req["seq"], command, ok, result))
            await self._busy.write_value(False)

    def _journaled_ack(self, req: dict[str, Any]) -> dict[str, Any] | None:
        """The ack of a request the device's retentive journal holds as finished, else None."""
        entry = self.device.journal.finished(self.device.name, str(req["seq"]))
        if entry is None:
            return None
        return _ack(req["seq"], entry.verb, entry.state == "done", entry.result)

    async def _write_ack(self, ack: dict[str, Any]) -> None:
        # `n` counts the acks: the same ack written again is a new value, so a subscriber hears it again
        self._acks_written += 1
        await self._ack.write_value(ua.Variant(json.dumps({**ack, "n": self._acks_written}), ua.VariantType.String))


def _ack(seq: Any, command: str, ok: bool, result: Any) -> dict[str, Any]:
    if ok:
        return {"seq": seq, "command": command, "ok": True, "error": None, "applied": result}
    return {"seq": seq, "command": command, "ok": False, "error": str(result), "applied": {}}
