"""The day's look-ahead (`plant_bridge.scheduler.admission`) and the timeline's unrecorded path.

Oracles: the recorded timeline (`Timeline.visit_ops`, the operations one by one) for the unrecorded
path that the searches use; the schedule validator (`validate`, its own reading of every constraint)
for every decoded day; the operations' own start times for the order in which the ranking lets
shoes in; and the issue's aim against the dispatch rules fifo and edd, judged by the lateness and
flow recomputed from the schedule (`study.lateness`, `Schedule.mean_flow_s`), not by J. The search
is bounded by a number of decodes, not by time, so it is the same on every machine.
"""

from __future__ import annotations

import dataclasses
import random
import time

import pytest

from plant_bridge.scheduler import (
    CellDurations,
    Dispatcher,
    arrivals,
    jobs_from_orders,
    library_resolver,
    run_dispatcher,
    validate,
)
from plant_bridge.scheduler.admission import AdmissionDecoder, improve_admission, initial_rankings
from plant_bridge.scheduler.day import day_orders, load_day_mix
from plant_bridge.scheduler.lookahead import CPSAT_MAX_TASKS, optimise, schedule, score, score_terms
from plant_bridge.scheduler.objective import DEFAULT_WEIGHTS
from plant_bridge.scheduler.result import Schedule
from plant_bridge.scheduler.rules import RULES, run_rule
from plant_bridge.scheduler.samples import sample_jobs
from plant_bridge.scheduler.state import CellSnapshot
from plant_bridge.scheduler.study import lateness
from plant_bridge.scheduler.timeline import Timeline
from twin.cell import default_config_dir, load_cell

CELL = load_cell()
D = CellDurations(CELL)
# the bench's loaded day (bench/schedule.py): 80 shoes/h for 2 h, promises 0.4 h (rush 0.375 h) + up to 0.25 h
LOADED = {"shoes_per_hour": 80.0, "hours": 2.0, "normal_h": 0.4, "rush_h": 0.375, "spread_h": 0.25}


def _day(seed: int, **over: float) -> list:
    mix = load_day_mix(default_config_dir(), CELL).with_(seed=seed, **{**LOADED, **over})
    return jobs_from_orders(day_orders(mix), CELL, library_resolver(CELL), D)


@pytest.fixture(scope="module")
def loaded() -> dict[int, list]:
    return {seed: _day(seed) for seed in (2, 3)}


def _state(tl: Timeline) -> tuple:
    return (tl.sequence, tl.storage_of, {k: (s.done, s.ready, s.storage) for k, s in tl.shoes.items()},
            tl.overflow_s, tl.over_limit, tl.t_robot, tl.loc, dict(tl.tool_last))


@pytest.mark.parametrize("storages", [18, 6])
def test_the_unrecorded_timeline_is_the_recorded_one(loaded: dict[int, list], storages: int) -> None:
    snap = CellSnapshot.initial(loaded[2], range(1, storages + 1))
    tasks = {t.key: t for s in snap.shoes for t in s.tasks()}
    statics: dict = {}  # shared across timelines, as the search shares them

    for rule in RULES:
        rec = run_rule(snap, D, rule)
        assert _state(run_rule(snap, D, rule, record=False)) == _state(rec), rule
        for _ in range(2):  # the second pass reads the cached figures
            tl = Timeline(snap, D, record=False, statics=statics)
            for key in rec.sequence:
                tl.append(tasks[key], rec.storage_of.get(key))
            assert _state(tl) == _state(rec), rule


def test_the_unrecorded_timeline_counts_waits_past_the_limits_as_the_recorded_one() -> None:
    snap = CellSnapshot.initial(_day(7, hours=0.5, shoes_per_hour=30.0), range(1, 19))  # storages to spare
    tasks = {t.key: t for s in snap.shoes for t in s.tasks()}
    order = run_rule(snap, D, "edd").sequence
    shoe = next(s.shoe_id for s in snap.shoes if len(s.tasks()) == 3)
    late = [i for i, k in enumerate(order) if k[0] == shoe][1:]  # fetched from its storage at the end of the day
    sequence = [k for i, k in enumerate(order) if i not in late] + [order[i] for i in late]
    rec, fast = Timeline(snap, D), Timeline(snap, D, record=False)
    for key in sequence:
        for tl in (rec, fast):
            tl.append(tasks[key])
    assert rec.over_limit >= 1 and rec.overflow_s > 0.0
    assert _state(fast) == _state(rec)


def test_every_decoded_day_is_valid(loaded: dict[int, list]) -> None:
    jobs = loaded[3]
    snap = CellSnapshot.initial(jobs, range(1, 19))
    dec = AdmissionDecoder(snap, D)
    rng = random.Random(5)
    rankings = list(initial_rankings(dec).values())
    for _ in range(3):
        shuffled = list(dec.orders)
        rng.shuffle(shuffled)
        rankings.append(shuffled)
    for ranking in rankings:
        tl = dec.decode(ranking, record=True)
        assert not tl.pending()
        s = Schedule.from_timeline(tl, jobs, "optimised", {})
        assert validate(s, jobs, CELL, check_max_wait=False) == []
        assert _state(dec.decode(ranking)) == _state(tl)  # recorded or not, the same day


