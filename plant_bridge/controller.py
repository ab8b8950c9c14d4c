"""The cell controller: runs each shoe's compiled work, one robot visit at a time.

Whenever the robot is free the dispatcher picks what it does next (a dried shoe back out
of its storage, or a new shoe from the line when a storage is free for it); the visit's
actions go to the devices as commands, each awaited until the device acknowledges it.
Drying happens in one of the 18 storages, assigned dynamically.

Every action goes out under an id of its own, `<shoe>.<visit>.<action>` (`.<n>` for the n-th
try after a refusal): the same id after a restart, so a device that already carried it out
answers with its first result instead of acting twice (no second dose of cream, no second
pass of a path), and a path a crash cut short is resumed by the robot where it stopped.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

from plant_bridge.calibration import CellCalibration
from plant_bridge.devices.client import DeviceClient
from plant_bridge.dispatch import FirstComeDispatcher
from plant_bridge.errors import DeviceError
from plant_bridge.messages import ShoeStatus
from plant_bridge.orders import OrderBook
from plant_bridge.robot_moves import RobotMoves
from plant_bridge.session import Bus
from plant_bridge.store import Store, StoredShoe
from plant_bridge.work import Action, ShoeRun, Visit
from twin.cell import Cell
from twin.cell_tools import TOOLS_MODULE, tool_name, tooldata_value, tools_module
from twin.errors import TwinError
from twin.loads import load_record, shoe_load
from twin.shoes import shoe_mesh
from twin.state import ShoeInCell, TwinState

__all__ = ["Controller"]

log = logging.getLogger(__name__)
LINE_WAIT_S = 600.0  # a requested shoe not at the transfer after this long of the SCADA up fails
ROBOT_WAIT_S = 600.0  # a module upload or a tooldata write waits this long for a controller that restarts


class Controller:
    def __init__(
        self,
        cell: Cell,
        bus: Bus,
        book: OrderBook,
        state: TwinState,
        devices: DeviceClient,
        notify_twin: Callable[[], None] = lambda: None,
        store: Store | None = None,
        calibration: CellCalibration | None = None,
        dispatcher: FirstComeDispatcher | None = None,
    ) -> None:
        self.store = store
        self.calibration = calibration
        self.cell = cell
        self.bus = bus
        self.clock = bus.clock
        self.book = book
        self.state = state
        self.devices = devices
        self.notify_twin = notify_twin
        self.dispatcher = dispatcher or FirstComeDispatcher()
        self.shoes: dict[str, ShoeRun] = {}
        self.reserved: dict[int, str] = {}  # storage -> shoe that holds or will hold it
        self.out_of_service: set[int] = set()
        self.machines_held: set[str] = set()
        self.held = False
        self.operation: Any = None  # the PackML machine (plant_bridge.operation) once attached: it owns `held`
        self._wake = asyncio.Event()
        self._seq = 0
        self.uploaded: set[str] = set()
        self.tooldata_sent: dict[str, str] = {}  # tooldata name -> the value the robot's system module holds
        self._loads: dict[tuple[str, float, str, str | None], dict[str, float] | None] = {}  # by shoe: GripLoad
        robot_io = lambda: self.state.io.get("robot", {})  # noqa: E731
        self.moves = RobotMoves(cell, self._robot_call, self._upload, lambda: robot_io().get("joints"),
                                lambda: bool(robot_io().get("busy")))

    # ------------------------------------------------------------------ orders in
    def add_shoes(self, runs: list[ShoeRun]) -> None:
        for r in runs:
            self._seq += 1
            r.seq = self._seq
            self.shoes[r.shoe_id] = r
            self.dispatcher.add(r, r.steps, self.clock.now())
            self.persist(r)
            self.state.register_shoe(ShoeInCell(r.shoe_id, r.model, r.size_eu, r.side, "line"))
            self.moves.set_cell(self.cell)
            self.moves.prepare_paths(self._shoe_held(r), [g[0][1] for v in r.visits for a in v.actions
                                                          if (g := self._goal(r, a, None, ahead=True)) is not None
                                                          and g[0][0] == "run"])
        self.wake()

    def restore_shoes(self, runs: list[ShoeRun]) -> None:
        """Shoes of orders the store knows, with their progress from before a restart."""
        stored = self.store.shoes() if self.store is not None else {}
        for r in runs:
            st = stored.get(r.shoe_id)
            if st is not None:
                r.seq, r.next_visit, r.action_index = st.seq, st.next_visit, st.action_index
                r.storage, r.ready_at, r.latest_at = st.storage, st.ready_at, st.latest_at
                r.location, r.step, r.target_storage = st.location, st.step, st.target
                r.state = "resume" if st.state in ("active", "requested", "resume") else st.state
                if r.state == "drying" and r.storage is not None:
                    self.reserved[r.storage] = r.shoe_id
                    self.state.set_storage(r.storage, r.shoe_id, r.ready_at)
                if r.target_storage is not None:
                    self.reserved[r.target_storage] = r.shoe_id
            self._seq = max(self._seq, r.seq)
            if r.state in ("finished", "failed", "cancelled"):
                continue
            self.shoes[r.shoe_id] = r
            self.dispatcher.restore(r, r.steps, self.clock.now())
            self.state.register_shoe(ShoeInCell(r.shoe_id, r.model, r.size_eu, r.side, r.location))
        self.wake()

    def cancel_order(self, order_id: str) -> None:
        for r in self.shoes.values():
            if r.order_id == order_id and r.state == "waiting":
                r.state = "cancelled"
                self.dispatcher.remove(r.shoe_id)
        self.wake()

    def wake(self) -> None:
        self._wake.set()

    def set_storage_in_service(self, index: int, in_service: bool) -> None:
        """A storage taken out of service (or back): no shoe is put there; one inside stays until taken out."""
        if not 1 <= index <= len(self.cell.storages):
            raise ValueError(f"storage must be 1 to {len(self.cell.storages)}, got {index}")
        (self.out_of_service.discard if in_service else self.out_of_service.add)(index)
        self.dispatcher.set_storage_available(index, in_service)
        self.state.set_storage_in_service(index, in_service)
        self.wake()

    def _follow_machines(self) -> None:
        """A machine on Hold (the PLC says so) takes its tools out of the schedule until it is back."""
        plc = self.state.io.get("plc", {})
        for machine in self.cell.machines:
            held = plc.get(f"{machine}.hold") is True
            if held != (machine in self.machines_held):
                (self.machines_held.add if held else self.machines_held.discard)(machine)
                self.dispatcher.set_machine_available(machine, not held)
                self.bus.event("warning" if held else "info",
                               f"{machine} {'on Hold: its steps wait' if held else 'back from Hold'}",
                               code="machine-hold" if held else "machine-unhold", source="controller")

    def set_hold(self, held: bool) -> None:
        if self.operation is not None:  # PackML Hold / Unhold: the machine stops at a safe point, then Held
            self.operation.command("Hold" if held else "Unhold", by="operator")
            return
        self.held = held
        self.state.set_packml("Held" if held else "Execute")
        self.wake()

    # ------------------------------------------------------------------ storages
    def free_storages(self) -> list[int]:
        return [s.index for s in self.cell.storages
                if s.index not in self.reserved and s.index not in self.out_of_service]

    # ------------------------------------------------------------------ loop
    async def run(self) -> None:
        if self.operation is None:
            self.state.set_packml("Execute")
        while True:
            pick = None
            self._follow_machines()
            if not self.held:
                await self._maintenance()
                active = [s for s in self.shoes.values() if s.state in ("waiting", "drying", "resume")]
                pick = self.dispatcher.pick(active, self.clock.now(), len(self.free_storages()),
                                            self.state.io.get("plc", {}))
            holding = self.state.io.get("robot", {}).get("holding")
            if pick is not None and holding and holding != pick.shoe.shoe_id and holding in self.shoes:
                pick = None  # the gripper holds a shoe whose visit was cut short: only that one goes on
            if pick is None:
                self._wake.clear()
                timeout = self._next_ready_wall()
                try:
                    await asyncio.wait_for(self._wake.wait(), timeout=timeout)
                except TimeoutError:
                    pass
                continue
            if not await self._run_visit(pick.shoe, pick.storage):
                self._wake.clear()  # no storage for it yet: wait until one frees (a wake) instead of asking again
                try:
                    await asyncio.wait_for(self._wake.wait(), timeout=self._next_ready_wall())
                except TimeoutError:
                    pass

    async def _maintenance(self) -> None:
        """Photocell probes that are due, while the gripper is empty (paper section 9)."""
        if self.calibration is None or self.state.io.get("robot", {}).get("holding"):
            return
        self.calibration.poll()
        self.cell = self.calibration.cell
        plc = self.state.io.get("plc", {})
        for tool in self.calibration.rollers:
            work = float(plc.get(f"{tool}.contact_work_kj", 0.0) or 0.0)
            if not self.calibration.probe_due(tool, work):
                continue
            try:
                self.moves.forget()  # the probe moves the robot by itself, and ends at home
                applied = await self.devices.call("robot", "probe", {
                    "tool": tool, "radius_mm": self.cell.tool(tool).radius_mm}, timeout_s=120, retries=0)
                self.calibration.record_probe(tool, applied.get("sweep", {}), work)
                self.cell = self.calibration.cell
            except (DeviceError, TwinError) as e:
                self.bus.event("warning", f"photocell probe of {tool} failed: {e}", code="probe-failed",
                               source="controller")
                return

    def _next_ready_wall(self) -> float:
        times = [s.ready_at for s in self.shoes.values() if s.state == "drying" and s.ready_at is not None]
        wake = self.dispatcher.wake_at()
        if wake is not None:
            times.append(wake)
        if not times:
            return 1.0
        return min(1.0, max(0.001, self.clock.wall(min(times) - self.clock.now())))

    # ------------------------------------------------------------------ a visit
    def _status(self, shoe: ShoeRun, step: str | None = None, location: str | None = None) -> None:
        if step is not None:
            shoe.step = step
        if location is not None:
            shoe.location = location
        self.persist(shoe)
        self.book.set_shoe(shoe.order_id, ShoeStatus(shoe_id=shoe.shoe_id, step=shoe.step, storage=shoe.storage,
                                                     side=shoe.side, location=shoe.location))

    async def _run_visit(self, shoe: ShoeRun, storage: int | None = None) -> bool:
        """Run the shoe's next visit from its first undone action (all of it, or the rest after a restart).

        A visit that ends in a storage starts only with one reserved for it: with none free it does not
        start (False), and a shoe from the line stays on the line rather than be taken with nowhere to go."""
        visit = shoe.visits[shoe.next_visit]
        rec = self.book.get(shoe.order_id)
        resuming = shoe.state == "resume"
        if visit.target == "storage" and shoe.target_storage is None:
            free = self.free_storages()
            if not free:
                return False
            shoe.target_storage = storage if storage in free else free[0]
            self.reserved[shoe.target_storage] = shoe.shoe_id
        shoe.state = "active"
        try:
            if shoe.next_visit == 0 and shoe.action_index == 0:
                if rec is not None and rec.state == "planned":
                    rec.entered = True
                    self.book.set_state(shoe.order_id, "in_progress")
                await self._bring_from_line(shoe)
            self.persist(shoe)
            self.moves.set_cell(self.cell)
            self.moves.prepare([g for a in visit.actions[shoe.action_index:]
                                if (g := self._goal(shoe, a, shoe.target_storage, ahead=True)) is not None])
            for i in range(shoe.action_index, len(visit.actions)):
                action = visit.actions[i]
                again = resuming and i == shoe.action_index
                if not (again and self._already_done(shoe, action)):
                    await self._do(shoe, action, shoe.target_storage, f"{shoe.shoe_id}.{shoe.next_visit}.{i}", again)
                if self.store is not None:
                    self.store.action_done(shoe.shoe_id, shoe.next_visit, i, action.command, self.clock.now())
                shoe.action_index = i + 1
                self.persist(shoe)
            self._visit_done(shoe, visit)
            self.dispatcher.done(shoe, shoe.next_visit - 1, self.clock.now())
            if visit.target != "storage":
                await self.devices.call("scada", "shoe_done", {"shoe_id": shoe.shoe_id}, timeout_s=30,
                                        cmd_id=f"{shoe.shoe_id}.done")
                self._maybe_done(shoe.order_id)
        except DeviceError as e:
            await self._fail(shoe, str(e))
        self.notify_twin()
        return True

    def _visit_done(self, shoe: ShoeRun, visit: Visit) -> None:
        shoe.next_visit += 1
        shoe.action_index = 0
        if visit.target == "storage":
            now = self.clock.now()
            shoe.storage, shoe.target_storage = shoe.target_storage, None
            shoe.ready_at = now + visit.dry_s
            shoe.latest_at = now + max(visit.max_wait_s, visit.dry_s)
            shoe.state = "drying"
            self.state.set_storage(shoe.storage, shoe.shoe_id, shoe.ready_at)  # type: ignore[arg-type]
            self._status(shoe, "dry", f"storage:{shoe.storage}")
        else:
            shoe.state = "finished"
            self._status(shoe, "finished", "out")

    def _already_done(self, shoe: ShoeRun, action: Action) -> bool:
        """After a restart: did the interrupted action happen before the crash? The plant says so."""
        holding = self.state.io.get("robot", {}).get("holding")
        if action.device == "robot" and action.command == "take":
            return holding == shoe.shoe_id
        if action.device == "robot" and action.command == "put":
            return holding != shoe.shoe_id
        return False  # the device's journal knows the rest: a repeated id is answered, a cut path resumed

    def persist(self, shoe: ShoeRun) -> None:
        if self.store is not None:
            self.store.save_shoe(StoredShoe(shoe.shoe_id, shoe.order_id, shoe.seq, shoe.next_visit, shoe.action_index,
                                            shoe.state, shoe.storage, shoe.ready_at, shoe.latest_at, shoe.location,
                                            shoe.step, shoe.target_storage))
            self.store.set_meta("clock", self.clock.now())

    async def _bring_from_line(self, shoe: ShoeRun) -> None:
        def at(device: str, signal: str) -> bool:
            return self.state.io.get(device, {}).get(signal) == shoe.shoe_id

        # the robot may have it already: taken just before the cell went down, its take not yet written (the
        # take is then skipped: `_already_done`)
        if not at("scada", "shoe_at_transfer") and not at("robot", "holding"):
            shoe.state = "requested"
            self._status(shoe, "requested", "line")
            await self.devices.call("scada", "request_shoe", {"shoe_id": shoe.shoe_id, "order_id": shoe.order_id},
                                    timeout_s=30, cmd_id=f"{shoe.shoe_id}.request")
        # the line's time runs only while the SCADA is there: a plant down for a while (restarted, its link
        # lost) holds the shoe where it is, it does not fail it
        waited, last = 0.0, self.clock.now()
        while not at("scada", "shoe_at_transfer") and not at("robot", "holding"):
            now = self.clock.now()
            if self.state.io.get("scada", {}).get("connected", True):
                waited += now - last
            last = now
            if waited > LINE_WAIT_S:
                raise DeviceError("scada", "request_shoe", f"{shoe.shoe_id} did not arrive at the transfer within "
                                                           f"{LINE_WAIT_S:.0f} s of the line running")
            await asyncio.sleep(0.005)
        shoe.state = "active"
        self._status(shoe, "arrived", "transfer")

    async def _tool_on_robot(self, tool: str) -> None:
        """The robot's system module of tool TCPs is there, and holds `tool` as calibrated now.

        The first run uploads the whole module (`twin.cell_tools`); after a brush's radius was
        measured, or a machine's pose, only that tool's PERS tooldata is written (`tooldata`), and
        every path module on it follows without being uploaded again."""
        if TOOLS_MODULE not in self.uploaded:
            await self.devices.call("robot", "upload", {"module": TOOLS_MODULE, "text": tools_module(self.cell)},
                                    timeout_s=ROBOT_WAIT_S)
            self.uploaded.add(TOOLS_MODULE)
            self.tooldata_sent = {tool_name(t): tooldata_value(self.cell, t) for t in self.cell.tools}
        name, value = tool_name(tool), tooldata_value(self.cell, tool)
        if self.tooldata_sent.get(name) != value:
            await self.devices.call("robot", "tooldata", {"name": name, "value": value}, timeout_s=ROBOT_WAIT_S)
            self.tooldata_sent[name] = value
            self.bus.event("info", f"the robot's {name} follows {tool}'s calibration now", code="tooldata",
                           source="controller")

    async def _shoe_load(self, shoe: ShoeRun) -> dict[str, float] | None:
        """The shoe on its last as the take's loaddata record (the mesh's mass and inertia, as the path modules'
        GripLoad has it); None for a mesh that is no closed volume (its mass is unknown: the robot keeps load0)."""
        key = (shoe.model, float(shoe.size_eu), shoe.side, shoe.mesh)
        if key not in self._loads:
            try:
                self._loads[key] = await asyncio.to_thread(_load_of, self.cell, *key)
            except TwinError as e:  # the programs were made from this mesh: it should not happen; the shoe goes on
                self.bus.event("warning", f"shoe {shoe.shoe_id}: no GripLoad for it ({e}); the robot keeps load0",
                               code="grip-load", source="controller", order_id=shoe.order_id)
                self._loads[key] = None
        return self._loads[key]

    def _shoe_held(self, shoe: ShoeRun) -> tuple[str, float, str, str | None]:
        return (shoe.model, float(shoe.size_eu), shoe.side, shoe.mesh)

    def _goal(self, shoe: ShoeRun, action: Action, target_storage: int | None, ahead: bool = False
              ) -> tuple[tuple[str, Any], tuple[str, float, str, str | None] | None] | None:
        """Where a robot action starts, and the shoe held on the way there (`RobotMoves`); None for the others."""
        if action.device != "robot" or action.command not in ("take", "put", "run"):
            return None
        args = action.args
        if action.command == "run":
            module = str(args.get("module"))
            text = shoe.modules.get(module)
            return None if text is None else (("run", (module, text, str(args.get("tool")))), self._shoe_held(shoe))
        if action.command == "take":
            where, n = args.get("source"), shoe.storage
            holding = not ahead and self.state.io.get("robot", {}).get("holding") == shoe.shoe_id
        else:
            where, n, holding = args.get("target"), target_storage, True
        if where == "storage" and n is None:
            return None
        place = "transfer" if where == "transfer" else f"storage:{n}"
        return (action.command, place), (self._shoe_held(shoe) if holding else None)

    async def _robot_call(self, command: str, args: dict[str, Any], cmd_id: str) -> dict[str, Any]:
        return await self.devices.call("robot", command, args, timeout_s=600, retries=0, cmd_id=cmd_id)

    async def _upload(self, module: str, text: str) -> None:
        """The module on the robot (once: a module's name holds a digest of its text)."""
        if module not in self.uploaded:
            await self.devices.call("robot", "upload", {"module": module, "text": text}, timeout_s=ROBOT_WAIT_S)
            self.uploaded.add(module)

    async def _do(self, shoe: ShoeRun, action: Action, target_storage: int | None, cmd_id: str,
                  again: bool = False) -> None:
        """One action; `again`: the action a restart interrupted, done once more (the devices resume it)."""
        args: dict[str, Any] = dict(action.args)
        if action.device == "robot":
            if action.command == "take":
                args["shoe_id"] = shoe.shoe_id
                args["load"] = await self._shoe_load(shoe)  # GripLoad at the grip (put: load0)
                if args.get("source") == "storage":
                    args["storage"] = shoe.storage
            elif action.command == "put":
                args["shoe_id"] = shoe.shoe_id
                if args.get("target") == "storage":
                    args["storage"] = target_storage
            elif action.command == "run":
                tool = self.cell.tools.get(str(args.get("tool")))
                if tool is not None and tool.kind == "roller":
                    args["radius_mm"] = tool.radius_mm  # the calibrated TCP now (the robot follows its tooldata)
                if tool is not None:
                    await self._tool_on_robot(tool.name)
                # the shoe it holds: a simulated plant presses its mesh into the tools (a real robot ignores it)
                args["shoe"] = {"model": shoe.model, "size_eu": shoe.size_eu, "side": shoe.side, "mesh": shoe.mesh}
                module = str(args.get("module"))
                if module not in self.uploaded:
                    text = shoe.modules.get(module)
                    if text is None:
                        raise DeviceError("robot", "run", f"module {module} was never generated")
                    await self._upload(module, text)
            goal = self._goal(shoe, action, target_storage)
            if goal is not None:  # a collision-free transit to where the command starts
                await self.moves.before(goal[0], goal[1], cmd_id, again)
            if action.command == "run":
                self._status(shoe, action.step, f"tool:{args.get('tool')}")
            applied = await self._robot_call(action.command, args, cmd_id)
            if goal is not None:
                self.moves.done(goal[0], applied)
            if action.command == "take":
                if args.get("source") == "storage" and shoe.storage is not None:
                    self.reserved.pop(shoe.storage, None)
                    self.state.set_storage(shoe.storage, None, None)
                    shoe.storage = None
                    shoe.ready_at = None
                self._status(shoe, action.step or "take", "gripper")
            elif action.command == "put" and args.get("target") == "storage":
                self._status(shoe, action.step or "put", f"storage:{target_storage}")
            del applied
        elif action.device == "plc":
            await self._plc(action.command, args, cmd_id)
        else:
            raise DeviceError(action.device, action.command, "unknown device in compiled work")

    def check_done(self, order_id: str) -> None:
        """After a restart: an order whose shoes all finished before the crash is done now."""
        rec = self.book.get(order_id)
        if rec is None or rec.state in ("done", "failed", "cancelled"):
            return
        shoes = rec.shoes.values()
        if shoes and all(s.step == "finished" for s in shoes) and not any(
                r.order_id == order_id for r in self.shoes.values()):
            self.book.set_state(order_id, "done")

    async def _plc(self, command: str, args: dict[str, Any], cmd_id: str) -> None:
        """A PLC set point; while its machine is on Hold the shoe waits in the gripper (Hold is not a fault).

        A try the PLC refused (on Hold) did nothing; the next try goes out under the next id."""
        tool = self.cell.tools.get(str(args.get("tool")))
        machine = tool.machine if tool is not None else None
        deadline = self.clock.now() + 3600.0
        attempt = 0
        while True:
            self._follow_machines()
            if machine is None or machine not in self.machines_held:
                try:
                    await self.devices.call("plc", command, args, timeout_s=120,
                                            cmd_id=cmd_id if attempt == 0 else f"{cmd_id}.{attempt}")
                    return
                except DeviceError as e:
                    if "on Hold" not in e.message:
                        raise
                    attempt += 1
            if self.clock.now() > deadline:
                raise DeviceError("plc", command, f"{machine} stayed on Hold for an hour")
            await asyncio.sleep(0.05)

    def _maybe_done(self, order_id: str) -> None:
        runs = [s for s in self.shoes.values() if s.order_id == order_id]
        if runs and all(s.state == "finished" for s in runs):
            self.book.set_state(order_id, "done")
            self.bus.event("info", f"order {order_id} done", code="done", order_id=order_id, source="controller")
            for s in runs:
                del self.shoes[s.shoe_id]
                self.uploaded.difference_update(s.modules)  # a finished shoe's modules are not run again

    async def _fail(self, shoe: ShoeRun, reason: str) -> None:
        self.bus.event("alarm", f"shoe {shoe.shoe_id}: {reason}", code="shoe-failed", order_id=shoe.order_id,
                       source="controller")
        shoe.state = "failed"
        self.dispatcher.remove(shoe.shoe_id)
        holding = self.state.io.get("robot", {}).get("holding")
        if holding == shoe.shoe_id:
            try:  # hand the shoe back to the line rather than keep it in the gripper (by a transit: none, it stays)
                back = ("put", "transfer")
                await self.moves.before(back, self._shoe_held(shoe), f"{shoe.shoe_id}.failed", False)
                self.moves.done(back, await self.devices.call("robot", "put", {"target": "transfer",
                                                                               "shoe_id": shoe.shoe_id},
                                                              timeout_s=600, retries=0))
                await self.devices.call("scada", "shoe_done", {"shoe_id": shoe.shoe_id, "failed": True},
                                        timeout_s=30)
                self._status(shoe, "failed", "out")
            except DeviceError as e:
                self.bus.event("alarm", f"shoe {shoe.shoe_id} is still in the gripper: {e}", code="shoe-stuck",
                               order_id=shoe.order_id, source="controller")
        if shoe.storage is not None and shoe.location.startswith("storage"):
            pass  # it stays in its storage, reserved, until an operator takes it out
        elif shoe.storage is not None:
            self.reserved.pop(shoe.storage, None)
        target = shoe.target_storage
        if target is not None and self.reserved.get(target) == shoe.shoe_id and shoe.location != f"storage:{target}":
            self.reserved.pop(target, None)  # reserved for a put that never happened
            shoe.target_storage = None
        self.book.set_state(shoe.order_id, "failed", reason)


def _load_of(cell: Cell, model: str, size_eu: float, side: str, mesh: str | None) -> dict[str, float] | None:
    surface = shoe_mesh(cell, model, size_eu, side, mesh)
    return load_record(shoe_load(cell, surface)) if surface.is_volume else None
