"""What the optimiser minimises, the same for the exact timetable and the CP-SAT model.

    J = makespan_weight * W * makespan + sum_o f_o * flow_o
        + over_limit_weight * W * (seconds of drying past the plans' limits)
        + tardiness_weight * W * sum_o max(0, finish_o - due_o)      (the orders with a due date)
        + priority_weight * W * (seconds a priority order finishes after a normal order that
          arrived with it)

with `f_o = w_o = 1 + rush_weight * priority` and `W = sum_o f_o`, so that J / W reads as a
(rush-weighted) mean flow time plus a fraction of the
makespan. The order of what matters (issue 17): a finish that suffers from a too-long wait
weighs most, then lateness (a second late on a promised order outweighs `tardiness_weight`
seconds of everyone's mean flow; a rush order is urgent by its shorter promise), then the
priority order, then the mean flow time, then the makespan (a second of mean flow weighs fifty
of the makespan). Orders "arrive together" when their arrival times are equal to the tenth of
a second.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from plant_bridge.scheduler.jobs import ShoeJob

__all__ = ["DEFAULT_WEIGHTS", "Weights", "order_weights", "arrival_groups", "priority_lateness_s",
           "order_due", "order_finish", "tardiness_s", "evaluate_terms"]


@dataclass(frozen=True)
class Weights:
    makespan: float = 0.02
    rush: float = 4.0
    over_limit: float = 500.0
    priority: float = 10.0
    tardiness: float = 20.0


DEFAULT_WEIGHTS = Weights()


def order_weights(jobs: Iterable[ShoeJob], w: Weights) -> dict[str, float]:
    """Each order's urgency `w_o = 1 + rush * priority`: what a second of its flow time weighs (a rush order is
    wanted as soon as it can be, whatever its promise)."""
    out: dict[str, float] = {}
    for j in jobs:
        out[j.order_id] = max(out.get(j.order_id, 0.0), 1.0 + w.rush * max(j.priority, 0))
    return out


def order_due(jobs: Iterable[ShoeJob]) -> dict[str, float]:
    """Each order's due time (the earliest its shoes name), for the orders that have one."""
    out: dict[str, float] = {}
    for j in jobs:
        if j.due_s is not None:
            out[j.order_id] = min(out.get(j.order_id, j.due_s), j.due_s)
    return out


def order_finish(jobs: Iterable[ShoeJob], done: Mapping[str, float]) -> dict[str, float]:
    """Each order's finish (its last shoe done), for the orders whose shoes are all done."""
    finish: dict[str, float] = {}
    missing: set[str] = set()
    for j in jobs:
        if j.shoe_id in done:
            finish[j.order_id] = max(finish.get(j.order_id, done[j.shoe_id]), done[j.shoe_id])
        else:
            missing.add(j.order_id)
    return {o: f for o, f in finish.items() if o not in missing}


def tardiness_s(jobs: Iterable[ShoeJob], done: Mapping[str, float], weights: Weights | None = None,
                unfinished_s: float | None = None) -> float:
    """Total lateness: the sum over orders with a due date of max(0, finish - due) [s], each weighted
    by `w_o` when `weights` is given. An unfinished order counts as finishing at `unfinished_s` (None:
    it is left out)."""
    jobs = list(jobs)
    due = order_due(jobs)
    finish = order_finish(jobs, done)
    w = order_weights(jobs, weights) if weights is not None else {}
    total = 0.0
    for o, d in due.items():
        f = finish.get(o, unfinished_s)
        if f is not None:
            total += w.get(o, 1.0) * max(0.0, f - d)
    return total


def arrival_groups(jobs: Iterable[ShoeJob]) -> list[list[tuple[int, list[str]]]]:
    """Orders that arrived together with more than one priority: [(priority, [order ids])], highest first."""
    groups: dict[int, dict[int, set[str]]] = {}
    for j in jobs:
        groups.setdefault(round(j.arrival_s * 10), {}).setdefault(j.priority, set()).add(j.order_id)
    out = []
    for _, levels in sorted(groups.items()):
        if len(levels) > 1:
            out.append([(p, sorted(levels[p])) for p in sorted(levels, reverse=True)])
    return out


def priority_lateness_s(jobs: Iterable[ShoeJob], done: Mapping[str, float]) -> float:
    """Sum over arrival groups of how long the last higher-priority order finishes after the first
    lower-priority one."""
    jobs = list(jobs)
    finish: dict[str, float] = {}
    for j in jobs:
        if j.shoe_id in done:
            finish[j.order_id] = max(finish.get(j.order_id, 0.0), done[j.shoe_id])
    late = 0.0
    for levels in arrival_groups(jobs):
        for (_, hi), (_, lo) in zip(levels, levels[1:], strict=False):
            hi_end = max((finish[o] for o in hi if o in finish), default=None)
            lo_end = min((finish[o] for o in lo if o in finish), default=None)
            if hi_end is not None and lo_end is not None:
                late += max(0.0, hi_end - lo_end)
    return late


def evaluate_terms(jobs: Iterable[ShoeJob], done: Mapping[str, float], origin_s: float, end_s: float,
                   overflow_s: float, w: Weights, unfinished_penalty_s: float = 0.0) -> dict[str, float]:
    """J's terms for a timetable, each weighted (their sum is J): `done` shoe -> finish time, `end_s` its
    last operation's end."""
    jobs = list(jobs)
    fw = order_weights(jobs, w)
    total = sum(fw.values()) or 1.0
    arrival: dict[str, float] = {}
    finish: dict[str, float] = {}
    for j in jobs:
        arrival[j.order_id] = min(arrival.get(j.order_id, j.arrival_s), j.arrival_s)
        f = done.get(j.shoe_id, end_s + unfinished_penalty_s)
        finish[j.order_id] = max(finish.get(j.order_id, f), f)
    due = order_due(jobs)
    late = sum(max(0.0, finish[o] - d) for o, d in due.items() if o in finish)
    return {"makespan": w.makespan * total * (end_s - origin_s),
            "flow": sum(fw[o] * (finish[o] - arrival[o]) for o in finish),
            "over_limit": w.over_limit * total * overflow_s,
            "tardiness": w.tardiness * total * late,
            "priority": w.priority * total * priority_lateness_s(jobs, done)}
