"""The cell's operating state: the PackML machine, what holds it, and how it drives the controller.

`CellOperation` owns the PackML state (`P/twin/state`'s `packml_state` follows it). Commands
come from operators (the cell's OPC UA server, the web page via `Controller.set_hold`) and
from the device links: a PLC or robot link that drops holds the cell (Held: the cell's own
equipment), a SCADA link that drops suspends it (Suspended: the plant around it); when the
link is back and nothing else holds it, the cell goes on. Acting states end (SC) when the
cell is there: Holding, Suspending, Stopping and Aborting once no device command is in
flight (the one running finishes: the shoe stays where it is), Resetting once every device
link is up.

`GatedDevices` stands between the controller and the devices: outside Execute no new
command goes out; a command that times out is not dropped: it holds the cell with an
alarm and is asked again (the adapter joins the retry to the original, so it runs once)
until the device answers.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from plant_bridge.devices.client import DeviceClient
from plant_bridge.errors import DeviceTimeout
from plant_bridge.messages import decode_json
from plant_bridge.packml import PackmlError, PackmlMachine, PackmlState, UnitMode, parse_command
from plant_bridge.session import Bus, undeclare
from plant_bridge.tasks import cancel_and_wait
from twin.state import TwinState

__all__ = ["CellOperation", "GatedDevices"]

log = logging.getLogger(__name__)
S = PackmlState
_EQUIPMENT = ("robot", "plc")  # their links hold the cell; the SCADA's suspends it


class GatedDevices:
    """The controller's `DeviceClient`, opened and closed by the PackML state."""

    def __init__(self, inner: DeviceClient) -> None:
        self.inner = inner
        self.open = asyncio.Event()
        self.in_flight = 0
        self.operation: CellOperation | None = None

    def __getattr__(self, name: str) -> Any:  # start, stop, sent ...: the client's own
        return getattr(self.inner, name)

    async def call(self, device: str, command: str, args: dict[str, Any] | None = None,
                   timeout_s: float = 60.0, retries: int | None = None, cmd_id: str | None = None) -> dict[str, Any]:
        await self.open.wait()
        self.in_flight += 1
        try:
            escalated = False
            while True:
                try:
                    result = await self.inner.call(device, command, args, timeout_s=timeout_s, retries=retries,
                                                   cmd_id=cmd_id)
                    break
                except DeviceTimeout as e:
                    if self.operation is None:
                        raise
                    if not escalated:
                        escalated = True
                        self.operation.hold_for(f"no-answer:{device}", f"{e}; the cell holds and asks again")
                    await asyncio.sleep(max(0.05, self.operation.timing_retry_s))
            if escalated and self.operation is not None:
                self.operation.release(f"no-answer:{device}")
            return result
        finally:
            self.in_flight -= 1


