"""Greedy dispatching rules: whenever the robot is free, pick the next task by a rule.

`fifo` is the plain first-come baseline: the shoe that became ready first (arrival or end
of drying), in the order of the orders list, each put into the lowest-numbered free
storage. `edd` is the earliest-due-date baseline: of what can start now, the shoe whose
order is due first (orders without a due date after, first come), puts into the nearest
free storage. The look-ahead rules keep the robot busy and prefer, among what can start now:
priority orders; shoes already in the cell (they free a storage and finish orders);
then new shoes in a chosen order, `spt` (least drying and work first), `lpt` (most
first), `arrival`, `edd` (due first) or `mdd` (the modified due date, for total lateness: the
larger of the due date and the earliest the shoe could finish if started now, smallest first).
`gspt` (guarded SPT) takes least work first, except that a shoe whose slack to its due date is
under a guard (`gspt:600`, seconds) goes first by its due date; `atc` is the apparent tardiness
cost (`atc:2`, its look-ahead k). The `fill-` variants
start new shoes that need a storage while one is free and keep shoes that need none for when the
storages are full. A normal
order does not finish before a priority order that arrived with it: its last task waits.
Puts go to the nearest free storage. The rules are the dispatcher's fallback and the
optimiser's starting points.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

from plant_bridge.scheduler.durations import CellDurations
from plant_bridge.scheduler.objective import order_due
from plant_bridge.scheduler.state import CellSnapshot, Task
from plant_bridge.scheduler.timeline import Timeline, lowest_storage, nearest_storage

__all__ = ["RULES", "BASELINES", "Ranker", "run_rule", "shoe_order"]

RULES = ("fifo", "edd", "spt", "lpt", "arrival", "mdd", "atc", "fill-spt", "fill-lpt", "fill-edd", "fill-mdd",
         "fill-atc", "gspt", "fill-gspt")
BASELINES = ("fifo", "edd")  # the dispatch rules a plant would run without a look-ahead
_EPS = 1e-6
_LIMIT_MARGIN_S = 60.0  # a held-back shoe is released this long before its drying limit


def shoe_order(snap: CellSnapshot) -> dict[str, int]:
    """Each shoe's rank by arrival, then by its place in the orders list."""
    ranked = sorted(enumerate(snap.shoes), key=lambda p: (p[1].job.arrival_s, p[0]))
    return {s.shoe_id: rank for rank, (_, s) in enumerate(ranked)}


