"""The PackML state machine: the TR88 transitions, refusals that say what is allowed, unit modes."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant_bridge.packml import (
    ACTING_STATES,
    TRANSITIONS,
    PackmlCommand,
    PackmlError,
    PackmlMachine,
    PackmlRefused,
    PackmlState,
    UnitMode,
    parse_command,
)

S, C = PackmlState, PackmlCommand


def test_start_up_hold_unhold_and_suspend_cycle() -> None:
    m = PackmlMachine()
    seen: list[tuple[str, str]] = []
    m.listeners.append(lambda a, b: seen.append((a.name, b.name)))
    assert m.state == S.Stopped
    assert m.command("Reset") == S.Resetting and m.acting
    assert m.complete() == S.Idle and not m.acting
    assert m.command(C.Start) == S.Starting
    assert m.complete() == S.Execute
    assert m.command(4) == S.Holding  # PackTags number of Hold
    assert m.complete() == S.Held
    assert m.command("unhold") == S.Unholding
    assert m.complete() == S.Execute
    assert m.command("Suspend") == S.Suspending
    assert m.complete() == S.Suspended
    assert m.command("Hold") == S.Holding  # the 2015 model's Hold from Suspended
    assert m.complete() == S.Held
    assert seen[0] == ("Stopped", "Resetting") and seen[-1] == ("Holding", "Held")
    assert m.transitions == len(seen) == 12


def test_refusal_names_the_allowed_commands() -> None:
    m = PackmlMachine()
    with pytest.raises(PackmlRefused) as e:
        m.command("Start")
    assert e.value.state == S.Stopped and e.value.command == "Start"
    assert set(e.value.allowed) == {"Reset", "Abort"}
    assert "Reset" in str(e.value) and "Stopped" in str(e.value)
    assert m.state == S.Stopped  # nothing changed


def test_stop_and_abort_from_everywhere_they_apply() -> None:
    for state in S:
        if state == S.Undefined:
            continue
        m = PackmlMachine(state=state)
        if state in (S.Stopped, S.Stopping, S.Aborting, S.Aborted, S.Clearing):
            with pytest.raises(PackmlRefused):
                m.command("Stop")
        else:
            assert m.command("Stop") == S.Stopping
            assert m.complete() == S.Stopped
        m = PackmlMachine(state=state)
        if state in (S.Aborting, S.Aborted):
            with pytest.raises(PackmlRefused):
                m.command("Abort")
        else:
            assert m.command("Abort") == S.Aborting
            assert m.complete() == S.Aborted
            assert m.command("Clear") == S.Clearing
            assert m.complete() == S.Stopped


def test_complete_of_a_wait_state_changes_nothing() -> None:
    for state in (S.Stopped, S.Idle, S.Held, S.Suspended, S.Aborted, S.Complete, S.Execute):
        m = PackmlMachine(state=state)
        assert m.complete() == state
        assert m.transitions == 0


def test_unit_mode_only_where_production_is_not_running() -> None:
    m = PackmlMachine()
    assert m.set_unit_mode("Maintenance") == UnitMode.Maintenance
    assert m.set_unit_mode(1) == UnitMode.Production
    m = PackmlMachine(state=S.Execute)
    with pytest.raises(PackmlError, match="Execute"):
        m.set_unit_mode(UnitMode.Manual)
    with pytest.raises(PackmlError, match="Production"):
        PackmlMachine().set_unit_mode(7)


def test_commands_by_name_or_number() -> None:
    for c in C:
        assert parse_command(c.name.upper()) == c
        assert parse_command(int(c)) == c
    with pytest.raises(PackmlRefused, match="Hold"):
        parse_command("Pause")
    with pytest.raises(PackmlRefused):
        parse_command(42)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([*(c.name for c in C if c), "SC"]), max_size=40))
def test_random_command_sequences_stay_inside_the_model(seq: list[str]) -> None:
    """Whatever operators send, the machine moves only along TR88 transitions (seeded by hypothesis)."""
    m = PackmlMachine()
    for word in seq:
        before = m.state
        if word == "SC":
            after = m.complete()
            assert after == ACTING_STATES.get(before, before)
            continue
        cmd = PackmlCommand[word]
        if (before, cmd) in TRANSITIONS:
            assert m.command(cmd) == TRANSITIONS[(before, cmd)]
        else:
            with pytest.raises(PackmlRefused):
                m.command(cmd)
            assert m.state == before
        assert m.state in S and m.state != S.Undefined


# ---------------------------------------------------------------------- the cell's operation (links, gate)
import asyncio  # noqa: E402
import json  # noqa: E402

from plant_bridge.errors import DeviceTimeout  # noqa: E402
from plant_bridge.keys import Keys  # noqa: E402
from plant_bridge.operation import CellOperation, GatedDevices  # noqa: E402
from twin.state import TwinState  # noqa: E402


class _Bus:
    def __init__(self) -> None:
        self.keys = Keys("ipp/finishing/cell-1")
        self.events: list[tuple[str, str, str | None]] = []

    def event(self, severity: str, message: str, *, code: str | None = None, **_: object) -> None:
        self.events.append((severity, message, code))


class _Controller:
    held = False
    operation = None

    def wake(self) -> None:
        pass


class _Client:
    def __init__(self, timeouts: int = 0) -> None:
        self.timeouts = timeouts
        self.calls = 0
        self.ids: list[str | None] = []

    async def call(self, device: str, command: str, args=None, timeout_s: float = 60.0, retries=None,  # noqa: ANN001, ANN201
                   cmd_id: str | None = None):
        self.calls += 1
        self.ids.append(cmd_id)
        if self.calls <= self.timeouts:
            raise DeviceTimeout(device, command, timeout_s)
        return {"ok": self.calls}


def _cell(timeouts: int = 0) -> tuple[CellOperation, _Bus, _Controller, TwinState]:
    bus, state, ctl = _Bus(), TwinState(), _Controller()
    op = CellOperation(bus, state, GatedDevices(_Client(timeouts)), links=("scada", "plc", "robot"))  # type: ignore[arg-type]
    op.attach(ctl)
    return op, bus, ctl, state


def _link(op: CellOperation, device: str, up: bool) -> None:
    op._on_link(op.bus.keys.io(device, "connected"), "put", json.dumps({"value": up, "ts": 0.0}).encode())


def _settle(op: CellOperation, n: int = 6) -> str:
    for _ in range(n):
        op.step()
    return op.machine.state.name


def test_operation_starts_when_every_link_is_up_and_holds_on_a_lost_link() -> None:
    op, bus, ctl, state = _cell()
    assert _settle(op) == "Resetting" and ctl.held and not op.devices.open.is_set()
    for dev in ("scada", "plc", "robot"):
        _link(op, dev, True)
    assert _settle(op) == "Execute" and state.packml_state == "Execute"
    assert not ctl.held and op.devices.open.is_set()
    _link(op, "plc", False)  # the cell's own equipment: Held
    assert _settle(op) == "Held" and ctl.held and state.packml_state == "Held"
    assert any(sev == "alarm" and code == "cell-held" for sev, _, code in bus.events)
    with pytest.raises(PackmlError, match="link:plc"):
        op.command("Unhold")
    _link(op, "plc", True)
    assert _settle(op) == "Execute"
    _link(op, "scada", False)  # the plant around the cell: Suspended
    assert _settle(op) == "Suspended" and ctl.held
    _link(op, "scada", True)
    assert _settle(op) == "Execute"


def test_an_operator_hold_outlasts_a_link_that_comes_back() -> None:
    op, _, ctl, state = _cell()
    for dev in ("scada", "plc", "robot"):
        _link(op, dev, True)
    _settle(op)
    op.devices.in_flight = 1  # a command is running: Holding until it is done
    assert op.command("Hold", by="operator").name == "Holding"
    assert _settle(op) == "Holding"
    op.devices.in_flight = 0
    assert _settle(op) == "Held"
    _link(op, "robot", False)
    _link(op, "robot", True)
    assert _settle(op) == "Held"  # the operator's hold is still there
    assert op.command("Unhold").name == "Unholding"
    assert _settle(op) == "Execute" and not ctl.held


def test_counters_count_each_order_once() -> None:
    op, *_ = _cell()
    op.on_order_state("A", "done", 2)
    op.on_order_state("A", "done", 2)
    op.on_order_state("B", "failed", 1)
    op.on_order_state("C", "in_progress", 2)
    assert (op.good, op.rejected) == (2, 1)


def test_a_command_that_times_out_holds_the_cell_and_is_asked_again() -> None:
    async def scenario() -> None:
        op, bus, _, _ = _cell(timeouts=2)
        op.timing_retry_s = 0.0
        for dev in ("scada", "plc", "robot"):
            _link(op, dev, True)
        _settle(op)
        assert await op.devices.call("plc", "suction", {"on": True}, cmd_id="S-1-R.0.4") == {"ok": 3}
        assert op.devices.inner.calls == 3  # asked again until it answered, never dropped
        assert op.devices.inner.ids == ["S-1-R.0.4"] * 3  # ... under its own id: the device runs it once
        assert "no-answer:plc" not in op.hold_reasons
        assert op.machine.state.name == "Holding"  # ... and the cell goes on once it is Held and released
        assert _settle(op) == "Execute"
        assert any(code == "cell-held" and "no answer" in msg for _, msg, code in bus.events)

    asyncio.run(scenario())
