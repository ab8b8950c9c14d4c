"""`finishing-cell up`: opens the Zenoh session, wires the parts, shuts down cleanly.

The parts, each with one job: the mirror (I/O into the twin, twin state out), the order
book and intake (MES orders, status), the planner (plans and trajectories per shoe), the
controller (runs the shoes through the cell), the recorder (MCAP), the plant bridge (OPC UA,
the robot's line and FTP) and with `--sim` the simulated plant's own process it connects to
(`devices.sim.process`, supervised); the PackML machine (`operation`) and the cell's OPC UA server.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import time
from collections.abc import Awaitable
from dataclasses import dataclass, field
from pathlib import Path

from plant_bridge.calibration import CellCalibration
from plant_bridge.clock import SimClock
from plant_bridge.controller import Controller
from plant_bridge.devices.client import DeviceClient
from plant_bridge.devices.plant import open_plant
from plant_bridge.devices.sim.process import find_running_plant, retire
from plant_bridge.dispatch import ScheduledDispatcher
from plant_bridge.forecast import DueWatch
from plant_bridge.keys import DEVICES, Keys
from plant_bridge.messages import OrderError
from plant_bridge.mirror import Mirror
from plant_bridge.opcua_security import OpcUaSettings
from plant_bridge.opcua_server import CellOpcUaServer
from plant_bridge.operation import CellOperation, GatedDevices
from plant_bridge.orders import Intake, OrderBook
from plant_bridge.planner import Planner, PlanningError
from plant_bridge.planning_pool import PlanningPool
from plant_bridge.program_store import ProgramStore
from plant_bridge.recorder import Recorder
from plant_bridge.session import Bus, open_session, zenoh_config
from plant_bridge.store import Store
from plant_bridge.ui.foxglove_channels import FoxgloveChannels
from plant_bridge.ui.foxglove_live import FoxgloveLive, FoxgloveLiveError
from plant_bridge.ui.view import OperatorView
from twin.calibration import CalibrationHistory
from twin.calibration import apply as apply_calibration
from twin.cell import Cell, load_cell
from twin.robot import load_robot
from twin.shoes import shoe_mesh
from twin.state import TwinState
from twin.world import TwinWorld

__all__ = ["ServiceOptions", "CellService"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServiceOptions:
    mode: str = "sim"  # "sim" | "live"
    config_dir: Path | None = None
    state_dir: Path = Path("cell-state")
    time_scale: float = 1.0
    record: Path | None = None
    ui_port: int | None = 8080
    ui_control: bool = False  # operator actions from the page (`--ui-control`)
    duration_s: float | None = None  # wall seconds, then stop
    listen: tuple[str, ...] | None = None  # override the config's Zenoh endpoints
    connect: tuple[str, ...] | None = None
    opcua_port: int | None = 4840  # the cell's own OPC UA server (None or 0: none)
    foxglove_port: int | None = None  # `--foxglove PORT`: the live cell to Foxglove over WebSocket (None or 0: none)
    extra: dict = field(default_factory=dict)


SHUTDOWN_STEP_S = 5.0  # [s] a part of the service that takes longer to stop is left, with a warning


async def _bounded(stopping: Awaitable[object], what: str) -> None:
    """Await one part's stop for at most `SHUTDOWN_STEP_S`: a part that hangs must not keep the service up."""
    try:
        await asyncio.wait_for(stopping, timeout=SHUTDOWN_STEP_S)
    except TimeoutError:
        log.warning("shutdown: %s did not stop in %g s; going on", what, SHUTDOWN_STEP_S)
    except Exception as e:  # noqa: BLE001 - a part that fails to stop is named, the others still stop
        log.warning("shutdown: %s: %s", what, e)


