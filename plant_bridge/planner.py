"""The planner: an order's plan checked against the cell, then compiled and given trajectories.

`validate` runs on arrival (the model, the plan or plan text, the upper, the mesh); any
breach is a reason the MES can act on. Planning compiles the plan into each shoe's work
(cheap, in the caller's process) and gets one verified program for each side of the pair:
the optimiser (`twin.optimiser`: templates projected onto the shoe, kinematic
redundancy, variable TCP) makes one RAPID module for every path of every contact step,
replayed in the PyBullet twin before it counts; `planned` means every path of both shoes
is feasible and verified. An order whose shoe cannot be finished fails with the
optimiser's reason.

Programs are keyed by `program_cache_key` (model, size, side, plan hash, mesh content,
the calibration of the tools the program works with and their machines, the code
version) and looked up in order: the in-memory cache, the program store in the state
folder (`plant_bridge.program_store`, so a restart plans nothing again), then the
optimiser. The service awaits `plan_order_async`, which sends the heavy part to the
worker processes of `plant_bridge.planning_pool` (two orders wanting the same program
share one job; an order cancelled meanwhile drops its job if nobody else waits for it);
`plan_order` does the same in the caller's thread (tests, tools). A stored program made
while other machines or tools stood elsewhere (`calibration_digest`) is replayed in the
twin again before reuse and optimised again only if something now touches.

Every program the optimiser makes is reported through `on_program("optimised", ...)`,
every one used again through `on_program("program-reused", ...)` (the service puts both
on `P/events`).
"""

from __future__ import annotations

import asyncio
import dataclasses
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from plant_bridge.errors import BridgeError
from plant_bridge.messages import Order
from plant_bridge.planning_pool import (
    JobResult,
    PlanningPool,
    ProgramJob,
    StepDescription,
    WorkerDied,
    make_program,
    make_program_modules,
)
from plant_bridge.plans import (
    PlanContext,
    PlanError,
    PlanLibrary,
    compile_work,
    load_plan_text,
    plan_for_model,
    step_tilt_deg,
)
from plant_bridge.program_store import ProgramStore
from plant_bridge.work import Action, ShoeRun, split_visits
from twin.cell import Cell
from twin.errors import TwinError
from twin.optimiser import ShoeProgram
from twin.optimiser.program import calibration_digest, program_cache_key
from twin.rapid import rename_module
from twin.robot import load_robot
from twin.shoes import cached_user_mesh
from twin.taught import TaughtPositions

__all__ = ["Planner", "PlanningError", "ProgramListener"]

ProgramListener = Callable[[str, str, "str | None"], None]  # (code, message, order_id)
CACHE_PROGRAMS = 256  # programs kept in memory (some 60 kB each); the store keeps every one


class PlanningError(BridgeError):
    """An order that cannot be planned, with the reason."""


@dataclasses.dataclass
class _Shoe:
    shoe_id: str
    side: str
    actions: list[Action]

    @property
    def robot_runs(self) -> list[Action]:
        return [a for a in self.actions if a.device == "robot" and a.command == "run"]


