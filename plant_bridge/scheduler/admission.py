"""The order in which the cell takes new shoes in: a day's look-ahead, searched on the exact timeline.

On a loaded day the storages are the bottleneck (18 of 18 full for long stretches, the robot some
57 % busy): a shoe that is in the cell is served as soon as its drying is over, and what decides the
day's lateness and flow time is which waiting order enters when a storage comes free. So the search
works on that decision alone, a ranking of the orders waiting on the line, and leaves the robot's
sequence to a decoder:

- the shoe the robot holds goes on; then, of the shoe in the cell whose drying ended first and the
  best-ranked shoe that has arrived on the line (if a storage is free), the one that was ready first;
  otherwise whatever can start first (a shoe's drying ending, the next arrival). Between the line
  and the cell it is first come, first served; among the waiting orders, the ranking decides;
- both shoes of a pair share their order's rank, so they enter one after the other;
- when priority orders arrived together with normal ones, a normal shoe is held back as the rules
  hold it (`Ranker.blocked`): it does not finish before them;
- every decoded day is the exact `Timeline` (its operations only when asked for), so J
  (`objective.py`) is the look-ahead's own.

`improve_admission` starts from the rankings of `initial_rankings`, keeps the best, and moves one
order at a time: an order that is late is pulled ahead (drawn in proportion to its lateness), another
order is moved a few places either way, and a move is kept when it lowers J (first improvement).
J's lateness term is what makes a loaded day hard: weighed in full from the start, every move that
makes anyone a second later is refused, and the search stalls at the first ranking that keeps the
promises, whatever its flow. So the search weighs a second of lateness `START_WEIGHT` seconds of
(weighted) flow at first and grows the weight geometrically to J's own over `CONTINUATION_SHARE`
of the budget (a continuation, as a penalty method's): it settles the flow while lateness is cheap,
then squeezes the lateness out. The best ranking by J itself is what it returns. A decode costs
about 4 ms for a day of 150 shoes (`Timeline`'s unrecorded path, with its per-task figures cached
across decodes), so a day's 9 s try some 1,500 to 2,500 rankings.
"""

from __future__ import annotations

import heapq
import math
import random
import threading
import time
from collections.abc import Callable, Mapping, Sequence

from plant_bridge.scheduler.durations import CellDurations
from plant_bridge.scheduler.objective import Weights, arrival_groups, order_due, order_finish, order_weights
from plant_bridge.scheduler.rules import Ranker
from plant_bridge.scheduler.state import CellSnapshot, Task
from plant_bridge.scheduler.timeline import Timeline, _Static

__all__ = ["AdmissionDecoder", "improve_admission", "initial_rankings"]

_EPS = 1e-6
REACH = 8  # a random move: this many places either way at most
PULL = 12  # a late order moves ahead this many places at most
PULL_SHARE = 0.3  # of the moves: a late order ahead
START_WEIGHT = 5.0  # what a second of lateness weighs at the search's start, in seconds of (weighted) flow
CONTINUATION_SHARE = 0.8  # of the budget, over which the lateness weight grows to J's own
GUARDS_S = (300.0, 600.0, 900.0)  # the guarded rankings' slack thresholds [s]
Terms = Callable[[Timeline, Weights], Mapping[str, float]]


