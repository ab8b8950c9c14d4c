"""The trajectory optimiser in one run: the paper's method against fixed TCP and plain DLS.

    python bench/optimise.py [--sizes 36,42,47] [--side right] [--repeat 3] [--dense 300] [--json] [--quick] [--check]
        [--grid-sizes 42] [--grid-sides right,left] [--grid-methods paper,fixed-tcp,dls] [--no-grid]

Over every path of the `classic-gloss` plan (as the library has it; today cream toe/quarter
with the sponge, brush toe/vamp with the hard felt at 40 N, spray every template, polish the
toe with the soft felt at 25 N) on the oxford's last at each size, for

    (a) paper:     redundancy resolution (eqs. 1-9) with the variable TCP on the rollers,
    (b) fixed-tcp: the same, the rollers touching at their nominal contact only,
    (c) dls:       plain damped least squares along the path, no null-space terms,

it prints points per second (CPU time of one process on one core, BLAS threads off, the
best of `--repeat` runs of each path, obstacle-distance and felt-depth terms on, the joints
seeded at the taught home as the service's planning pool does; the per-shoe set-up, the
mesh, the convex hull, the fcl objects and the surface samples, is timed apart), joint
travel and minimum manipulability (over the paths every method finds feasible, so the
figures compare like with like), the feasible paths, and the joint travel of the toe paths
on the felt rollers with the variable TCP as a fraction of the fixed TCP's. `--dense N` also
times the size-42 toe resampled to N points on each tool (the hard and the soft felt, the
sponge, the spray gun; the paper's method, obstacle and felt-depth terms on; the aim: 300
points in under 50 ms of CPU each, which `--check` holds).

Then the feasibility grid: every plan of the library (`config/plans/`) on every shoe model
of the cell, at each of `--grid-sizes` and `--grid-sides`, by each of `--grid-methods`, each
shoe through `twin.optimiser.optimise_paths` as the service's planning pool calls it (the
collision model and the shoe surface built there, each step's tolerance from the plan, the
joints seeded at the taught home). A cell of the grid is
feasible paths / paths of one plan on one model by one method, summed over sizes and sides.
The aim: the paper's method finds every path of the library feasible (fixed TCP beside it).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core: small matrices gain nothing from BLAS threads

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout

from bench.aims import Figure, add_flags, finish  # noqa: E402
from plant_bridge.commands.optimise import steps_from_plan  # noqa: E402
from plant_bridge.plans import PlanContext, PlanLibrary  # noqa: E402
from twin.cell import Cell, load_cell  # noqa: E402
from twin.optimiser.collision import CollisionModel  # noqa: E402
from twin.optimiser.optimise import PathOptimiser  # noqa: E402
from twin.optimiser.penetration import ShoeSurface  # noqa: E402
from twin.optimiser.program import optimise_paths  # noqa: E402
from twin.optimiser.tasks import METHODS, default_tilt_deg, path_task, pressing_depth_m, tool_contact  # noqa: E402
from twin.paths import ProjectedPath  # noqa: E402
from twin.robot import Robot, load_robot  # noqa: E402
from twin.shoes import shoe_mesh  # noqa: E402
from twin.taught import TaughtPositions  # noqa: E402


def resample(path: ProjectedPath, n: int) -> ProjectedPath:
    """The same path with n points, evenly along its length (normals interpolated)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path.points, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], n)
    p = np.column_stack([np.interp(t, s, path.points[:, k]) for k in range(3)])
    nn = np.column_stack([np.interp(t, s, path.normals[:, k]) for k in range(3)])
    nn /= np.linalg.norm(nn, axis=1)[:, None]
    return ProjectedPath(path.name, p, nn, float(s[-1]) / (n - 1), path.coverage, path.orientation_rpy_deg, path.tools,
                         path.tool_rpy_deg)


def service_optimiser(cell: Cell, robot: Robot, model: str, size: float, side: str) -> PathOptimiser:
    """The optimiser `optimise_paths` builds for one shoe: its collision model and its surface (the felt's depth)."""
    mesh = shoe_mesh(cell, model, size, side)
    return PathOptimiser(robot, CollisionModel(cell, robot, mesh), None, ShoeSurface(mesh.vertices, mesh.faces))