class Planner:
    def __init__(
        self,
        cell: Cell,
        store: ProgramStore | None = None,
        pool: PlanningPool | None = None,
        on_program: ProgramListener | None = None,
    ) -> None:
        self.cell = cell
        self.ctx = PlanContext.from_cell(cell)
        self.library = PlanLibrary.load(cell, self.ctx)
        self.store = store
        self.pool = pool
        self.on_program = on_program
        self._local = threading.local()
        self._cache: OrderedDict[str, ShoeProgram] = OrderedDict()
        self._lock = threading.Lock()
        self._inflight: dict[str, asyncio.Task] = {}
        self._waiters: dict[str, int] = {}
        self.optimiser_calls = 0  # jobs the optimiser ran for this planner (made a program or not)
        self.optimised = 0  # programs the optimiser made for this planner
        self.reused = 0  # programs used again (memory, store, a shared job)
        # `plan_order_async` keeps programs' modules only in memory (`modules_only`); `plan_order` whole programs

    def set_cell(self, cell: Cell) -> None:
        """The calibrated cell changed: new plans use it (program keys hold tool radii and machine poses)."""
        self.cell = cell
        self._local = threading.local()  # taught positions follow the machines

    # ------------------------------------------------------------------ arrival checks
    def resolve_plan(self, order: Order) -> Any:
        try:
            if order.plan is not None:
                return self.library.get(order.plan)
            return load_plan_text(order.plan_text or "", self.ctx, f"order {order.order_id}", library=self.library)
        except PlanError as e:
            raise PlanningError(_plan_reason(e)) from None

    def validate(self, order: Order) -> tuple[str | None, str]:
        """(plan name, plan hash) of an order the cell can make, else PlanningError."""
        model = order.shoe.model
        if model not in self.cell.shoe_models:
            known = ", ".join(sorted(self.cell.shoe_models))
            raise PlanningError(f"unknown shoe model {model!r}; the cell knows {known}")
        plan = self.resolve_plan(order)
        if plan.upper != order.shoe.upper:
            raise PlanningError(f"plan {plan.name} is for {plan.upper} uppers, the order's shoe is {order.shoe.upper}")
        templates = set(self.cell.shoe_model(model).get("templates", {}))
        for step in plan.steps:
            missing = [p for p in step.paths if p != "all" and p not in templates]
            if missing:
                raise PlanningError(f"plan {plan.name} line {step.line}: shoe model {model} has no path "
                                    f"{', '.join(missing)}; it has {', '.join(sorted(templates))}")
        if order.mesh is not None:
            try:
                cached_user_mesh(Path(order.mesh))
            except TwinError as e:
                raise PlanningError(f"mesh {order.mesh}: {e}") from None
        return (order.plan, plan.content_hash)

    # ------------------------------------------------------------------ planning: the cheap part
    def _shoes(self, order: Order, plan: Any) -> list[_Shoe]:
        shoes = []
        for shoe_id in order.shoe_ids():
            side = "right" if shoe_id.endswith("-R") else "left"
            try:
                work = compile_work(plan, self.ctx, order.shoe.model, side, shoe_id)
            except PlanError as e:
                raise PlanningError(_plan_reason(e)) from None
            shoes.append(_Shoe(shoe_id, side, _actions(work)))
        return shoes

    def job(self, order: Order, side: str, plan: Any, cell: Cell | None = None) -> ProgramJob:
        """The picklable spec of one shoe's program, with its key."""
        cell = cell or self.cell
        model, size, mesh_path = order.shoe.model, order.shoe.size_eu, order.mesh
        try:
            typed = plan_for_model(plan, self.ctx, model)
        except PlanError as e:
            raise PlanningError(_plan_reason(e)) from None
        steps = tuple(StepDescription(i, s.step, str(s.tool), s.force_n, tuple(s.paths),
                                      orientation_tolerance_deg=step_tilt_deg(cell, s))
                      for i, s in enumerate(typed.steps) if s.contact)
        key = program_cache_key(cell, model, size, side, plan.content_hash, mesh_path,
                                tools={s.tool for s in steps}, steps=[s.to_json() for s in steps])
        return ProgramJob(key, cell, model, float(size), side, None if mesh_path is None else str(mesh_path), steps,
                          calibration_digest(cell),
                          store_dir=None if self.store is None else str(self.store.folder))

    def _runs(self, order: Order, plan: Any, cell: Cell, shoes: list[_Shoe],
              programs: dict[str, ShoeProgram]) -> list[ShoeRun]:
        plan_steps = plan_for_model(plan, self.ctx, order.shoe.model).to_json()["steps"]
        runs = []
        for shoe in shoes:
            program = programs.get(shoe.side)
            modules = self._modules(order, shoe, cell, program)
            runs.append(ShoeRun(shoe_id=shoe.shoe_id, order_id=order.order_id, side=shoe.side,
                                model=order.shoe.model, size_eu=order.shoe.size_eu,
                                visits=split_visits(shoe.actions), modules=modules, priority=order.priority,
                                due=order.due,
                                steps=_timed_steps(plan_steps, shoe, program),
                                mesh=None if order.mesh is None else str(order.mesh)))
        return runs

    def _modules(self, order: Order, shoe: _Shoe, cell: Cell, program: ShoeProgram | None) -> dict[str, str]:
        # (the module of each run is the generic program's, renamed for the shoe)
        """One verified RAPID module for every path the shoe's work runs (the optimiser, paper sections 6-8)."""
        modules: dict[str, str] = {}
        for a in shoe.robot_runs:
            tool, path = str(a.args["tool"]), str(a.args["path"])
            name = None if program is None else program.module_for(a.step_index, path)
            text = None if name is None else program.modules.get(name)  # type: ignore[union-attr]
            if text is None:
                raise PlanningError(f"shoe {order.order_id} ({shoe.side}) step {a.step} with {tool}: path {path} has "
                                    "no module")
            modules[str(a.args["module"])] = rename_module(text, str(a.args["module"]))
        return modules

    # ------------------------------------------------------------------ programs: memory, store
    def _cached(self, key: str) -> ShoeProgram | None:
        with self._lock:
            program = self._cache.get(key)
            if program is not None:
                self._cache.move_to_end(key)
            return program

    def _keep(self, key: str, program: ShoeProgram) -> None:
        with self._lock:
            self._cache[key] = program
            self._cache.move_to_end(key)
            while len(self._cache) > CACHE_PROGRAMS:
                self._cache.popitem(last=False)

    def _tell(self, code: str, message: str, order_id: str | None) -> None:
        with self._lock:
            if code == "optimised":
                self.optimised += 1
            else:
                self.reused += 1
        if self.on_program is not None:
            self.on_program(code, message, order_id)

    def _from_store(self, job: ProgramJob, modules: bool = False) -> tuple[ShoeProgram | None, ProgramJob]:
        """A stored program as it is (its obstacles unmoved), else the job (to check a stored one again, or make).

        `modules`: a program found is read without its paths and report (`modules_only`)."""
        if self.store is None:
            return None, job
        stored = self.store.get(job.key, modules)
        if stored is None:
            return None, job
        if stored.calibration == job.calibration:
            return stored.program, job
        full = self.store.get(job.key) if modules else stored  # the twin replays the whole program
        return None, job if full is None else dataclasses.replace(job, check=full.program)

    def _result(self, job: ProgramJob, result: JobResult, order_id: str) -> ShoeProgram | None:
        if not result.checked_only:
            with self._lock:
                self.optimiser_calls += 1
        if result.program is None:
            return None
        self._keep(job.key, result.program)
        what = f"{job.model} {job.size_eu:g} {job.side}"
        if result.checked_only:
            self._tell("program-reused", f"program {job.key} ({what}) reused from the state folder: the twin "
                       f"found it clean among the moved machines and tools (pid {result.pid}, "
                       f"{result.seconds:.2f} s)", order_id)
        else:
            self._tell("optimised", f"program {job.key} ({what}) optimised in {result.seconds:.2f} s "
                       f"(pid {result.pid})", order_id)
        return result.program

    # ------------------------------------------------------------------ planning in the caller's thread
    def _robot(self) -> tuple[Any, TaughtPositions]:
        loc = self._local
        if not hasattr(loc, "robot"):
            loc.robot = load_robot(self.cell)
            loc.taught = TaughtPositions(self.cell, loc.robot)
        return loc.robot, loc.taught

    def plan_order(self, order: Order) -> list[ShoeRun]:
        """Plan an order here, in the caller's thread (the service awaits `plan_order_async` instead)."""
        cell = self.cell
        plan = self.resolve_plan(order)
        shoes = self._shoes(order, plan)
        programs = {s.side: self._program(order, s.side, plan) for s in shoes if s.robot_runs}
        return self._runs(order, plan, cell, shoes, programs)

    def _program(self, order: Order, side: str, plan: Any) -> ShoeProgram:
        """The optimised, twin-verified program of one shoe, made here if neither memory nor the store has it."""
        job = self.job(order, side, plan)
        what = f"{job.model} {job.size_eu:g} {job.side}"
        program = self._cached(job.key)
        if program is not None and (program.paths or not program.modules):  # a whole one, not `modules_only`
            self._tell("program-reused", f"program {job.key} ({what}) reused from memory", order.order_id)
            return program
        program, job = self._from_store(job)
        if program is not None:
            self._keep(job.key, program)
            self._tell("program-reused", f"program {job.key} ({what}) reused from the state folder", order.order_id)
            return program
        robot, taught = self._robot()
        result = make_program(job, robot, taught.q_home)
        program = self._result(job, result, order.order_id)
        if program is None:
            raise PlanningError(f"shoe {order.order_id} ({side}): {result.reason}")
        return program

    # ------------------------------------------------------------------ planning on the event loop
    async def plan_order_async(self, order: Order) -> list[ShoeRun]:
        """Plan an order with the optimiser in the worker processes; the loop only sends specs and keeps results."""
        cell = self.cell
        plan = self.resolve_plan(order)
        shoes = self._shoes(order, plan)
        sides = [s.side for s in shoes if s.robot_runs]
        found = await asyncio.gather(*(self._program_async(order, side, plan, cell) for side in sides))
        return self._runs(order, plan, cell, shoes, dict(zip(sides, found, strict=True)))

    async def _program_async(self, order: Order, side: str, plan: Any, cell: Cell) -> ShoeProgram:
        job = self.job(order, side, plan, cell)
        what = f"{job.model} {job.size_eu:g} {job.side}"
        program = self._cached(job.key)
        if program is not None:
            self._tell("program-reused", f"program {job.key} ({what}) reused from memory", order.order_id)
            return program
        task = self._inflight.get(job.key)
        shared = task is not None
        if task is None:
            task = asyncio.ensure_future(self._obtain(job, order.order_id))
            self._inflight[job.key] = task
            task.add_done_callback(lambda t, key=job.key: self._inflight.pop(key, None)
                                   if self._inflight.get(key) is t else None)
        self._waiters[job.key] = self._waiters.get(job.key, 0) + 1
        try:
            program, reason = await asyncio.shield(task)
        except asyncio.CancelledError:
            if self._release(job.key) == 0 and not task.done():
                task.cancel()  # nobody else waits: the queued job goes too
            raise
        except WorkerDied as e:
            self._release(job.key)
            raise PlanningError(f"shoe {order.order_id} ({side}): {e}") from None
        except Exception as e:  # noqa: BLE001 - a fault in the optimiser fails the order, never the cell
            self._release(job.key)
            raise PlanningError(f"shoe {order.order_id} ({side}): the optimiser failed: {e!r}") from None
        self._release(job.key)
        if program is None:
            raise PlanningError(f"shoe {order.order_id} ({side}): {reason}")
        if shared:
            self._tell("program-reused", f"program {job.key} ({what}) shared with an order planned at the same time",
                       order.order_id)
        return program

    def _release(self, key: str) -> int:
        left = self._waiters.get(key, 1) - 1
        if left <= 0:
            self._waiters.pop(key, None)
        else:
            self._waiters[key] = left
        return max(0, left)

    async def _obtain(self, job: ProgramJob, order_id: str) -> tuple[ShoeProgram | None, str | None]:
        """(program, None) from the store or a worker, else (None, the reason)."""
        what = f"{job.model} {job.size_eu:g} {job.side}"
        program, job = await asyncio.to_thread(self._from_store, job, True)
        if program is not None:
            self._keep(job.key, program)
            self._tell("program-reused", f"program {job.key} ({what}) reused from the state folder", order_id)
            return program, None
        if self.pool is not None:
            result = await self.pool.run(job)
        else:
            result = await asyncio.to_thread(self._make_here, job)
        return self._result(job, result, order_id), result.reason

    def _make_here(self, job: ProgramJob) -> JobResult:
        robot, taught = self._robot()
        return make_program_modules(job, robot, taught.q_home)

