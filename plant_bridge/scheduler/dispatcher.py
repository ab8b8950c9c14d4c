"""The event-driven dispatcher the running service asks, whenever the robot is free, what next.

It keeps what it is told (shoes added and removed, ops done, machines and storages in
and out of service) and a look-ahead plan over every known shoe (`lookahead.optimise`,
warm-started from the previous plan). A structural event (a shoe added or removed, a
machine or storage changing state) starts a re-solve, in a background thread by default;
every improvement replaces the plan as soon as it exists. A decision follows the plan's
order of tasks, re-timed from the cell as it is now; without a plan (none yet, or the
policy is `fifo`) it falls back to a greedy rule over the same live state, so a decision
never waits for the solver.

Protocol: `next_action(now)` returns an `Action` (a whole robot visit: take, contact
steps, put, with the storage for the put) and considers it started; the service calls
`mark_done(shoe_id, op_index, at_s)` as ops finish (marking an op marks those before
it). If a machine goes out of service while the robot holds a shoe between ops, the next
`next_action` either resumes the visit or parks the shoe in a storage (`kind="park"`);
a parked shoe later resumes from that storage at the op it stopped at.
"""

from __future__ import annotations

import gc
import logging
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from plant_bridge.scheduler.durations import TRANSFER, CellDurations, storage_location
from plant_bridge.scheduler.errors import SchedulerError
from plant_bridge.scheduler.jobs import ShoeJob
from plant_bridge.scheduler.live import Action, LiveCell
from plant_bridge.scheduler.lookahead import Plan, optimise
from plant_bridge.scheduler.objective import DEFAULT_WEIGHTS, Weights
from plant_bridge.scheduler.result import Schedule
from plant_bridge.scheduler.rules import BASELINES, Ranker
from plant_bridge.scheduler.state import CellSnapshot, Task
from plant_bridge.scheduler.timeline import Operation, Timeline, lowest_storage, nearest_storage
from twin.cell import Cell

__all__ = ["Action", "Dispatcher", "DispatcherStats"]

log = logging.getLogger(__name__)

_EPS = 1e-6


def _covers(plan: Plan, shoes: Iterable[str]) -> bool:
    """Whether the plan has every one of these shoes (a plan holds every task of the shoes it was made for)."""
    planned = {k[0] for k in plan.order}
    return all(s in planned for s in shoes)


@dataclass
class DispatcherStats:
    decisions_s: list[float] = field(default_factory=list)  # wall time of every next_action
    solves: list[dict[str, Any]] = field(default_factory=list)  # one record a re-solve


