"""`finishing-cell schedule ORDERS.json`: what a day of orders will look like in the simulated cell.

ORDERS.json is a JSON list of orders (CONTRACT section 2), each with an optional
`"arrival": s` and `"due": s` (the same clock). Plans resolve through the cell's plan library
(`plant_bridge.plans`); `plan_text` is compiled. `--json` prints CONTRACT section 6 (with the
summary figures and the lower bounds beside); `--gantt FILE.png|FILE.html` draws it.

`--day` builds a day of the MES stream from config/day.toml (`--seed`, `--rate`, `--hours`
override it), schedules it with every policy side by side (fifo, edd, optimised) and proves
how far each can be from the best possible day (the gap: (value - bound) / value, for total
lateness and for flow time); `--write-orders FILE` keeps the day's orders for
`schedule FILE`. `--study` runs the storage study: throughput, flow time and lateness against
the arrival rate (20 to 90 shoes/h) with 12, 18 and 24 storages (`--png FILE` plots it), and
the rate at which 18 storages become the bottleneck.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["register", "run"]

POLICY_CHOICES = ("optimised", "fifo", "edd")
DEFAULT_TIME_LIMIT_S = {"orders": 5.0, "day": 10.0, "study": 1.0}


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("schedule", help="schedule a list of orders in the simulated cell",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("orders", metavar="ORDERS.json", nargs="?",
                   help="a JSON list of orders, each with an optional arrival and due [s] (not with --day, --study)")
    p.add_argument("--policy", choices=POLICY_CHOICES, default=None,
                   help="optimised look-ahead (default), the plain first-come baseline fifo, or edd (earliest due "
                        "date first); with --study the study's policy (default edd); not with --day (every policy)")
    p.add_argument("--json", action="store_true", help="print the schedule as JSON (CONTRACT section 6)")
    p.add_argument("--gantt", metavar="FILE", help="draw the schedule to FILE.png or FILE.html")
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help="the optimiser's time budget [s]. With ORDERS.json the look-ahead's (default 5). With --day "
                        "the whole comparison's, bounds included (default 10): fifo and edd first (tenths of a "
                        "second), then the proven bounds on lateness and on flow time up to 20 %% each, then the "
                        "look-ahead what is left less 5 %%. With --study the look-ahead's a day, for "
                        "--policy optimised (default 1)")
    day = p.add_argument_group("a day in the plant (config/day.toml)")
    day.add_argument("--day", action="store_true", help="generate a day of orders and compare every policy on it")
    day.add_argument("--study", action="store_true",
                     help="the storage study: rates 20 to 90 shoes/h against 12, 18 and 24 storages")
    day.add_argument("--seed", type=int, default=None, metavar="N", help="the day's seed (default: day.toml's)")
    day.add_argument("--rate", type=float, default=None, metavar="SHOES_PER_HOUR",
                     help="arrival rate [shoes/h] (default: day.toml's; --day only)")
    day.add_argument("--hours", type=float, default=None, metavar="H",
                     help="how long orders keep arriving [h] (default: day.toml's)")
    day.add_argument("--write-orders", metavar="FILE",
                     help="save the day's orders (with arrival and due) as a file `schedule FILE` reads (--day only)")
    day.add_argument("--png", metavar="FILE", help="plot the storage study to FILE.png (--study only)")
    p.add_argument("--out-of-service", default="", metavar="N[,N...]",
                   help="storages out of service, e.g. 3,17")
    p.add_argument("--config", metavar="DIR", help="the cell's configuration directory")
    p.set_defaults(func=run)


def _fail(reason: str) -> int:
    print(f"finishing-cell: error: {reason}", file=sys.stderr)
    return 2


def _storages(text: str, count: int) -> set[int]:
    out: set[int] = set()
    for part in filter(None, (p.strip() for p in text.split(","))):
        if not part.isdigit() or not 1 <= int(part) <= count:
            raise ValueError(f"--out-of-service: {part!r} is not a storage number 1 to {count}")
        out.add(int(part))
    return out


@contextlib.contextmanager
def _spinner(what: str, quiet: bool) -> Iterator[None]:
    """Progress on stderr while the solver works (only on a terminal, never with --json)."""
    if quiet or not sys.stderr.isatty():
        yield
        return
    from rich.console import Console
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    with Progress(SpinnerColumn(), TextColumn(what), TimeElapsedColumn(), console=Console(stderr=True),
                  transient=True) as bar:
        bar.add_task(what, total=None)
        yield


def _mode(args: argparse.Namespace) -> str:
    """"orders", "day" or "study"; ValueError naming the option that does not fit."""
    if args.day and args.study:
        raise ValueError("give --day or --study, not both")
    mode = "day" if args.day else "study" if args.study else "orders"
    if mode == "orders":
        if args.orders is None:
            raise ValueError("give ORDERS.json (a JSON list of orders), or --day or --study")
        for flag, value in (("--seed", args.seed), ("--rate", args.rate), ("--hours", args.hours),
                            ("--write-orders", args.write_orders), ("--png", args.png)):
            if value is not None:
                raise ValueError(f"{flag} belongs to --day or --study")
        return mode
    if args.orders is not None:
        raise ValueError(f"--{mode} makes its own orders: give ORDERS.json or --{mode}, not both")
    if args.gantt:
        raise ValueError(f"--gantt draws one schedule, not with --{mode} (--day --write-orders FILE, then "
                         "schedule FILE --gantt)")
    if mode == "day" and args.policy is not None:
        raise ValueError("--day runs every policy side by side: leave out --policy")
    if mode == "day" and args.png:
        raise ValueError("--png plots the storage study: use it with --study")
    if mode == "study":
        for flag, value in (("--rate", args.rate), ("--write-orders", args.write_orders)):
            if value is not None:
                raise ValueError(f"{flag} belongs to --day (the study runs its own rates and days)")
        if args.out_of_service:
            raise ValueError("--out-of-service: the study chooses the storages itself")
        if args.png and Path(args.png).suffix.lower() != ".png":
            raise ValueError(f"--png {args.png}: the file must end in .png")
    if args.rate is not None and not 0 < args.rate <= 1000:
        raise ValueError(f"--rate must be a rate of more than 0 and at most 1000 shoes an hour, not {args.rate:g}")
    if args.hours is not None and not 0 < args.hours <= 24:
        raise ValueError(f"--hours must be more than 0 and at most 24, not {args.hours:g}")
    return mode


def run(args: argparse.Namespace) -> int:
    if args.time_limit is not None and not args.time_limit > 0:
        return _fail("--time-limit must be a positive number of seconds")
    try:
        mode = _mode(args)
    except ValueError as e:
        return _fail(str(e))
    if args.time_limit is None:
        args.time_limit = DEFAULT_TIME_LIMIT_S[mode]
    if mode == "day":
        return _run_day(args)
    if mode == "study":
        return _run_study(args)
    if args.policy is None:
        args.policy = "optimised"
    return _run_orders(args)


def _day_mix(args: argparse.Namespace, cell: Any) -> Any:
    from plant_bridge.scheduler.day import load_day_mix
    from twin.cell import default_config_dir

    mix = load_day_mix(args.config or default_config_dir(), cell)
    return mix.with_(seed=args.seed, shoes_per_hour=args.rate, hours=args.hours)


def _mix_json(mix: Any) -> dict[str, Any]:
    return {"seed": mix.seed, "shoes_per_hour": mix.shoes_per_hour, "hours": mix.hours,
            "pair_fraction": mix.pair_fraction, "rush_fraction": mix.rush_fraction,
            "due": {"normal_h": mix.normal_h, "rush_h": mix.rush_h, "spread_h": mix.spread_h},
            "plans": dict(mix.plans), "models": dict(mix.models)}


def _run_day(args: argparse.Namespace) -> int:
    from plant_bridge.scheduler import CellDurations, SchedulerError, jobs_from_orders
    from plant_bridge.scheduler.day import day_orders
    from plant_bridge.scheduler.study import compare_policies
    from twin.cell import default_config_dir, load_cell
    from twin.errors import TwinError

    try:
        cell = load_cell(args.config or default_config_dir())
        mix = _day_mix(args, cell)
        out_of_service = _storages(args.out_of_service, len(cell.storages))
        orders = day_orders(mix)
        if not orders:
            return _fail(f"the day has no orders ({mix.shoes_per_hour:g} shoes/h for {mix.hours:g} h): raise --rate "
                         "or --hours")
        if args.write_orders:
            try:
                Path(args.write_orders).write_text(json.dumps(orders, indent=1) + "\n", encoding="utf-8")
            except OSError as e:
                return _fail(f"--write-orders {args.write_orders}: cannot write it ({e})")
        durations = CellDurations(cell)
        jobs = jobs_from_orders(orders, cell, _resolver(cell), durations)
        available = {s.index for s in cell.storages} - out_of_service
        with _spinner(f"a day of {len(jobs)} shoes, every policy (up to {args.time_limit:g} s)", args.json):
            comparison = compare_policies(jobs, cell, durations=durations, storages_available=available,
                                          time_limit_s=args.time_limit)
    except (SchedulerError, TwinError, ValueError) as e:
        return _fail(str(e))
    day = {**_mix_json(mix), "orders": len(orders), "shoes": len(jobs), "storages_available": sorted(available),
           "config": str(args.config or default_config_dir()), "orders_file": args.write_orders}
    if args.json:
        json.dump({"day": day, **comparison.to_json()}, sys.stdout, indent=1)
        print()
        return 0
    rush = sum(1 for o in orders if o.get("priority", 0) > 0)
    print(f"a day in the plant: seed {mix.seed}, {mix.shoes_per_hour:g} shoes/h for {mix.hours:g} h: {len(orders)} "
          f"orders ({rush} rush), {len(jobs)} shoes; promises {mix.normal_h:g} h (rush {mix.rush_h:g} h) + up to "
          f"{mix.spread_h:g} h; {len(available)} storages; {comparison.wall_s:.1f} s of {args.time_limit:g}")
    print(comparison.table())
    if args.write_orders:
        print(f"orders            {args.write_orders}")
    return 0


def _run_study(args: argparse.Namespace) -> int:
    from plant_bridge.scheduler import SchedulerError
    from plant_bridge.scheduler.study import STUDY_POLICY, storage_study
    from twin.cell import default_config_dir, load_cell
    from twin.errors import TwinError

    policy = args.policy or STUDY_POLICY
    try:
        cell = load_cell(args.config or default_config_dir())
        mix = _day_mix(args, cell)
        with _spinner(f"the storage study ({policy})", args.json):
            study = storage_study(cell, mix, policy=policy, time_limit_s=args.time_limit, resolver=_resolver(cell))
        if args.png:
            try:
                study.write_png(args.png)
            except OSError as e:
                return _fail(f"--png {args.png}: cannot write it ({e})")
    except (SchedulerError, TwinError, ValueError) as e:
        return _fail(str(e))
    if args.json:
        json.dump({**study.to_json(), "png": args.png}, sys.stdout, indent=1)
        print()
        return 0
    print(f"storage study: {policy}, seed {mix.seed}, {mix.hours:g} h of arrivals a day, promises {mix.normal_h:g} h "
          f"(rush {mix.rush_h:g} h); {study.wall_s:.1f} s")
    print(study.table())
    if args.png:
        print(f"plot              {args.png}")
    return 0


def _run_orders(args: argparse.Namespace) -> int:
    from plant_bridge.scheduler import (
        CellDurations,
        SchedulerError,
        jobs_from_orders,
        lower_bounds,
        schedule,
    )
    from plant_bridge.scheduler.gantt import write_gantt
    from twin.cell import default_config_dir, load_cell
    from twin.errors import TwinError

    if args.gantt and Path(args.gantt).suffix.lower() not in (".png", ".html", ".htm"):
        return _fail(f"--gantt {args.gantt}: the file must end in .png or .html")
    try:
        cell = load_cell(args.config or default_config_dir())
    except TwinError as e:
        return _fail(str(e))
    path = Path(args.orders)
    try:
        orders = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return _fail(f"{path}: no such file")
    except (OSError, UnicodeDecodeError) as e:
        return _fail(f"{path}: cannot read it ({e})")
    except json.JSONDecodeError as e:
        return _fail(f"{path}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})")
    if not isinstance(orders, list):
        return _fail(f"{path}: expected a JSON list of orders, found a {type(orders).__name__}")
    try:
        out_of_service = _storages(args.out_of_service, len(cell.storages))
        durations = CellDurations(cell)
        jobs = jobs_from_orders(orders, cell, _resolver(cell), durations)
        if not jobs:
            return _fail(f"{path}: the list has no orders")
        available = {s.index for s in cell.storages} - out_of_service
        with _spinner(f"scheduling {len(jobs)} shoes ({args.policy}, up to {args.time_limit:g} s)", args.json):
            sched = schedule(jobs, cell, args.policy, time_limit_s=args.time_limit, storages_available=available,
                             durations=durations)
        bounds = lower_bounds(jobs, durations, sorted(available))
        if args.gantt:
            write_gantt(sched, args.gantt)
    except (SchedulerError, TwinError, ValueError) as e:
        return _fail(str(e))
    except OSError as e:
        return _fail(f"--gantt {args.gantt}: cannot write it ({e})")
    doc = sched.to_json()
    doc["lower_bounds"] = bounds.to_json()
    if args.json:
        json.dump(doc, sys.stdout, indent=1)
        print()
        return 0
    print(f"policy            {sched.policy} ({doc.get('solver', {}).get('source', 'first come')})")
    print(f"shoes             {sched.shoes_done} done of {len(jobs)} ({len({j.order_id for j in jobs})} orders)")
    print(f"makespan          {sched.makespan_s:.1f} s (lower bound {bounds.best_s:.1f} s; robot work alone "
          f"{bounds.robot_s:.1f} s)")
    print(f"throughput        {sched.throughput_per_hour:.1f} shoes/h")
    print(f"storages used     {sched.max_storages_used} at most, of {len(available)}")
    print(f"robot utilisation {100 * sched.robot_utilisation:.1f} %")
    print(f"mean flow time    {sched.mean_flow_s:.1f} s (order arrival to both shoes done)")
    if sched.over_limit_waits():
        print(f"over-long drying  {sched.over_limit_waits()} waits past their plan's limit")
    if sched.unscheduled:
        print(f"not scheduled     {', '.join(sched.unscheduled)}")
    if args.gantt:
        print(f"gantt             {args.gantt}")
    return 0


def _resolver(cell: Any) -> Any:
    """The cell's plan library; without the plans package, the scheduler's sample plans."""
    from plant_bridge.scheduler.errors import SchedulerError
    from plant_bridge.scheduler.jobs import dict_resolver, library_resolver

    try:
        return library_resolver(cell)
    except ImportError:
        from plant_bridge.scheduler.samples import SAMPLE_PLANS

        return dict_resolver(SAMPLE_PLANS)
    except Exception as e:  # the plan library's own errors (a broken plan file): one line for the user
        raise SchedulerError(f"the cell's plan library: {e}") from None
