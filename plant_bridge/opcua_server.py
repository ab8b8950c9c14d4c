"""The cell's own OPC UA server, for the plant's SCADA: PackML by OPC 30050, counters, orders, storages.

Default `opc.tcp://127.0.0.1:4840/finishing-cell/` (`up --opcua-port`, 0 = none; `[opcua] host`). Namespaces:
`urn:finishing-cell:<cell_id>` (index 2, the cell's own nodes, string NodeIds) and
`http://opcfoundation.org/UA/PackML/` (index 3, the vendored OPC 30050 nodeset, `plant_bridge/nodesets/`); the
server's application URI (index 1, in its certificate) is `urn:finishing-cell:<cell_id>:opcua-server`.

The cell is an instance of the companion specification's `PackMLBaseObjectType`, at Objects/FinishingCell
(also organized by Objects/PackMLObjects); browse names in the PackML namespace unless marked 0:

    FinishingCell                                s=Cell            TypeDefinition PackMLBaseObjectType
      BaseStateMachine                           s=Cell.BaseStateMachine  (PackMLBaseStateMachineType)
        0:CurrentState (LocalizedText) + 0:Id (NodeId of the state in the type) + 0:Number (UInt32, StateNumber)
        0:AvailableStates, 0:AvailableTransitions (NodeId[] of the type's states / transitions possible now)
        Abort() Clear()
        MachineState                             (PackMLMachineStateMachineType): the same variables; Stop() Reset()
          ExecuteState                           (PackMLExecuteStateMachineType): the same variables;
                                                 Start() Hold() Unhold() Suspend() Unsuspend() Reset() ToComplete()
      Status     UnitModeCurrent (1 Produce, 2 Maintenance, 3 Manual), EquipmentStarved (no unfinished order),
                 EquipmentBlocked, MachSpeed, CurMachSpeed, UnitSupportedModes
      Admin      ProdProcessedCount, ProdDefectiveCount (PackMLCountDataType[]: shoes)
      PackMLVersion, TagID (the cell id)
      SetUnitMode(RequestedMode Int32); SetMachSpeed, SetParameter, SetProduct answer BadNotSupported

The state machine is hierarchical, as the specification models it: BaseStateMachine is Aborting, Aborted or
Cleared; inside Cleared, MachineState is Clearing, Stopped, Stopping or Running; inside Running, ExecuteState is
Resetting, Idle, Starting, Execute, Holding, Held, ... (a sub-machine that is not active reads BadStateNotActive).
Every value follows `plant_bridge/packml.py` through `CellOperation`; every method drives it.

The earlier PackTags-like tree stays as an alias (same values, same commands), for clients written against it:

      PackML (urn ns)                            s=Cell.PackML      methods Reset Start Stop Hold Unhold
                                                                    Suspend Unsuspend Abort Clear ()
                                                                    SetUnitMode (Int32)
        Status/StateCurrent (Int32, PackTags number) s=Cell.PackML.Status.StateCurrent
        Status/StateName (String)  Status/UnitModeCurrent (Int32)  Status/UnitModeName (String)
        Status/AllowedCommands (String[])  Status/HoldReasons (String[])
        Command/CntrlCmd (Int32, writable)  Command/CmdChangeRequest (Boolean, writable)
        Command/UnitMode (Int32, writable)  Command/UnitModeChangeRequest (Boolean, writable)
        Command/LastResult (String)         the PackTags handshake: write CntrlCmd, then
                                            CmdChangeRequest = true; the cell executes it and
                                            puts CmdChangeRequest back to false
        Admin/ProdProcessedCount Admin/ProdDefectiveCount Admin/GoodCount Admin/RejectedCount (Int64)
      Orders/Current (String[], ids not finished)  Orders/States (String, JSON {id: state})  Orders/Count
      Storages/Occupied (Int32)  Storages/Storage01 .. /StorageNN: ShoeId (String), ReadyAt (Double, unix s;
                                 0 = none), InService (Boolean)
      Devices/RobotConnected, PlcConnected, ScadaConnected (Boolean)

A method that the current state does not allow answers BadInvalidState (the alias's methods with the reason).

Security (`[opcua.security]`, `plant_bridge/opcua_security.py`): endpoints Basic256Sha256 Sign and SignAndEncrypt
with the server's certificate `<state>/pki/own/cert.der` (made on first start, then reused), plus NoSecurity for
anonymous reading (`anonymous = false` removes it). Client certificates must chain to `<state>/pki/trusted/`
(refused ones land in `<state>/pki/rejected/`). Writes and method calls need an operator: a user name and password
(`users`, `users_file`) over a signed channel, or a trusted client certificate; anonymous sessions may browse, read
and subscribe, and a write or call answers BadUserAccessDenied.
"""