def _plan_reason(e: PlanError) -> str:
    diags = getattr(e, "diagnostics", None)
    if diags:
        more = f" (and {len(diags) - 5} more)" if len(diags) > 5 else ""
        return "; ".join(d.format() for d in diags[:5]) + more
    return str(e)


def _actions(work: Any) -> list[Action]:
    """The compiled work of `plant_bridge.plans` as the controller's actions."""
    return [
        Action(
            device=a.device,
            command=a.command,
            args=dict(a.args),
            step_index=-1 if a.step_index is None else int(a.step_index),
            step=a.step,
            line=int(a.line or 0),
            needs_storage=bool(a.needs_storage),
        )
        for a in work.actions
    ]


def _timed_steps(steps: list[dict[str, Any]], shoe: _Shoe, program: ShoeProgram | None) -> list[dict[str, Any]]:
    """The plan's steps, each contact step with `path_s` {path: seconds}: how long its optimised modules run on the
    controller (what the scheduler times the step by, instead of the templates' length at the cell's speed)."""
    if program is None or not program.durations_s:
        return steps
    out = [dict(s) for s in steps]
    for a in shoe.robot_runs:
        i, path = a.step_index, str(a.args["path"])
        name = program.module_for(i, path)
        seconds = None if name is None else program.durations_s.get(name)
        if seconds is not None and 0 <= i < len(out):
            out[i].setdefault("path_s", {})[path] = round(float(seconds), 4)
    return out