class Ranker:
    """Ranks the tasks that could start next under one rule (smaller key first)."""

    def __init__(self, snap: CellSnapshot, rule: str, *, priority_groups: bool = True) -> None:
        rule, _, param = rule.partition(":")  # "gspt:600": the rule's parameter (guard [s]; atc: k)
        atc_k, guard_s = 2.0, 900.0
        if rule not in RULES:
            raise ValueError(f"unknown rule {rule!r}; known: {', '.join(RULES)}")
        if param:
            if rule.removeprefix("fill-") == "gspt":
                guard_s = float(param)
            elif rule.removeprefix("fill-") == "atc":
                atc_k = float(param)
            else:
                raise ValueError(f"rule {rule!r} takes no parameter")
        self.rule = rule
        self.priority_groups = priority_groups and rule not in BASELINES
        self.fill = rule.startswith("fill-")
        self.order = rule.removeprefix("fill-")
        self.index = shoe_order(snap)
        due = order_due(s.job for s in snap.shoes)
        self.due = {s.shoe_id: due.get(s.job.order_id, math.inf) for s in snap.shoes}
        self.atc_k = atc_k
        self.guard_s = guard_s
        self.remaining: dict[str, list[float]] = {}  # shoe -> remaining drying and work from each task
        self.longest: dict[str, float] = {}  # shoe -> its work and every drying at its limit
        self.group: dict[str, tuple[int, int]] = {}  # shoe -> (arrival group, priority)
        self.ahead: dict[tuple[int, int], set[str]] = {}  # (group, priority) -> its unfinished shoes
        for st in snap.shoes:
            ops = st.job.ops
            per = [sum(ops[i].duration_s for i in t.contacts) + (ops[t.dry_op].duration_s if t.dry_op is not None
                                                               else 0.0) for t in st.tasks()]
            self.remaining[st.shoe_id] = [sum(per[k:]) for k in range(len(per))] + [0.0]
            longest = [sum(ops[i].duration_s for i in t.contacts) + (ops[t.dry_op].max_s or ops[t.dry_op].duration_s
                       if t.dry_op is not None else 0.0) for t in st.tasks()]
            self.longest[st.shoe_id] = sum(longest)
            g = (round(st.job.arrival_s * 10), st.job.priority)
            self.group[st.shoe_id] = g
            self.ahead.setdefault(g, set()).add(st.shoe_id)
        firsts = [r[0] for r in self.remaining.values() if r]
        self.p_mean = max(1.0, sum(firsts) / len(firsts)) if firsts else 1.0  # a shoe's mean work and drying
        self.higher: dict[str, list[set[str]]] = {}  # shoe -> the unfinished shoes it must not finish before
        for sid, (g, p) in self.group.items():
            self.higher[sid] = [shoes for (g2, p2), shoes in self.ahead.items() if g2 == g and p2 > p]

    def finished(self, shoe_id: str) -> None:
        self.ahead[self.group[shoe_id]].discard(shoe_id)

    def reset(self) -> None:
        """Every shoe of the snapshot unfinished again (for another timeline of the same snapshot)."""
        for g, shoes in self.ahead.items():  # in place: `higher` holds these very sets
            shoes.update(sid for sid, group in self.group.items() if group == g)

    def blocked(self, tl: Timeline, task: Task) -> bool:
        """A normal shoe's last task waits for the priority shoes that arrived with it."""
        if not self.priority_groups:
            return False
        sh = tl.shoes[task.shoe]
        if not any(self.higher[task.shoe]):
            return False
        if sh.next == 0 and task.pickup == "transfer":  # not started: would it be done too early even so?
            ahead = max((tl.shoes[h].ready + self.remaining[h][tl.shoes[h].next] for group in self.higher[task.shoe]
                         for h in group), default=0.0)
            return tl.t_robot + self.longest[task.shoe] < ahead
        if sh.next != len(sh.tasks) - 1:
            return False
        if task.pickup == "storage" and task.dry_op is not None and sh.since is not None:
            limit = sh.job.ops[task.dry_op].max_s
            if limit is not None and tl.t_robot >= sh.since + limit - _LIMIT_MARGIN_S:
                return False  # waiting longer would spoil the finish
        return True

    def key(self, tl: Timeline, task: Task) -> tuple[float, ...]:
        sh = tl.shoes[task.shoe]
        if self.rule == "fifo":
            return (sh.ready, self.index[task.shoe])
        start = tl.start_s(task)
        if self.rule == "edd":
            if start > tl.t_robot + _EPS:
                return (1.0, start, self.due[task.shoe], self.index[task.shoe])
            return (0.0, self.due[task.shoe], sh.ready, self.index[task.shoe])
        prio = -float(sh.job.priority)
        if start > tl.t_robot + _EPS:
            return (1.0, start, prio, self.index[task.shoe])
        if task.pickup == "storage":
            return (0.0, prio, 0.0, sh.ready, self.index[task.shoe])
        rem = self.remaining[task.shoe][sh.next]
        if self.order == "spt":
            order = rem
        elif self.order == "lpt":
            order = -rem
        elif self.order == "edd":
            order = self.due[task.shoe]
        elif self.order == "mdd":
            order = max(self.due[task.shoe], start + rem)
        elif self.order == "gspt":  # guarded SPT: least work first, but a shoe short of slack goes by its due date
            slack = self.due[task.shoe] - start - rem
            order = self.due[task.shoe] - 1e9 if slack < self.guard_s else rem
        elif self.order == "atc":  # apparent tardiness cost: short work first, the more so the less slack
            p = max(rem, 1.0)
            slack = max(0.0, self.due[task.shoe] - p - start)
            order = -math.exp(-slack / (self.atc_k * self.p_mean)) / p
        else:
            order = sh.arrival
        klass = 1.0 if not self.fill or task.drop == "storage" else 2.0
        return (0.0, prio, klass, order, self.index[task.shoe])

    def choose(self, tl: Timeline, shoes: Iterable[str]) -> Task | None:
        """The task to start next, or None when nothing can start (all waiting on tools)."""
        best: Task | None = None
        best_key: tuple[float, ...] | None = None
        held_back: Task | None = None
        for sid in shoes:
            task = tl.next_task(sid)
            if task is None or not tl.startable(task):
                continue
            if task.pickup == "robot":
                return task  # the robot holds this shoe: nothing else can come first
            if self.blocked(tl, task):
                held_back = held_back or task
                continue
            k = self.key(tl, task)
            if best_key is None or k < best_key:
                best, best_key = task, k
        return best if best is not None else held_back


def run_rule(snap: CellSnapshot, durations: CellDurations, rule: str, *, record: bool = True,
             priority_groups: bool = True, stop: Callable[[], bool] | None = None) -> Timeline:
    """Dispatch every task of the snapshot by one rule (`name` or `name:parameter`); returns the exact timeline."""
    ranker = Ranker(snap, rule, priority_groups=priority_groups)
    tl = Timeline(snap, durations, record=record)
    picker = lowest_storage if ranker.rule == "fifo" else nearest_storage
    pending = tl.pending()
    while pending:
        if stop is not None and stop():
            break
        task = ranker.choose(tl, pending)
        if task is None:
            break
        tl.append(task, picker=picker)
        if tl.shoes[task.shoe].done is not None:
            pending.remove(task.shoe)
            ranker.finished(task.shoe)
    return tl