def timed(optimiser: PathOptimiser, task: Any, method: str, repeat: int, seed: np.ndarray) -> tuple[Any, float, float]:
    """(solution, best CPU seconds, best wall seconds) of `repeat` runs."""
    cpu, wall, sol = [], [], None
    for _ in range(repeat):
        t0, w0 = time.process_time(), time.perf_counter()
        sol = optimiser.optimise(task, method, seed)
        cpu.append(time.process_time() - t0)
        wall.append(time.perf_counter() - w0)
    return sol, min(cpu), min(wall)


def run(sizes: list[float], side: str, repeat: int, dense: int) -> dict[str, Any]:
    cell = load_cell()
    robot = load_robot(cell)
    seed = TaughtPositions(cell, robot).q_home  # where the service's planning pool seeds every shoe
    rows: list[dict[str, Any]] = []
    setup = []
    for size in sizes:
        steps, _ = steps_from_plan(cell, "classic-gloss", "oxford", size, side, None)
        t0 = time.process_time()
        optimiser = service_optimiser(cell, robot, "oxford", size, side)
        setup.append(time.process_time() - t0)
        for step in steps:
            contact = tool_contact(cell, step.tool, pressing_depth_m(cell, step.tool, step.force_n))
            for path in step.paths:
                for method in METHODS:
                    task = path_task(cell, path, contact, method, step.orientation_tolerance_deg)
                    sol, cpu, wall = timed(optimiser, task, method, repeat, seed)
                    ev = sol.evaluation
                    rows.append({"size": size, "step": step.step, "tool": step.tool, "path": path.name,
                                 "method": method, "points": len(task), "feasible": sol.feasible,
                                 "cpu_s": cpu, "wall_s": wall, "iterations": sol.iterations,
                                 "joint_travel": ev.joint_travel if ev else float("nan"),
                                 "min_manipulability": ev.min_manipulability if ev else float("nan"),
                                 "min_clearance": ev.min_clearance if ev else float("nan"),
                                 "reason": sol.reason})
    out: dict[str, Any] = {"sizes": sizes, "side": side, "repeat": repeat, "setup_cpu_s": setup, "paths": rows}
    key = lambda r: (r["size"], r["step"], r["tool"], r["path"])  # noqa: E731
    common = {k for k in {key(r) for r in rows}
              if all(r["feasible"] for r in rows if key(r) == k)}
    methods = {}
    for m in METHODS:
        mine = [r for r in rows if r["method"] == m]
        feas = [r for r in mine if r["feasible"]]
        comp = [r for r in mine if key(r) in common]
        methods[m] = {
            "points_per_s": sum(r["points"] for r in mine) / sum(r["cpu_s"] for r in mine),
            "points_per_s_feasible": (sum(r["points"] for r in feas) / sum(r["cpu_s"] for r in feas)) if feas else None,
            "feasible": f"{len(feas)}/{len(mine)}",
            "joint_travel_common": sum(r["joint_travel"] for r in comp),
            "min_manipulability_common": min((r["min_manipulability"] for r in comp), default=None),
            "median_ms_per_path": 1000 * statistics.median(r["cpu_s"] for r in mine),
        }
    out["methods"] = methods
    out["common_paths"] = len(common)
    both = {k for k in {key(r) for r in rows}
            if all(r["feasible"] for r in rows if key(r) == k and r["method"] != "dls")}
    out["paper_vs_fixed"] = {
        "paths": len(both),
        **{m: {"joint_travel": sum(r["joint_travel"] for r in rows if r["method"] == m and key(r) in both),
               "min_manipulability": min((r["min_manipulability"] for r in rows
                                          if r["method"] == m and key(r) in both), default=None)}
           for m in ("paper", "fixed-tcp")},
    }
    ratios = []
    for r in rows:
        if r["method"] == "paper" and r["path"] == "toe" and r["tool"] in ("hard-brush", "soft-brush"):
            f = next(x for x in rows if x["method"] == "fixed-tcp" and key(x) == key(r))
            ratios.append({"size": r["size"], "tool": r["tool"], "paper": r["joint_travel"],
                           "fixed_tcp": f["joint_travel"], "ratio": r["joint_travel"] / f["joint_travel"]})
    out["toe_ratio"] = ratios
    if dense:
        paths = steps_from_plan(cell, "classic-gloss", "oxford", 42.0, side, None)[0]
        toe = next(p for s in paths for p in s.paths if p.name == "toe")
        optimiser = service_optimiser(cell, robot, "oxford", 42.0, side)
        dense_rows = []
        for tool, force in (("hard-brush", 40.0), ("soft-brush", 25.0), ("sponge", None), ("spray-gun", None)):
            task = path_task(cell, resample(toe, dense), tool_contact(cell, tool, pressing_depth_m(cell, tool, force)),
                             "paper", default_tilt_deg(cell, tool))
            sol, cpu, wall = timed(optimiser, task, "paper", repeat, seed)
            dense_rows.append({"tool": tool, "points": dense, "feasible": sol.feasible, "cpu_ms": 1000 * cpu,
                               "wall_ms": 1000 * wall, "points_per_s": dense / cpu, "iterations": sol.iterations})
        out["dense"] = dense_rows
    return out


