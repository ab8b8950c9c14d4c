"""The look-ahead model: OR-Tools CP-SAT over the robot tasks still to do.

One interval a task on the robot (no overlap), the drying lags between a shoe's tasks
(minimum hard, the plan's limit soft), every storage stay an interval of a cumulative
whose capacity is the number of storages in service, arrivals as release times. The
robot's empty moves and the storages' travel are estimated (mean over the nearer half
of the storages); the solution gives the robot's *order*, which `assign_storages` and
the exact `Timeline` then turn into storages and times. A previous plan or a greedy
one, re-timed under the model, is a complete feasible hint (the warm start).
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from ortools.sat.python import cp_model

from plant_bridge.scheduler.durations import TRANSFER, CellDurations, storage_location, tool_location
from plant_bridge.scheduler.objective import (
    DEFAULT_WEIGHTS,
    Weights,
    arrival_groups,
    order_due,
    order_weights,
)
from plant_bridge.scheduler.state import CellSnapshot, Task
from plant_bridge.scheduler.timeline import Operation

__all__ = ["CpsatResult", "solve_order", "model_tasks", "visit_times", "UNIT_S"]

UNIT_S = 0.1  # the model's time unit [s]


@dataclass
class CpsatResult:
    order: list[Task]
    status: str
    objective: float | None = None
    bound: float | None = None
    wall_s: float = 0.0
    solutions: list[tuple[float, float]] = field(default_factory=list)  # (seconds into the solve, J)
    starts_s: dict[tuple[str, int], float] = field(default_factory=dict)  # the model's start of each task


def model_tasks(snap: CellSnapshot) -> list[Task]:
    """The tasks the look-ahead can schedule: each shoe's, up to the first that needs a tool out of service."""
    out: list[Task] = []
    for st in snap.shoes:
        ops = st.job.ops
        for t in st.tasks():
            if any(ops[i].tool in snap.tools_unavailable for i in t.contacts):
                break
            out.append(t)
    return out


