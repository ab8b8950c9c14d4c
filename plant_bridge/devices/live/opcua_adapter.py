"""OPC UA devices (the brushing-machine PLC, the IPP SCADA) on the cell's Zenoh side.

The adapter connects as an OPC UA client, subscribes to every signal variable (the folder
of `signals_folder`, plus the explicit `[<device>.signals]` node ids of `plant.toml`) and
puts each data change on `P/io/<device>/<signal>`; a subscription's first notification is
the full re-read after every (re)connect. A command on `P/cmd/<device>/<command>` becomes
the request/ack handshake (`devices.sim.opcua_server` documents it): write
`{"seq","command","args"}` to the request node, wait for the ack node to carry that `seq`.

When the link drops, the pending command waits and is written again on the next
connection under the same `seq` (the cell's `cmd_id`): the device runs a `seq` once, and a
device that keeps a retentive journal (the simulated ones do) answers it again after a
power cycle instead of running it afresh.
A restarted server (its ServerStatus.StartTime changed) first gets the latched set points
replayed (`latched` in `plant.toml`): the last roller speeds, suction, sponge, spray.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import itertools
import json
import logging
import secrets
from pathlib import Path
from typing import Any

from asyncua import Client, ua
from asyncua.common.subscription import DataChangeEvent, OverflowPolicy, StatusChangeEvent, Subscription
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

from plant_bridge.devices.live.config import BridgeTiming, OpcUaDeviceConfig
from plant_bridge.devices.live.link import LinkedDevice, LinkLost
from plant_bridge.errors import DeviceError
from plant_bridge.opcua_security import (
    Pki,
    TrustListValidator,
    cell_application_uri,
    ensure_own_certificate,
    thumbprint,
)
from plant_bridge.session import Bus

__all__ = ["OpcUaAdapter", "OpcUaPlcAdapter", "OpcUaScadaAdapter", "from_ua", "SIGNAL_QUEUE"]

log = logging.getLogger(__name__)
logging.getLogger("asyncua").setLevel(logging.WARNING)

_SERVER_STATE = ua.NodeId(ua.ObjectIds.Server_ServerStatus_State)
_START_TIME = ua.NodeId(ua.ObjectIds.Server_ServerStatus_StartTime)
# Values a signal's monitored item keeps between two publishes: a signal that changes faster than the
# publishing interval loses none (the server discards the oldest only past this many).
SIGNAL_QUEUE = 64
# Notifications the client holds before the bridge takes them (about 10 s at 10,000 a second); past it
# the link is dropped and made again, so that the subscription's first notification re-reads every value.
EVENT_QUEUE = 100_000


def from_ua(value: Any) -> Any:
    """A JSON-friendly Python value from what an OPC UA variable holds (the empty String is null)."""
    if value == "":
        return None
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, dt.datetime):
        return value.isoformat()
    if isinstance(value, bytes):
        return value.hex()
    if isinstance(value, list | tuple):
        return [from_ua(v) for v in value]
    if isinstance(value, ua.LocalizedText):
        return value.Text
    return str(value)


def _source_time(data: Any) -> float | None:
    """A data change's SourceTimestamp in unix seconds (None if the server gave none)."""
    try:
        stamp = data.monitored_item.Value.SourceTimestamp
    except AttributeError:
        return None
    if not isinstance(stamp, dt.datetime):
        return None
    return (stamp if stamp.tzinfo else stamp.replace(tzinfo=dt.UTC)).timestamp()


class _Pinned:
    """The device's certificate must be the one plant.toml names (its thumbprint), nothing else."""

    def __init__(self, path: Path, device: str) -> None:
        self.path = path
        self.device = device
        self.want = thumbprint(path)

    async def __call__(self, cert: Any, _app: Any) -> None:
        got = thumbprint(cert)
        if got != self.want:
            log.warning("%s: the server's certificate %s is not the pinned %s (%s)", self.device, got, self.want,
                        self.path)
            raise ua.UaStatusCodeError(ua.StatusCodes.BadCertificateUntrusted)


