"""Proven lower bounds: a relaxation of the cell that knows the storages and the drying lags, solved by CP-SAT.

Every schedule of the real cell maps onto a solution of this model with an objective no larger,
so CP-SAT's proven bound on the model (its `best_objective_bound`, whatever the time limit) bounds
every schedule: no robot order does better. Against it a schedule reports its proven *gap*.

The model, per robot visit `k` of a shoe (start `S_k`, in units of 0.1 s):

- the robot does one visit at a time, each at least its least time `D_k` (`bounds.visit_min_s`: the
  nearest storages, no set-up, the shortest empty move): no-overlap of `[S_k, S_k + D_k]`;
- a shoe's first visit starts once it is on the line: `S_k >= arrival`;
- drying: the robot sets off for a drying shoe no sooner than its longest empty move into a storage
  (`move_max`) before the drying ends: `S_k+1 + move_max >= S_k + D_k + dry_k`;
- storages: a drying shoe occupies a storage at least for `dry_k - move_max` before the next visit
  starts (the real put ended before that), at most as many at once as storages in service (a
  cumulative);
- an order finishes with its last shoe's last visit, no sooner than `S + D`.

Times are floored and due times ceiled, so rounding never cuts off a real schedule. The objective
drops J's terms for drying past the limits and for the priority order (both never negative), so
the bound holds for J itself.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from ortools.sat.python import cp_model

from plant_bridge.scheduler.bounds import visit_min_s
from plant_bridge.scheduler.durations import TRANSFER, CellDurations, storage_location
from plant_bridge.scheduler.jobs import ShoeJob
from plant_bridge.scheduler.objective import DEFAULT_WEIGHTS, Weights, order_due, order_weights

__all__ = ["RelaxedBound", "relaxed_bound", "OBJECTIVES", "gap"]

UNIT_S = 0.1
OBJECTIVES = ("tardiness", "flow", "makespan", "J")


@dataclass(frozen=True)
class RelaxedBound:
    """What the relaxation proves about one objective [s] (`J`: in J's own units)."""

    objective: str
    bound: float  # no schedule of the cell does better than this
    relaxed_best: float | None  # the best relaxed solution found (not a schedule of the cell)
    status: str  # CP-SAT's: OPTIMAL (the bound is the relaxation's optimum), FEASIBLE, UNKNOWN
    wall_s: float

    def to_json(self) -> dict[str, object]:
        return {"objective": self.objective, "bound": round(self.bound, 3),
                "relaxed_best": None if self.relaxed_best is None else round(self.relaxed_best, 3),
                "status": self.status, "wall_s": round(self.wall_s, 3)}


def gap(value: float, bound: float) -> float:
    """The proven gap of a result: how far above the bound it can be at most, as a fraction of it (0: optimal)."""
    if value <= 0 or value <= bound:
        return 0.0
    return (value - max(bound, 0.0)) / value


def _floor(seconds: float) -> int:
    return int(math.floor(seconds / UNIT_S + 1e-9))


def _ceil(seconds: float) -> int:
    return int(math.ceil(seconds / UNIT_S - 1e-9))


def relaxed_bound(jobs: Sequence[ShoeJob], d: CellDurations, storages: Iterable[int], objective: str = "J", *,
                  weights: Weights = DEFAULT_WEIGHTS, time_limit_s: float = 2.0, workers: int | None = None,
                  seed: int = 0) -> RelaxedBound:
    """The proven lower bound on `objective` ("tardiness": total lateness of the orders with a due date [s],
    unweighted; "flow": the sum of the orders' flow times [s]; "makespan" [s]; "J": the scheduler's J)."""
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, not {objective!r}")
    t0 = time.perf_counter()
    jobs = list(jobs)
    stor = sorted(storages)
    if not jobs:
        return RelaxedBound(objective, 0.0, 0.0, "EMPTY", 0.0)
    origin = min(j.arrival_s for j in jobs)
    places = [storage_location(n) for n in stor] or [TRANSFER]
    move_max = max((d.transfer_s(a, b) for a in [TRANSFER, *places] for b in places), default=0.0)
    m = cp_model.CpModel()
    robot: list[cp_model.IntervalVar] = []
    stays: list[cp_model.IntervalVar] = []
    shoe_end: dict[str, cp_model.LinearExprT] = {}
    lb_end = 0
    for j in jobs:
        prev: tuple[cp_model.IntVar, int] | None = None
        release = _floor(j.arrival_s - origin)
        for v in j.visits:
            whole, _, _ = visit_min_s(j, v, d, stor)
            dur = max(0, _floor(whole))
            s = m.new_int_var(release, 10**9, "")
            robot.append(m.new_fixed_size_interval_var(s, dur, ""))
            if prev is not None:
                ps, pdur = prev
                dry = j.ops[v.dry_before].duration_s if v.dry_before is not None else 0.0
                m.add(s + _ceil(move_max) >= ps + pdur + _floor(dry))
                held = _floor(dry - move_max) - 1  # one unit less: a floored start may fall before the put's end
                if held > 0 and v.pickup == "storage":
                    stays.append(m.new_fixed_size_interval_var(s - held, held, ""))
            prev = (s, dur)
            release += dur
        assert prev is not None
        shoe_end[j.shoe_id] = prev[0] + prev[1]
        lb_end = max(lb_end, release)
    if stays and not stor:  # no storage in service: no plan that dries fits
        return RelaxedBound(objective, math.inf, None, "INFEASIBLE", time.perf_counter() - t0)
    m.add_no_overlap(robot)
    if stays:
        m.add_cumulative(stays, [1] * len(stays), len(stor))
    horizon = 10**9
    order_end: dict[str, cp_model.IntVar] = {}
    by_order: dict[str, list[cp_model.LinearExprT]] = {}
    arrival: dict[str, float] = {}
    for j in jobs:
        by_order.setdefault(j.order_id, []).append(shoe_end[j.shoe_id])
        arrival[j.order_id] = min(arrival.get(j.order_id, j.arrival_s), j.arrival_s)
    for oid, ends in by_order.items():
        c = m.new_int_var(0, horizon, f"c_{oid}")
        m.add_max_equality(c, ends)
        order_end[oid] = c
    cmax = m.new_int_var(lb_end, horizon, "cmax")
    for c in order_end.values():
        m.add(cmax >= c)
    due = order_due(jobs)
    tard: dict[str, cp_model.IntVar] = {}
    for oid, dd in due.items():
        t = m.new_int_var(0, horizon, f"t_{oid}")
        m.add(t >= order_end[oid] - _ceil(dd - origin))
        tard[oid] = t
    # the objective, and how its value reads in seconds (offsets are the constants J adds)
    fw = order_weights(jobs, weights)
    total_w = sum(fw.values()) or 1.0
    scale = 10  # integer coefficients, rounded down (a bound must never weigh more than J does)
    offset = 0.0
    if objective == "tardiness":
        obj, unit = sum(tard.values()), UNIT_S
    elif objective == "flow":
        obj, unit = sum(order_end.values()), UNIT_S
        offset = sum(arrival[o] - origin for o in order_end)
    elif objective == "makespan":
        obj, unit = cmax, UNIT_S
    else:
        obj = (math.floor(scale * weights.makespan * total_w) * cmax
               + sum(math.floor(scale * fw[o]) * c for o, c in order_end.items())
               + math.floor(scale * weights.tardiness * total_w) * sum(tard.values()))
        unit = UNIT_S / scale
        offset = sum(math.floor(scale * fw[o]) / scale * (arrival[o] - origin) for o in order_end)
    m.minimize(obj)
    solver = cp_model.CpSolver()
    p = solver.parameters
    p.max_time_in_seconds = max(0.05, time_limit_s - (time.perf_counter() - t0))
    p.num_workers = workers or max(1, min(8, os.cpu_count() or 1))
    p.random_seed = seed
    p.catch_sigint_signal = False
    status = solver.solve(m)
    name = solver.status_name(status)
    bound = max(0.0, solver.best_objective_bound * unit - offset)
    best = solver.objective_value * unit - offset if status in (cp_model.OPTIMAL, cp_model.FEASIBLE) else None
    if status == cp_model.INFEASIBLE:
        bound = math.inf
    return RelaxedBound(objective, bound, best, name, time.perf_counter() - t0)
