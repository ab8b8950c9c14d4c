"""Scheduler bench: the optimised look-ahead against the fifo baseline, decision and re-solve times,
and the storages the cell needs at a given throughput.

    python bench/schedule.py [--quick] [--time-limit S] [--json FILE] [--check]

1. Batches of 10, 30 and 100 pairs of mixed plans (the cell's library, seeded), all known at
   the start: makespan, robot utilisation, mean order flow time, how late priority orders
   finish after the normal orders that arrived with them, waits past the plans' limits, and
   the lower bounds (robot work alone; the best of robot work, longest shoe, storage area);
   in the cell as configured (storage-bound) and with paths four times slower (robot-bound).
2. The running dispatcher on the 30-pair batch and on a day of 30 pairs arriving over an
   hour: wall time of every decision, and of every re-solve (first feasible plan, whole).
3. A re-solve after one new order, warm-started from the previous plan: time to a feasible
   plan, J after 1 s, against J after a long solve and the CP-SAT bound.
4. Storages against throughput: classic-gloss pairs arriving at a steady rate with ample
   storages (the peak used), and the cell's shoes per hour with its 18 storages and with as
   many as it could use; and how slow the paths would have to be for 18 to suffice.
5. A day in the plant (issue 17): three seeded days of config/day.toml's mix (seeds 1, 2, 3) at
   80 shoes an hour for 2 hours, promises 0.4 h (rush 0.375 h) plus up to 0.25 h. Why: the cell
   takes about 62-64 shoes an hour of this mix with its 18 storages (the storage study's
   throughput at 80-90 shoes/h), and 80 is where 18 storages become the bottleneck, so queues
   build over the two hours; every promise is one an empty cell keeps (the longest order, a
   classic-gloss pair, takes about 21 min alone: the bench counts the orders an empty cell would
   make late, and there are none), so what is late is late from the load, which is what a
   scheduler can change. Measured when chosen (fifo / edd total lateness): 3.5 / 0.0, 54.6 / 46.2,
   13.3 / 4.7 min; with day.toml's own promises (1.5 h) or at 70 shoes/h no rule is late at all.
   Every policy side by side with the proven gaps (`study.compare_policies`, 10 s for a day, bounds
   included), the dispatcher's re-solves on the first day, and the storage study (`study.py`).

Aims of section 5 (issue 17): (a) optimised total lateness <= 0.7 x the better of fifo and edd on
each day, or else the proven lateness bound above 0.7 x theirs (no schedule could do better; the
figure's name says which); (b) optimised mean flow <= the better of theirs (+ 1 s of rounding);
(c) each day's optimised result with its bounds in <= 10 s; (d) the dispatcher's first plan after
a new order < 100 ms.

    python bench/schedule.py --only day [--check]     runs section 5 alone
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.aims import NAN, Figure, add_flags, finish  # noqa: E402
from plant_bridge.scheduler import (  # noqa: E402
    CellDurations,
    Dispatcher,
    Weights,
    arrivals,
    lower_bounds,
    optimise,
    run_dispatcher,
    schedule,
    validate,
)
from plant_bridge.scheduler.day import day_orders, load_day_mix  # noqa: E402
from plant_bridge.scheduler.jobs import jobs_from_orders, library_resolver  # noqa: E402
from plant_bridge.scheduler.objective import priority_lateness_s  # noqa: E402
from plant_bridge.scheduler.samples import sample_jobs  # noqa: E402
from plant_bridge.scheduler.state import CellSnapshot  # noqa: E402
from plant_bridge.scheduler.study import cell_with_storages, compare_policies, lateness, storage_study  # noqa: E402
from twin.cell import Cell, default_config_dir, load_cell  # noqa: E402

DAY_SEEDS = (1, 2, 3)
DAY = {"shoes_per_hour": 80.0, "hours": 2.0, "normal_h": 0.4, "rush_h": 0.375}  # and spread_h below
DAY_SPREAD_H = 0.25
DAY_LIMIT_S = 10.0


def _ms(xs: list[float]) -> dict[str, float]:
    if not xs:
        return {}
    s = sorted(xs)
    return {"mean_ms": round(1000 * statistics.fmean(s), 3), "p95_ms": round(1000 * s[int(0.95 * (len(s) - 1))], 3),
            "max_ms": round(1000 * s[-1], 3), "n": len(s)}


def batches(cell: Cell, d: CellDurations, sizes: list[int], limit: float, label: str) -> list[dict[str, Any]]:
    rows = []
    variants = (("fifo", "fifo", Weights()), ("optimised", "optimised", Weights()),
                ("optimised_no_priority_rule", "optimised", Weights(priority=0.0)))
    for n in sizes:
        jobs = sample_jobs(cell, n, seed=n, durations=d)
        lb = lower_bounds(jobs, d, list(range(1, 19)))
        row: dict[str, Any] = {"cell": label, "pairs": n, "lower_bounds": lb.to_json()}
        for name, policy, weights in variants:
            t0 = time.perf_counter()
            s = schedule(jobs, cell, policy, time_limit_s=limit if n < 100 else 2 * limit, durations=d,
                         weights=weights)
            wall = time.perf_counter() - t0
            problems = validate(s, jobs, cell, check_max_wait=False)
            busy = sum(o.end_s - o.start_s for o in s.operations if o.uses_robot or o.step == "setup")
            row[name] = {
                "makespan_s": round(s.makespan_s, 1), "vs_robot_lb": round(s.makespan_s / lb.robot_s, 3),
                "vs_best_lb": round(s.makespan_s / lb.best_s, 3), "robot_utilisation": round(s.robot_utilisation, 3),
                "robot_idle_s": round(s.makespan_s - busy, 1),
                "mean_flow_s": round(s.mean_flow_s, 1), "throughput_per_hour": round(s.throughput_per_hour, 1),
                "max_storages_used": s.max_storages_used,
                "priority_late_s": round(priority_lateness_s(jobs, s.done_s), 1),
                "waits_over_limit": s.over_limit_waits(), "valid": not problems, "wall_s": round(wall, 2),
                "source": s.solver.get("source", policy),
            }
        fifo_flow = row["fifo"]["mean_flow_s"]
        row["flow_ratio"] = round(row["optimised"]["mean_flow_s"] / fifo_flow, 3)
        row["flow_ratio_no_priority_rule"] = round(row["optimised_no_priority_rule"]["mean_flow_s"] / fifo_flow, 3)
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def slow_paths(cell: Cell, factor: float) -> Cell:
    """The cell with every path run `factor` times slower (more passes, or slower speed data)."""
    motion = dataclasses.replace(cell.motion, path_speed=cell.motion.path_speed / factor)
    return dataclasses.replace(cell, motion=motion)


def online(cell: Cell, d: CellDurations, limit: float) -> list[dict[str, Any]]:
    rows = []
    for name, window in (("batch of 30 pairs", 0.0), ("30 pairs over an hour", 3600.0)):
        jobs = sample_jobs(cell, 30, seed=30, durations=d, arrival_window_s=window)
        for policy in ("fifo", "optimised"):
            disp = Dispatcher(cell, d, policy, background=False, time_limit_s=limit)
            r = run_dispatcher(disp, arrivals(jobs))
            s = r.schedule
            row = {"scenario": name, "policy": policy, "makespan_s": round(s.makespan_s, 1),
                   "mean_flow_s": round(s.mean_flow_s, 1), "robot_utilisation": round(s.robot_utilisation, 3),
                   "valid": not validate(s, jobs, cell, check_max_wait=False), "decision": _ms(r.decisions_s)}
            if r.solves:
                row["resolve_first_plan"] = _ms([x["first_plan_s"] for x in r.solves if "first_plan_s" in x])
                row["resolve_whole"] = _ms([x["wall_s"] for x in r.solves])
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def resolve(cell: Cell, d: CellDurations, long_s: float) -> dict[str, Any]:
    jobs = sample_jobs(cell, 30, seed=31, durations=d)
    extra = sample_jobs(cell, 1, seed=99, durations=d)
    extra = [dataclasses.replace(j, shoe_id="NEW-" + j.shoe_id, order_id="NEW-1") for j in extra]
    snap = CellSnapshot.initial(jobs, range(1, 19))
    prev = optimise(snap, d, time_limit_s=2.0)
    snap2 = CellSnapshot.initial([*jobs, *extra], range(1, 19))
    first: list[float] = []
    t0 = time.perf_counter()
    warm = optimise(snap2, d, time_limit_s=1.0, hint=prev.order, hint_storages=dict(prev.timeline.storage_of),
                    on_plan=lambda p: first.append(time.perf_counter() - t0))
    best = optimise(snap2, d, time_limit_s=long_s, hint=warm.order, hint_storages=dict(warm.timeline.storage_of))
    bound = best.info.get("cpsat_bound")
    row = {"pairs": 31, "first_feasible_ms": round(1000 * first[0], 1), "J_1s": round(warm.objective, 1),
           f"J_{long_s:.0f}s": round(best.objective, 1),
           "gap_to_long_solve": round(warm.objective / best.objective - 1, 4),
           "cpsat_bound": bound, "gap_to_bound": round(warm.objective / bound - 1, 4) if bound else None,
           "source_1s": warm.source}
    print(json.dumps(row), flush=True)
    return row


def _with_storages(cell: Cell, n: int) -> Cell:
    """The cell with `n` storages: the real ones, then copies of their poses (for the study only)."""
    return cell_with_storages(cell, n)


def storages_study(cell: Cell) -> dict[str, Any]:
    out: dict[str, Any] = {"classic_gloss": {}}
    big = _with_storages(cell, 60)
    d_big = CellDurations(big)
    d = CellDurations(cell)
    probe = sample_jobs(cell, 1, seed=1, durations=d, plans=["classic-gloss"])[0]
    robot_s = lower_bounds([probe], d, list(range(1, 19))).robot_s
    out["classic_gloss"]["robot_s_per_shoe"] = round(robot_s, 1)
    out["classic_gloss"]["robot_bound_shoes_per_hour"] = round(3600 / robot_s, 1)
    rows = []
    for rate in (20, 30, 40, 50, 60, 70, 80):  # shoes an hour, pairs arriving evenly over two hours
        pairs = rate  # rate shoes/h for 2 h = rate pairs
        jobs = sample_jobs(big, pairs, seed=rate, durations=d_big, plans=["classic-gloss"], rush_fraction=0.0)
        jobs = [dataclasses.replace(j, arrival_s=(i // 2) * 7200.0 / pairs) for i, j in enumerate(jobs)]
        s = schedule(jobs, big, "optimised", time_limit_s=0.0, durations=d_big)
        rows.append({"arrivals_shoes_per_hour": rate, "peak_storages_used": s.max_storages_used,
                     "mean_flow_s": round(s.mean_flow_s, 1)})
        print(json.dumps(rows[-1]), flush=True)
    out["peak_storages_against_throughput"] = rows
    for name, c, dd in (("18 storages", cell, d), ("60 storages", big, d_big)):
        jobs = sample_jobs(c, 60, seed=5, durations=dd, plans=["classic-gloss"], rush_fraction=0.0)
        s = schedule(jobs, c, "optimised", time_limit_s=0.0, durations=dd)
        out[f"batch_of_60_pairs_{name.replace(' ', '_')}"] = {
            "shoes_per_hour": round(s.throughput_per_hour, 1), "peak_storages_used": s.max_storages_used,
            "robot_utilisation": round(s.robot_utilisation, 3)}
        print(name, json.dumps(out[f"batch_of_60_pairs_{name.replace(' ', '_')}"]), flush=True)
    slow = []
    for factor in (1, 2, 3, 4):
        c = slow_paths(cell, factor)
        motion = c.motion
        dd = CellDurations(c)
        jobs = sample_jobs(c, 40, seed=7, durations=dd, plans=["classic-gloss"], rush_fraction=0.0)
        s = schedule(jobs, c, "optimised", time_limit_s=0.0, durations=dd)
        one = lower_bounds(jobs[:1], dd, list(range(1, 19))).robot_s
        slow.append({"path_speed": motion.path_speed, "robot_s_per_shoe": round(one, 1),
                     "robot_bound_shoes_per_hour": round(3600 / one, 1),
                     "shoes_per_hour_with_18": round(s.throughput_per_hour, 1),
                     "robot_utilisation": round(s.robot_utilisation, 3), "peak_storages_used": s.max_storages_used})
        print(json.dumps(slow[-1]), flush=True)
    out["slower_paths"] = slow
    return out


def _empty_cell_late(orders: list[dict[str, Any]], cell: Cell, d: CellDurations) -> int:
    """How many orders would be late even alone in an empty cell (their promise is shorter than they take)."""
    resolve = library_resolver(cell)
    n = 0
    for o in orders:
        jobs = jobs_from_orders([o], cell, resolve, d)
        s = schedule(jobs, cell, "fifo", durations=d)
        n += lateness(jobs, s.done_s).late_orders
    return n


def a_day(cell: Cell, d: CellDurations, quick: bool) -> dict[str, Any]:
    """Section 5: the three loaded days, the dispatcher on the first, and the storage study."""
    base = load_day_mix(default_config_dir(), cell)
    days = []
    for seed in DAY_SEEDS:
        mix = base.with_(seed=seed, spread_h=DAY_SPREAD_H, **DAY)
        orders = day_orders(mix)
        jobs = jobs_from_orders(orders, cell, library_resolver(cell), d)
        c = compare_policies(jobs, cell, durations=d, time_limit_s=DAY_LIMIT_S)
        doc = c.to_json()
        row: dict[str, Any] = {"seed": seed, "orders": c.orders, "shoes": c.shoes, "wall_s": round(c.wall_s, 2),
                               "bounds": doc["bounds"], "empty_cell_late_orders": _empty_cell_late(orders, cell, d),
                               "policies": {}}
        for name, r in c.results.items():
            row["policies"][name] = {
                **r.lateness.to_json(), "mean_flow_s": round(r.schedule.mean_flow_s, 1),
                "makespan_s": round(r.schedule.makespan_s, 1),
                "throughput_per_hour": round(r.schedule.throughput_per_hour, 1),
                "max_storages_used": r.schedule.max_storages_used, "gap_lateness": round(r.gap_lateness, 4),
                "gap_flow": round(r.gap_flow, 4), "wall_s": round(r.wall_s, 2),
                "valid": not validate(r.schedule, jobs, cell, check_max_wait=False)}
        days.append(row)
        print(f"-- day seed {seed}: {mix.shoes_per_hour:g} shoes/h for {mix.hours:g} h, {c.orders} orders, "
              f"{c.shoes} shoes, {c.wall_s:.1f} s", flush=True)
        print(c.table(), flush=True)
        print(json.dumps(row), flush=True)
    # the running dispatcher on the first day: every re-solve after an order arrives (first plan, whole)
    mix = base.with_(seed=DAY_SEEDS[0], spread_h=DAY_SPREAD_H, **DAY)
    if quick:
        mix = mix.with_(hours=1.0)
    jobs = jobs_from_orders(day_orders(mix), cell, library_resolver(cell), d)
    disp = Dispatcher(cell, d, "optimised", background=False, time_limit_s=0.2)
    r = run_dispatcher(disp, arrivals(jobs))
    online_row = {"shoes": len(jobs), "hours": mix.hours, "decision": _ms(r.decisions_s),
                  "resolve_first_plan": _ms([x["first_plan_s"] for x in r.solves if "first_plan_s" in x]),
                  "resolve_whole": _ms([x["wall_s"] for x in r.solves]),
                  "total_lateness_s": round(lateness(jobs, r.schedule.done_s).total_s, 1),
                  "mean_flow_s": round(r.schedule.mean_flow_s, 1),
                  "valid": not validate(r.schedule, jobs, cell, check_max_wait=False)}
    print("-- the dispatcher on day 1:", json.dumps(online_row), flush=True)
    print("-- the storage study", flush=True)
    study = storage_study(cell, base, rates=(20.0, 40.0, 60.0, 80.0, 90.0) if quick else tuple(range(20, 91, 10)))
    print(study.table(), flush=True)
    return {"days": days, "dispatcher": online_row, "study": study.to_json()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="10 and 30 pairs only, short solves")
    ap.add_argument("--time-limit", type=float, default=5.0, help="optimiser budget per batch [s]")
    ap.add_argument("--json", metavar="FILE", help="write every figure to FILE")
    ap.add_argument("--only", choices=("day",), help="run one section alone: day = 5, a day in the plant")
    add_flags(ap)
    args = ap.parse_args()
    cell = load_cell()
    d = CellDurations(cell)
    print(f"duration model: {d.source}; weights {Weights()}", flush=True)
    report: dict[str, Any] = {}
    if args.only == "day":
        print("== a day in the plant", flush=True)
        report["day"] = a_day(cell, d, args.quick)
        if args.json:
            Path(args.json).write_text(json.dumps(report, indent=1))
        finish(day_figures(report["day"]), args)
        return 0
    sizes = [10, 30] if args.quick else [10, 30, 100]
    print("== batches, the configured cell (paths at motion.path_speed)", flush=True)
    report["batches"] = batches(cell, d, sizes, args.time_limit, "config")
    slow = slow_paths(cell, 4.0)
    print("== batches, paths 4x slower (robot-bound: 18 storages are enough)", flush=True)
    report["batches_slow_paths"] = batches(slow, CellDurations(slow), sizes, args.time_limit, "paths/4")
    print("== the running dispatcher", flush=True)
    report["online"] = online(cell, d, 1.0)
    print("== re-solve after a new order", flush=True)
    report["resolve"] = resolve(cell, d, 5.0 if args.quick else 20.0)
    print("== storages against throughput", flush=True)
    report["storages"] = storages_study(cell)
    print("== a day in the plant", flush=True)
    report["day"] = a_day(cell, d, args.quick)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    finish(figures(report) + day_figures(report["day"]), args)
    return 0


def figures(report: dict[str, Any]) -> list[Figure]:
    """Issue 5's aims, on the 30-pair batch of the configured cell, the running dispatcher and the re-solve."""
    b = next(r for r in report["batches"] if r["pairs"] == 30)
    opt, fifo = b["optimised"], b["fifo"]
    on = {(r["scenario"], r["policy"]): r for r in report["online"]}
    dec, dec_fifo = on[("batch of 30 pairs", "optimised")]["decision"], on[("batch of 30 pairs", "fifo")]["decision"]
    rs = report["resolve"]
    long_key = next(k for k in rs if k.startswith("J_") and k != "J_1s")  # J after the long solve
    variants = ("fifo", "optimised", "optimised_no_priority_rule")
    valid = all(r[v]["valid"] for r in report["batches"] + report["batches_slow_paths"] for v in variants)
    valid = valid and all(r["valid"] for r in report["online"])
    return [
        Figure("schedule", "makespan / robot-work bound, 30 pairs", opt["vs_robot_lb"], "x", "<=", 1.03,
               fifo["vs_robot_lb"], "fifo"),
        Figure("schedule", "mean order flow time, 30 pairs", opt["mean_flow_s"], "s", "<=", 0.8 * fifo["mean_flow_s"],
               fifo["mean_flow_s"], "fifo"),
        Figure("schedule", "priority orders late after normal ones", opt["priority_late_s"], "s", "<=", 0.0,
               fifo["priority_late_s"], "fifo"),
        Figure("schedule", "decision time, worst (30 pairs)", dec["max_ms"], "ms", "<", 50.0, dec_fifo["max_ms"],
               "fifo"),
        Figure("schedule", "re-solve after a new order: first plan", rs["first_feasible_ms"], "ms", "<", 100.0),
        Figure("schedule", f"re-solve after 1 s: gap to {long_key[2:]} solve", rs["gap_to_long_solve"], "x", "<=",
               0.01),
        Figure("schedule", "every schedule valid", float(valid), "bool", "==", 1),
    ]


