"""Studies of a day in the plant: every policy side by side with proven gaps, and the storage study.

`compare_policies(jobs, cell, ...)` schedules one day with every policy (fifo, edd, optimised) and
proves, with the relaxation (`relaxation.relaxed_bound`), how far each result can be from the best
possible day: for total lateness and for the orders' flow time. The time budget is split so that the
whole comparison, bounds included, ends within `time_limit_s`: the dispatch rules first (tenths of a
second), then the look-ahead the rest (less a 5 % margin), while a thread proves the bounds beside it
on the second core (CP-SAT, one worker, releases the GIL): the lateness bound up to 45 % of the
budget, then the flow bound what is left of it.

`storage_study(cell, mix, ...)` runs the day of `mix` at every arrival rate of `rates` [shoes/h] with
every storage count of `counts`: throughput (shoes done an hour from the first arrival to the last
shoe done, `Schedule.throughput_per_hour`), mean order flow time and total lateness. Each rate's day
is drawn once (the mix's seed), so every storage count sees the very same orders. Fewer storages
than the cell has are its first ones (`storages_available`); more are copies of the real storages'
poses (`cell_with_storages`), so the duration model (`CellDurations`) times them as the real ones.

Policy of the study: `edd` (earliest due date). Measured on this machine at 90 shoes/h over two
hours: edd 0.1 s a day against the optimised look-ahead's whole budget, throughput 61.9 against
62.2 shoes/h and the same mean flow (24.7 min) with a 1 s look-ahead. The storage question is about
what the cell can take, which a good dispatch rule shows as well as the look-ahead; edd is also
deterministic, so the storage counts differ by the storages alone, not by a solver's luck.

**The rate at which 18 storages become the bottleneck** (`bottleneck_rate`): the lowest arrival
rate of the grid at which 24 storages give at least 3 % more throughput, or at least 10 % less mean
flow time, than 18 on the same day; that is where more storages would help. None when no rate of
the grid does.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plant_bridge.scheduler.day import DayMix, day_orders
from plant_bridge.scheduler.durations import CellDurations
from plant_bridge.scheduler.jobs import PlansResolver, ShoeJob, jobs_from_orders, library_resolver
from plant_bridge.scheduler.lookahead import schedule
from plant_bridge.scheduler.objective import order_due, order_finish, tardiness_s
from plant_bridge.scheduler.relaxation import RelaxedBound, gap, relaxed_bound
from plant_bridge.scheduler.result import Schedule
from twin.cell import Cell, Storage

__all__ = ["COUNTS", "DAY_POLICIES", "RATES", "STUDY_POLICY", "DayComparison", "Lateness", "PolicyResult",
           "StoragePoint", "StorageStudy", "bottleneck_rate", "cell_with_storages", "compare_policies",
           "lateness", "storage_study"]

DAY_POLICIES = ("fifo", "edd", "optimised")
RATES = tuple(float(r) for r in range(20, 91, 10))  # shoes an hour
COUNTS = (12, 18, 24)
STUDY_POLICY = "edd"
BOUND_SHARE = 0.45  # of the day's budget at most, for the lateness bound (the flow bound gets the rest)
MARGIN_SHARE = 0.05  # of the day's budget, left for the look-ahead's last timeline and the results
THROUGHPUT_GAIN = 0.03  # the bottleneck rate: 24 storages give at least 3 % more throughput ...
FLOW_CUT = 0.10  # ... or at least 10 % less mean flow time than 18


# ------------------------------------------------------------------ lateness
@dataclass(frozen=True)
class Lateness:
    """How late the orders with a due date finish [s] (a finish at its due time is on time)."""

    total_s: float
    late_orders: int
    max_s: float
    orders_with_due: int

    def to_json(self) -> dict[str, Any]:
        return {"total_lateness_s": round(self.total_s, 3), "late_orders": self.late_orders,
                "max_lateness_s": round(self.max_s, 3), "orders_with_due": self.orders_with_due}


def lateness(jobs: Sequence[ShoeJob], done_s: Mapping[str, float]) -> Lateness:
    due = order_due(jobs)
    finish = order_finish(jobs, done_s)
    late = [max(0.0, finish[o] - d) for o, d in due.items() if o in finish]
    return Lateness(tardiness_s(jobs, done_s), sum(1 for x in late if x > 1e-6), max(late, default=0.0), len(due))


# ------------------------------------------------------------------ a day, every policy
@dataclass(frozen=True)
class PolicyResult:
    schedule: Schedule
    lateness: Lateness
    sum_flow_s: float
    gap_lateness: float
    gap_flow: float
    wall_s: float

    def to_json(self) -> dict[str, Any]:
        return {**self.schedule.to_json(), **self.lateness.to_json(), "sum_flow_time_s": round(self.sum_flow_s, 3),
                "gap_lateness": round(self.gap_lateness, 4), "gap_flow": round(self.gap_flow, 4),
                "wall_s": round(self.wall_s, 3)}


@dataclass(frozen=True)
class DayComparison:
    """One day with every policy, and the proven bounds (no schedule of the cell does better)."""

    results: Mapping[str, PolicyResult]
    lateness_bound: RelaxedBound
    flow_bound: RelaxedBound  # on the sum of the orders' flow times [s]
    orders: int
    shoes: int
    time_limit_s: float
    wall_s: float  # bounds and every policy

    @property
    def mean_flow_bound_s(self) -> float:
        return self.flow_bound.bound / self.orders if self.orders else 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "orders": self.orders, "shoes": self.shoes, "time_limit_s": self.time_limit_s,
            "wall_s": round(self.wall_s, 3),
            "bounds": {"total_lateness": self.lateness_bound.to_json(),
                       "flow": {**self.flow_bound.to_json(), "mean_flow_time": round(self.mean_flow_bound_s, 3)}},
            "policies": {name: r.to_json() for name, r in self.results.items()},
        }

    def table(self) -> str:
        names = list(self.results)
        rows: list[tuple[str, ...]] = [("", *names)]

        def row(label: str, fmt: Callable[[PolicyResult], str]) -> None:
            rows.append((label, *(fmt(self.results[n]) for n in names)))

        row("shoes done", lambda r: f"{r.schedule.shoes_done} of {self.shoes}")
        row("total lateness [min]", lambda r: f"{r.lateness.total_s / 60:.1f}")
        row("late orders", lambda r: f"{r.lateness.late_orders} of {r.lateness.orders_with_due}")
        row("max lateness [min]", lambda r: f"{r.lateness.max_s / 60:.1f}")
        row("mean flow [min]", lambda r: f"{r.schedule.mean_flow_s / 60:.2f}")
        row("makespan [h]", lambda r: f"{r.schedule.makespan_s / 3600:.2f}")
        row("throughput [shoes/h]", lambda r: f"{r.schedule.throughput_per_hour:.1f}")
        row("peak storages", lambda r: str(r.schedule.max_storages_used))
        row("robot utilisation", lambda r: f"{100 * r.schedule.robot_utilisation:.1f} %")
        row("gap, lateness", lambda r: f"{100 * r.gap_lateness:.1f} %")
        row("gap, flow", lambda r: f"{100 * r.gap_flow:.1f} %")
        row("wall [s]", lambda r: f"{r.wall_s:.2f}")
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))
                 for r in rows]
        lb, fb = self.lateness_bound, self.flow_bound
        lines.append(f"proven bounds: total lateness >= {lb.bound / 60:.1f} min ({lb.status}, {lb.wall_s:.1f} s); "
                     f"mean flow >= {self.mean_flow_bound_s / 60:.2f} min ({fb.status}, {fb.wall_s:.1f} s)")
        lines.append("gap = (value - bound) / value: how far above the best possible day a result can be at most")
        return "\n".join(lines)


def _result(s: Schedule, jobs: Sequence[ShoeJob], lb: RelaxedBound, fb: RelaxedBound, wall_s: float) -> PolicyResult:
    late = lateness(jobs, s.done_s)
    sum_flow = sum(s.flow_times_s().values())
    return PolicyResult(s, late, sum_flow, gap(late.total_s, lb.bound), gap(sum_flow, fb.bound), wall_s)


def compare_policies(jobs: Sequence[ShoeJob], cell: Cell, *, durations: CellDurations | None = None,
                     storages_available: Iterable[int] | None = None, time_limit_s: float = 10.0,
                     policies: Sequence[str] = DAY_POLICIES, workers: int | None = None) -> DayComparison:
    """Every policy on these shoes, and the proven bounds, all within about `time_limit_s` (see the module doc)."""
    t0 = time.perf_counter()
    d = durations or CellDurations(cell)
    avail = sorted({s.index for s in cell.storages} if storages_available is None else set(storages_available))
    done: dict[str, tuple[Schedule, float]] = {}
    for p in policies:  # the dispatch rules first: they take tenths of a second
        if p != "optimised":
            t = time.perf_counter()
            done[p] = (schedule(jobs, cell, p, storages_available=avail, durations=d), time.perf_counter() - t)
    bounds: dict[str, RelaxedBound] = {}
    failed: list[BaseException] = []

    def prove() -> None:  # CP-SAT releases the GIL: the bounds take the second core while the look-ahead runs
        try:
            bounds["tardiness"] = relaxed_bound(jobs, d, avail, "tardiness", workers=1,
                                                time_limit_s=BOUND_SHARE * time_limit_s)
            left = (1.0 - MARGIN_SHARE) * time_limit_s - (time.perf_counter() - t0)  # what lateness left over
            bounds["flow"] = relaxed_bound(jobs, d, avail, "flow", workers=1, time_limit_s=max(0.1, left))
        except BaseException as e:  # noqa: BLE001 - handed to the caller's thread below
            failed.append(e)

    prover = threading.Thread(target=prove, name="day-bounds", daemon=True)
    prover.start()
    if "optimised" in policies:
        left = max(0.1, (1.0 - MARGIN_SHARE) * time_limit_s - (time.perf_counter() - t0))
        t = time.perf_counter()
        s = schedule(jobs, cell, "optimised", time_limit_s=left, storages_available=avail, durations=d,
                     workers=workers)
        done["optimised"] = (s, time.perf_counter() - t)
    prover.join()
    if failed:
        raise failed[0]
    lb, fb = bounds["tardiness"], bounds["flow"]
    results = {p: _result(done[p][0], jobs, lb, fb, done[p][1]) for p in policies}
    return DayComparison(results, lb, fb, len({j.order_id for j in jobs}), len(jobs), time_limit_s,
                         time.perf_counter() - t0)


# ------------------------------------------------------------------ the storage study
def cell_with_storages(cell: Cell, n: int) -> Cell:
    """The cell with `n` storages: its real ones, then copies of their poses in turn (for studies only)."""
    base = list(cell.storages)
    extra = [Storage(k + 1, base[k % len(base)].machine, base[k % len(base)].shoe_pose) for k in range(len(base), n)]
    return dataclasses.replace(cell, storages=tuple(base[:n] + extra))


@dataclass(frozen=True)
class StoragePoint:
    shoes_per_hour: float  # the arrival rate asked for
    storages: int
    orders: int
    shoes: int
    shoes_done: int
    throughput_per_hour: float
    mean_flow_s: float
    total_lateness_s: float
    late_orders: int
    peak_storages: int
    robot_utilisation: float
    makespan_s: float
    wall_s: float

    def to_json(self) -> dict[str, Any]:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in dataclasses.asdict(self).items()}


def bottleneck_rate(points: Iterable[StoragePoint], base: int = 18, more: int = 24,
                    throughput_gain: float = THROUGHPUT_GAIN, flow_cut: float = FLOW_CUT) -> float | None:
    """The lowest rate where `more` storages give `throughput_gain` more throughput or `flow_cut` less mean flow
    than `base` (None: no such rate among the points)."""
    at = {(p.shoes_per_hour, p.storages): p for p in points}
    for rate in sorted({r for r, _ in at}):
        b, m = at.get((rate, base)), at.get((rate, more))
        if b is None or m is None:
            continue
        if m.throughput_per_hour >= (1 + throughput_gain) * b.throughput_per_hour or \
                m.mean_flow_s <= (1 - flow_cut) * b.mean_flow_s:
            return rate
    return None


@dataclass(frozen=True)
class StorageStudy:
    policy: str
    mix: DayMix
    points: tuple[StoragePoint, ...]
    counts: tuple[int, ...]
    rates: tuple[float, ...]
    base: int = 18
    more: int = 24
    wall_s: float = 0.0
    extra: Mapping[str, Any] = field(default_factory=dict)

    def point(self, rate: float, storages: int) -> StoragePoint:
        return next(p for p in self.points if p.shoes_per_hour == rate and p.storages == storages)

    @property
    def bottleneck_rate(self) -> float | None:
        return bottleneck_rate(self.points, self.base, self.more)

    def bottleneck_text(self) -> str:
        r = self.bottleneck_rate
        crit = (f"{self.more} storages give >= {100 * THROUGHPUT_GAIN:g} % more throughput or >= "
                f"{100 * FLOW_CUT:g} % less mean flow than {self.base}")
        if self.base not in self.counts or self.more not in self.counts:
            return f"bottleneck rate: not measured (needs {self.base} and {self.more} storages in the study)"
        if r is None:
            return (f"{self.base} storages are not the bottleneck from {min(self.rates):g} to {max(self.rates):g} "
                    f"shoes/h ({crit} at no rate)")
        return f"{self.base} storages become the bottleneck at {r:g} shoes/h (the lowest rate where {crit})"

    def table(self) -> str:
        k = len(self.counts)
        rows = [["rate [shoes/h]", *[f"{n}" for _ in range(4) for n in self.counts]]]
        for r in self.rates:
            pts = [self.point(r, n) for n in self.counts]
            rows.append([f"{r:g}", *(f"{p.throughput_per_hour:.1f}" for p in pts),
                         *(f"{p.mean_flow_s / 60:.1f}" for p in pts), *(f"{p.total_lateness_s / 60:.1f}" for p in pts),
                         *(str(p.peak_storages) for p in pts)])
        groups = ["", "throughput [shoes/h]", "mean flow [min]", "total lateness [min]", "peak storages used"]
        widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
        for g in range(4):  # each group's columns wide enough for its title
            need = len(groups[1 + g]) - (sum(widths[1 + g * k: 1 + (g + 1) * k]) + 2 * (k - 1))
            for i in range(max(0, need)):
                widths[1 + g * k + i % k] += 1
        gw = [widths[0]] + [sum(widths[1 + g * k: 1 + (g + 1) * k]) + 2 * (k - 1) for g in range(4)]
        lines = ["  ".join(t.center(w) for t, w in zip(groups, gw, strict=True)).rstrip()]
        for row in rows:
            lines.append("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)))
        lines.append(f"policy {self.policy}; each rate one seeded day (seed {self.mix.seed}, {self.mix.hours:g} h of "
                     f"arrivals) for every storage count; storages: columns")
        lines.append(self.bottleneck_text())
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        return {"policy": self.policy, "seed": self.mix.seed, "hours": self.mix.hours, "rates": list(self.rates),
                "storages": list(self.counts), "points": [p.to_json() for p in self.points],
                "bottleneck": {"rate_shoes_per_hour": self.bottleneck_rate, "base": self.base, "more": self.more,
                               "throughput_gain": THROUGHPUT_GAIN, "flow_cut": FLOW_CUT,
                               "text": self.bottleneck_text()},
                "wall_s": round(self.wall_s, 3), **dict(self.extra)}

    def write_png(self, path: str | Path) -> Path:
        """Three panels against the arrival rate: throughput, mean flow, total lateness; one line a storage count."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), constrained_layout=True)
        panels = (("throughput [shoes/h]", lambda p: p.throughput_per_hour),
                  ("mean order flow time [min]", lambda p: p.mean_flow_s / 60),
                  ("total lateness [min]", lambda p: p.total_lateness_s / 60))
        for ax, (label, value) in zip(axes, panels, strict=True):
            for n in self.counts:
                ax.plot(self.rates, [value(self.point(r, n)) for r in self.rates], marker="o", label=f"{n} storages")
            ax.set_xlabel("arrival rate [shoes/h]")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0].plot(self.rates, self.rates, color="grey", lw=0.8, ls="--", label="arrival rate")
        r = self.bottleneck_rate
        if r is not None:
            for ax in axes:
                ax.axvline(r, color="red", lw=0.8, ls=":")
        axes[0].legend()
        fig.suptitle(f"storage study ({self.policy}, seed {self.mix.seed}, {self.mix.hours:g} h); "
                     + self.bottleneck_text(), fontsize=9)
        out = Path(path)
        fig.savefig(out, dpi=110)
        plt.close(fig)
        return out


