"""Co-simulation speed of the whole simulated plant against the simulation clock.

Runs a shift of the plant's physics (both felt rollers, the cream machine, the drying
of 18 storages) at the plant's step, as the simulated PLC drives it: a shoe a cycle is
creamed, hung to dry, brushed and polished, with the robot's pressing depth changing
every step and the PLC reading every signal every step. Prints co-simulation steps per
second and the real-time factor at time-scale 1 (simulated seconds per wall second);
the aim is a full 8-hour shift in under a minute.

    python bench/fmus.py [--hours 8] [--step 0.1] [--cycle 60] [--json] [--quick] [--check]

The baseline is the shift itself at time-scale 1 (28,800 s of the simulation clock).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.aims import NAN, Figure, add_flags, finish  # noqa: E402
from twin.cell import load_cell  # noqa: E402
from twin.fmu import PlantPhysics, build_all  # noqa: E402


def shift(plant: PlantPhysics, hours: float, step_s: float, cycle_s: float) -> dict[str, float]:
    """Drive the plant through `hours` of cycles; returns counts for the report."""
    steps = round(hours * 3600.0 / step_s)
    n_storages = plant.storages.count
    shoes = dried = 0
    phase = cycle_s  # the first step starts a cycle
    storage = 0
    for k in range(steps):
        t = k * step_s
        c = t % cycle_s
        if c < phase:  # a new cycle: the next shoe
            shoes += 1
            storage = shoes % n_storages + 1
            if plant.is_dry(storage):
                dried += 1
            plant.clear_storage(storage)
            plant.set_sponge(True)
        phase = c
        frac = c / cycle_s
        if math.isclose(c, 1.0, abs_tol=step_s / 2):
            plant.dose_cream(1.5)
        elif math.isclose(c, 0.2 * cycle_s, abs_tol=step_s / 2):
            plant.set_sponge(False)
            plant.start_drying(storage, "cream")
            plant.set_speed_setpoint("hard-brush", 500.0)
            plant.feed_wax("hard-brush", 0.2)
        elif 0.25 <= frac < 0.55:
            plant.set_pressing("hard-brush", 19.0 + 3.0 * math.sin(t))
        elif math.isclose(frac, 0.55, abs_tol=step_s / (2 * cycle_s)):
            plant.set_pressing("hard-brush", 0.0)
            plant.set_speed_setpoint("hard-brush", 0.0)
            plant.set_speed_setpoint("soft-brush", 750.0)
        elif 0.6 <= frac < 0.9:
            plant.set_pressing("soft-brush", 12.0 + 2.0 * math.sin(t))
        elif math.isclose(frac, 0.9, abs_tol=step_s / (2 * cycle_s)):
            plant.set_pressing("soft-brush", 0.0)
            plant.set_speed_setpoint("soft-brush", 0.0)
        plant.step(step_s)
        plant.signals()
    return {"steps": steps, "shoes": shoes, "dry_on_return": dried}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=8.0)
    ap.add_argument("--step", type=float, default=None, help="plant step, s (default: config)")
    ap.add_argument("--cycle", type=float, default=60.0, help="seconds a shoe")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--quick", action="store_true", help="one hour, extrapolated to the 8-hour shift")
    add_flags(ap)
    args = ap.parse_args(argv)
    if args.quick:
        args.hours = 1.0

    cell = load_cell()
    t0 = time.perf_counter()
    build_all(cell)
    t_build = time.perf_counter() - t0
    with PlantPhysics(cell) as plant:
        step_s = args.step or plant.step_s
        t1 = time.perf_counter()
        counts = shift(plant, args.hours, step_s, args.cycle)
        wall = time.perf_counter() - t1
        sig = plant.signals()
    sim_s = args.hours * 3600.0
    report = {
        "hours": args.hours,
        "step_s": step_s,
        "steps": counts["steps"],
        "wall_s": round(wall, 3),
        "steps_per_s": round(counts["steps"] / wall, 1),
        "real_time_factor": round(sim_s / wall, 1),
        "wall_s_per_8h_shift": round(wall * 8.0 / args.hours, 2),
        "build_or_cache_s": round(t_build, 3),
        "shoes": counts["shoes"],
        "dry_on_return": counts["dry_on_return"],
        "hard_brush_radius_mm": round(float(sig["hard-brush.radius_mm"]), 4),
        "hard_brush_wax_left_mm": round(float(sig["hard-brush.wax_left_mm"]), 3),
        "cream_dosed_ml": round(float(sig["cream.dosed_ml"]), 3),
    }
    if args.json:
        print(json.dumps(report))
    else:
        for k, v in report.items():
            print(f"{k:>24}: {v}")
    finish([Figure("fmus", "wall time of an 8-hour shift", report["wall_s_per_8h_shift"], "s", "<", 60.0,
                   8 * 3600.0, "the shift at time-scale 1"),
            Figure("fmus", "co-simulation steps a second", report["steps_per_s"], "1/s", "info", NAN,
                   1.0 / step_s, "steps a second at time-scale 1")], args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