class CellOperation:
    def __init__(self, bus: Bus, state: TwinState, devices: GatedDevices, links: tuple[str, ...] = (),
                 autostart: bool = True, tick_s: float = 0.02) -> None:
        self.bus = bus
        self.state = state
        self.devices = devices
        devices.operation = self
        self.machine = PackmlMachine()
        self.links: dict[str, bool] = {d: False for d in links}
        self.autostart = autostart
        self.tick_s = tick_s
        self.timing_retry_s = 0.2
        self.hold_reasons: set[str] = set()
        self.suspend_reasons: set[str] = set()
        self.good = 0
        self.rejected = 0
        self._counted: set[str] = set()
        self.controller: Any = None
        self._subs: list[Any] = []
        self._task: asyncio.Task[None] | None = None
        self._auto_reset = autostart
        self.machine.listeners.append(self._on_transition)
        self.state.set_packml(self.machine.state.name)

    # ------------------------------------------------------------------ life cycle
    def attach(self, controller: Any) -> None:
        """The controller this machine drives (it calls back through `controller.operation`)."""
        self.controller = controller
        controller.operation = self
        self._apply()

    def start(self) -> None:
        loop = asyncio.get_running_loop()
        for dev in self.links:
            self._subs.append(self.bus.subscribe_async(self.bus.keys.io(dev, "connected"), loop, self._on_link))
        self._task = asyncio.create_task(self._run(), name="packml")

    async def stop(self) -> None:
        undeclare(*self._subs)
        if self._task is not None:
            await cancel_and_wait([self._task])

    # ------------------------------------------------------------------ commands
    def command(self, command: str | int, by: str = "operator") -> PackmlState:
        """An operator's PackML command; raises PackmlRefused (with what is allowed) otherwise."""
        cmd = parse_command(command)
        if cmd.name == "Hold":
            self.hold_reasons.add(by)
        elif cmd.name == "Unhold":
            others = sorted(r for r in self.hold_reasons if r.startswith(("link:", "no-answer:")))
            if others and self.machine.state == S.Held:
                raise PackmlError(f"Unhold refused: the cell is held by {', '.join(others)} until that clears "
                                  "(it then goes on by itself)")
            self.hold_reasons.clear()
        elif cmd.name == "Suspend":
            self.suspend_reasons.add(by)
        elif cmd.name == "Unsuspend":
            self.suspend_reasons = {r for r in self.suspend_reasons if r.startswith("link:")}
        state = self.machine.command(cmd)
        if cmd.name in ("Stop", "Abort", "Reset", "Clear"):
            self._auto_reset = False  # an operator has taken over the start-up sequence
        return state

    def set_unit_mode(self, mode: int | str) -> UnitMode:
        return self.machine.set_unit_mode(mode)

    def hold_for(self, reason: str, message: str) -> None:
        """Hold the cell because of `reason` (a link, a silent device) until `release(reason)`."""
        self.hold_reasons.add(reason)
        self.bus.event("alarm", message, code="cell-held", source="packml")
        if self.machine.state in (S.Execute, S.Suspending, S.Suspended, S.Unsuspending):
            self.machine.command("Hold")

    def release(self, reason: str) -> None:
        self.hold_reasons.discard(reason)
        self.suspend_reasons.discard(reason)

    # ------------------------------------------------------------------ links
    def _on_link(self, key: str, kind: str, payload: bytes) -> None:
        parts = self.bus.keys.split_io(key)
        if parts is None or kind != "put":
            return
        try:
            up = bool(decode_json(payload).get("value"))
        except Exception:  # noqa: BLE001 - a malformed signal changes nothing
            return
        device = parts[0]
        was = self.links.get(device)
        self.links[device] = up
        if was is None or was == up:
            return
        reason = f"link:{device}"
        if up:
            self.release(reason)
            return
        if device in _EQUIPMENT:
            self.hold_for(reason, f"{device} link lost: the cell holds until it is back")
        else:
            self.suspend_reasons.add(reason)
            self.bus.event("alarm", f"{device} link lost: the cell suspends until it is back", code="cell-suspended",
                           source="packml")
            if self.machine.state == S.Execute:
                self.machine.command("Suspend")

    # ------------------------------------------------------------------ counters
    def on_order_state(self, order_id: str, state: str, shoes: int) -> None:
        if state not in ("done", "failed") or order_id in self._counted:
            return
        self._counted.add(order_id)
        if state == "done":
            self.good += shoes
        else:
            self.rejected += shoes

    # ------------------------------------------------------------------ the machine
    def _on_transition(self, old: PackmlState, new: PackmlState) -> None:
        why = sorted(self.hold_reasons | self.suspend_reasons)
        self.bus.event("info", f"PackML {old.name} -> {new.name}" + (f" ({', '.join(why)})" if why else ""),
                       code="packml", source="packml")
        self._apply()

    def _apply(self) -> None:
        st = self.machine.state
        self.state.set_packml(st.name)
        running = st == S.Execute
        (self.devices.open.set if running else self.devices.open.clear)()
        if self.controller is not None:
            self.controller.held = not running
            self.controller.wake()

    def step(self) -> None:
        """One tick: end acting states that are done; start up; go on when nothing holds the cell."""
        m = self.machine
        st = m.state
        quiet = self.devices.in_flight == 0
        if st == S.Resetting and all(self.links.values()):
            m.complete()
        elif st in (S.Starting, S.Unholding, S.Unsuspending, S.Clearing, S.Completing):
            m.complete()
        elif st in (S.Holding, S.Suspending, S.Stopping, S.Aborting) and quiet:
            m.complete()
        elif st == S.Stopped and self._auto_reset:
            m.command("Reset")
        elif st == S.Idle and self._auto_reset:
            self._auto_reset = False
            m.command("Start")
        elif st == S.Held and not self.hold_reasons:
            m.command("Unhold")
        elif st == S.Suspended and not self.suspend_reasons and not self.hold_reasons:
            m.command("Unsuspend")
        elif st == S.Suspended and self.hold_reasons:
            m.command("Hold")
        elif st == S.Execute and self.hold_reasons:
            m.command("Hold")
        elif st == S.Execute and self.suspend_reasons:
            m.command("Suspend")
        if self.state.packml_state != m.state.name:  # somebody else wrote it: the machine is the truth
            self.state.set_packml(m.state.name)

    async def _run(self) -> None:
        while True:
            try:
                self.step()
            except Exception:  # noqa: BLE001 - the state machine must keep ticking
                log.exception("PackML tick")
            await asyncio.sleep(self.tick_s)
