"""The cell's OPC UA server as an OPC 30050 PackML object, checked by stock clients against the nodeset itself.

The oracle is the vendored `Opc.Ua.PackML.NodeSet2.xml`, read here with `xml.etree` (browse names, state numbers,
transitions, methods), never the server's own constants; the clients are asyncua's `uals`, `uaread`, `uacall`
(subprocesses) and asyncua's `Client`; the cell's own state is the `CellOperation` behind the server.
"""

from __future__ import annotations

import ast
import asyncio
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import pytest
from asyncua import Client, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

from plant_bridge.opcua_security import OpcUaSecuritySettings, hash_password
from plant_bridge.opcua_server import CellOpcUaServer
from plant_bridge.packml import PackmlState
from tests.conftest import free_port
from tests.opcua_pki import CertificateAuthority
from tests.opcua_rig import CellRig, wait_for
from tests.opcua_rig import ua as ua_tool
from tests.test_packml import _cell

NODESET = Path(__file__).resolve().parents[1] / "plant_bridge" / "nodesets" / "Opc.Ua.PackML.NodeSet2.xml"
PACKML_URI = "http://opcfoundation.org/UA/PackML/"
CELL_URI = "urn:finishing-cell:cell-1"
_X = {"u": "http://opcfoundation.org/UA/2011/03/UANodeSet.xsd"}
USER, PASSWORD = "operator", "polish-the-toe-cap"


# ---------------------------------------------------------------------- the oracle: the nodeset
class Nodeset:
    def __init__(self, path: Path) -> None:
        root = ET.parse(path).getroot()
        self.nodes = {el.get("NodeId"): el for el in root if el.get("NodeId")}
        self.by_name = {}
        for nid, el in self.nodes.items():
            self.by_name.setdefault(el.get("BrowseName"), []).append(nid)

    def refs(self, nid: str, rtype: str, forward: bool = True) -> list[str]:
        el = self.nodes[nid]
        return [r.text.strip() for r in el.find("u:References", _X)
                if r.get("ReferenceType") == rtype and (r.get("IsForward", "true") != "false") == forward]

    def name(self, nid: str) -> str:
        return self.nodes[nid].get("BrowseName").split(":", 1)[-1]

    def type_id(self, type_name: str) -> str:
        return next(n for n in self.by_name[f"1:{type_name}"] if self.nodes[n].tag.endswith("UAObjectType"))

    def mandatory_children(self, nid: str) -> set[str]:
        """Browse names (with their nodeset namespace prefix) of the children an instance must have."""
        out = set()
        for rtype in ("HasComponent", "HasProperty"):
            for c in self.refs(nid, rtype):
                if "i=78" in self.refs(c, "HasModellingRule"):
                    out.add(self.nodes[c].get("BrowseName"))
        return out

    def methods(self, type_name: str) -> set[str]:
        tid = self.type_id(type_name)
        return {self.name(c) for c in self.refs(tid, "HasComponent") if self.nodes[c].tag.endswith("UAMethod")}

    def states(self, type_name: str) -> dict[str, tuple[int, int]]:
        """State name -> (numeric NodeId in the PackML namespace, StateNumber)."""
        out = {}
        for c in self.refs(self.type_id(type_name), "HasComponent"):
            if self.refs(c, "HasTypeDefinition") == ["i=2307"]:
                prop = next(p for p in self.refs(c, "HasProperty") if self.name(p) == "StateNumber")
                number = int("".join(self.nodes[prop].find("u:Value", _X).itertext()).strip())
                out[self.name(c)] = (int(c.split("i=")[1]), number)
        return out

    def transitions_from(self, type_name: str, state: str) -> set[int]:
        out = set()
        for c in self.refs(self.type_id(type_name), "HasComponent"):
            if self.refs(c, "HasTypeDefinition") == ["i=2310"] and self.name(self.refs(c, "FromState")[0]) == state:
                out.add(int(c.split("i=")[1]))
        return out


@pytest.fixture(scope="module")
def nodeset() -> Nodeset:
    return Nodeset(NODESET)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("opcua-packml")
    ca = CertificateAuthority("plant CA")
    ca.write_cert(tmp / "state" / "pki" / "trusted" / "plant-ca.der")
    cert, key = ca.issue_client(tmp / "client")
    return {"state": tmp / "state", "cert": cert, "key": key}


@pytest.fixture(scope="module")
def rig(pki: dict[str, Path]) -> Iterator[CellRig]:
    security = OpcUaSecuritySettings(users={USER: hash_password(PASSWORD)})
    with CellRig(pki["state"], security) as r:
        yield r