class AdmissionDecoder:
    """Decodes a ranking of the waiting orders into the exact timeline of the snapshot's day."""

    def __init__(self, snap: CellSnapshot, durations: CellDurations) -> None:
        self.snap, self.d = snap, durations
        self.statics: dict[Task, _Static] = {}
        self.index = {s.shoe_id: i for i, s in enumerate(snap.shoes)}
        self.order_of = {s.shoe_id: s.job.order_id for s in snap.shoes}
        self.new: list[str] = []  # shoes still on the line, their first visit not begun
        for s in snap.shoes:
            tasks = s.tasks()
            if tasks and s.next_visit == 0 and s.storage is None and not s.held and tasks[0].pickup == "transfer":
                self.new.append(s.shoe_id)
        seen: dict[str, None] = {}
        for sid in sorted(self.new, key=lambda x: (self.snap.shoes[self.index[x]].ready_s, self.index[x])):
            seen.setdefault(self.order_of[sid], None)
        self.orders: list[str] = list(seen)  # the waiting orders, by arrival
        waiting = set(self.new)
        self.all_stored = all(s.tasks()[0].drop == "storage" for s in snap.shoes if s.shoe_id in waiting)
        # a normal shoe does not finish before a priority shoe that arrived with it (the rules' hold-back)
        self.ranker = Ranker(snap, "arrival") if arrival_groups(s.job for s in snap.shoes) else None

    def decode(self, ranking: Sequence[str], *, record: bool = False) -> Timeline:
        """The exact timeline with the waiting orders entering in `ranking`'s order (orders it leaves
        out come after, by arrival)."""
        rank = {o: i for i, o in enumerate(ranking)}
        tail = len(rank)
        tl = Timeline(self.snap, self.d, record=record, statics=self.statics)
        shoes, index, order_of = tl.shoes, self.index, self.order_of

        def key(sid: str) -> tuple[int, int]:
            return (rank.get(order_of[sid], tail), index[sid])

        waiting = sorted(self.new, key=lambda sid: (shoes[sid].ready, key(sid)))  # on the line, not arrived yet
        wi = 0
        arrived: list[tuple[tuple[int, int], str]] = []  # on the line and arrived, by rank
        new = set(self.new)
        incell: list[tuple[float, tuple[int, int], str]] = []  # by the end of their drying
        held: Task | None = None
        for sid in tl.pending():
            if sid not in new:
                task = tl.next_task(sid)
                if task is not None and task.pickup == "robot":
                    held = task
                else:
                    incell.append((shoes[sid].ready, key(sid), sid))
        heapq.heapify(incell)
        ranker = self.ranker
        if ranker is not None:
            ranker.reset()
        blocked = (lambda task: ranker.blocked(tl, task)) if ranker is not None else None
        while True:
            t = tl.t_robot
            while wi < len(waiting) and shoes[waiting[wi]].ready <= t + _EPS:
                heapq.heappush(arrived, (key(waiting[wi]), waiting[wi]))
                wi += 1
            best, held = held, None
            if best is None:
                later, held_back = self._first_ready(tl, incell, blocked)  # the cell's shoe whose drying ends first
                entering = self._entering(tl, arrived, by_rank=True, blocked=blocked)  # the best-ranked arrived
                if later is not None and tl.start_s(later) <= t + _EPS and (
                        entering is None or shoes[later.shoe].ready <= shoes[entering.shoe].ready):
                    best, later = later, None
                elif entering is not None:
                    best = entering
                else:  # nothing can start now: the next arrival, if it comes before that drying ends
                    cand = self._entering(tl, [(key(s), s) for s in waiting[wi:]], by_rank=False, blocked=blocked)
                    if cand is not None and (later is None or shoes[cand.shoe].ready < tl.start_s(later) - _EPS):
                        best = cand
                    else:
                        best, later = later, None
                if later is not None:
                    heapq.heappush(incell, (shoes[later.shoe].ready, key(later.shoe), later.shoe))
                if best is None and held_back is not None:  # only held-back shoes are left: they go on
                    best = held_back
                    incell = [e for e in incell if e[2] != best.shoe]
                    heapq.heapify(incell)
            if best is None:
                break
            sid = best.shoe
            tl.append(best)
            if sid in new:
                new.discard(sid)
                if arrived and arrived[0][1] == sid:
                    heapq.heappop(arrived)
                elif sid in waiting[wi:]:
                    waiting.remove(sid)
                else:
                    arrived = [e for e in arrived if e[1] != sid]
                    heapq.heapify(arrived)
            if shoes[sid].done is not None and ranker is not None:
                ranker.finished(sid)
            if shoes[sid].done is None:
                task = tl.next_task(sid)
                if task is not None and task.pickup == "robot":
                    held = task
                else:
                    heapq.heappush(incell, (shoes[sid].ready, key(sid), sid))
        return tl

    @staticmethod
    def _first_ready(tl: Timeline, incell: list[tuple[float, tuple[int, int], str]],
                     blocked: Callable[[Task], bool] | None) -> tuple[Task | None, Task | None]:
        """Pops the shoe of the cell whose drying ends first among those that can go on (a put needs a
        storage, a contact its tool) and are not held back; the others stay in the heap. Also the first
        held-back one (left in the heap)."""
        aside = []
        found: Task | None = None
        held_back: Task | None = None
        while incell:
            entry = heapq.heappop(incell)
            task = tl.next_task(entry[2])
            if task is not None and tl.startable(task):
                if blocked is None or not blocked(task):
                    found = task
                    break
                held_back = held_back or task
            aside.append(entry)
        for entry in aside:
            heapq.heappush(incell, entry)
        return found, held_back

    def _entering(self, tl: Timeline, queue: list[tuple[tuple[int, int], str]], *, by_rank: bool,
                  blocked: Callable[[Task], bool] | None = None) -> Task | None:
        """The first shoe of `queue` (a heap by rank, or a list in the line's order) that can enter now
        and is not held back."""
        if not queue:
            return None
        free = any(n not in tl.held for n in tl.available)
        if not free and self.all_stored:
            return None  # every waiting shoe's first visit ends in a storage, and none is free
        first = queue[0][1]
        task = tl.next_task(first)
        if task is not None and tl.startable(task) and (blocked is None or not blocked(task)):
            return task
        for _, sid in sorted(queue)[1:] if by_rank else queue[1:]:
            task = tl.next_task(sid)
            if task is not None and tl.startable(task) and (blocked is None or not blocked(task)):
                return task
        return None