def grid(cell: Cell, robot: Robot, sizes: list[float], sides: list[str], methods: list[str]) -> dict[str, Any]:
    """The feasibility grid: every library plan x every shoe model x each method, over sizes and sides.

    Each shoe goes through `optimise_paths` as the service's planning pool sends it: the
    steps and their tolerances from `steps_from_plan`, the joints seeded at the taught home.
    A plan the compiler refuses on a model is kept with its reason ("refused")."""
    plans = PlanLibrary.load(cell, PlanContext.from_cell(cell), strict=False).names()
    models = list(cell.shoe_models)
    q_home = TaughtPositions(cell, robot).q_home  # plant_bridge.planning_pool seeds every shoe here
    rows: list[dict[str, Any]] = []
    refused: list[dict[str, Any]] = []
    w0 = time.perf_counter()
    for model in models:
        for size in sizes:
            for side in sides:
                w1 = time.perf_counter()
                mesh = shoe_mesh(cell, model, size, side)
                for plan in plans:
                    try:
                        steps, _ = steps_from_plan(cell, plan, model, size, side, None)
                    except Exception as e:  # noqa: BLE001 -- a refusal is a result of the grid, kept with its reason
                        refused.append({"plan": plan, "model": model, "size": size, "side": side,
                                        "reason": f"{type(e).__name__}: {e}"})
                        continue
                    for method in methods:
                        program = optimise_paths(cell, robot, model, size, side, steps, None, q_home, method,
                                                 mesh=mesh)
                        rows += [{"plan": plan, "model": model, "size": size, "side": side, "method": method,
                                  "step": r.step, "tool": r.tool, "path": r.path, "feasible": r.feasible,
                                  "reason": r.reason} for r in program.paths.values()]
                print(f"grid: {model} {size:g} {side} done in {time.perf_counter() - w1:.0f} s", file=sys.stderr,
                      flush=True)
    cells = []
    for plan in plans:
        for model in models:
            gone = any(r["plan"] == plan and r["model"] == model for r in refused)
            for method in methods:
                mine = [r for r in rows if r["plan"] == plan and r["model"] == model and r["method"] == method]
                cells.append({"plan": plan, "model": model, "method": method, "refused": gone,
                              "feasible": sum(r["feasible"] for r in mine), "paths": len(mine)})
    totals = {m: {"feasible": sum(c["feasible"] for c in cells if c["method"] == m),
                  "paths": sum(c["paths"] for c in cells if c["method"] == m)} for m in methods}
    return {"plans": plans, "models": models, "methods": methods, "sizes": sizes, "sides": sides,
            "wall_s": time.perf_counter() - w0, "cells": cells, "totals": totals, "refused": refused, "paths": rows}