class Dispatcher:
    """See the module doc. `policy` is "optimised" (look-ahead) or "fifo" (first come)."""

    def __init__(self, cell: Cell, durations: CellDurations | None = None, policy: str = "optimised", *,
                 time_limit_s: float = 1.0, background: bool = True, weights: Weights = DEFAULT_WEIGHTS,
                 workers: int | None = None, seed: int = 0) -> None:
        if policy not in ("optimised", *BASELINES):
            raise SchedulerError(f"unknown policy {policy!r}; known: optimised, {', '.join(BASELINES)}")
        self.cell = cell
        self.durations = durations or CellDurations(cell)
        self.policy = policy
        self.time_limit_s = time_limit_s
        self.background = background
        self.weights = weights
        self.workers = workers
        self.seed = seed
        self.stats = DispatcherStats()
        self.on_plan: Callable[[Plan], None] | None = None  # each new look-ahead plan (in the solver's thread)
        self.wake_at_s: float | None = None  # when to ask again if next_action returned None
        self.live = LiveCell(cell)
        self._lock = self.live.lock
        self._plan: Plan | None = None
        self._epoch = 0
        self._plan_epoch = -1
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._abort = threading.Event()
        self._thread: threading.Thread | None = None
        if background and policy == "optimised":
            self._thread = threading.Thread(target=self._solver_loop, name="scheduler", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------- lifecycle
    def close(self) -> None:
        self._stop.set()
        self._abort.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def __enter__(self) -> Dispatcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------- events in
    def _changed(self) -> None:
        self._epoch += 1
        self._abort.set()  # a running solve is for the old state
        self._wake.set()

    def add_job(self, job: ShoeJob) -> None:
        self._event(self.live.add_job, job)

    def remove_job(self, shoe_id: str) -> None:
        """Forget a shoe: not yet in the cell, or taken out of its storage by an operator."""
        self._event(self.live.remove_job, shoe_id)

    def set_machine_available(self, machine: str, available: bool) -> None:
        """A machine (every tool on it) or a single tool in or out of service (Hold, roller off)."""
        self._event(self.live.set_machine_available, machine, available)

    def set_storage_available(self, n: int, available: bool) -> None:
        self._event(self.live.set_storage_available, n, available)

    def mark_done(self, shoe_id: str, op_index: int, at_s: float) -> None:
        """Ops up to `op_index` of the shoe are done (at `at_s`)."""
        self._event(self.live.mark_done, shoe_id, op_index, at_s)

    def _event(self, method: Any, *args: Any) -> None:
        with self._lock:
            self.live.changed = False
            method(*args)
            if self.live.changed:
                self._changed()

    def snapshot(self, now_s: float) -> CellSnapshot:
        return self.live.snapshot(now_s)

    # ------------------------------------------------------------- deciding
    def next_action(self, now_s: float, robot_free: bool = True) -> Action | None:
        """What the robot does next, considered started; None: nothing now (ask again at `wake_at_s`
        or on the next event)."""
        with self._lock:
            self.live.now = max(self.live.now, now_s)
            if not robot_free:
                return None
            if not self.background and self.policy == "optimised" and self._plan_epoch != self._epoch:
                self.replan(now_s)  # simulated time: solve first (not part of the decision)
            t0 = time.perf_counter()
            collecting = gc.isenabled()
            gc.disable()  # a full collection (tens of ms in a big process) waits until after the decision
            try:
                act = self.live.active
                if act is not None:
                    if not self.live.progress:
                        return act  # asked again before any progress: the same visit
                    self.live.active = None  # the visit stopped between ops: carry on, or park the shoe
                action = self._held_action(now_s) if self.live.held is not None else self._decide(now_s)
                self.live.active, self.live.progress = action, False
                return action
            finally:
                if collecting:
                    gc.enable()
                self.stats.decisions_s.append(time.perf_counter() - t0)

    def _held_action(self, now_s: float) -> Action | None:
        """The robot holds a shoe between ops: carry on with the visit, or park the shoe if a tool
        it needs is out of service (None: no storage is free, hold it until something changes)."""
        live = self.live.shoes[str(self.live.held)]
        job = live.job
        tl = Timeline(self.snapshot(now_s), self.durations)
        task = tl.next_task(job.shoe_id)
        assert task is not None and task.pickup == "robot"
        if not tl.tools_ok(task):
            free = tl.free_storages()
            self.wake_at_s = None
            if not free:
                return None
            d = self.durations
            n = min(free, key=lambda s: (d.transfer_s(self.live.robot_loc, storage_location(s)), s))
            end = now_s + d.transfer_s(self.live.robot_loc, storage_location(n)) + d.handle_s(storage_location(n))
            put = Operation(job.shoe_id, "park", "robot", now_s, end, n, None, task.put_op, task.visit)
            return Action("park", job.shoe_id, job.order_id, task.visit, (task.put_op,), "robot",
                          storage_location(n), n, now_s, end, now_s, "rule", (put,))
        return self._action(tl, task, None, "rule")

    def _action(self, tl: Timeline, task: Task, storage: int | None, source: str) -> Action:
        picker = nearest_storage if self.policy != "fifo" else lowest_storage
        if storage is not None and storage not in tl.free_storages(task):
            storage = None
        ops, storage = tl.visit_ops(task, storage, picker)
        sh = tl.shoes[task.shoe]
        if task.pickup == "robot":  # the rest of the visit in hand
            indices = tuple(range(self.live.shoes[task.shoe].next_op, task.put_op + 1))
        elif task.resumed:  # the take from the parking storage, then the ops still to do
            rest = task.contacts[0] if task.contacts else task.put_op
            indices = (task.take_op, *range(rest, task.put_op + 1))
        else:
            indices = tuple(range(task.take_op, task.put_op + 1))
        return Action("visit", sh.job.shoe_id, sh.job.order_id, task.visit, indices,
                      "robot" if task.pickup == "robot" else tl.pickup_location(task),
                      storage_location(storage) if storage is not None else TRANSFER, storage,
                      ops[0].start_s if ops else tl.t_robot, ops[-1].end_s if ops else tl.t_robot, sh.ready,
                      source, tuple(ops))

    def _decide(self, now_s: float) -> Action | None:
        snap = self.snapshot(now_s)
        tl = Timeline(snap, self.durations)
        pending = [sid for sid, sh in tl.shoes.items() if sh.done is None]
        task: Task | None = None
        source = "rule"
        storage: int | None = None
        plan = self._plan if self.policy == "optimised" else None
        if plan is not None and self._plan_epoch != self._epoch and not _covers(plan, pending):
            plan = None  # a shoe came after the plan was made: the rule decides until the next plan has it
        if plan is not None:
            task, storage, wait_until = self._from_plan(tl, plan, now_s)
            source = "plan"
            if task is None and wait_until is not None:
                self.wake_at_s = wait_until
                return None
        if task is None:
            ranker = Ranker(snap, self.policy if self.policy in BASELINES else "fill-lpt")
            task = ranker.choose(tl, pending)
            source = "rule"
            if task is None:
                self.wake_at_s = None
                return None
            start = tl.start_s(task)
            if start > now_s + _EPS:
                self.wake_at_s = start
                return None
        self.wake_at_s = None
        return self._action(tl, task, storage, source)

    def _from_plan(self, tl: Timeline, plan: Plan, now_s: float) -> tuple[Task | None, int | None, float | None]:
        """The plan's first task that can start now; a later one only if it ends before the first
        is due. Returns (task, its planned storage, when to ask again)."""
        first_start: float | None = None
        candidates = 0
        for key in plan.order:
            sh = tl.shoes.get(key[0])
            if sh is None or sh.done is not None:
                continue
            task = tl.next_task(key[0])
            if task is None or task.key != key or not tl.startable(task):
                continue
            start = tl.start_s(task)
            storage = plan.timeline.storage_of.get(key)
            if first_start is None:
                if start <= now_s + _EPS:
                    return task, storage, None
                first_start = start
            elif start <= now_s + _EPS:
                ops, _ = tl.visit_ops(task)
                if ops[-1].end_s <= first_start + _EPS:
                    return task, storage, None
            candidates += 1
            if candidates > 30:
                break
        return None, None, first_start

    # ------------------------------------------------------------- planning
    def replan(self, now_s: float | None = None, time_limit_s: float | None = None) -> Plan | None:
        """Re-solve now, in the caller's thread (the background thread calls this too)."""
        with self._lock:
            epoch = self._epoch
            snap = self.snapshot(now_s if now_s is not None else self.live.now)
            prev = self._plan
            self._abort.clear()
        if not snap.shoes:
            with self._lock:
                self._plan, self._plan_epoch = None, epoch
            return None
        t0 = time.perf_counter()
        record: dict[str, Any] = {"epoch": epoch, "shoes": len(snap.shoes)}

        def publish(plan: Plan) -> None:
            with self._lock:
                current = self._epoch == epoch
                if current:
                    self._plan, self._plan_epoch = plan, epoch
            record.setdefault("first_plan_s", time.perf_counter() - t0)
            if current and self.on_plan is not None:
                try:
                    self.on_plan(plan)
                except Exception:  # noqa: BLE001 - a listener's failure must not stop the planning
                    log.exception("scheduler: a plan listener failed")

        plan = optimise(snap, self.durations, time_limit_s=time_limit_s or self.time_limit_s, weights=self.weights,
                        hint=prev.order if prev is not None else None,
                        hint_storages=dict(prev.timeline.storage_of) if prev is not None else None,
                        workers=self.workers, seed=self.seed, stop=self._abort, on_plan=publish)
        record.update({"wall_s": time.perf_counter() - t0, "objective": plan.objective, "source": plan.source})
        self.stats.solves.append(record)
        return plan

    def _solver_loop(self) -> None:
        try:  # Linux: a nicer solver thread (and the CP-SAT workers it starts) leaves the cores to decisions
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 10)
        except (AttributeError, OSError):
            pass
        while not self._stop.is_set():
            self._wake.wait()
            self._wake.clear()
            if self._stop.is_set():
                return
            if self._plan_epoch == self._epoch:
                continue
            try:
                self.replan()
            except Exception:  # a failed solve must not end the thread: the rule keeps deciding
                with self._lock:
                    self._plan = None

    def plan_ahead(self, now_s: float | None = None) -> Schedule:
        """The current look-ahead schedule from now (default: the latest time told), for the
        operators' Gantt chart."""
        with self._lock:
            snap = self.snapshot(now_s if now_s is not None else self.live.now)
            plan = self._plan
            jobs = [s.job for s in snap.shoes]
        from plant_bridge.scheduler.lookahead import replay

        tl = replay(snap, self.durations, plan.order if plan is not None else [],
                    dict(plan.timeline.storage_of) if plan is not None else None)
        return Schedule.from_timeline(tl, jobs, self.policy, {"source": plan.source if plan else "rule"})

    def shoes(self) -> Iterable[str]:
        return list(self.live.shoes)

    @property
    def plan(self) -> Plan | None:
        """The look-ahead plan decisions follow now (None: none yet, or the policy is fifo)."""
        return self._plan