from __future__ import annotations

import asyncio
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from asyncua import Node, Server, ua
from asyncua.common.callback import CallbackType, ServerItemCallback
from asyncua.common.instantiate_util import instantiate

from plant_bridge.nodesets import PACKML_NODESET, PACKML_URI
from plant_bridge.opcua_security import (
    OpcUaSecuritySettings,
    OpcUaUserManager,
    OperatorRuleset,
    TrustListValidator,
    cell_application_uri,
    ensure_own_certificate,
)
from plant_bridge.operation import CellOperation
from plant_bridge.packml import ACTING_STATES, TRANSITIONS, PackmlError, PackmlState, parse_command
from plant_bridge.tasks import cancel_and_wait
from twin.state import TwinState

__all__ = ["CellOpcUaServer", "PACKML_METHODS", "PACKML_BASE_OBJECT_TYPE"]

log = logging.getLogger(__name__)
logging.getLogger("asyncua").setLevel(logging.WARNING)

PACKML_METHODS = ("Reset", "Start", "Stop", "Hold", "Unhold", "Suspend", "Unsuspend", "Abort", "Clear")
PACKML_BASE_OBJECT_TYPE = 6  # PackMLBaseObjectType, numeric id in the PackML namespace (PackML.NodeIds.csv)
_PACKML_OBJECTS = 72  # the PackMLObjects folder
_ADMIN_COUNTS = {"ProdProcessedCount": 120, "ProdDefectiveCount": 119}  # Admin's optional counters
_UNSUPPORTED = ("SetMachSpeed", "SetParameter", "SetProduct")
_METHOD_COMMAND = {"ToComplete": "Complete"}  # OPC 30050 method name -> PackML command, where they differ
_VT = ua.VariantType
# UNECE Rec. 20 "H87" (piece), as OPC 10000-8 encodes it: UnitId = the code's three bytes
_PIECE = ua.EUInformation(NamespaceUri="http://www.opcfoundation.org/UA/units/un/cefact",
                          UnitId=(ord("H") << 16) | (ord("8") << 8) | ord("7"),
                          DisplayName=ua.LocalizedText("pcs"), Description=ua.LocalizedText("piece"))
_STATE_TYPES = (ua.NodeId(ua.ObjectIds.StateType), ua.NodeId(ua.ObjectIds.InitialStateType))


@dataclass
class _Level:
    """One state machine of the hierarchy: its instance, its type's states and transitions."""

    node: Node
    states: dict[str, tuple[ua.NodeId, int]] = field(default_factory=dict)  # name -> (state node in type, number)
    transitions: list[tuple[ua.NodeId, str, str, str | None]] = field(default_factory=list)  # id, from, to, cause
    substates: dict[str, _Level] = field(default_factory=dict)  # composite state name -> its sub-machine
    vars: dict[str, Node] = field(default_factory=dict)


