"""Local search on the robot's order, judged by the exact timeline: the look-ahead for a whole day.

CP-SAT proves and improves small look-aheads (the running cell's window of some 40 shoes); on a
day of hundreds of shoes its model no longer beats the rules in seconds. There the look-ahead
moves single visits in the best order found and keeps a move when the exact `Timeline` (a replay
costs some 10 ms for 500 visits) gives a smaller J:

- a late order's visit is pulled earlier (an order drawn in proportion to its lateness), by up to
  `pull` places, never before its own shoe's previous visit;
- otherwise a visit drawn at random moves a few places either way (the flow time's share).

Only improvements are kept (first improvement); the search stops at its deadline or when told.
"""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Callable, Sequence

from plant_bridge.scheduler.durations import CellDurations
from plant_bridge.scheduler.objective import Weights, order_due, order_finish
from plant_bridge.scheduler.state import CellSnapshot
from plant_bridge.scheduler.timeline import Timeline

__all__ = ["improve_order"]

Replay = Callable[[Sequence[tuple[str, int]]], Timeline]


def improve_order(snap: CellSnapshot, durations: CellDurations, start: Timeline, weights: Weights, *,
                  deadline: float, score: Callable[[Timeline, Weights], float], replay: Replay,
                  stop: threading.Event | None = None, seed: int = 0, pull: int = 25,
                  on_better: Callable[[Timeline, float], None] | None = None) -> tuple[Timeline, float, dict]:
    """The best timeline found from `start` before `deadline` (time.perf_counter()), its J and counts."""
    rng = random.Random(seed)
    jobs = [s.job for s in snap.shoes]
    order_of = {j.shoe_id: j.order_id for j in jobs}
    due = order_due(jobs)
    best_tl, best_j = start, score(start, weights)
    order = list(start.sequence)
    tried = kept = 0

    def lateness(tl: Timeline) -> dict[str, float]:
        finish = order_finish(jobs, {sid: sh.done for sid, sh in tl.shoes.items() if sh.done is not None})
        return {o: finish[o] - d for o, d in due.items() if o in finish and finish[o] > d}

    late = lateness(best_tl)  # of the best order: it changes only when a move is kept
    while time.perf_counter() < deadline and not (stop is not None and stop.is_set()) and len(order) > 1:
        tried += 1
        cand = list(order)
        if late and rng.random() < 0.8:
            o = rng.choices(list(late), weights=list(late.values()))[0]
            p = rng.choice([i for i, k in enumerate(cand) if order_of.get(k[0]) == o])
            key = cand[p]
            prev = max((i for i in range(p) if cand[i][0] == key[0]), default=-1)
            q = max(prev + 1, p - rng.randint(1, pull))
        else:
            p = rng.randrange(len(cand))
            key = cand[p]
            prev = max((i for i in range(p) if cand[i][0] == key[0]), default=-1)
            nxt = min((i for i in range(p + 1, len(cand)) if cand[i][0] == key[0]), default=len(cand))
            q = rng.randint(max(prev + 1, p - 10), min(nxt - 1, p + 10))
        if q == p:
            continue
        cand.pop(p)
        cand.insert(q, key)
        tl = replay(cand)
        if tl.pending():
            continue  # a move that leaves a shoe unscheduled (no storage when its put came) is no better
        j = score(tl, weights)
        if j < best_j - 1e-6:
            best_tl, best_j, order = tl, j, list(tl.sequence)
            late = lateness(tl)
            kept += 1
            if on_better is not None:
                on_better(tl, j)
    return best_tl, best_j, {"moves_tried": tried, "moves_kept": kept}