class OpcUaAdapter(LinkedDevice):
    def __init__(self, bus: Bus, config: OpcUaDeviceConfig, timing: BridgeTiming) -> None:
        super().__init__(bus, timing, config.endpoint)
        self.name = config.name
        self.config = config
        self.client: Client | None = None
        self._by_node: dict[ua.NodeId, str] = {}
        self._ack_node: ua.NodeId | None = None
        self._model_node: ua.NodeId | None = None
        self._model_version: Any = None
        self._rebrowse = asyncio.Event()
        self._waiting: dict[str, asyncio.Future[dict[str, Any]]] = {}
        self._recent_acks: dict[str, dict[str, Any]] = {}
        self._seq = itertools.count(1)
        self._nonce = secrets.token_hex(3)
        self._latched: dict[str, tuple[str, dict[str, Any]]] = {}
        self._start_time: Any = None
        self._broken: str | None = None
        self._drain_task: asyncio.Task[None] | None = None
        self._replay_due = False
        self.ns = 0
        self.signals_seen = 0
        self.replays = 0

    # ------------------------------------------------------------------ connect
    def _nid(self, text: str) -> ua.NodeId:
        return ua.NodeId.from_string(text.replace("{ns}", str(self.ns)))

    async def connect(self) -> None:
        self._broken = None
        client = Client(self.config.endpoint, timeout=self.timing.request_timeout_s)
        client.session_timeout = 30000
        self.client = client
        if self.config.security != "none":
            await self._secure(client)
        await client.connect()
        self.ns = await client.get_namespace_index(self.config.namespace)
        start_time = await client.get_node(_START_TIME).read_value()
        restarted = self._start_time is not None and start_time != self._start_time
        self._start_time = start_time
        self._ack_node = self._nid(self.config.ack)
        self._request = client.get_node(self._nid(self.config.request))
        self._by_node = {}
        self._sub = await client.create_subscription(self.config.publishing_interval_ms, None,
                                                     queue_maxsize=EVENT_QUEUE, overflow=OverflowPolicy.DISCONNECT)
        self._sub.set_overflow_disconnect_handler(self._overflowed)
        self._drain_task = asyncio.create_task(self._drain(self._sub), name=f"{self.name}-notifications")
        await self._sub.subscribe_data_change(client.get_node(self._ack_node), queuesize=16)
        if self.config.model_version:
            self._model_node = self._nid(self.config.model_version)
            await self._sub.subscribe_data_change(client.get_node(self._model_node))
        await self._subscribe_signals()
        self._replay_due = restarted and bool(self._latched)

    async def _secure(self, client: Client) -> None:
        """A Basic256Sha256 session: the bridge's own certificate (made once in its PKI folder), the device's
        certificate pinned (`server_certificate`) or judged by the trust list, and the user's password."""
        cfg = self.config
        pki = Pki(cfg.pki or Path("cell-state") / "pki")
        app_uri = cell_application_uri(self.bus.keys.prefix.rsplit("/", 1)[-1])  # the cell's, as its server's
        cert, key = ensure_own_certificate(pki, app_uri)
        client.application_uri = app_uri
        mode = ua.MessageSecurityMode.SignAndEncrypt if cfg.security == "sign-and-encrypt" \
            else ua.MessageSecurityMode.Sign
        pinned = cfg.server_certificate
        client.certificate_validator = _Pinned(pinned, self.name) if pinned is not None \
            else TrustListValidator(pki, peer="server")
        await client.set_security(SecurityPolicyBasic256Sha256, str(cert), str(key),
                                  server_certificate=str(pinned) if pinned is not None else None, mode=mode)
        if cfg.user:
            client.set_user(cfg.user)
            client.set_password(cfg.password)

    async def after_connect(self) -> None:
        if self._replay_due:
            self._replay_due = False
            await self._replay()

    async def _subscribe_signals(self) -> None:
        assert self.client is not None
        wanted: dict[ua.NodeId, str] = {}
        if self.config.signals_folder:
            folder = self.client.get_node(self._nid(self.config.signals_folder))
            for child in await folder.get_children(nodeclassmask=ua.NodeClass.Variable):
                wanted[child.nodeid] = (await child.read_browse_name()).Name
        for signal, text in self.config.signals.items():
            wanted = {n: s for n, s in wanted.items() if s != signal}
            wanted[self._nid(text)] = signal
        new = [n for n in wanted if n not in self._by_node]
        self._by_node.update(wanted)
        if new:
            await self._sub.subscribe_data_change([self.client.get_node(n) for n in new], queuesize=SIGNAL_QUEUE)

    async def serve(self) -> None:
        assert self.client is not None
        state = self.client.get_node(_SERVER_STATE)
        while True:
            try:
                await asyncio.wait_for(self._rebrowse.wait(), timeout=0.5)
            except TimeoutError:
                pass
            if self._broken:
                raise LinkLost(self._broken)
            if self._rebrowse.is_set():
                self._rebrowse.clear()
                await self._subscribe_signals()
            await asyncio.wait_for(state.read_value(), timeout=self.timing.request_timeout_s)

    async def disconnect(self) -> None:
        drain, self._drain_task = self._drain_task, None
        if drain is not None:
            drain.cancel()
        client, self.client = self.client, None
        if client is None:
            return
        try:
            await asyncio.wait_for(client.disconnect(), timeout=1.0)
        except Exception:  # noqa: BLE001 - the server may be gone already
            try:
                client.disconnect_socket()
            except Exception:  # noqa: BLE001
                pass

    # ------------------------------------------------------------------ signals
    async def _drain(self, sub: Subscription) -> None:
        """Take the subscription's notifications as they come: all of one publish in one pass (the
        iterator does not wait while its queue holds some), each put on Zenoh as it is taken."""
        async for event in sub:
            if isinstance(event, DataChangeEvent):
                self._on_change(event.node.nodeid, event.value, _source_time(event.data))
            elif isinstance(event, StatusChangeEvent):
                self._broken = f"subscription status {event.notification.Status}"

    def _overflowed(self) -> None:
        self._broken = (f"more than {EVENT_QUEUE:,} notifications waited for the bridge; the link is made again "
                        "and every value read afresh")

    def _on_change(self, nodeid: ua.NodeId, value: Any, ts: float | None = None) -> None:
        if nodeid == self._ack_node:
            self._on_ack(value)
            return
        if nodeid == self._model_node:
            if self._model_version is not None and value != self._model_version:
                self._rebrowse.set()
            self._model_version = value
            return
        signal = self._by_node.get(nodeid)
        if signal is not None:
            self.signals_seen += 1
            self.publish(signal, from_ua(value), ts)

    # ------------------------------------------------------------------ commands
    def _on_ack(self, text: Any) -> None:
        try:
            ack = json.loads(text) if isinstance(text, str) and text else None
        except ValueError:
            ack = None
        if not isinstance(ack, dict):
            return
        seq = str(ack.get("seq"))
        self._recent_acks[seq] = ack  # an ack that comes before its request is written again (a restarted cell)
        while len(self._recent_acks) > 64:
            self._recent_acks.pop(next(iter(self._recent_acks)))
        fut = self._waiting.get(seq)
        if fut is not None and not fut.done():
            fut.set_result(ack)

    async def _roundtrip(self, command: str, args: dict[str, Any], direct_s: float | None = None,
                         seq: str | None = None) -> dict[str, Any]:
        """Write the request, wait for its ack; across link drops, until it is answered.

        `seq`: the cell's cmd_id (the device runs an id once); `direct_s`: write once on the link
        being set up, and wait at most that long (replays, under a new seq each).
        """
        seq = seq or f"{self._nonce}-{next(self._seq)}"
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        if seq in self._recent_acks:
            return self._recent_acks[seq]
        self._waiting[seq] = fut
        request = json.dumps({"seq": seq, "command": command, "args": args})
        try:
            if direct_s is not None:
                await self._request.write_value(ua.Variant(request, ua.VariantType.String))
                return await asyncio.wait_for(fut, timeout=direct_s)
            while True:
                await self.link_up.wait()
                try:
                    await self._request.write_value(ua.Variant(request, ua.VariantType.String))
                except Exception as e:  # noqa: BLE001 - the link failed under the write: wait for the next one
                    log.info("%s %s: request not written (%s); waiting for the link", self.name, command, e)
                    await self.until_down()
                    continue
                down = asyncio.ensure_future(self.until_down())
                try:
                    await asyncio.wait({fut, down}, return_when=asyncio.FIRST_COMPLETED)
                finally:
                    down.cancel()
                if fut.done():
                    return fut.result()
                self.bus.event("warning", f"{self.name} {command}: link lost while running; the command is sent "
                                          "again when the link is back", code="command-carried", source=self.name)
        finally:
            self._waiting.pop(seq, None)

    async def execute(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        ack = await self._roundtrip(command, args, seq=self.cmd_id)
        if not ack.get("ok"):
            raise DeviceError(self.name, command, str(ack.get("error") or "refused"))
        applied = ack.get("applied") or {}
        self._latch(command, args)
        return dict(applied) if isinstance(applied, dict) else {"value": applied}

    def _latch(self, command: str, args: dict[str, Any]) -> None:
        for spec in self.config.latched:
            verb, _, arg = spec.partition(":")
            if verb == command:
                key = f"{verb}:{args.get(arg)}" if arg else verb
                self._latched[key] = (command, dict(args))

    async def _replay(self) -> None:
        """A restarted server: put back the set points it forgot, before anything else is sent."""
        self.bus.event("warning", f"{self.name} restarted (server start time changed); replaying "
                                  f"{len(self._latched)} set point(s)", code="device-restarted", source=self.name)
        for command, args in list(self._latched.values()):
            ack = await self._roundtrip(command, args, direct_s=60.0)
            self.replays += 1
            if not ack.get("ok"):
                self.bus.event("alarm", f"{self.name} refused the replayed {command} {args}: {ack.get('error')}",
                               code="replay-refused", source=self.name)


class OpcUaPlcAdapter(OpcUaAdapter):
    """The brushing machine's PLC (with the cream machine's and the spray cabin's I/O)."""


class OpcUaScadaAdapter(OpcUaAdapter):
    """The IPP plant SCADA: the line that brings and takes the shoes."""
