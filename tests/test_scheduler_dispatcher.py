"""The running service's dispatcher against the simulated cell: batches, a rush order, a machine on
Hold and back (with a shoe parked mid-visit), a storage out of service, and its refusals."""

from __future__ import annotations

import dataclasses
import time

import pytest

from plant_bridge.scheduler import (
    BadEvent,
    CellDurations,
    Dispatcher,
    Event,
    ShoeInCell,
    UnknownShoe,
    arrivals,
    run_dispatcher,
    validate,
)
from plant_bridge.scheduler.samples import sample_jobs
from twin.cell import load_cell

CELL = load_cell()
D = CellDurations(CELL)
BRUSHES = ("hard-brush", "soft-brush")


def dispatcher(policy: str = "optimised", **kw: object) -> Dispatcher:
    return Dispatcher(CELL, D, policy, background=False, time_limit_s=0.25, workers=2, **kw)  # type: ignore[arg-type]


def order_done(result, jobs) -> dict[str, float]:  # noqa: ANN001
    done: dict[str, float] = {}
    for j in jobs:
        done[j.order_id] = max(done.get(j.order_id, 0.0), result.schedule.done_s[j.shoe_id])
    return done


@pytest.mark.parametrize("policy", ["fifo", "optimised"])
def test_a_batch_runs_to_the_end_and_validates(policy: str) -> None:
    jobs = sample_jobs(CELL, 5, 1, durations=D)
    r = run_dispatcher(dispatcher(policy), arrivals(jobs))
    assert r.stuck == []
    assert validate(r.schedule, jobs, CELL) == []
    assert len(r.decisions_s) >= 3 * len(jobs)
    sources = {a.source for a in r.actions}
    assert sources == ({"rule"} if policy == "fifo" else {"plan"})


def test_the_dispatcher_follows_its_plan_exactly_in_a_deterministic_cell() -> None:
    jobs = sample_jobs(CELL, 4, 2, durations=D)
    disp = dispatcher()
    r = run_dispatcher(disp, arrivals(jobs))
    ahead = [(a.shoe_id, a.visit) for a in r.actions]
    assert len(r.solves) == 1  # one event (the batch) and nothing that changes the plan
    assert disp.plan is not None and ahead == list(disp.plan.order)


def test_jittered_durations_still_give_a_valid_run() -> None:
    jobs = sample_jobs(CELL, 4, 3, durations=D, arrival_window_s=400.0)
    r = run_dispatcher(dispatcher(), arrivals(jobs), jitter=0.2, seed=5)
    assert r.stuck == [] and validate(r.schedule, jobs, CELL, check_max_wait=False) == []


def test_a_rush_order_overtakes_the_normal_orders_before_it() -> None:
    normal = sample_jobs(CELL, 12, 4, durations=D, rush_fraction=0.0)  # enough to fill the storages
    rush = [dataclasses.replace(j, shoe_id=j.shoe_id.replace("ORD", "RUSH"), order_id="RUSH-1", priority=2,
                                arrival_s=150.0) for j in sample_jobs(CELL, 1, 4, durations=D, rush_fraction=0.0)]
    jobs = normal + rush
    flows = {}
    for policy in ("fifo", "optimised"):
        r = run_dispatcher(dispatcher(policy), arrivals(jobs))
        assert r.stuck == [] and validate(r.schedule, jobs, CELL) == []
        done = order_done(r, jobs)
        flows[policy] = done["RUSH-1"] - 150.0
        if policy == "optimised":
            assert sum(done[o] > done["RUSH-1"] for o in {j.order_id for j in normal}) >= 3
    assert flows["optimised"] < flows["fifo"]


def test_a_machine_on_hold_and_back_loses_no_shoe() -> None:
    jobs = sample_jobs(CELL, 6, 5, durations=D)
    t_hold, t_back = 400.0, 1000.0
    events = [*arrivals(jobs), Event(t_hold, "machine", name="brushing-machine", available=False),
              Event(t_back, "machine", name="brushing-machine", available=True)]
    for policy in ("fifo", "optimised"):
        r = run_dispatcher(dispatcher(policy), events)
        assert r.stuck == [], policy
        assert validate(r.schedule, jobs, CELL, check_max_wait=False) == [], policy
        started = [o.start_s for o in r.schedule.operations if o.tool in BRUSHES and o.step != "setup"]
        assert started and not any(t_hold <= t < t_back for t in started), policy


def test_a_shoe_on_its_way_to_a_machine_that_goes_on_hold_is_parked_and_resumed() -> None:
    jobs = sample_jobs(CELL, 4, 6, durations=D, plans=["classic-gloss"], rush_fraction=0.0)
    dry = run_dispatcher(dispatcher(), arrivals(jobs))
    brush = next(o for o in sorted(dry.schedule.operations, key=lambda o: o.start_s) if o.step == "brush")
    t_hold = brush.start_s + 0.5 * (brush.end_s - brush.start_s)  # during the brushing, before the spray
    t_back = t_hold + 300.0
    events = [*arrivals(jobs), Event(t_hold, "machine", name="spray-cabin", available=False),
              Event(t_back, "machine", name="spray-cabin", available=True)]
    r = run_dispatcher(dispatcher(), events)
    parks = [a for a in r.actions if a.kind == "park"]
    assert len(parks) == 1 and parks[0].shoe_id == brush.shoe_id
    assert r.stuck == []
    assert validate(r.schedule, jobs, CELL, tool_downtime={"spray-gun": [(t_hold, t_back)]},
                    check_max_wait=False) == []
    spray = [o for o in r.schedule.operations if o.shoe_id == brush.shoe_id and o.step == "spray"]
    assert len(spray) == 1 and spray[0].start_s >= t_back  # sprayed once, after the Hold
    assert any(o.step == "wait" and o.shoe_id == brush.shoe_id for o in r.schedule.operations)


