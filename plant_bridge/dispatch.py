"""How the controller asks what the robot does next.

`FirstComeDispatcher` is the plain rule (a dried shoe first, else the oldest waiting shoe
when a storage is free). `ScheduledDispatcher` puts the scheduler (`plant_bridge.scheduler`:
event-driven decisions guided by the CP-SAT look-ahead, storage assignment minimising
travel) behind the same `pick`, so the controller runs either; the running service uses
the scheduler. Drying is done when the clock says so *and* the PLC's drying model says
the coat is dry (`storage.<n>.dry`, from the drying FMU).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from plant_bridge.scheduler import CellDurations, Dispatcher, SchedulerError, job_from_steps
from plant_bridge.scheduler.live import restore_shoe
from plant_bridge.work import ShoeRun
from twin.cell import Cell

__all__ = ["Pick", "FirstComeDispatcher", "ScheduledDispatcher"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Pick:
    shoe: ShoeRun
    storage: int | None = None  # where the visit's put goes, if the dispatcher chose it


def _dry(shoe: ShoeRun, now: float, io_plc: Mapping[str, Any]) -> bool:
    if shoe.ready_at is None or shoe.ready_at > now:
        return False
    return io_plc.get(f"storage.{shoe.storage}.dry") is not False  # the FMU has the last word, when it speaks


class FirstComeDispatcher:
    def add(self, run: ShoeRun, steps: Sequence[Mapping[str, Any]], now: float) -> None:
        pass

    def remove(self, shoe_id: str) -> None:
        pass

    def done(self, run: ShoeRun, visit: int, now: float) -> None:
        pass

    def restore(self, run: ShoeRun, steps: Sequence[Mapping[str, Any]], now: float) -> None:
        pass

    def pick(self, shoes: list[ShoeRun], now: float, free_storages: int, io_plc: Mapping[str, Any]) -> Pick | None:
        resumed = [s for s in shoes if s.state == "resume"]
        if resumed:
            return Pick(min(resumed, key=lambda s: s.seq))
        dried = [s for s in shoes if s.state == "drying" and _dry(s, now, io_plc)]
        if dried:
            return Pick(min(dried, key=lambda s: (s.ready_at, s.seq)))
        for s in sorted((s for s in shoes if s.state == "waiting"), key=lambda s: (-s.priority, s.seq)):
            if s.visits[0].target != "storage" or free_storages > 0:
                return Pick(s)
        return None

    def wake_at(self) -> float | None:
        return None

    def set_machine_available(self, machine: str, available: bool) -> None:
        pass

    def set_storage_available(self, index: int, available: bool) -> None:
        pass

    def close(self) -> None:
        pass


class ScheduledDispatcher(FirstComeDispatcher):
    """The scheduler's decisions for the running cell. Times given to it are seconds from `epoch`.

    The look-ahead covers a window of `window` shoes (those in the cell and the next ones on the line,
    rush orders first); the rest wait in a backlog and enter the window as shoes finish, so a queue of a
    thousand orders costs the solver no more than a full cell does.
    """

    def __init__(self, cell: Cell, epoch: float, policy: str = "optimised",
                 clock_now: Callable[[], float] | None = None, window: int = 40) -> None:
        self.cell = cell
        self.window = window
        self._backlog: list[tuple[int, int, ShoeRun, Sequence[Mapping[str, Any]]]] = []
        self.epoch = epoch
        self.clock_now = clock_now
        self.durations = CellDurations(cell)
        self.scheduler = Dispatcher(cell, self.durations, policy, background=True)
        self.scheduler.on_plan = self._on_plan
        # each look-ahead's finish of every order it covers whole [unix s] (`Forecast`), in the solver's thread
        self.on_forecast: Callable[[dict[str, float]], None] | None = None
        self._finished: dict[str, tuple[str, float]] = {}  # shoe -> (its order, when back on the line [unix s])
        self.jobs: dict[str, Any] = {}
        self._resumed: set[str] = set()  # shoes whose interrupted visit the controller finishes by itself

    def _job(self, run: ShoeRun, steps: Sequence[Mapping[str, Any]], now: float) -> Any:
        job = job_from_steps(run.shoe_id, run.order_id, steps, self.cell, self.durations,
                             arrival_s=max(0.0, now - self.epoch), priority=run.priority, model=run.model,
                             size_eu=run.size_eu, due_s=None if run.due is None else run.due - self.epoch)
        if len(job.visits) != len(run.visits):
            raise SchedulerError(f"{run.shoe_id}: the scheduler sees {len(job.visits)} visits, the compiled "
                                 f"work has {len(run.visits)}")
        return job

    def add(self, run: ShoeRun, steps: Sequence[Mapping[str, Any]], now: float) -> None:
        if len(self.jobs) >= self.window:
            self._backlog.append((-run.priority, run.seq, run, steps))
            self._backlog.sort(key=lambda b: (b[0], b[1]))
            return
        self._admit(run, steps, now)

    def _admit(self, run: ShoeRun, steps: Sequence[Mapping[str, Any]], now: float) -> None:
        job = self._job(run, steps, now)
        self.jobs[run.shoe_id] = job
        self.scheduler.add_job(job)

    def _refill(self, now: float) -> None:
        while self._backlog and len(self.jobs) < self.window:
            _, _, run, steps = self._backlog.pop(0)
            if run.state == "waiting":
                self._admit(run, steps, now)

    def restore(self, run: ShoeRun, steps: Sequence[Mapping[str, Any]], now: float) -> None:
        """A shoe with progress from before a restart: where it is, and which visit is next."""
        if run.next_visit == 0 and run.state != "resume":
            self.add(run, steps, now)  # still on the line: window or backlog
            return
        self._admit(run, steps, now)  # in the cell: the scheduler must know it
        if run.next_visit == 0 and run.state != "resume":
            return
        if run.state == "resume":
            self._resumed.add(run.shoe_id)
        self._sync(run)

    def _sync(self, run: ShoeRun) -> None:
        """Tell the scheduler where the shoe is, from the controller's own record."""
        job = self.jobs[run.shoe_id]
        visits = job.visits
        if run.state == "resume":
            # the interrupted visit is run by the controller itself; the scheduler hears when it ends
            where, storage = "robot", None
            next_op = visits[run.next_visit].take + 1
        else:
            where = "storage" if run.storage is not None else "done"
            storage = run.storage
            next_op = visits[run.next_visit].take if run.next_visit < len(visits) else len(job.ops)
        ready = 0.0 if run.ready_at is None else run.ready_at - self.epoch
        since = None
        if where == "storage" and run.next_visit > 0:
            since = ready - job.ops[visits[run.next_visit - 1].put + 1].duration_s
        restore_shoe(self.scheduler.live, run.shoe_id, next_op, where, storage, since, ready)

    def remove(self, shoe_id: str) -> None:
        self._backlog = [b for b in self._backlog if b[2].shoe_id != shoe_id]
        if self.jobs.pop(shoe_id, None) is not None:
            try:
                self.scheduler.remove_job(shoe_id)
            except SchedulerError as e:
                log.warning("scheduler: %s", e)
            self._refill(self.clock_now() if self.clock_now is not None else self.epoch)

    def done(self, run: ShoeRun, visit: int, now: float) -> None:
        job = self.jobs.get(run.shoe_id)
        if job is None:
            return
        if run.shoe_id in self._resumed:
            self._resumed.discard(run.shoe_id)
            self._sync(run)
        else:
            try:
                self.scheduler.mark_done(run.shoe_id, job.visits[visit].put, now - self.epoch)
            except SchedulerError as e:
                log.warning("scheduler: %s", e)
        if visit == len(job.visits) - 1:  # the shoe is back on the line: make room in the window
            self._finished[run.shoe_id] = (run.order_id, now)
            del self.jobs[run.shoe_id]
            try:
                self.scheduler.remove_job(run.shoe_id)  # finished: out of every later look-ahead
            except SchedulerError as e:
                log.debug("scheduler keeps %s: %s", run.shoe_id, e)
            self._refill(now)

    def pick(self, shoes: list[ShoeRun], now: float, free_storages: int, io_plc: Mapping[str, Any]) -> Pick | None:
        resumed = [s for s in shoes if s.state == "resume"]
        if resumed:
            return Pick(min(resumed, key=lambda s: s.seq))
        act = self.scheduler.next_action(now - self.epoch)
        if act is None:
            return None
        by_id = {s.shoe_id: s for s in shoes}
        shoe = by_id.get(act.shoe_id)
        if shoe is None or act.kind != "visit" or act.visit != shoe.next_visit:
            log.warning("scheduler proposed %s visit %s, the cell has %s; using the plain rule", act.shoe_id,
                        act.visit, None if shoe is None else shoe.next_visit)
            return super().pick(shoes, now, free_storages, io_plc)
        if shoe.state == "drying" and not _dry(shoe, now, io_plc):
            return None  # not dry yet: asked again, the scheduler answers the same visit
        if shoe.state not in ("waiting", "drying"):
            return None
        return Pick(shoe, act.storage)

    def set_machine_available(self, machine: str, available: bool) -> None:
        self.scheduler.set_machine_available(machine, available)

    def set_storage_available(self, index: int, available: bool) -> None:
        self.scheduler.set_storage_available(index, available)

    def wake_at(self) -> float | None:
        w = self.scheduler.wake_at_s
        return None if w is None else w + self.epoch

    def plan_ahead(self, now: float | None = None) -> dict[str, Any]:
        """The look-ahead schedule (CONTRACT section 6 form); `origin` is the unix time its 0 stands for."""
        if now is None:
            now = self.clock_now() if self.clock_now is not None else self.epoch
        schedule = self.scheduler.plan_ahead(now - self.epoch)
        return {**schedule.to_json(), "origin": self.epoch + schedule.origin_s}

    def forecast(self, plan: Any) -> dict[str, float]:
        """When each order is done by `plan` [unix s]: the orders whose every shoe is finished or in the
        look-ahead (an order with a shoe still in the backlog has no forecast yet)."""
        waiting = {b[2].order_id for b in self._backlog}
        finish: dict[str, float] = {}
        planned = plan.timeline.shoes
        for sid, job in list(self.jobs.items()):
            sh = planned.get(sid)
            if sh is None or sh.done is None:
                waiting.add(job.order_id)
                continue
            finish[job.order_id] = max(finish.get(job.order_id, 0.0), self.epoch + sh.done)
        open_orders = {j.order_id for j in self.jobs.values()} | waiting
        self._finished = {s: (oid, at) for s, (oid, at) in self._finished.items() if oid in open_orders}
        for oid, at in self._finished.values():
            if oid in finish:
                finish[oid] = max(finish[oid], at)
        return {o: f for o, f in finish.items() if o not in waiting}

    def _on_plan(self, plan: Any) -> None:
        if self.on_forecast is not None:
            self.on_forecast(self.forecast(plan))

    def close(self) -> None:
        self.scheduler.close()