class _Estimates:
    """Model durations [s] per task: the take (empty move and handling), the whole robot visit."""

    def __init__(self, snap: CellSnapshot, d: CellDurations) -> None:
        self.snap, self.d = snap, d
        self.storages = [storage_location(n) for n in sorted(snap.storages_available)] or [TRANSFER]
        self.sources = [TRANSFER, *self.storages]
        self.held = {s.shoe_id: s.storage for s in snap.shoes if s.storage is not None}
        self.jobs = {s.shoe_id: s.job for s in snap.shoes}

    def _near_mean(self, loc: str) -> float:
        ts = sorted(self.d.transfer_s(loc, s) for s in self.storages)
        half = ts[: max(1, len(ts) // 2)]
        return sum(half) / len(half)

    def _from_any(self, loc: str) -> float:
        return sum(self.d.transfer_s(s, loc) for s in self.sources) / len(self.sources)

    def _handle_mean(self, places: Sequence[str]) -> float:
        return sum(self.d.handle_s(p) for p in places) / len(places)

    def task(self, t: Task, first: bool) -> tuple[float, float, float, float]:
        """(take, handling at the pickup, handling at the drop, whole visit) [s]."""
        d, ops = self.d, self.jobs[t.shoe].ops
        fixed = self.held.get(t.shoe) if first and t.pickup == "storage" else None
        pickup: str | None
        if t.pickup == "robot":
            pickup = self.snap.robot_location
            empty, h_pick = 0.0, 0.0
        elif t.pickup == "transfer":
            pickup = TRANSFER
            empty, h_pick = self._from_any(TRANSFER) + d.line_delay_s, d.handle_s(TRANSFER)
        elif fixed is not None:
            pickup = storage_location(fixed)
            empty, h_pick = self._from_any(pickup), d.handle_s(pickup)
        else:
            pickup = None
            empty = sum(self._from_any(s) for s in self.storages) / len(self.storages)
            h_pick = self._handle_mean(self.storages)
        take = empty + h_pick
        total = take
        loc = pickup
        for i in t.contacts:
            op = ops[i]
            there = tool_location(str(op.tool))
            carry = d.transfer_s(loc, there) if loc is not None else self._near_mean(there)
            total += d.setup_s(None, op.settings()) + carry + op.duration_s
            loc = there
        if t.drop == "storage":
            h_drop = self._handle_mean(self.storages)
            total += (self._near_mean(loc) if loc is not None else self._near_mean(TRANSFER)) + h_drop
        else:
            h_drop = d.handle_s(TRANSFER)
            total += (d.transfer_s(loc, TRANSFER) if loc is not None else self._near_mean(TRANSFER)) + h_drop
        return take, h_pick, h_drop, total


class _Progress(cp_model.CpSolverSolutionCallback):
    def __init__(self, stop: threading.Event | None, scale: float, t0: float) -> None:
        super().__init__()
        self.stop, self.scale, self.t0 = stop, scale, t0
        self.solutions: list[tuple[float, float]] = []

    def on_solution_callback(self) -> None:
        self.solutions.append((time.perf_counter() - self.t0, self.objective_value * self.scale))
        if self.stop is not None and self.stop.is_set():
            self.stop_search()


def visit_times(ops: Sequence[Operation], durations: CellDurations) -> dict[tuple[str, int], tuple[float, ...]]:
    """Each visit's (take, handling at pickup, handling at drop, whole) [s] in a timed schedule."""
    first: dict[tuple[str, int], Operation] = {}
    last: dict[tuple[str, int], Operation] = {}
    for o in ops:
        if o.visit is None or not (o.uses_robot or o.step == "setup"):
            continue
        k = (o.shoe_id, o.visit)
        if k not in first or o.start_s < first[k].start_s:
            first[k] = o
        if k not in last or o.end_s > last[k].end_s:
            last[k] = o
    out = {}
    for k, a in first.items():
        b = last[k]
        pick = durations.handle_s(storage_location(a.storage) if a.storage else TRANSFER) if a.step == "take" else 0.0
        drop = b.end_s - b.start_s if b.step == "put" else 0.0
        take = a.end_s - a.start_s if a.step == "take" else 0.0
        out[k] = (take, pick, drop, b.end_s - a.start_s)
    return out


def _units(seconds: float) -> int:
    return int(math.ceil(seconds / UNIT_S - 1e-9))


def solve_order(
    snap: CellSnapshot,
    durations: CellDurations,
    hint: Sequence[tuple[str, int]] | None,
    *,
    time_limit_s: float = 1.0,
    weights: Weights = DEFAULT_WEIGHTS,
    workers: int | None = None,
    seed: int = 0,
    stop: threading.Event | None = None,
    log: Callable[[str], None] | None = None,
    measured: Mapping[tuple[str, int], tuple[float, float, float, float]] | None = None,
) -> CpsatResult:
    """The robot's order of the snapshot's tasks that minimises J in the model. `measured` gives
    tasks' (take, handling at pickup, handling at drop, whole visit) [s] as timed in the hint's exact
    timeline (`visit_times`): the model is then exact for the hint and close to it around it."""
    t0 = time.perf_counter()
    tasks = model_tasks(snap)
    if not tasks:
        return CpsatResult([], "EMPTY")
    est = _Estimates(snap, durations)
    jobs = {s.shoe_id: s.job for s in snap.shoes}
    status_of = {s.shoe_id: s for s in snap.shoes}
    first_of: dict[str, Task] = {}
    for t in tasks:
        first_of.setdefault(t.shoe, t)
    take_u, pick_u, drop_u, dur_u = {}, {}, {}, {}
    for t in tasks:
        k = t.key
        take, h_pick, h_drop, total = (measured or {}).get(k) or est.task(t, first_of[t.shoe] is t)
        take_u[k], dur_u[k] = _units(take), max(1, _units(total))
        pick_u[k], drop_u[k] = min(_units(h_pick), take_u[k]), min(_units(h_drop), dur_u[k])
    now_u = _units(max(snap.robot_free_s, snap.now_s) - snap.origin_s)

    def rel(seconds: float) -> int:
        return int(math.floor((seconds - snap.origin_s) / UNIT_S + 1e-9))

    # -- the hint's order re-timed in the model, which also bounds the horizon
    by_key = {t.key: t for t in tasks}
    order = [by_key[k] for k in (hint or []) if k in by_key]
    seen = {t.key for t in order}
    order += [t for t in tasks if t.key not in seen]
    order.sort(key=lambda t: t.pickup != "robot")  # stable: a held shoe's task goes first
    start: dict[tuple[str, int], int] = {}
    prev_end: dict[str, int] = {}
    lag_min: dict[tuple[str, int], int] = {}
    for t in tasks:
        dry = jobs[t.shoe].ops[t.dry_op] if t.dry_op is not None else None
        lag_min[t.key] = _units(dry.duration_s) if dry is not None else 0
    robot = now_u
    for t in order:
        if t.shoe in prev_end:
            earliest = prev_end[t.shoe] + lag_min[t.key] - take_u[t.key] + pick_u[t.key]
        elif t.pickup == "robot":
            earliest = now_u
        elif t.pickup == "transfer":
            earliest = rel(status_of[t.shoe].ready_s) + 1
        else:
            earliest = rel(status_of[t.shoe].ready_s) - take_u[t.key] + pick_u[t.key] + 1
        s = max(robot, earliest)
        start[t.key] = s
        robot = s + dur_u[t.key]
        prev_end[t.shoe] = robot
    max_dry = max((lag_min[k] for k in lag_min), default=0)
    horizon = int(robot * 1.3) + 2 * max_dry + 100

    m = cp_model.CpModel()
    S, E, robot_iv = {}, {}, []
    for t in tasks:
        k = t.key
        S[k] = m.new_int_var(now_u, horizon, f"s_{k[0]}_{k[1]}")
        E[k] = S[k] + dur_u[k]
        robot_iv.append(m.new_fixed_size_interval_var(S[k], dur_u[k], f"r_{k[0]}_{k[1]}"))
    m.add_no_overlap(robot_iv)

    def expr(spec: tuple[tuple[str, int] | None, int]) -> cp_model.LinearExprT:
        key, off = spec
        return S[key] + off if key is not None else off

    def val(spec: tuple[tuple[str, int] | None, int]) -> int:
        key, off = spec
        return start[key] + off if key is not None else off

    fws = order_weights(jobs.values(), weights)
    total_w = sum(fws[o] for o in {jobs[t.shoe].order_id for t in tasks}) or 1.0
    stays: list[cp_model.IntervalVar] = []
    overs: list[cp_model.IntVar] = []
    by_shoe: dict[str, list[Task]] = {}
    for t in tasks:
        by_shoe.setdefault(t.shoe, []).append(t)

    def stay(begin: tuple, end: tuple) -> None:
        size = m.new_int_var(0, horizon, "")
        m.add(size == expr(end) - expr(begin))
        m.add_hint(size, val(end) - val(begin))
        stays.append(m.new_interval_var(expr(begin), size, expr(end), ""))

    for sid, ts in by_shoe.items():
        st, ops = status_of[sid], jobs[sid].ops
        first = ts[0]
        if first.pickup == "robot":  # in the gripper: the robot carries on with it first
            m.add(S[first.key] == now_u)
        elif first.pickup == "transfer":  # the robot sets off once the shoe is on the line
            m.add(S[first.key] >= rel(st.ready_s) + 1)
        else:
            m.add(S[first.key] + take_u[first.key] - pick_u[first.key] >= rel(st.ready_s) + 1)
        # (put start, put end, the next take's end, the dry op): every stay of the shoe
        chain: list[tuple[tuple, tuple, tuple, int | None]] = []
        if st.storage is not None:
            since = rel(st.in_storage_since_s if st.in_storage_since_s is not None else snap.now_s)
            chain.append(((None, since), (None, since), (first.key, take_u[first.key]), first.dry_op))
        for a, b in zip(ts, ts[1:], strict=False):
            m.add(S[b.key] + take_u[b.key] - pick_u[b.key] >= E[a.key] + lag_min[b.key])
            if a.drop == "storage":
                chain.append(((a.key, dur_u[a.key] - drop_u[a.key]), (a.key, dur_u[a.key]), (b.key, take_u[b.key]),
                              b.dry_op))
        if ts[-1].drop == "storage":
            last = ts[-1].key
            chain.append(((last, dur_u[last] - drop_u[last]), (last, dur_u[last]), (None, horizon), None))
        for put_start, put_end, take_end, dry_op in chain:
            stay(put_start, take_end)
            limit = ops[dry_op].max_s if dry_op is not None else None
            if take_end[0] is not None and limit is not None:
                over = m.new_int_var(0, horizon, "")
                m.add(expr(take_end) - expr(put_end) - _units(limit) <= over)
                m.add_hint(over, max(0, val(take_end) - val(put_end) - _units(limit)))
                overs.append(over)
    capacity = len(snap.storages_available) + sum(
        1 for s in snap.shoes if s.storage is not None and s.storage not in snap.storages_available)
    for s in snap.shoes:  # a shoe in a storage out of service blocks it until it leaves, then for good
        if s.storage is not None and s.storage not in snap.storages_available and s.shoe_id in by_shoe:
            first = by_shoe[s.shoe_id][0]
            stay((first.key, take_u[first.key]), (None, horizon))
    if stays:
        m.add_cumulative(stays, [1] * len(stays), max(capacity, 0))

    # -- objective
    cmax = m.new_int_var(now_u, horizon + 1, "cmax")
    order_end: dict[str, cp_model.IntVar] = {}
    last_ends: dict[str, list[cp_model.LinearExprT]] = {}
    for sid, ts in by_shoe.items():
        last_ends.setdefault(jobs[sid].order_id, []).append(E[ts[-1].key])
        m.add(cmax >= E[ts[-1].key])
    for oid, exprs in last_ends.items():  # exact, not a bound: the priority lateness subtracts it
        order_end[oid] = m.new_int_var(now_u, horizon + 1, f"c_{oid}")
        m.add_max_equality(order_end[oid], exprs)
    ends = {k: start[k] + dur_u[k] for k in start}
    oend: dict[str, int] = {}
    for sid, ts in by_shoe.items():
        oid = jobs[sid].order_id
        oend[oid] = max(oend.get(oid, 0), ends[ts[-1].key])
    lateness = []
    for levels in arrival_groups([jobs[sid] for sid in by_shoe]):
        for (_, hi), (_, lo) in zip(levels, levels[1:], strict=False):
            hi, lo = [o for o in hi if o in order_end], [o for o in lo if o in order_end]
            if not hi or not lo:
                continue
            mid = m.new_int_var(0, horizon + 1, "")
            late = m.new_int_var(0, horizon + 1, "")
            for o in hi:
                m.add(order_end[o] <= mid)
            for o in lo:
                m.add(mid - order_end[o] <= late)
            mid_v = max(oend[o] for o in hi)
            m.add_hint(mid, mid_v)
            m.add_hint(late, max(0, mid_v - min(oend[o] for o in lo)))
            lateness.append(late)
    tardy = []
    for oid, due in order_due([jobs[sid] for sid in by_shoe]).items():
        if oid not in order_end:
            continue
        tard = m.new_int_var(0, horizon + 1, f"t_{oid}")
        m.add(tard >= order_end[oid] - rel(due))
        m.add_hint(tard, max(0, oend[oid] - rel(due)))
        tardy.append(tard)
    c = 10  # integer coefficients: weights are multiples of 1/10
    obj = (round(c * weights.makespan * total_w) * cmax
           + sum(round(c * fws[o]) * v for o, v in order_end.items())
           + round(c * weights.over_limit * total_w) * sum(overs)
           + round(c * weights.tardiness * total_w) * sum(tardy)
           + round(c * weights.priority * total_w) * sum(lateness))
    m.minimize(obj)
    for k, v in start.items():
        m.add_hint(S[k], v)
    for oid, v in order_end.items():
        m.add_hint(v, oend[oid])
    m.add_hint(cmax, max(ends.values()))
    solver = cp_model.CpSolver()
    p = solver.parameters
    p.max_time_in_seconds = max(0.01, time_limit_s - (time.perf_counter() - t0))
    p.catch_sigint_signal = False  # the service owns SIGINT (a clean shutdown), not a solve in a worker thread
    p.num_workers = workers or max(1, min(8, os.cpu_count() or 1))
    p.random_seed = seed
    p.log_search_progress = log is not None
    cb = _Progress(stop, UNIT_S / c, t0)
    status = solver.solve(m, cb)
    name = solver.status_name(status)
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        return CpsatResult(order, name, None, None, time.perf_counter() - t0, cb.solutions)
    result = sorted(tasks, key=lambda t: (solver.value(S[t.key]), t.shoe, t.visit))
    starts = {t.key: snap.origin_s + solver.value(S[t.key]) * UNIT_S for t in tasks}
    return CpsatResult(result, name, solver.objective_value * UNIT_S / c, solver.best_objective_bound * UNIT_S / c,
                       time.perf_counter() - t0, cb.solutions, starts)