def initial_rankings(decoder: AdmissionDecoder) -> dict[str, list[str]]:
    """The starting rankings: by due date, by arrival, by least slack (due less the order's least time in
    the cell), by least time in the cell, and by arrival except that an order whose slack is under a guard
    (`GUARDS_S`) goes ahead by its slack; orders without a due date after, by arrival. When priority orders
    arrived together with normal ones, also priority first (then by due date)."""
    snap = decoder.snap
    due = order_due(s.job for s in snap.shoes)
    remaining = (decoder.ranker or Ranker(snap, "arrival")).remaining  # a shoe's work and drying, from each task on
    work: dict[str, float] = {}
    for s in snap.shoes:
        work[s.job.order_id] = max(work.get(s.job.order_id, 0.0), remaining[s.shoe_id][0])
    arrival = {o: i for i, o in enumerate(decoder.orders)}
    first: dict[str, float] = {}
    priority: dict[str, int] = {}
    for s in snap.shoes:
        first[s.job.order_id] = min(first.get(s.job.order_id, s.ready_s), s.ready_s)
        priority[s.job.order_id] = max(priority.get(s.job.order_id, s.job.priority), s.job.priority)
    out = {
        "due": sorted(decoder.orders, key=lambda o: (due.get(o, math.inf), arrival[o])),
        "arrival": list(decoder.orders),
        "slack": sorted(decoder.orders, key=lambda o: (due.get(o, math.inf) - work[o], arrival[o])),
        "work": sorted(decoder.orders, key=lambda o: (work[o], arrival[o])),
    }
    if decoder.ranker is not None:  # priority orders came with normal ones: theirs first, as the rules do
        out["priority"] = sorted(decoder.orders, key=lambda o: (-priority[o], due.get(o, math.inf), arrival[o]))
    for g in GUARDS_S:  # arrival order, but an order short of slack goes ahead by its slack
        out[f"guard {g:g}"] = sorted(decoder.orders, key=lambda o: (
            due.get(o, math.inf) - work[o] - g if due.get(o, math.inf) - work[o] - first[o] < g else first[o],
            arrival[o]))
    return out