def _grid_text(g: dict[str, Any]) -> list[str]:
    methods, models = g["methods"], g["models"]
    cell = {(c["plan"], c["model"], c["method"]): c for c in g["cells"]}
    width = max(9, *(len(m) for m in methods))
    block = " ".join(f"{m:>{width}s}" for m in methods)
    pw = max(13, *(len(p) for p in g["plans"]))
    lines = [f"feasibility grid: feasible paths / paths, sizes {', '.join(f'{s:g}' for s in g['sizes'])}, "
             f"sides {', '.join(g['sides'])} (optimise_paths, as the service; {g['wall_s']:.0f} s wall)", ""]
    lines.append(" " * pw + " | " + " | ".join(f"{m:^{len(block)}s}" for m in models))
    lines.append(" " * pw + " | " + " | ".join(block for _ in models))
    fmt = lambda c: "refused" if c["refused"] else f"{c['feasible']}/{c['paths']}"  # noqa: E731
    for plan in g["plans"]:
        lines.append(f"{plan:{pw}s} | " + " | ".join(
            " ".join(f"{fmt(cell[(plan, mo, me)]):>{width}s}" for me in methods) for mo in models))
    per_model = " | ".join(" ".join(
        f"{sum(c['feasible'] for c in g['cells'] if c['model'] == mo and c['method'] == me)}/"
        f"{sum(c['paths'] for c in g['cells'] if c['model'] == mo and c['method'] == me)}".rjust(width)
        for me in methods) for mo in models)
    lines.append(f"{'all':{pw}s} | {per_model}")
    lines.append("library: " + ", ".join(f"{m} {t['feasible']}/{t['paths']}" for m, t in g["totals"].items()))
    for r in g["refused"]:
        lines.append(f"  refused: {r['plan']} on {r['model']} {r['size']:g} {r['side']}: {r['reason']}")
    if "paper" in methods:
        lines.append("")
        lines.append("paper's infeasible paths in the grid (the reason up to its first ';'):")
        groups: dict[tuple[Any, ...], list[str]] = {}
        for r in g["paths"]:
            if r["method"] == "paper" and not r["feasible"]:
                why = (r["reason"] or "").split(";")[0]
                why = why.split(": ", 1)[1] if why.startswith(f"{r['path']} on ") else why
                k = (r["model"], r["size"], r["side"], r["step"], r["tool"], r["path"], why)
                groups.setdefault(k, []).append(r["plan"])
        for (mo, size, side, step, tool, path, why), plans in groups.items():
            lines.append(f"  {mo} {size:g} {side[0].upper()} {step} {path} on {tool} ({', '.join(plans)}): {why}")
    return lines