class CellService:
    def __init__(self, options: ServiceOptions, cell: Cell | None = None) -> None:
        self.options = options
        self.base_cell = cell or load_cell(options.config_dir)
        self.cell = apply_calibration(self.base_cell, CalibrationHistory(options.state_dir))
        self.keys = Keys.for_cell(self.cell.prefix, self.cell.cell_id)
        self.store = Store(options.state_dir)
        # the simulation clock goes on from where the last run stopped (drying times survive a restart);
        # a simulated plant that outlived the last service keeps its clock, and the service takes it
        self.adopt = find_running_plant(options.state_dir) if options.mode == "sim" else None
        if self.adopt is not None and abs(self.adopt.clock[0] - options.time_scale) > 1e-9:
            log.warning("the simulated plant left running (pid %d) runs at time scale %g, not %g: stopping it",
                        self.adopt.pid, self.adopt.clock[0], options.time_scale)
            retire(self.adopt)
            self.adopt = None
        if self.adopt is not None:
            self.clock = SimClock.at(*self.adopt.clock)
        else:
            self.clock = SimClock(options.time_scale,
                                  start_unix=max(time.time(), float(self.store.meta("clock", 0.0))))
        self.stopping = asyncio.Event()
        self.ready = asyncio.Event()
        self._tasks: list[asyncio.Task] = []
        self._planning: dict[str, asyncio.Task] = {}
        # the optimiser in worker processes (started now: they load the robot while the service starts);
        # its programs kept in the state folder for a restart or a repeated order
        self.programs = ProgramStore(options.state_dir / "programs")
        self.planning_pool = PlanningPool(self.cell, self.cell.planner.workers, on_event=lambda severity, code, msg: (
            self.bus.event(severity, msg, code=code, source="planner") if getattr(self, "bus", None) else None))
        self.planning_pool.start()

    # ------------------------------------------------------------------ wiring
    def _endpoints(self) -> list[str]:
        return list(self.options.listen if self.options.listen is not None else self.cell.zenoh.listen)

    async def run(self) -> None:
        """Run until `stop()` (or `duration_s`), then shut everything down in order."""
        cell, opts = self.cell, self.options
        loop = asyncio.get_running_loop()
        conf = zenoh_config(cell.zenoh, listen=self._endpoints(),
                            connect=opts.connect if opts.connect is not None else None)
        session = open_session(conf)
        bus = Bus(session, self.keys, self.clock, source="cell")
        self.bus = bus
        recorder = None
        plant = None
        world = None
        mirror = None
        book = None
        devices = None
        try:
            if opts.record is not None:
                recorder = Recorder(session, self.keys, opts.record, derive=FoxgloveChannels(self.keys, cell))
                recorder.start()
            robot = load_robot(cell)
            self.state = TwinState(mode=opts.mode, storage_count=len(cell.storages))
            world = TwinWorld(cell, robot.urdf())
            self.world = world
            mirror = Mirror(bus, self.state, world, shoe_loader=self._shoe_mesh)
            mirror.start(answer_now=False)  # answers `get` once the service takes orders
            self.mirror = mirror

            def on_state(order_id: str, st: str) -> None:
                self.state.set_order(order_id, st)
                mirror.notify()
                if getattr(self, "operation", None) is not None:
                    rec = self.book.get(order_id)
                    shoes = len(rec.order.shoe_ids()) if rec is not None and rec.order is not None else 0
                    self.operation.on_order_state(order_id, st, shoes)

            book = OrderBook(bus, on_state=on_state, store=self.store)
            book.start()
            self.book = book
            self.planner = Planner(cell, self.programs, self.planning_pool, on_program=lambda code, msg, order_id: (
                bus.event("info", msg, code=code, order_id=order_id, source="planner")))
            self.calibration = CellCalibration(self.base_cell, opts.state_dir, bus)
            self.calibration.listeners.append(self._on_calibrated)
            self.calibration.start()
            devices = DeviceClient(bus)
            devices.start()
            self.devices = devices
            gated = GatedDevices(devices)  # PackML opens and closes the way to the devices
            epoch = float(self.store.meta("epoch", 0.0)) or self.clock.now()
            self.store.set_meta("epoch", epoch)
            self.dispatcher = ScheduledDispatcher(cell, epoch, clock_now=self.clock.now)
            self.due_watch = DueWatch(book, bus)
            self.dispatcher.on_forecast = self.due_watch.update
            self.controller = Controller(cell, bus, book, self.state, gated, notify_twin=mirror.notify,
                                         store=self.store, calibration=self.calibration, dispatcher=self.dispatcher)
            self.operation = CellOperation(bus, self.state, gated, links=DEVICES)
            self.operation.attach(self.controller)
            self.intake = Intake(book, self._validate, self._on_new_order, self._on_cancel)
            self._restore()  # the orders the store knows first: a new order cannot overtake its own restored record
            self._mes_sub = bus.subscribe_async(self.keys.mes_orders_any, loop, self.intake.handle)

            plant = open_plant(opts.mode, cell, self.clock, self._endpoints(), state_dir=opts.state_dir,
                               session=session, bus=bus, adopt=self.adopt)
            await plant.start()
            self.plant = plant
            self.operation.start()
            self.opcua = await self._start_opcua()
            self.foxglove = self._start_foxglove(session)
            self._tasks.append(asyncio.create_task(self.controller.run(), name="controller"))
            self.operator_view = OperatorView(self, opts.ui_port, control=opts.ui_control)
            await self.operator_view.start()
            bus.event("info", f"cell {cell.cell_id} up ({opts.mode}, time scale {opts.time_scale:g})",
                      code="up", source="service")
            gc.freeze()  # start-up objects out of the collector's way: no long pauses in decisions later
            self.ready.set()
            mirror.answering.set()
            if opts.duration_s is not None:
                try:
                    await asyncio.wait_for(self.stopping.wait(), timeout=opts.duration_s)
                except TimeoutError:
                    pass
            else:
                await self.stopping.wait()
        finally:
            await self._shutdown(session, bus, recorder, plant, world, mirror, book, devices)

    async def _shutdown(self, session, bus, recorder, plant, world, mirror, book, devices) -> None:  # noqa: ANN001
        # first what burns CPU: the scheduler's solver and the planner's queue
        if getattr(self, "dispatcher", None) is not None:
            self.dispatcher.close()
        self.planning_pool.close()  # queued jobs dropped, workers terminated (a path in progress is not waited for)
        view = getattr(self, "operator_view", None)
        if view is not None:
            await _bounded(view.stop(), "the operators' view")
        if getattr(self, "opcua", None) is not None:
            await _bounded(self.opcua.stop(), "the OPC UA server")
        if getattr(self, "operation", None) is not None:
            await _bounded(self.operation.stop(), "the PackML machine")
        tasks = list(self._planning.values()) + self._tasks
        for t in tasks:
            t.cancel()
        if tasks:
            _, pending = await asyncio.wait(tasks, timeout=SHUTDOWN_STEP_S)
            for t in pending:
                log.warning("shutdown: task %s did not end in %g s after its cancel; going on", t.get_name(),
                            SHUTDOWN_STEP_S)
        try:
            bus.event("info", f"cell {self.cell.cell_id} shutting down", code="down", source="service")
        except Exception:  # noqa: BLE001
            pass
        if getattr(self, "controller", None) is not None:
            self.controller.moves.close()  # its planning thread, before the interpreter goes
        if plant is not None:
            await _bounded(plant.stop(), "the simulated plant")
        if devices is not None:
            devices.stop()
        if book is not None:
            book.stop()
        if getattr(self, "calibration", None) is not None:
            self.calibration.stop()
        if mirror is not None:
            mirror.stop()
        if getattr(self, "foxglove", None) is not None:
            self.foxglove.stop()
        if recorder is not None:
            recorder.close()
        bus.close()
        session.close()
        if world is not None:
            world.close()
        self.store.close()

    def stop(self) -> None:
        self.stopping.set()

    def _start_foxglove(self, session) -> FoxgloveLive | None:  # noqa: ANN001 - the service's Zenoh session
        """The live Foxglove server; a port already taken is an alarm, not the end of the service."""
        port = self.options.foxglove_port
        if not port:
            return None
        server = FoxgloveLive(session, self.keys, self.cell, port)
        try:
            server.start()
        except FoxgloveLiveError as e:
            self.bus.event("alarm", str(e), code="foxglove-port", source="foxglove")
            return None
        return server

    async def _start_opcua(self) -> CellOpcUaServer | None:
        """The cell's own OPC UA server; a port already taken is an alarm, not the end of the service."""
        port = self.options.opcua_port
        if not port:
            return None
        # `[opcua]` of cell.toml (host, security); certificates and trust lists in <state>/pki (README "OPC UA")
        settings = OpcUaSettings.from_dict(self.cell.raw.get("opcua"), self.cell.config_dir)
        server = CellOpcUaServer(self.operation, self.state, self.cell.cell_id, host=settings.host, port=port,
                                 security=settings.security, state_dir=self.options.state_dir)
        try:
            await server.start()
        except OSError as e:
            self.bus.event("alarm", f"the cell's OPC UA server cannot listen on port {port}: {e}",
                           code="opcua-port", source="opcua")
            await server.stop()
            return None
        return server

    def _on_calibrated(self, cell: Cell) -> None:
        """A new calibration: the planner and the controller use the new poses and radii at once."""
        self.cell = cell
        self.planner.set_cell(cell)
        self.controller.cell = cell

    # ------------------------------------------------------------------ restart
    def _restore(self) -> None:
        """Orders and shoes from the store: every order that was not finished goes on."""
        ids = self.book.restore()
        resumed = 0
        # the orders in the cell first: their programs come from the program store, the new ones queue after them
        in_cell = {i for i in ids if (r := self.book.get(i)) is not None and r.state in ("planned", "in_progress")}
        for order_id in sorted(ids, key=lambda i: i not in in_cell):  # stable: the book's order within each
            rec = self.book.get(order_id)
            if rec is None or rec.order is None:
                continue
            self.state.set_order(order_id, rec.state)
            if rec.state == "accepted":
                self._on_new_order(order_id)
                resumed += 1
            elif rec.state in ("planned", "in_progress"):
                task = asyncio.create_task(self._replan(order_id, rec), name=f"replan-{order_id}")
                self._planning[order_id] = task
                resumed += 1
        if ids:
            self.bus.event("info", f"restored {len(ids)} order(s) from {self.store.path}, {resumed} going on",
                           code="restored", source="service")

    async def _replan(self, order_id: str, rec) -> None:  # noqa: ANN001
        """The programs of an order planned before a restart (from the program store, else the workers again);
        its shoes keep their progress."""
        try:
            runs = await self.planner.plan_order_async(rec.order)
        except PlanningError as e:
            self.book.set_state(order_id, "failed", f"after restart: {e}")
            return
        finally:
            self._planning.pop(order_id, None)
        self.controller.restore_shoes(runs)
        self.controller.check_done(order_id)

    # ------------------------------------------------------------------ orders
    def _validate(self, order):  # noqa: ANN001, ANN202 - OrderValidator
        try:
            return self.planner.validate(order)
        except PlanningError as e:
            raise OrderError(str(e)) from None

    def _on_new_order(self, order_id: str) -> None:
        rec = self.book.get(order_id)
        if rec is None or rec.order is None:
            return
        task = asyncio.create_task(self._plan(order_id, rec), name=f"plan-{order_id}")
        self._planning[order_id] = task

    def _on_cancel(self, order_id: str) -> None:
        task = self._planning.pop(order_id, None)
        if task is not None:
            task.cancel()
        self.controller.cancel_order(order_id)

    async def _plan(self, order_id: str, rec) -> None:  # noqa: ANN001
        try:
            runs = await self.planner.plan_order_async(rec.order)  # the optimiser runs in the worker processes
        except asyncio.CancelledError:
            return
        except PlanningError as e:
            if self.book.get(order_id) is rec:
                self.book.set_state(order_id, "failed", str(e))
                self.bus.event("alarm", f"order {order_id} failed: {e}", code="planning-failed",
                               order_id=order_id, source="planner")
            return
        finally:
            self._planning.pop(order_id, None)
        if self.book.get(order_id) is not rec or rec.state != "accepted":
            return  # amended or cancelled meanwhile
        self.book.set_state(order_id, "planned")
        self.controller.add_shoes(runs)

    # ------------------------------------------------------------------ twin
    def _shoe_mesh(self, shoe_id: str):  # noqa: ANN202 - ShoeLoader
        shoe = self.state.shoes.get(shoe_id)
        if shoe is None:
            return None
        order_id = shoe_id.rsplit("-", 1)[0]
        rec = self.book.get(order_id)
        mesh_path = rec.order.mesh if rec is not None and rec.order is not None else None
        mesh = shoe_mesh(self.cell, shoe.model, shoe.size_eu, shoe.side, mesh_path)
        return mesh.vertices, mesh.faces, (shoe.model, shoe.size_eu, shoe.side, mesh_path)