def namespaces(url: str) -> list[str]:
    out = ua_tool("uaread", "-u", url, "-n", "i=2255")  # Server.NamespaceArray, read anonymously
    assert out.returncode == 0, out.stderr
    return ast.literal_eval(out.stdout.strip())


def secure(pki: dict[str, Path], mode: str = "SignAndEncrypt") -> list[str]:
    return ["--user", USER, "--password", PASSWORD, "--security",
            f"Basic256Sha256,{mode},{pki['cert']},{pki['key']}"]


def browse_names(listing: str) -> set[str]:
    return set(re.findall(r"(?<![\w.;=])(\d+:[A-Za-z]\w*)", listing))


async def _read(url: str, *nodes: ua.NodeId) -> list[ua.DataValue]:
    async with Client(url) as c:
        return [await c.get_node(n).read_data_value(raise_on_bad_status=False) for n in nodes]


# ---------------------------------------------------------------------- tests
def test_a_stock_client_browses_the_packml_object_by_the_nodeset(rig: CellRig, nodeset: Nodeset) -> None:
    ns_array = namespaces(rig.url)
    pk, ns = ns_array.index(PACKML_URI), ns_array.index(CELL_URI)
    assert ns == 2  # as before PackML came: the documented alias `ns=2;s=Cell.PackML...` still holds
    # the cell's object holds every mandatory child of PackMLBaseObjectType, in the PackML namespace
    listing = ua_tool("uals", "-u", rig.url, "-n", f"ns={ns};s=Cell", "-l")
    assert listing.returncode == 0, listing.stderr
    want = {n.replace("1:", f"{pk}:", 1) for n in nodeset.mandatory_children(nodeset.type_id("PackMLBaseObjectType"))}
    assert {f"{pk}:Status", f"{pk}:Admin", f"{pk}:BaseStateMachine"} <= want
    assert want <= browse_names(listing.stdout), listing.stdout
    # ... and the base state machine what its instance declaration asks for, with its type's methods
    sm_decl = next(c for c in nodeset.refs(nodeset.type_id("PackMLBaseObjectType"), "HasComponent")
                   if nodeset.name(c) == "BaseStateMachine")
    levels = {"BaseStateMachine": "PackMLBaseStateMachineType",
              "BaseStateMachine.MachineState": "PackMLMachineStateMachineType",
              "BaseStateMachine.MachineState.ExecuteState": "PackMLExecuteStateMachineType"}
    for path, type_name in levels.items():
        out = ua_tool("uals", "-u", rig.url, "-n", f"ns={ns};s=Cell.{path}", "-l")
        assert out.returncode == 0, out.stderr
        names = browse_names(out.stdout)
        assert {"0:CurrentState", "0:AvailableTransitions", "0:AvailableStates"} <= names, out.stdout
        assert {f"{pk}:{m}" for m in nodeset.methods(type_name)} <= names, (path, out.stdout)
    decl = {n.replace("1:", f"{pk}:", 1) if n.startswith("1:") else f"0:{n}"
            for n in nodeset.mandatory_children(sm_decl)}
    out = ua_tool("uals", "-u", rig.url, "-n", f"ns={ns};s=Cell.BaseStateMachine", "-l")
    assert decl <= browse_names(out.stdout)

    async def types() -> tuple[ua.NodeId, list[ua.NodeId]]:
        async with Client(rig.url) as c:
            cell = c.get_node(ua.NodeId("Cell", ns))
            folder = c.get_node(ua.NodeId(int(nodeset.by_name["1:PackMLObjects"][0].split("i=")[1]), pk))
            return await cell.read_type_definition(), [n.nodeid for n in await folder.get_children()]

    typedef, organized = asyncio.run(types())
    assert typedef == ua.NodeId(int(nodeset.type_id("PackMLBaseObjectType").split("i=")[1]), pk)
    assert ua.NodeId("Cell", ns) in organized  # Objects/PackMLObjects/FinishingCell, as OPC 30050 6.2 places it


def _levels(ns: int) -> dict[str, str]:
    return {"PackMLBaseStateMachineType": "Cell.BaseStateMachine",
            "PackMLMachineStateMachineType": "Cell.BaseStateMachine.MachineState",
            "PackMLExecuteStateMachineType": "Cell.BaseStateMachine.MachineState.ExecuteState"}