def improve_admission(snap: CellSnapshot, durations: CellDurations, weights: Weights, *, deadline: float,
                      terms: Terms, stop: threading.Event | None = None, seed: int = 0, reach: int = REACH,
                      pull: int = PULL, pull_share: float = PULL_SHARE, start_weight: float = START_WEIGHT,
                      max_rankings: int | None = None,
                      on_better: Callable[[Timeline, float], None] | None = None) -> tuple[Timeline, float, dict]:
    """The best exact timeline found by ranking the waiting orders before `deadline`
    (time.perf_counter()) or `max_rankings` decodes, its J, and counts; the timeline records its
    operations. `terms` gives J's weighted terms of a timeline (`lookahead.score_terms`). The lateness
    weight grows with whichever budget is spent faster, so a search bounded by `max_rankings` alone (a
    far deadline) is the same on every machine."""
    t0 = time.perf_counter()
    decoder = AdmissionDecoder(snap, durations)
    rng = random.Random(seed)
    jobs = [s.job for s in snap.shoes]
    due = order_due(jobs)
    total_w = sum(order_weights(jobs, weights).values()) or 1.0
    # the share of J's lateness term the search sees: start_weight / (J's own weight) at first, all of it
    # from CONTINUATION_SHARE of the budget on
    first_share = min(1.0, start_weight / (weights.tardiness * total_w)) if weights.tardiness > 0 else 1.0
    span = max(1e-3, CONTINUATION_SHARE * (deadline - t0))
    counts = {"rankings_tried": 0, "rankings_kept": 0, "start": ""}

    def share() -> float:
        spent = (time.perf_counter() - t0) / span
        if max_rankings:
            spent = max(spent, counts["rankings_tried"] / (CONTINUATION_SHARE * max_rankings))
        return first_share ** max(0.0, 1.0 - spent)

    def lateness(tl: Timeline) -> dict[str, float]:
        finish = order_finish(jobs, {sid: sh.done for sid, sh in tl.shoes.items() if sh.done is not None})
        return {o: finish[o] - d for o, d in due.items() if o in finish and finish[o] > d and o in waiting}

    def judge(ranking: list[str]) -> tuple[Timeline, float, float, float] | None:
        """The ranking's timeline, J, J less its lateness term, and that term (None: a shoe is left over)."""
        tl = decoder.decode(ranking)
        counts["rankings_tried"] += 1
        if tl.pending():
            return None
        t = terms(tl, weights)
        j = sum(t.values())
        return tl, j, j - t["tardiness"], t["tardiness"]

    waiting = set(decoder.orders)
    cur: tuple[list[str], float, float] | None = None  # (ranking, J less its lateness, lateness term)
    best: tuple[float, list[str]] = (math.inf, [])
    for name, ranking in initial_rankings(decoder).items():
        judged = judge(ranking)
        if judged is None:
            continue
        tl, j, rest, tard = judged
        if cur is None or rest + first_share * tard < cur[1] + first_share * cur[2]:
            cur, counts["start"] = (ranking, rest, tard), name
        if j < best[0]:
            best = (j, ranking)
    if cur is None:  # no ranking gets every shoe through (a tool out of service): nothing to improve
        return decoder.decode(decoder.orders, record=True), math.inf, counts
    place = {o: i for i, o in enumerate(cur[0])}
    late = lateness(decoder.decode(cur[0]))
    n = len(cur[0])
    while n > 1 and time.perf_counter() < deadline and not (stop is not None and stop.is_set()) and (
            max_rankings is None or counts["rankings_tried"] < max_rankings):
        cand = list(cur[0])
        if late and rng.random() < pull_share:  # a late order ahead, drawn by its lateness
            o = rng.choices(list(late), weights=list(late.values()))[0]
            p = place[o]
            q = max(0, p - rng.randint(1, pull))
        else:  # any order a few places either way
            p = rng.randrange(n)
            q = min(n - 1, max(0, p + rng.randint(-reach, reach)))
        if q == p:
            continue
        cand.insert(q, cand.pop(p))
        judged = judge(cand)
        if judged is None:
            continue
        tl, j, rest, tard = judged
        a = share()
        if rest + a * tard < cur[1] + a * cur[2] - 1e-6:
            cur = (cand, rest, tard)
            place = {o: i for i, o in enumerate(cand)}
            late = lateness(tl)
            counts["rankings_kept"] += 1
            if j < best[0] - 1e-6:
                best = (j, cand)
                if on_better is not None:
                    on_better(tl, j)
    final = decoder.decode(best[1], record=True)
    return final, best[0], counts