def day_figures(day: dict[str, Any]) -> list[Figure]:
    """Issue 17's aims on the loaded days (section 5), with fifo and edd as baselines."""
    out: list[Figure] = []
    valid = True
    for row in day["days"]:
        pol, seed = row["policies"], row["seed"]
        opt = pol["optimised"]
        best_rule = min(("fifo", "edd"), key=lambda p: (pol[p]["total_lateness_s"], p != "edd"))
        rule_late = pol[best_rule]["total_lateness_s"] / 60
        bound = row["bounds"]["total_lateness"]["bound"] / 60
        if opt["total_lateness_s"] / 60 > 0.7 * rule_late and bound > 0.7 * rule_late:
            out.append(Figure("schedule", f"day {seed}: PROVEN lateness bound > 0.7 x {best_rule}'s (none does better)",
                              bound, "min", ">", 0.7 * rule_late, rule_late, best_rule))
        else:
            out.append(Figure("schedule", f"day {seed}: total lateness, optimised <= 0.7 x better rule",
                              opt["total_lateness_s"] / 60, "min", "<=", 0.7 * rule_late, rule_late, best_rule))
        flow_rule = min(("fifo", "edd"), key=lambda p: pol[p]["mean_flow_s"])
        out.append(Figure("schedule", f"day {seed}: mean flow, optimised <= better rule (+1 s)", opt["mean_flow_s"],
                          "s", "<=", pol[flow_rule]["mean_flow_s"] + 1.0, pol[flow_rule]["mean_flow_s"], flow_rule))
        out.append(Figure("schedule", f"day {seed}: every policy and the bounds, wall", row["wall_s"], "s", "<=",
                          DAY_LIMIT_S))
        out.append(Figure("schedule", f"day {seed}: optimised proven gap, lateness", opt["gap_lateness"], "x", "info",
                          baseline=pol["edd"]["gap_lateness"], baseline_name="edd"))
        out.append(Figure("schedule", f"day {seed}: optimised proven gap, flow", opt["gap_flow"], "x", "info",
                          baseline=pol["edd"]["gap_flow"], baseline_name="edd"))
        out.append(Figure("schedule", f"day {seed}: orders an empty cell makes late", row["empty_cell_late_orders"],
                          "orders", "info"))
        valid = valid and all(p["valid"] for p in pol.values())
    on = day["dispatcher"]
    out.append(Figure("schedule", "day 1, dispatcher: re-solve after a new order, first plan (worst)",
                      on["resolve_first_plan"].get("max_ms", NAN), "ms", "<", 100.0))
    out.append(Figure("schedule", "every day schedule valid", float(valid and on["valid"]), "bool", "==", 1))
    rate = day["study"]["bottleneck"]["rate_shoes_per_hour"]
    out.append(Figure("schedule", "storage study: rate where 18 storages become the bottleneck",
                      NAN if rate is None else rate, "shoes/h", "info"))
    return out


if __name__ == "__main__":
    sys.exit(main())