def _check_levels(rig: CellRig, nodeset: Nodeset, pk: int, ns: int, expect: dict[str, str | None]) -> None:
    """Each level's CurrentState (text, Id, Number) and AvailableTransitions against the nodeset."""
    rig.synced()
    for type_name, path in _levels(ns).items():
        cur, ident, number, avail = asyncio.run(_read(
            rig.url, *(ua.NodeId(f"{path}.{v}", ns) for v in ("CurrentState", "CurrentState.Id",
                                                               "CurrentState.Number", "AvailableTransitions"))))
        state = expect[type_name]
        if state is None:  # a sub-machine whose parent state is not active
            assert cur.StatusCode.value == ua.StatusCodes.BadStateNotActive, (path, cur)
            assert avail.Value.Value in ([], None)
            continue
        states = nodeset.states(type_name)
        assert cur.StatusCode.is_good() and cur.Value.Value.Text == state, (path, cur)
        assert ident.Value.Value == ua.NodeId(states[state][0], pk)
        assert number.Value.Value == states[state][1]
        want = {ua.NodeId(i, pk) for i in nodeset.transitions_from(type_name, state)}
        assert set(avail.Value.Value) == want, (path, state)


def test_current_state_and_available_transitions_follow_the_cell(rig: CellRig, nodeset: Nodeset) -> None:
    ns_array = namespaces(rig.url)
    pk, ns = ns_array.index(PACKML_URI), ns_array.index(CELL_URI)
    assert rig.state == "Execute"
    _check_levels(rig, nodeset, pk, ns, {"PackMLBaseStateMachineType": "Cleared",
                                         "PackMLMachineStateMachineType": "Running",
                                         "PackMLExecuteStateMachineType": "Execute"})
    # the stock reader shows the standard state as LocalizedText
    out = ua_tool("uaread", "-u", rig.url, "-n", f"ns={ns};s=Cell.BaseStateMachine.MachineState.ExecuteState"
                  ".CurrentState")
    assert "Text='Execute'" in out.stdout, out.stdout + out.stderr


def test_uacall_hold_authenticated_holds_the_cell_and_the_standard_methods_drive_it(
        rig: CellRig, nodeset: Nodeset, pki: dict[str, Path]) -> None:
    ns_array = namespaces(rig.url)
    pk, ns = ns_array.index(PACKML_URI), ns_array.index(CELL_URI)
    execute = f"ns={ns};s=Cell.BaseStateMachine.MachineState.ExecuteState"
    held = ua_tool("uacall", "-u", rig.url, "-n", execute, "-m", f"{pk}:Hold", *secure(pki))
    assert held.returncode == 0, held.stdout + held.stderr
    wait_for(lambda: rig.state == "Held", 10, "Held")  # the cell's own machine
    wait_for(lambda: ua_tool("uaread", "-u", rig.url, "-n", f"ns={ns};s=Cell.PackML.Status.StateCurrent")
             .stdout.strip() == "11", 10, "the alias's StateCurrent = 11 (Held)")
    _check_levels(rig, nodeset, pk, ns, {"PackMLBaseStateMachineType": "Cleared",
                                         "PackMLMachineStateMachineType": "Running",
                                         "PackMLExecuteStateMachineType": "Held"})
    # a method the state does not allow: BadInvalidState, nothing changes
    start = ua_tool("uacall", "-u", rig.url, "-n", execute, "-m", f"{pk}:Start", *secure(pki, "Sign"))
    assert start.returncode != 0 and "BadInvalidState" in start.stdout + start.stderr
    assert rig.state == "Held"

    async def operate() -> None:
        c = Client(rig.url)
        c.set_user(USER)
        c.set_password(PASSWORD)
        await c.set_security(SecurityPolicyBasic256Sha256, str(pki["cert"]), str(pki["key"]),
                             mode=ua.MessageSecurityMode.Sign)
        async with c:
            cell = c.get_node(ua.NodeId("Cell", ns))
            await cell.call_method(f"{pk}:SetUnitMode", ua.Variant(2, ua.VariantType.Int32))  # Maintenance, in Held
            assert await c.get_node(ua.NodeId("Cell.Status.UnitModeCurrent", ns)).read_value() == 2
            await cell.call_method(f"{pk}:SetUnitMode", ua.Variant(1, ua.VariantType.Int32))
            await c.get_node(ua.NodeId(execute.split(";s=")[1], ns)).call_method(f"{pk}:Unhold")
            for _ in range(200):
                if rig.state == "Execute":
                    break
                await asyncio.sleep(0.02)
            machine = c.get_node(ua.NodeId("Cell.BaseStateMachine.MachineState", ns))
            await machine.call_method(f"{pk}:Stop")

    asyncio.run(operate())
    assert rig.op.machine.unit_mode.name == "Production"
    wait_for(lambda: rig.state == "Stopped", 10, "Stopped")
    _check_levels(rig, nodeset, pk, ns, {"PackMLBaseStateMachineType": "Cleared",
                                         "PackMLMachineStateMachineType": "Stopped",
                                         "PackMLExecuteStateMachineType": None})
    machine = f"ns={ns};s=Cell.BaseStateMachine.MachineState"
    assert ua_tool("uacall", "-u", rig.url, "-n", machine, "-m", f"{pk}:Reset", *secure(pki)).returncode == 0
    wait_for(lambda: rig.state == "Idle", 10, "Idle")
    assert ua_tool("uacall", "-u", rig.url, "-n", execute, "-m", f"{pk}:Start", *secure(pki)).returncode == 0
    wait_for(lambda: rig.state == "Execute", 10, "Execute again")
    _check_levels(rig, nodeset, pk, ns, {"PackMLBaseStateMachineType": "Cleared",
                                         "PackMLMachineStateMachineType": "Running",
                                         "PackMLExecuteStateMachineType": "Execute"})