class CellOpcUaServer:
    def __init__(self, operation: CellOperation, state: TwinState, cell_id: str, host: str = "127.0.0.1",
                 port: int = 4840, sync_s: float = 0.1, security: OpcUaSecuritySettings | None = None,
                 state_dir: Path = Path("cell-state")) -> None:
        self.operation = operation
        self.state = state
        self.cell_id = cell_id
        self.host = host
        self.port = port
        self.url = f"opc.tcp://{host}:{port}/finishing-cell/"
        self.namespace_uri = f"urn:finishing-cell:{cell_id}"
        # the server's own URI (namespace 1, and in its certificate): apart from the cell's namespace, which
        # stays index 2 as it always was (`ns=2;s=Cell...`); PackML's comes after it
        self.application_uri = cell_application_uri(cell_id)
        self.sync_s = sync_s
        self.security = security or OpcUaSecuritySettings()
        self.pki = self.security.pki(state_dir)
        self.cert_path: Path | None = None
        self.server: Server | None = None
        self.ns = 0
        self.pk = 0
        self._vars: dict[str, Any] = {}
        self._last: dict[str, Any] = {}
        self._task: asyncio.Task[None] | None = None
        self._base: _Level | None = None
        self.commands = 0
        self.last_refusal = ""

    def _nid(self, path: str) -> ua.NodeId:
        return ua.NodeId(f"Cell.{path}" if path else "Cell", self.ns)

    async def _var(self, parent: Any, path: str, value: Any, vtype: ua.VariantType, writable: bool = False) -> None:
        name = path.rsplit(".", 1)[-1]
        node = await parent.add_variable(self._nid(path), ua.QualifiedName(name, self.ns), ua.Variant(value, vtype))
        if writable:
            await node.set_writable(True)
        self._vars[path] = (node, vtype)
        self._last[path] = value

    # ------------------------------------------------------------------ life cycle
    async def _secure(self, server: Server) -> None:
        sec = self.security
        self.cert_path, key_path = ensure_own_certificate(self.pki, self.application_uri, [self.host],
                                                          common_name=f"finishing-cell {self.cell_id}",
                                                          days=sec.certificate_days)
        await server.load_certificate(str(self.cert_path))
        await server.load_private_key(str(key_path))
        validator = TrustListValidator(self.pki, peer="client")
        server.set_certificate_validator(validator)  # type: ignore[arg-type]
        server.iserver.set_user_manager(OpcUaUserManager(sec.users, validator, anonymous=sec.anonymous,  # type: ignore[arg-type]
                                                         trusted_certificates_operate=sec.trusted_certificates_operate))
        server.set_security_policy(sec.policy_types(), permission_ruleset=OperatorRuleset())  # type: ignore[arg-type]
        server.set_identity_tokens([ua.AnonymousIdentityToken, ua.UserNameIdentityToken, ua.X509IdentityToken])

    async def start(self) -> None:
        server = Server()
        await server.init()
        server.set_endpoint(self.url)
        server.set_server_name(f"finishing-cell {self.cell_id}")
        server.product_uri = "urn:finishing-cell"
        await server.set_application_uri(self.application_uri)
        await self._secure(server)
        self.ns = await server.register_namespace(self.namespace_uri)
        await server.import_xml(str(PACKML_NODESET))
        self.pk = await server.get_namespace_index(PACKML_URI)
        self.server = server
        cell = await self._packml_object(server)
        await self._alias(cell)
        server.subscribe_server_callback(CallbackType.PostWrite, self._on_write)
        await self.sync()
        await server.start()
        self._task = asyncio.create_task(self._sync_loop(), name="cell-opcua-sync")
        log.info("cell OPC UA server on %s (PackML, %s)", self.url, ", ".join(p.name for p in self.security
                                                                                 .policy_types()))

    async def stop(self) -> None:
        if self._task is not None:
            await cancel_and_wait([self._task])
        if self.server is not None:
            try:
                await self.server.stop()
            except Exception as e:  # noqa: BLE001
                log.debug("cell OPC UA stop: %s", e)
            self.server = None

    # ------------------------------------------------------------------ the OPC 30050 object
    async def _packml_object(self, server: Server) -> Node:
        pk, objects = self.pk, server.nodes.objects
        base_type = server.get_node(ua.NodeId(PACKML_BASE_OBJECT_TYPE, pk))
        await instantiate(objects, base_type, nodeid=self._nid(""), bname=ua.QualifiedName("FinishingCell", self.ns),
                          dname=ua.LocalizedText("FinishingCell"), instantiate_optional=False)
        cell = server.get_node(self._nid(""))
        await server.get_node(ua.NodeId(_PACKML_OBJECTS, pk)).add_reference(cell.nodeid, ua.ObjectIds.Organizes)
        await cell.add_property(self._nid("PackMLVersion"), ua.QualifiedName("PackMLVersion", pk),
                                ua.Variant("TR88.00.02-2015", _VT.String))
        await cell.add_property(self._nid("TagID"), ua.QualifiedName("TagID", pk), ua.Variant(self.cell_id, _VT.String))
        admin = await cell.get_child(f"{pk}:Admin")
        for name, ident in _ADMIN_COUNTS.items():
            await instantiate(admin, server.get_node(ua.NodeId(ident, pk)), nodeid=self._nid(f"Admin.{name}"),
                              instantiate_optional=False)
        server.link_method(await cell.get_child(f"{pk}:SetUnitMode"), self._set_unit_mode)
        for name in _UNSUPPORTED:
            server.link_method(await cell.get_child(f"{pk}:{name}"), _not_supported)
        sm = await cell.get_child(f"{pk}:BaseStateMachine")
        self._base = await self._level(server, sm)
        return cell

    async def _level(self, server: Server, node: Node) -> _Level:
        """Read the state machine's type (its states, transitions, methods) and give the instance its methods."""
        level = _Level(node)
        mtype = server.get_node(await node.read_type_definition())
        methods: dict[str, Node] = {}
        for child in await mtype.get_children():
            name = (await child.read_browse_name()).Name
            ncls = await child.read_node_class()
            if ncls == ua.NodeClass.Method:
                methods[name] = child
                continue
            if ncls != ua.NodeClass.Object:
                continue
            td = await child.read_type_definition()
            if td in _STATE_TYPES:
                number = await (await child.get_child("0:StateNumber")).read_value()
                level.states[name] = (child.nodeid, int(number))
                for sub in await child.get_referenced_nodes(ua.ObjectIds.HasSubStateMachine):
                    sub_name = (await sub.read_browse_name()).to_string()
                    inst = await node.get_child(sub_name)
                    level.substates[name] = await self._level(server, inst)
            elif td == ua.NodeId(ua.ObjectIds.TransitionType):
                src = (await child.get_referenced_nodes(ua.ObjectIds.FromState))[0]
                dst = (await child.get_referenced_nodes(ua.ObjectIds.ToState))[0]
                cause = await child.get_referenced_nodes(ua.ObjectIds.HasCause)
                level.transitions.append((child.nodeid, (await src.read_browse_name()).Name,
                                          (await dst.read_browse_name()).Name,
                                          (await cause[0].read_browse_name()).Name if cause else None))
        for name, decl in methods.items():
            await instantiate(node, decl, nodeid=ua.NodeId(f"{node.nodeid.Identifier}.{name}", self.ns),
                              instantiate_optional=False)
            method = server.get_node(ua.NodeId(f"{node.nodeid.Identifier}.{name}", self.ns))
            server.link_method(method, self._standard_method(_METHOD_COMMAND.get(name, name)))
        current = await node.get_child("0:CurrentState")
        level.vars = {"CurrentState": current, "Id": await current.get_child("0:Id"),
                      "Number": await current.add_property(ua.NodeId(f"{current.nodeid.Identifier}.Number", self.ns),
                                                           ua.QualifiedName("Number", 0), ua.Variant(0, _VT.UInt32)),
                      "AvailableStates": await node.get_child("0:AvailableStates"),
                      "AvailableTransitions": await node.get_child("0:AvailableTransitions")}
        await server.write_attribute_value(level.vars["AvailableStates"].nodeid, ua.DataValue(ua.Variant(
            [nid for nid, _ in level.states.values()], _VT.NodeId)))
        return level

    def _leaves(self, level: _Level, name: str) -> set[str]:
        """The packml.py states a state of `level` stands for (a composite one: every state inside)."""
        sub = level.substates.get(name)
        if sub is None:
            return {name}
        return set().union(*(self._leaves(sub, s) for s in sub.states))

    def _next(self, current: PackmlState, cause: str | None) -> PackmlState | None:
        """Where packml.py goes from `current` on the method `cause` (None: state complete, SC)."""
        if cause is None:
            return ACTING_STATES.get(current)
        return TRANSITIONS.get((current, parse_command(_METHOD_COMMAND.get(cause, cause))))

    async def _sync_level(self, level: _Level | None, current: PackmlState) -> None:
        if level is None:
            return
        name = next((s for s in level.states if current.name in self._leaves(level, s)), None)
        cur, ident, number = (level.vars[k] for k in ("CurrentState", "Id", "Number"))
        key = f"@{cur.nodeid.Identifier}"
        if self._last.get(key) == (name, current):
            return
        self._last[key] = (name, current)
        write = self.server.write_attribute_value  # type: ignore[union-attr]
        if name is None:  # this machine is not active (its parent state is another)
            bad = ua.StatusCode(ua.StatusCodes.BadStateNotActive)
            for node, value in ((cur, ua.Variant(ua.LocalizedText())), (ident, ua.Variant(ua.NodeId())),
                                (number, ua.Variant(0, _VT.UInt32))):
                await write(node.nodeid, ua.DataValue(value, StatusCode=bad))
            await write(level.vars["AvailableTransitions"].nodeid, ua.DataValue(ua.Variant([], _VT.NodeId)))
        else:
            state_id, state_number = level.states[name]
            await write(cur.nodeid, ua.DataValue(ua.Variant(ua.LocalizedText(name, "en"), _VT.LocalizedText)))
            await write(ident.nodeid, ua.DataValue(ua.Variant(state_id, _VT.NodeId)))
            await write(number.nodeid, ua.DataValue(ua.Variant(state_number, _VT.UInt32)))
            possible = [tid for tid, src, dst, cause in level.transitions
                        if current.name in self._leaves(level, src)
                        and (nxt := self._next(current, cause)) is not None and nxt.name in self._leaves(level, dst)]
            await write(level.vars["AvailableTransitions"].nodeid, ua.DataValue(ua.Variant(possible, _VT.NodeId)))
        for sub in level.substates.values():
            await self._sync_level(sub, current)

    # ------------------------------------------------------------------ the PackTags-like alias
    async def _alias(self, cell: Node) -> None:
        ns = self.ns
        packml = await cell.add_object(self._nid("PackML"), ua.QualifiedName("PackML", ns))
        for name in PACKML_METHODS:
            await packml.add_method(self._nid(f"PackML.{name}"), ua.QualifiedName(name, ns), self._method(name),
                                    [], [_VT.String])
        await packml.add_method(self._nid("PackML.SetUnitMode"), ua.QualifiedName("SetUnitMode", ns),
                                self._set_unit_mode_alias, [_VT.Int32], [_VT.String])
        status = await packml.add_object(self._nid("PackML.Status"), ua.QualifiedName("Status", ns))
        m = self.operation.machine
        await self._var(status, "PackML.Status.StateCurrent", int(m.state), _VT.Int32)
        await self._var(status, "PackML.Status.StateName", m.state.name, _VT.String)
        await self._var(status, "PackML.Status.UnitModeCurrent", int(m.unit_mode), _VT.Int32)
        await self._var(status, "PackML.Status.UnitModeName", m.unit_mode.name, _VT.String)
        await self._var(status, "PackML.Status.AllowedCommands", list(m.allowed()), _VT.String)
        await self._var(status, "PackML.Status.HoldReasons", [], _VT.String)
        command = await packml.add_object(self._nid("PackML.Command"), ua.QualifiedName("Command", ns))
        await self._var(command, "PackML.Command.CntrlCmd", 0, _VT.Int32, writable=True)
        await self._var(command, "PackML.Command.CmdChangeRequest", False, _VT.Boolean, writable=True)
        await self._var(command, "PackML.Command.UnitMode", int(m.unit_mode), _VT.Int32, writable=True)
        await self._var(command, "PackML.Command.UnitModeChangeRequest", False, _VT.Boolean, writable=True)
        await self._var(command, "PackML.Command.LastResult", "", _VT.String)
        admin = await packml.add_object(self._nid("PackML.Admin"), ua.QualifiedName("Admin", ns))
        for name in ("ProdProcessedCount", "ProdDefectiveCount", "GoodCount", "RejectedCount"):
            await self._var(admin, f"PackML.Admin.{name}", 0, _VT.Int64)
        orders = await cell.add_object(self._nid("Orders"), ua.QualifiedName("Orders", ns))
        await self._var(orders, "Orders.Current", [], _VT.String)
        await self._var(orders, "Orders.States", "{}", _VT.String)
        await self._var(orders, "Orders.Count", 0, _VT.Int32)
        storages = await cell.add_object(self._nid("Storages"), ua.QualifiedName("Storages", ns))
        await self._var(storages, "Storages.Occupied", 0, _VT.Int32)
        for slot in self.state.storages:
            obj = await storages.add_object(self._nid(f"Storages.Storage{slot.index:02d}"),
                                            ua.QualifiedName(f"Storage{slot.index:02d}", ns))
            await self._var(obj, f"Storages.Storage{slot.index:02d}.ShoeId", "", _VT.String)
            await self._var(obj, f"Storages.Storage{slot.index:02d}.ReadyAt", 0.0, _VT.Double)
            await self._var(obj, f"Storages.Storage{slot.index:02d}.InService", True, _VT.Boolean)
        devices = await cell.add_object(self._nid("Devices"), ua.QualifiedName("Devices", ns))
        for dev in ("Robot", "Plc", "Scada"):
            await self._var(devices, f"Devices.{dev}Connected", False, _VT.Boolean)

    # ------------------------------------------------------------------ commands
    def _standard_method(self, command: str):  # noqa: ANN202 - an asyncua method callback
        async def call(parent: ua.NodeId, *_args: Any) -> list[ua.Variant] | ua.CallMethodResult:
            try:
                self._command(command, "opcua")
            except ua.UaStatusCodeError:
                log.info("PackML %s refused: %s", command, self.last_refusal)
                return ua.CallMethodResult(StatusCode=ua.StatusCode(ua.StatusCodes.BadInvalidState))
            await self.sync()
            return []

        return call

    def _method(self, name: str):  # noqa: ANN202 - an asyncua method callback
        async def call(parent: ua.NodeId) -> list[ua.Variant] | ua.CallMethodResult:
            try:
                return [ua.Variant(self._command(name, "opcua"), _VT.String)]
            except ua.UaStatusCodeError:
                return _refused(self.last_refusal)

        return call

    def _command(self, command: str | int, by: str) -> str:
        try:
            cmd = parse_command(command)
            state = self.operation.command(cmd.name, by=by)
        except PackmlError as e:
            self.last_refusal = str(e)
            raise ua.UaStatusCodeError(ua.StatusCodes.BadInvalidState) from e
        self.commands += 1
        self.operation.bus.event("info", f"PackML {cmd.name} from OPC UA: {state.name}", code="packml-command",
                                 source="opcua")
        return state.name

    async def _set_unit_mode(self, parent: ua.NodeId, mode: Any = None, *_: Any) -> list[Any] | ua.CallMethodResult:
        try:
            self.operation.set_unit_mode(int(mode.Value if isinstance(mode, ua.Variant) else mode))
        except (PackmlError, TypeError, ValueError) as e:
            log.info("SetUnitMode refused: %s", e)
            return ua.CallMethodResult(StatusCode=ua.StatusCode(ua.StatusCodes.BadInvalidArgument
                                                                if not isinstance(e, PackmlError)
                                                                else ua.StatusCodes.BadInvalidState))
        await self.sync()
        return []

    async def _set_unit_mode_alias(self, parent: ua.NodeId, mode: ua.Variant) -> list[ua.Variant] | ua.CallMethodResult:
        try:
            new = self.operation.set_unit_mode(int(mode.Value if isinstance(mode, ua.Variant) else mode))
        except PackmlError as e:
            return _refused(str(e))
        return [ua.Variant(new.name, _VT.String)]

    async def _on_write(self, event: ServerItemCallback, _dispatcher: Any) -> None:
        if not event.is_external:
            return
        for wv, status in zip(event.request_params.NodesToWrite, event.response_params or [], strict=False):
            if not status.is_good():
                continue
            value = wv.Value.Value.Value if wv.Value is not None and wv.Value.Value is not None else None
            if wv.NodeId == self._nid("PackML.Command.CmdChangeRequest") and value:
                cmd = int(await self._vars["PackML.Command.CntrlCmd"][0].read_value())
                try:
                    result = self._command(cmd, "opcua")
                except ua.UaStatusCodeError:
                    result = f"refused: {self.last_refusal}"
                await self._put("PackML.Command.LastResult", result)
                await self._put("PackML.Command.CmdChangeRequest", False, force=True)
            elif wv.NodeId == self._nid("PackML.Command.UnitModeChangeRequest") and value:
                mode = int(await self._vars["PackML.Command.UnitMode"][0].read_value())
                try:
                    result = self.operation.set_unit_mode(mode).name
                except PackmlError as e:
                    result = f"refused: {e}"
                await self._put("PackML.Command.LastResult", result)
                await self._put("PackML.Command.UnitModeChangeRequest", False, force=True)

    # ------------------------------------------------------------------ state out
    async def _put(self, path: str, value: Any, force: bool = False) -> None:
        if not force and self._last.get(path) == value:
            return
        node, vtype = self._vars[path]
        self._last[path] = value
        assert self.server is not None
        await self.server.write_attribute_value(node.nodeid, ua.DataValue(ua.Variant(value, vtype)))

    async def _put_std(self, path: str, value: Any, vtype: ua.VariantType) -> None:
        """A variable of the OPC 30050 object (its node id is `Cell.<path>`)."""
        key = f"@{path}"
        if self._last.get(key) == value:
            return
        self._last[key] = value
        assert self.server is not None
        await self.server.write_attribute_value(self._nid(path), ua.DataValue(ua.Variant(value, vtype)))

    async def _sync_standard(self) -> None:
        op, m = self.operation, self.operation.machine
        await self._sync_level(self._base, m.state)
        await self._put_std("Status.UnitModeCurrent", int(m.unit_mode), _VT.Int32)
        busy = any(v not in ("done", "failed", "rejected", "cancelled") for v in self.state.snapshot()["orders"]
                   .values())
        await self._put_std("Status.EquipmentStarved", m.state == PackmlState.Execute and not busy, _VT.Boolean)
        counts = {"ProdProcessedCount": op.good + op.rejected, "ProdDefectiveCount": op.rejected}
        for name, n in counts.items():
            if self._last.get(f"@Admin.{name}") == n:
                continue
            self._last[f"@Admin.{name}"] = n
            count = ua.PackMLCountDataType(ID=1, Name="shoes", Unit=_PIECE, Count=n, AccCount=n)  # type: ignore[attr-defined]
            assert self.server is not None
            await self.server.write_attribute_value(self._nid(f"Admin.{name}"), ua.DataValue(ua.Variant([count])))

    async def sync(self) -> None:
        """Bring every variable up to date with the operation and the twin's state."""
        op, m = self.operation, self.operation.machine
        await self._sync_standard()
        await self._put("PackML.Status.StateCurrent", int(m.state))
        await self._put("PackML.Status.StateName", m.state.name)
        await self._put("PackML.Status.UnitModeCurrent", int(m.unit_mode))
        await self._put("PackML.Status.UnitModeName", m.unit_mode.name)
        await self._put("PackML.Status.AllowedCommands", list(m.allowed()))
        await self._put("PackML.Status.HoldReasons", sorted(op.hold_reasons | op.suspend_reasons))
        await self._put("PackML.Admin.GoodCount", op.good)
        await self._put("PackML.Admin.RejectedCount", op.rejected)
        await self._put("PackML.Admin.ProdProcessedCount", op.good + op.rejected)
        await self._put("PackML.Admin.ProdDefectiveCount", op.rejected)
        snap = self.state.snapshot()
        orders = snap["orders"]
        current = sorted(k for k, v in orders.items() if v not in ("done", "failed", "rejected", "cancelled"))
        await self._put("Orders.Current", current)
        await self._put("Orders.States", json.dumps(orders, sort_keys=True))
        await self._put("Orders.Count", len(orders))
        await self._put("Storages.Occupied", sum(1 for s in snap["storages"] if s["shoe_id"]))
        for s in snap["storages"]:
            base = f"Storages.Storage{s['index']:02d}"
            await self._put(f"{base}.ShoeId", s["shoe_id"] or "")
            await self._put(f"{base}.ReadyAt", float(s["ready_at"] or 0.0))
            await self._put(f"{base}.InService", bool(s.get("in_service", True)))
        for dev in ("robot", "plc", "scada"):
            await self._put(f"Devices.{dev.capitalize()}Connected", bool(op.links.get(dev, False)))

    async def _sync_loop(self) -> None:
        while True:
            try:
                await self.sync()
            except Exception:  # noqa: BLE001 - keep serving
                log.exception("cell OPC UA sync")
            await asyncio.sleep(self.sync_s)


async def _not_supported(parent: ua.NodeId, *_: Any) -> ua.StatusCode:
    """OPC 30050's SetMachSpeed, SetParameter, SetProduct: the cell takes speed and product from each order."""
    return ua.StatusCode(ua.StatusCodes.BadNotSupported)


def _refused(reason: str) -> ua.CallMethodResult:
    """BadInvalidState, with the reason (what the state allows) as the output argument."""
    log.info("PackML command refused: %s", reason)
    return ua.CallMethodResult(StatusCode=ua.StatusCode(ua.StatusCodes.BadInvalidState),
                               OutputArguments=[ua.Variant(reason, _VT.String)])
