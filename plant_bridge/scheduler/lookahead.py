"""The look-ahead: the best robot order for a snapshot, and `schedule()` for a day of orders.

`optimise` tries the greedy rules (and a previous plan, if given), keeps the best by J
(`objective.py`), moves its stays to the storages that travel least, and hands it to
CP-SAT as a warm start for the rest of the time budget (a look-ahead of up to
`CPSAT_MAX_TASKS` visits: the running cell's), or, beyond, to the search of `admission.py`
on the order in which waiting orders enter the cell (a whole day, or a long queue); every
candidate is re-timed exactly by `Timeline` before it is compared, so the answer is never
worse than its hint. `fifo` is the plain first-come baseline, `edd`
the earliest-due-date one.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from plant_bridge.scheduler.admission import improve_admission
from plant_bridge.scheduler.cpsat import model_tasks, solve_order, visit_times
from plant_bridge.scheduler.durations import CellDurations
from plant_bridge.scheduler.errors import SchedulerError
from plant_bridge.scheduler.jobs import ShoeJob
from plant_bridge.scheduler.objective import DEFAULT_WEIGHTS, Weights, evaluate_terms
from plant_bridge.scheduler.result import Schedule
from plant_bridge.scheduler.rules import BASELINES, Ranker, run_rule
from plant_bridge.scheduler.state import CellSnapshot, Task
from plant_bridge.scheduler.storage import StorageOverflow, assign_storages
from plant_bridge.scheduler.timeline import Timeline
from twin.cell import Cell

__all__ = ["Plan", "POLICIES", "CPSAT_MAX_TASKS", "optimise", "replay", "score", "score_terms", "schedule"]

POLICIES = ("optimised", "fifo", "edd")
CPSAT_MAX_TASKS = 200  # beyond this many visits CP-SAT's model stops beating the rules in seconds
# the rules' parameters tried: guards of the guarded SPT [s], the ATC's k
_GUARDS_S = (300, 900, 1800)
_ATC_K = (0.5, 2.0)


@dataclass
class Plan:
    """A timed look-ahead: the exact timeline, its J, and where it came from."""

    timeline: Timeline
    objective: float
    source: str
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def order(self) -> list[tuple[str, int]]:
        return list(self.timeline.sequence)


def score(tl: Timeline, weights: Weights) -> float:
    """J of the timeline."""
    return sum(score_terms(tl, weights).values())


def score_terms(tl: Timeline, weights: Weights) -> dict[str, float]:
    """J's weighted terms for the timeline (`score` is their sum)."""
    jobs = [s.job for s in tl.snap.shoes]
    done = {sid: sh.done for sid, sh in tl.shoes.items() if sh.done is not None}
    return evaluate_terms(jobs, done, tl.snap.origin_s, tl.end_s(), tl.overflow_s, weights)


def replay(snap: CellSnapshot, durations: CellDurations, order: Iterable[tuple[str, int]],
           storages: dict[tuple[str, int], int] | None = None, *, complete: bool = True) -> Timeline:
    """The exact timeline of a robot order. Tasks the order leaves out (new shoes) follow by the
    `arrival` rule when `complete`; tasks that cannot run (a tool out of service) are dropped."""
    tl = Timeline(snap, durations)
    for key in order:
        if key[0] not in tl.shoes:
            continue  # finished or removed since
        task = tl.next_task(key[0])
        if task is None or task.key != key or not tl.startable(task):
            continue
        storage = (storages or {}).get(key)
        if storage is not None and storage not in tl.free_storages(task):
            storage = None
        tl.append(task, storage)
    if complete:
        _finish_greedily(tl)
    return tl


def _finish_greedily(tl: Timeline, rule: str = "fill-lpt") -> None:
    ranker = Ranker(tl.snap, rule)
    for sid, sh in tl.shoes.items():
        if sh.done is not None:
            ranker.finished(sid)
    pending = tl.pending()
    while pending:
        task = ranker.choose(tl, pending)
        if task is None:
            return
        tl.append(task)
        if tl.shoes[task.shoe].done is not None:
            pending.remove(task.shoe)
            ranker.finished(task.shoe)


def _tasks_in(tl: Timeline) -> list[Task]:
    tasks = {t.key: t for s in tl.snap.shoes for t in s.tasks()}
    return [tasks[k] for k in tl.sequence]


