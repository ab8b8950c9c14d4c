"""The optimiser in worker processes: the service's event loop sends specs and receives programs.

A `ProgramJob` is everything one shoe's program needs, as plain picklable data: the cell
description, the shoe (model, size, side, mesh file), the plan's contact steps by name
(`StepDescription`) and the key it is stored under. `make_program` does the heavy part,
the same in a worker and in-process: the templates projected onto the shoe
(`project_all`), the optimiser (`optimise_paths`), the PyBullet replay (`verify_in_twin`),
and the program written to the program store. What comes back from a worker (`JobResult`) is
the program's RAPID modules (`modules_only`: some 10 kB a path; the store keeps its paths and
report) or the reason the shoe cannot be made.

`PlanningPool` keeps the workers: a `ProcessPoolExecutor` on the `spawn` context (the
service has threads, Zenoh and PyBullet, which a fork would copy half-made), at most one
worker a spare core. Each worker loads the robot once (the initializer), ignores the
terminal's SIGINT (the service stops it), runs at a lower priority than the service and
exits by itself when the service is gone (even after a SIGKILL). A worker that dies breaks
the executor: a new one takes over, with an event, and each job it held is tried once
more. `close` drops queued jobs and terminates the workers without waiting for a path
in progress, so the service stops promptly.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import hashlib
import json
import logging
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

import numpy as np

from plant_bridge.errors import BridgeError
from plant_bridge.program_store import ProgramStore, modules_only
from twin.cell import Cell
from twin.errors import TwinError
from twin.optimiser import ShoeProgram, StepSpec, optimise_paths

__all__ = [
    "StepDescription",
    "ProgramJob",
    "JobResult",
    "WorkerDied",
    "PlanningPool",
    "make_program",
    "make_program_modules",
    "worker_count",
    "GENERIC_SHOE_KEY",
]

log = logging.getLogger(__name__)

GENERIC_SHOE_KEY = "S"  # programs are made for any shoe of the same kind; modules get each shoe's names
WORKER_NICE = 10  # the optimiser yields the cores to the service and the plant when they need them
_PARENT_POLL_S = 0.5


def worker_count(configured: int | None = None) -> int:
    """`configured` when positive, else one a spare core: max(1, usable cores - 1)."""
    if configured:
        return max(1, int(configured))
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, cores - 1)


@dataclass(frozen=True)
class StepDescription:
    """One contact step as the optimiser gets it, with its paths by template name."""

    index: int
    step: str
    tool: str
    force_n: float | None
    paths: tuple[str, ...]
    speed_mm_s: float | None = None
    zone_mm: float = 1.0
    orientation_tolerance_deg: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ProgramJob:
    key: str  # `program_cache_key` of everything below
    cell: Cell
    model: str
    size_eu: float
    side: str
    mesh_path: str | None
    steps: tuple[StepDescription, ...]
    calibration: str  # `calibration_digest(cell)`: stored beside the program
    method: str = "paper"
    store_dir: str | None = None  # where the program is stored once it is made (None: not stored)
    check: ShoeProgram | None = None  # a stored program made among other obstacles: replayed first, kept if clean


@dataclass(frozen=True)
class JobResult:
    key: str
    pid: int  # the process that made (or checked) the program
    seconds: float
    program: ShoeProgram | None  # None: the shoe cannot be made, see `reason`
    reason: str | None = None
    checked_only: bool = False  # `job.check` passed the twin again: nothing was optimised


class WorkerDied(BridgeError):
    """The optimiser's worker died twice on the same job."""


def make_program(job: ProgramJob, robot: Any, q_home: np.ndarray) -> JobResult:
    """The heavy part: projection, optimisation, the twin's replay, the store (runs in a worker)."""
    from twin.optimiser.verify import twin_depths_into_report, verify_in_twin  # PyBullet: only here
    from twin.shoes import shoe_mesh
    from twin.templates import project_all

    t0 = time.perf_counter()
    cell = job.cell
    store = ProgramStore(job.store_dir) if job.store_dir else None

    def done(program: ShoeProgram | None, reason: str | None = None, checked_only: bool = False) -> JobResult:
        return JobResult(job.key, os.getpid(), time.perf_counter() - t0, program, reason, checked_only)

    try:
        mesh = shoe_mesh(cell, job.model, job.size_eu, job.side, job.mesh_path)
        if job.check is not None and (checked := verify_in_twin(cell, robot, job.check, mesh)).ok:
            twin_depths_into_report(job.check.report, checked)
            if store is not None:
                store.put(job.key, job.check, job.calibration)
            return done(job.check, checked_only=True)
        names = sorted({p for s in job.steps for p in s.paths})
        projected = project_all(cell, job.model, job.size_eu, job.side, job.mesh_path, names=names) if names else {}
        steps = [StepSpec(s.index, s.step, s.tool, s.force_n, tuple(projected[p] for p in s.paths), s.speed_mm_s,
                          s.zone_mm, s.orientation_tolerance_deg) for s in job.steps]
        program = optimise_paths(cell, robot, job.model, job.size_eu, job.side, steps, job.mesh_path, q_home,
                                 job.method, key=GENERIC_SHOE_KEY, mesh=mesh)
    except TwinError as e:
        return done(None, str(e))
    if not program.feasible:
        return done(None, "cannot be finished: " + "; ".join(program.reasons))
    verification = verify_in_twin(cell, robot, program, mesh)
    twin_depths_into_report(program.report, verification)
    if not verification.ok:
        return done(None, "the twin's replay of the paths found: " + "; ".join(verification.problems[:3]))
    if store is not None:
        store.put(job.key, program, job.calibration)
    return done(program)