def storage_study(cell: Cell, mix: DayMix, *, rates: Sequence[float] = RATES, counts: Sequence[int] = COUNTS,
                  policy: str = STUDY_POLICY, time_limit_s: float = 1.0, resolver: PlansResolver | None = None,
                  on_point: Callable[[StoragePoint], None] | None = None) -> StorageStudy:
    """The study of the module doc (`time_limit_s`: the look-ahead's budget a day, for `policy="optimised"`)."""
    t0 = time.perf_counter()
    if not counts or min(counts) < 1:
        raise ValueError("the storage counts must be whole numbers of 1 or more")
    big = cell_with_storages(cell, max(max(counts), len(cell.storages)))
    d = CellDurations(big)
    resolve = resolver or library_resolver(big)
    points = []
    for rate in rates:
        orders = day_orders(mix.with_(shoes_per_hour=float(rate)))
        jobs = jobs_from_orders(orders, big, resolve, d)
        for n in counts:
            t = time.perf_counter()
            s = schedule(jobs, big, policy, time_limit_s=time_limit_s, storages_available=range(1, n + 1), durations=d)
            late = lateness(jobs, s.done_s)
            p = StoragePoint(float(rate), n, len(orders), len(jobs), s.shoes_done, s.throughput_per_hour,
                             s.mean_flow_s, late.total_s, late.late_orders, s.max_storages_used, s.robot_utilisation,
                             s.makespan_s, time.perf_counter() - t)
            points.append(p)
            if on_point is not None:
                on_point(p)
    return StorageStudy(policy, mix, tuple(points), tuple(counts), tuple(float(r) for r in rates),
                        wall_s=time.perf_counter() - t0)