def test_the_ranking_decides_which_waiting_order_enters_first() -> None:
    jobs = _day(7, hours=0.5, shoes_per_hour=60.0)
    t0 = min(j.arrival_s for j in jobs)
    jobs = [dataclasses.replace(j, arrival_s=t0, priority=0) for j in jobs]  # every order waits at once (no rush
    # order among them: a rush order's batch-mates are held back, see the test below)
    snap = CellSnapshot.initial(jobs, range(1, 19))
    dec = AdmissionDecoder(snap, D)
    ranking = list(reversed(dec.orders))
    random.Random(1).shuffle(ranking)
    s = Schedule.from_timeline(dec.decode(ranking, record=True), jobs, "optimised", {})
    first_take = {}
    for op in sorted(s.operations, key=lambda o: o.start_s):
        if op.step == "take" and op.visit == 0:
            first_take.setdefault(op.shoe_id, op.start_s)
    order_of = {j.shoe_id: j.order_id for j in jobs}
    entered = [order_of[sid] for sid in sorted(first_take, key=first_take.get)]
    # both shoes of a pair enter one after the other, and the orders enter in the ranking's order
    assert entered == [o for o in ranking for _ in range(sum(1 for j in jobs if j.order_id == o))]


@pytest.mark.parametrize("seed", [2, 3])
def test_the_search_beats_both_dispatch_rules_on_a_loaded_day(loaded: dict[int, list], seed: int) -> None:
    jobs = loaded[seed]
    snap = CellSnapshot.initial(jobs, range(1, 19))
    rules = {}
    for rule in ("fifo", "edd"):
        s = schedule(jobs, CELL, rule, durations=D)
        rules[rule] = (lateness(jobs, s.done_s).total_s, s.mean_flow_s)
    best_late = min(late for late, _ in rules.values())
    best_flow = min(flow for _, flow in rules.values())
    assert best_late > 60.0, "a loaded day: the rules make orders late, else the aim proves little"
    tl, j, counts = improve_admission(snap, D, DEFAULT_WEIGHTS, deadline=time.perf_counter() + 1e6,
                                      terms=score_terms, max_rankings=600)
    assert counts["rankings_tried"] == 600 and j == pytest.approx(score(tl, DEFAULT_WEIGHTS))
    s = Schedule.from_timeline(tl, jobs, "optimised", {})
    assert validate(s, jobs, CELL, check_max_wait=False) == []
    late = lateness(jobs, s.done_s).total_s
    assert late <= 0.7 * best_late, (late, rules)
    assert s.mean_flow_s <= best_flow, (s.mean_flow_s, rules)


def test_the_day_schedule_uses_the_admission_search_and_is_never_worse_than_a_rule(loaded: dict[int, list]) -> None:
    jobs = loaded[2]
    snap = CellSnapshot.initial(jobs, range(1, 19))
    s = schedule(jobs, CELL, "optimised", time_limit_s=1.0, durations=D)
    assert s.solver["source"].startswith("admission search from")
    assert s.solver["search"]["rankings_tried"] > len(initial_rankings(AdmissionDecoder(snap, D)))
    for rule in ("fifo", "edd"):
        assert s.solver["objective"] <= schedule(jobs, CELL, rule, durations=D).solver["objective"] + 1e-3


def test_a_mid_day_snapshot_is_planned_by_the_admission_search_and_the_day_stays_valid() -> None:
    """The running cell's look-ahead when the MES sends 144 shoes within a quarter of an hour: the cell runs
    (first come) until every order is in, then the look-ahead plans the rest from that snapshot, with shoes
    drying in storages and the rest on the line. What was done and what is planned make one valid day."""
    jobs = _day(2, hours=0.25, shoes_per_hour=640.0)
    for events in range(40, 400, 20):
        disp = Dispatcher(CELL, D, "fifo", background=False)
        r = run_dispatcher(disp, arrivals(jobs), max_events=events)
        if len(r.schedule.jobs) == len(jobs):
            break
    now = max(o.end_s for o in r.schedule.operations)
    snap = disp.snapshot(now)
    assert any(s.storage is not None for s in snap.shoes) and len(snap.tasks()) > CPSAT_MAX_TASKS
    plan = optimise(snap, D, time_limit_s=1.5)
    assert plan.source.startswith("admission search"), plan.source
    ops = (*r.schedule.operations, *plan.timeline.ops)
    done = {o.shoe_id: o.end_s for o in ops if o.step == "put" and o.storage is None}
    day = Schedule(ops, tuple(jobs), min(j.arrival_s for j in jobs), "optimised", done, ())
    assert len(done) == len(jobs)
    assert validate(day, jobs, CELL, check_max_wait=False) == []


def test_a_normal_order_does_not_finish_before_the_priority_orders_that_arrived_with_it() -> None:
    jobs = sample_jobs(CELL, 10, seed=10, durations=D)  # a batch: every order at once, some of them rush
    assert {j.priority for j in jobs} == {0, 1} and len({j.arrival_s for j in jobs}) == 1
    snap = CellSnapshot.initial(jobs, range(1, 19))
    dec = AdmissionDecoder(snap, D)

    def finish(tl: Timeline) -> dict[int, tuple[float, float]]:  # priority -> (first, last) order finish
        done: dict[str, float] = {}
        for j in jobs:
            done[j.order_id] = max(done.get(j.order_id, 0.0), tl.shoes[j.shoe_id].done)
        prio = {j.order_id: j.priority for j in jobs}
        return {p: (min(t for o, t in done.items() if prio[o] == p), max(t for o, t in done.items() if prio[o] == p))
                for p in (0, 1)}

    ranking = initial_rankings(dec)["priority"]
    held = finish(dec.decode(ranking))
    assert held[1][1] <= held[0][0], held  # the last rush order is done before the first normal one
    dec.ranker = None  # without the hold-back a quick normal pair finishes first: the check above is not idle
    free = finish(dec.decode(ranking))
    assert free[1][1] > free[0][0], free