def _text(res: dict[str, Any]) -> str:
    lines = [f"classic-gloss on oxford {', '.join(f'{s:g}' for s in res['sizes'])} ({res['side']}); "
             f"CPU time, best of {res['repeat']}; per-shoe set-up {1000 * np.mean(res['setup_cpu_s']):.0f} ms "
             "(mesh, hull, fcl objects, surface samples), not counted", ""]
    lines.append(f"{'method':10s} {'points/s':>9s} {'pts/s feasible':>15s} {'feasible':>9s} {'ms/path':>8s} "
                 f"{'joint travel*':>14s} {'min manip*':>11s}")
    for m, v in res["methods"].items():
        pf = f"{v['points_per_s_feasible']:.0f}" if v["points_per_s_feasible"] else "-"
        mm = f"{v['min_manipulability_common']:.3f}" if v["min_manipulability_common"] is not None else "-"
        lines.append(f"{m:10s} {v['points_per_s']:9.0f} {pf:>15s} {v['feasible']:>9s} {v['median_ms_per_path']:8.1f} "
                     f"{v['joint_travel_common']:11.2f} rad {mm:>11s}")
    lines.append(f"* over the {res['common_paths']} paths every method finds feasible")
    pf = res["paper_vs_fixed"]
    lines.append(f"over the {pf['paths']} paths both (a) and (b) find feasible: joint travel "
                 f"{pf['paper']['joint_travel']:.2f} rad (paper) vs {pf['fixed-tcp']['joint_travel']:.2f} rad "
                 f"(fixed TCP); min manipulability {pf['paper']['min_manipulability']:.3f} vs "
                 f"{pf['fixed-tcp']['min_manipulability']:.3f}")
    lines.append("")
    lines.append("toe on the felt rollers: joint travel, variable TCP / fixed TCP (aim: at most 0.7)")
    for r in res["toe_ratio"]:
        lines.append(f"  size {r['size']:4g} {r['tool']:10s} {r['paper']:6.2f} / {r['fixed_tcp']:6.2f} rad = "
                     f"{r['ratio']:.2f}")
    if "dense" in res:
        lines.append("")
        lines.append("the size-42 toe resampled, paper's method, obstacle and felt-depth terms on "
                     "(aim: 300 points in under 50 ms)")
        for r in res["dense"]:
            lines.append(f"  {r['tool']:10s} {r['points']} points: {r['cpu_ms']:6.1f} ms CPU ({r['wall_ms']:6.1f} ms "
                         f"wall), {r['points_per_s']:6.0f} points/s, {r['iterations']} iterations, "
                         f"{'feasible' if r['feasible'] else 'infeasible'}")
    lines.append("")
    lines.append("infeasible paths:")
    for r in res["paths"]:
        if not r["feasible"] and r["method"] == "paper":
            lines.append(f"  size {r['size']:g} {r['reason']}")
    if "grid" in res:
        lines.append("")
        lines += _grid_text(res["grid"])
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="36,42,47")
    ap.add_argument("--side", default="right", choices=("left", "right"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dense", type=int, default=300, help="also time the toe resampled to this many points (0: no)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--grid-sizes", default="42", help="the feasibility grid's sizes")
    ap.add_argument("--grid-sides", default="right,left", help="the feasibility grid's sides")
    ap.add_argument("--grid-methods", default=",".join(METHODS), help="the feasibility grid's methods")
    ap.add_argument("--no-grid", action="store_true", help="skip the feasibility grid")
    ap.add_argument("--quick", action="store_true", help="size 42 only, best of 1; the grid at size 42")
    add_flags(ap)
    a = ap.parse_args()
    if a.quick:
        a.sizes, a.repeat, a.grid_sizes = "42", 1, "42"
    sides = [s for s in a.grid_sides.split(",") if s]
    methods = [m for m in a.grid_methods.split(",") if m]
    for s in sides:
        if s not in ("left", "right"):
            ap.error(f"--grid-sides: {s!r} is not left or right")
    for m in methods:
        if m not in METHODS:
            ap.error(f"--grid-methods: {m!r} is not one of {', '.join(METHODS)}")
    res = run([float(s) for s in a.sizes.split(",")], a.side, max(1, a.repeat), a.dense)
    if not a.no_grid:
        cell = load_cell()
        res["grid"] = grid(cell, load_robot(cell), [float(s) for s in a.grid_sizes.split(",")], sides, methods)
    print(json.dumps(res, indent=1, default=float) if a.json else _text(res))
    finish(figures(res), a)
    return 0


def _count(feasible: str) -> float:
    return float(feasible.split("/")[0])


def figures(res: dict[str, Any]) -> list[Figure]:
    """Issue 4's aims: the variable TCP's toe travel at most 0.7 of the fixed TCP's; a 300-point path
    in under 50 ms; and the paper's method finds at least as many paths as its baselines. Issue 14's:
    the paper's method finds every path of the library's grid feasible (the fixed TCP's fraction beside it)."""
    m = res["methods"]
    out = [Figure("optimise", "feasible paths, paper's method", _count(m["paper"]["feasible"]), "paths", ">=",
                  _count(m["fixed-tcp"]["feasible"]), _count(m["fixed-tcp"]["feasible"]), "fixed TCP"),
           Figure("optimise", "feasible paths, paper vs plain DLS", _count(m["paper"]["feasible"]), "paths", ">=",
                  _count(m["dls"]["feasible"]), _count(m["dls"]["feasible"]), "plain DLS")]
    ratios = [r["ratio"] for r in res["toe_ratio"]]
    out.append(Figure("optimise", "toe joint travel, variable / fixed TCP (worst)", max(ratios, default=float("inf")),
                      "x", "<=", 0.7, 1.0, "fixed TCP"))
    for r in res.get("dense", []):
        out.append(Figure("optimise", f"{r['points']}-point toe on {r['tool']}", r["cpu_ms"], "ms CPU", "<", 50.0,
                          1000.0 * r["points"] / m["dls"]["points_per_s"], "plain DLS at its points/s"))
    g = res.get("grid")
    if g and "paper" in g["methods"]:
        out.append(Figure("optimise", "library feasible, paper's method", _fraction(g, "paper"), "of paths", ">=", 1.0,
                          _fraction(g, "fixed-tcp") if "fixed-tcp" in g["methods"] else None, "fixed TCP"))
    return out


def _fraction(g: dict[str, Any], method: str) -> float:
    """Feasible / all paths of the grid by one method; NaN (an aim missed) if a plan was refused or none ran."""
    t = g["totals"][method]
    return t["feasible"] / t["paths"] if t["paths"] and not g["refused"] else float("nan")


if __name__ == "__main__":
    sys.exit(main())