# packml.py's machine (TR88.00.02-2015) does not take Hold in Starting or Unholding, which OPC 30050 models
PACKML_PY_LACKS = {"StartingToHolding", "UnholdingToHolding"}


def test_every_state_reads_as_the_nodeset_models_it(tmp_path: Path, nodeset: Nodeset) -> None:
    """Each PackML state in turn: every level's CurrentState, Id, Number and AvailableTransitions."""
    levels = [("PackMLBaseStateMachineType", "Cell.BaseStateMachine"),
              ("PackMLMachineStateMachineType", "Cell.BaseStateMachine.MachineState"),
              ("PackMLExecuteStateMachineType", "Cell.BaseStateMachine.MachineState.ExecuteState")]
    # the nodeset's hierarchy: Cleared holds MachineState, Running holds ExecuteState
    inner = {"PackMLBaseStateMachineType": ("Cleared", "PackMLMachineStateMachineType"),
             "PackMLMachineStateMachineType": ("Running", "PackMLExecuteStateMachineType")}
    for outer, (state, sub) in inner.items():
        decl = next(c for c in nodeset.refs(nodeset.type_id(outer), "HasComponent") if nodeset.name(c) == state)
        sub_decl = nodeset.refs(decl, "HasSubStateMachine")[0]
        assert nodeset.refs(sub_decl, "HasTypeDefinition") == [nodeset.type_id(sub)]

    def active(leaf: str) -> dict[str, str | None]:
        """The state each level is in when the cell is in `leaf` (None: that machine is not active)."""
        out: dict[str, str | None] = {t: None for t, _ in levels}
        for t, _ in reversed(levels):
            if leaf in nodeset.states(t):
                out[t] = leaf
                break
        for outer, (state, sub) in reversed(list(inner.items())):
            if out[sub] is not None:
                out[outer] = state
        return out

    op, _, _, twin = _cell()
    port = free_port()
    server = CellOpcUaServer(op, twin, "cell-1", port=port, state_dir=tmp_path / "state")
    url = f"opc.tcp://127.0.0.1:{port}/finishing-cell/"

    async def run() -> None:
        await server.start()
        try:
            async with Client(url) as c:
                names = await c.get_namespace_array()
                pk, ns = names.index(PACKML_URI), names.index(CELL_URI)
                for leaf in PackmlState:
                    if leaf == PackmlState.Undefined:
                        continue
                    op.machine.state = leaf
                    await server.sync()
                    for type_name, path in levels:
                        want = active(leaf.name)[type_name]
                        cur, ident, number, avail = [await c.get_node(ua.NodeId(f"{path}.{v}", ns)).read_data_value(
                            raise_on_bad_status=False) for v in ("CurrentState", "CurrentState.Id",
                                                                 "CurrentState.Number", "AvailableTransitions")]
                        if want is None:
                            assert cur.StatusCode.value == ua.StatusCodes.BadStateNotActive, (leaf, path)
                            continue
                        nid, num = nodeset.states(type_name)[want]
                        assert (cur.Value.Value.Text, ident.Value.Value, number.Value.Value) == (
                            want, ua.NodeId(nid, pk), num), (leaf, path)
                        expected = {i for i in nodeset.transitions_from(type_name, want)
                                    if nodeset.name(f"ns=1;i={i}") not in PACKML_PY_LACKS}
                        assert {n.Identifier for n in avail.Value.Value or []} == expected, (leaf, path)
        finally:
            await server.stop()

    asyncio.run(run())