def test_a_storage_out_of_service_gets_no_more_shoes() -> None:
    jobs = sample_jobs(CELL, 6, 7, durations=D)
    first = run_dispatcher(dispatcher(), arrivals(jobs))
    puts = [o for o in first.schedule.operations if o.step == "put" and o.storage is not None]
    busiest = max(range(1, 19), key=lambda n: sum(o.storage == n for o in puts))
    t_off = 200.0
    r = run_dispatcher(dispatcher(), [*arrivals(jobs), Event(t_off, "storage", storage=busiest, available=False)])
    assert r.stuck == [] and validate(r.schedule, jobs, CELL) == []
    late_puts = [o for o in r.schedule.operations if o.step == "put" and o.storage == busiest and o.start_s >= t_off]
    assert late_puts == []


def test_a_removed_shoe_is_never_started() -> None:
    jobs = sample_jobs(CELL, 3, 8, durations=D, arrival_window_s=600.0)
    gone = jobs[-1].shoe_id
    r = run_dispatcher(dispatcher(), [*arrivals(jobs), Event(jobs[-1].arrival_s, "remove", name=gone)])
    assert all(o.shoe_id != gone for o in r.schedule.operations)
    assert validate(r.schedule, [j for j in jobs if j.shoe_id != gone], CELL) == []


def test_the_dispatcher_refuses_what_contradicts_it() -> None:
    disp = dispatcher()
    job = sample_jobs(CELL, 1, 9, durations=D)[0]
    disp.add_job(job)
    with pytest.raises(BadEvent, match="already known"):
        disp.add_job(job)
    with pytest.raises(UnknownShoe, match="nope"):
        disp.mark_done("nope", 0, 1.0)
    with pytest.raises(BadEvent, match="ops 0 to"):
        disp.mark_done(job.shoe_id, 99, 1.0)
    with pytest.raises(BadEvent, match="no visit"):
        disp.mark_done(job.shoe_id, 1, 1.0)
    with pytest.raises(BadEvent, match="unknown"):
        disp.set_machine_available("washing-machine", False)
    with pytest.raises(BadEvent, match="1 to 18"):
        disp.set_storage_available(0, False)
    action = disp.next_action(0.0)
    assert action is not None and action.shoe_id == job.shoe_id and action.take_from == "transfer"
    assert disp.next_action(0.0) is action  # asked again before any progress: the same visit
    disp.mark_done(job.shoe_id, action.op_indices[0], 5.0)
    with pytest.raises(ShoeInCell):
        disp.remove_job(job.shoe_id)
    disp.mark_done(job.shoe_id, action.put_op, 30.0)
    assert action.storage is not None and disp.next_action(31.0) is None  # drying: nothing to do
    assert disp.wake_at_s is not None and disp.wake_at_s > 31.0


def test_in_the_background_the_plan_arrives_without_blocking_decisions() -> None:
    jobs = sample_jobs(CELL, 6, 10, durations=D)
    with Dispatcher(CELL, D, "optimised", background=True, time_limit_s=0.5, workers=2) as disp:
        for j in jobs:
            disp.add_job(j)
        first = disp.next_action(0.0)  # no plan yet, or a plan: either way an answer now
        assert first is not None
        deadline = time.monotonic() + 20.0
        while not disp.stats.solves and time.monotonic() < deadline:
            time.sleep(0.05)
        assert disp.stats.solves, "the background solve never finished"
        ahead = disp.plan_ahead(0.0)
        assert ahead.shoes_done == len(jobs)
        assert ahead.operations, "the look-ahead schedules nothing"
        assert {o.shoe_id for o in ahead.operations} == {j.shoe_id for j in jobs}
    # the look-ahead runs from now: the visit already handed out is not in it. That visit and the
    # look-ahead together are the whole run, which the validator re-checks from scratch.
    assert first.operations and all(o.shoe_id == first.shoe_id for o in first.operations)
    assert not set(first.operations) & set(ahead.operations)
    whole = dataclasses.replace(ahead, operations=first.operations + ahead.operations)
    assert validate(whole, jobs, CELL) == []
    # the oracle can fail on this very schedule: without the handed-out visit a shoe is never taken,
    # and one robot move pushed onto another's time is an overlap
    assert any(first.shoe_id in p and "never done" in p for p in validate(ahead, jobs, CELL))
    robot = sorted((o for o in whole.operations if o.step in ("take", "put")), key=lambda o: o.start_s)
    a, b = robot[0], next(o for o in robot if o.shoe_id != robot[0].shoe_id)
    clash = dataclasses.replace(b, start_s=a.start_s, end_s=a.end_s)
    broken = dataclasses.replace(whole, operations=tuple(clash if o is b else o for o in whole.operations))
    assert any("overlaps" in p for p in validate(broken, jobs, CELL))