# ---------------------------------------------------------------------- the worker's side
_robots: dict[str, tuple[Any, np.ndarray]] = {}  # one worker process: robot and home joints by robot spec


def _robot_for(cell: Cell) -> tuple[Any, np.ndarray]:
    from twin.robot import load_robot
    from twin.taught import TaughtPositions

    spec = hashlib.sha256(json.dumps(cell.robot_config, sort_keys=True, default=str).encode()).hexdigest()
    if spec not in _robots:
        robot = load_robot(cell)
        _robots[spec] = (robot, TaughtPositions(cell, robot).q_home)
    return _robots[spec]


def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(_PARENT_POLL_S)
        if os.getppid() != parent_pid:
            os._exit(0)  # the service is gone (even by SIGKILL): nobody wants the result


def _init_worker(cell: Cell, parent_pid: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C reaches the whole group: the service stops us
    try:
        os.nice(WORKER_NICE)
    except OSError:
        pass
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="parent-watch", daemon=True).start()
    _robot_for(cell)
    from twin.optimiser import verify_in_twin  # noqa: F401 - PyBullet imported once, before the first job


def make_program_modules(job: ProgramJob, robot: Any, q_home: Any) -> JobResult:
    """The job's program made (and stored); what comes back is its modules (the store has paths and report)."""
    result = make_program(job, robot, q_home)
    if result.program is None:
        return result
    return dataclasses.replace(result, program=modules_only(result.program))


def _run_job(job: ProgramJob) -> JobResult:
    """A job in a worker."""
    robot, q_home = _robot_for(job.cell)
    return make_program_modules(job, robot, q_home)


def _ready() -> int:
    return os.getpid()


# ---------------------------------------------------------------------- the service's side
class PlanningPool:
    """Worker processes for `ProgramJob`s; `run` is awaited on the service's event loop."""

    def __init__(
        self,
        cell: Cell,
        workers: int | None = None,
        on_event: Callable[[str, str, str], None] | None = None,
        start_method: str = "spawn",
    ) -> None:
        self.cell = cell
        self.workers = worker_count(workers)
        self.on_event = on_event  # (severity, code, message)
        self._context = multiprocessing.get_context(start_method)
        self._executor: concurrent.futures.ProcessPoolExecutor | None = None
        self._closed = False
        self.replaced = 0  # how many times a dead worker was replaced

    def _new_executor(self) -> concurrent.futures.ProcessPoolExecutor:
        return concurrent.futures.ProcessPoolExecutor(
            max_workers=self.workers, mp_context=self._context, initializer=_init_worker,
            initargs=(self.cell, os.getpid()))

    def _current(self) -> concurrent.futures.ProcessPoolExecutor:
        if self._closed:
            raise asyncio.CancelledError()  # the service stops: no job is taken any more
        if self._executor is None:
            self._executor = self._new_executor()
        return self._executor

    def start(self) -> list[concurrent.futures.Future]:
        """Start every worker now (they load the robot and PyBullet while the service starts)."""
        ex = self._current()
        return [ex.submit(_ready) for _ in range(self.workers)]

    def pids(self) -> list[int]:
        ex = self._executor
        procs = getattr(ex, "_processes", None) or {}
        return sorted(int(p) for p in procs)

    async def run(self, job: ProgramJob) -> JobResult:
        """The job's result from a worker; a worker that dies is replaced and the job tried once more."""
        for attempt in (1, 2):
            ex = self._current()
            try:
                fut = ex.submit(_run_job, job)
                return await asyncio.wrap_future(fut)
            except BrokenProcessPool as e:
                if self._closed:
                    raise asyncio.CancelledError() from None  # the service stops: the job goes with it
                self._replace(ex, e)
                if attempt == 2:
                    raise WorkerDied(f"the optimiser's worker died twice on this shoe ({e})") from None
                log.warning("planning pool: job %s tried again after its worker died", job.key[:12])
        raise AssertionError("unreachable")

    def _replace(self, broken: concurrent.futures.ProcessPoolExecutor, error: BaseException) -> None:
        if broken is not self._executor or self._closed:
            return  # another job replaced it already
        self._executor = None
        _kill(broken)
        self.replaced += 1
        if self.on_event is not None:
            self.on_event("warning", "planner-worker-replaced",
                          f"an optimiser worker died ({error}); a new one takes over and its jobs are tried again")

    def close(self) -> None:
        """Drop queued jobs and terminate the workers (a path in progress is not waited for)."""
        self._closed = True
        ex, self._executor = self._executor, None
        if ex is not None:
            _kill(ex)


def _kill(ex: concurrent.futures.ProcessPoolExecutor, grace_s: float = 1.0) -> None:
    procs = list((getattr(ex, "_processes", None) or {}).values())
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + grace_s
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(0.5)