def optimise(
    snap: CellSnapshot,
    durations: CellDurations,
    *,
    time_limit_s: float = 1.0,
    weights: Weights = DEFAULT_WEIGHTS,
    hint: Sequence[tuple[str, int]] | None = None,
    hint_storages: dict[tuple[str, int], int] | None = None,
    rules: Sequence[str] = ("fill-lpt", "fill-spt", "fill-edd", "fill-mdd", "mdd", "lpt", "spt", "arrival",
                            *(f"gspt:{g}" for g in _GUARDS_S), *(f"atc:{k}" for k in _ATC_K)),
    use_cpsat: bool = True,
    workers: int | None = None,
    seed: int = 0,
    stop: threading.Event | None = None,
    on_plan: Callable[[Plan], None] | None = None,
) -> Plan:
    """The best plan found within `time_limit_s` (the first feasible one is published through
    `on_plan` as soon as it exists, then each improvement). Stopped by `stop`, it returns the best
    plan so far."""
    t0 = time.perf_counter()
    best: Plan | None = None

    def offer(tl: Timeline, source: str, **info: Any) -> None:
        nonlocal best
        j = score(tl, weights)
        if best is None or j < best.objective - 1e-6:
            best = Plan(tl, j, source, {"found_after_s": round(time.perf_counter() - t0, 4), **info})
            if on_plan is not None:
                on_plan(best)

    if hint is not None:
        offer(replay(snap, durations, hint, hint_storages), "previous plan")
    # the look-ahead's first rule (the plan a running cell follows at once), then the baselines whatever
    # the budget (the optimiser is never worse than either), then the other rules while time allows
    first_rules = [*rules[:1], *BASELINES]
    for n, rule in enumerate([*first_rules, *rules[1:]]):
        if n >= len(first_rules) and best is not None and ((stop is not None and stop.is_set()) or
                                                           time.perf_counter() - t0 > 0.4 * time_limit_s):
            break
        offer(run_rule(snap, durations, rule, priority_groups=weights.priority > 0), f"rule {rule}")
    assert best is not None, "at least one rule or a hint is needed"
    first = best
    try:
        storages = assign_storages(snap, _tasks_in(first.timeline), durations)
        offer(replay(snap, durations, first.order, storages), first.source + " + storages")
    except StorageOverflow:
        pass
    left = time_limit_s - (time.perf_counter() - t0)
    info: dict[str, Any] = {}
    large = len(model_tasks(snap)) > CPSAT_MAX_TASKS
    if large and left > 0.05 and not (stop is not None and stop.is_set()):
        tl, _, counts = improve_admission(snap, durations, weights, deadline=t0 + time_limit_s, terms=score_terms,
                                          stop=stop, seed=seed)
        info = {"search": counts}
        offer(tl, f"admission search from {counts['start']}", **info)
    elif use_cpsat and left > 0.05 and not (stop is not None and stop.is_set()):
        res = solve_order(snap, durations, best.order, time_limit_s=left, weights=weights, workers=workers,
                          seed=seed, stop=stop, measured=visit_times(best.timeline.ops, durations))
        info = {"cpsat_status": res.status, "cpsat_objective": res.objective, "cpsat_bound": res.bound,
                "cpsat_wall_s": round(res.wall_s, 3)}
        if res.order:
            try:
                storages = assign_storages(snap, res.order, durations)
                offer(replay(snap, durations, [t.key for t in res.order], storages), "cp-sat", **info)
            except StorageOverflow:
                pass
    best.info.update({k: v for k, v in info.items() if k not in best.info})
    best.info["wall_s"] = round(time.perf_counter() - t0, 4)
    return best


def schedule(
    jobs: Sequence[ShoeJob],
    cell: Cell,
    policy: str = "optimised",
    time_limit_s: float = 5.0,
    storages_available: Iterable[int] | None = None,
    *,
    tools_unavailable: Iterable[str] = (),
    durations: CellDurations | None = None,
    weights: Weights = DEFAULT_WEIGHTS,
    workers: int | None = None,
    seed: int = 0,
) -> Schedule:
    """The schedule of these shoes in the simulated cell, knowing every arrival in advance."""
    if policy not in POLICIES:
        raise SchedulerError(f"unknown policy {policy!r}; known: {', '.join(POLICIES)}")
    all_storages = {s.index for s in cell.storages}
    avail = set(all_storages if storages_available is None else storages_available)
    if not avail <= all_storages:
        missing = sorted(avail - all_storages)
        raise SchedulerError(f"storages {missing} do not exist; the cell has 1 to {len(all_storages)}")
    ids = [j.shoe_id for j in jobs]
    if len(set(ids)) != len(ids):
        raise SchedulerError("two shoe jobs have the same shoe_id")
    d = durations or CellDurations(cell)
    snap = CellSnapshot.initial(jobs, avail, tools_unavailable)
    if not jobs:
        return Schedule((), (), 0.0, policy)
    if policy in BASELINES:
        tl = run_rule(snap, d, policy)
        return Schedule.from_timeline(tl, jobs, policy, {"objective": round(score(tl, weights), 3)})
    plan = optimise(snap, d, time_limit_s=time_limit_s, weights=weights, workers=workers, seed=seed)
    info = {"source": plan.source, "objective": round(plan.objective, 3), **plan.info}
    return Schedule.from_timeline(plan.timeline, jobs, "optimised", info)
