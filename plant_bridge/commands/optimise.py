"""`finishing-cell optimise`: every path of a plan, optimised for one shoe (CONTRACT.md sections 5, 6).

    finishing-cell optimise --model M --size S [--side left|right] [--mesh FILE] --plan P --out DIR
                            [--method paper|fixed-tcp|dls] [--shoe-id ID] [--verify] [--config DIR] [--json]

`P` is a plan of the cell's library or a `.plan` file. Writes `DIR/report.json` (the
contract's report) and one RAPID module `DIR/<module>.mod` a feasible path, named
`<shoe>_<step>_<path>_<digest>` for the shoe `--shoe-id` (default `<model>-<size>-<R|L>`),
the digest holding the module's text (two modules of different content never share a
name), and the system module `DIR/cell_tools.sys` with the tools' PERS
tooldata the path modules use (load it into the task first). `--verify` replays the paths in PyBullet (paper step e).

Exit codes: 0 every path feasible (and verified); 3 the report is written but some path
is infeasible or failed the replay (stderr says how many; the report says why); 2 bad
input (one line on stderr).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

from plant_bridge.commands._common import add_config_arg, emit, fail
from twin.cell import Cell, load_cell
from twin.cell_tools import TOOLS_MODULE, tools_module
from twin.errors import TwinError
from twin.optimiser import METHODS, ShoeProgram, StepSpec, optimise_paths, shoe_key
from twin.optimiser.tasks import default_tilt_deg
from twin.robot import load_robot
from twin.shoes import shoe_mesh, validate_side, validate_size
from twin.templates import project_all

__all__ = ["register", "steps_from_plan", "steps_from_pairs"]

_EXIT_INFEASIBLE = 3


class _Refused(Exception):
    pass


def register(sub: Any) -> None:
    p = sub.add_parser(
        "optimise",
        help="optimise every path of a plan for one shoe: report.json and RAPID modules",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--model", required=True, help="shoe model (config/shoes)")
    p.add_argument("--size", required=True, help="EU size, 35 to 48, whole or half")
    p.add_argument("--side", default="right", choices=("left", "right"))
    p.add_argument("--mesh", type=Path, default=None, metavar="FILE", help="the shoe's surface (STL, OBJ, PLY; metres)")
    p.add_argument("--plan", default=None, metavar="P", help="a library plan name or a .plan file")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="where report.json and the .mod files go")
    p.add_argument("--method", default="paper", choices=METHODS,
                   help="paper: redundancy resolution with the variable TCP (default); fixed-tcp; dls: the baseline")
    p.add_argument("--shoe-id", default=None, help="the shoe whose module names to use")
    p.add_argument("--verify", action="store_true", help="replay the paths in PyBullet and report other contacts")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.add_argument("--tool-paths", default=None, help=argparse.SUPPRESS)  # tool:path[@force_n],... without a plan
    add_config_arg(p)
    p.set_defaults(func=_run)


# ------------------------------------------------------------------ steps
def steps_from_pairs(cell: Cell, text: str, paths: dict[str, Any]) -> list[StepSpec]:
    """`tool:path[@force_n],...` as one step per pair (indices 0, 1, ...)."""
    out = []
    for i, item in enumerate(t for t in text.split(",") if t.strip()):
        spec, _, force = item.strip().partition("@")
        tool, sep, path = spec.partition(":")
        if not sep or not tool or not path:
            raise _Refused(f"--tool-paths: {item!r} is not tool:path[@force_n]")
        if path not in paths:
            raise _Refused(f"--tool-paths: no template {path!r}; the shoe has {', '.join(sorted(paths))}")
        try:
            force_n = float(force) if force else None
        except ValueError:
            raise _Refused(f"--tool-paths: force {force!r} is not a number of newtons") from None
        kind = cell.tool(tool).kind
        step = {"roller": "brush", "sponge": "cream", "spray": "spray"}[kind]
        out.append(StepSpec(i, step, tool, force_n, (paths[path],),
                            orientation_tolerance_deg=default_tilt_deg(cell, tool)))
    return out


def steps_from_plan(cell: Cell, plan_arg: str, model: str, size: float, side: str,
                    mesh: Path | None) -> tuple[list[StepSpec], str]:
    """The contact steps of a library plan or a plan file, their templates projected on the shoe."""
    from plant_bridge.plans import PlanContext, PlanError, PlanLibrary, load_plan_text, plan_for_model, step_tilt_deg

    ctx = PlanContext.from_cell(cell)
    try:
        library = PlanLibrary.load(cell, ctx, strict=False)
        file = Path(plan_arg)
        if file.is_file():
            plan = load_plan_text(file.read_text(encoding="utf-8"), ctx, str(file), library)
        elif plan_arg in library:
            plan = library.get(plan_arg)
        else:
            known = ", ".join(library.names()) or "(none)"
            raise _Refused(f"--plan {plan_arg}: no such file, nor a library plan ({known})")
        plan = plan_for_model(plan, ctx, model)
    except PlanError as e:
        diags = getattr(e, "diagnostics", None)
        raise _Refused(diags[0].format() if diags else str(e)) from None
    except OSError as e:
        raise _Refused(f"--plan {plan_arg}: {e.strerror or e}") from None
    names = sorted({p for s in plan.steps if s.contact for p in s.paths})
    projected = project_all(cell, model, size, side, mesh, names=names)
    steps = [StepSpec(i, s.step, str(s.tool), s.force_n, tuple(projected[p] for p in s.paths),
                      orientation_tolerance_deg=step_tilt_deg(cell, s))
             for i, s in enumerate(plan.steps) if s.contact]
    return steps, plan.content_hash


# ------------------------------------------------------------------ output
def _summary(program: ShoeProgram, out: Path, problems: Sequence[str] | None, plan_hash: str | None) -> dict[str, Any]:
    paths = []
    for r in program.paths.values():
        paths.append({"step_index": r.step_index, "step": r.step, "path": r.path, "tool": r.tool,
                      "feasible": r.feasible, "reason": r.reason, "module": r.module, "points": len(r.targets),
                      "joint_travel": _round(r.joint_travel, 4), "min_clearance": _round(r.min_clearance, 5),
                      "min_manipulability": _round(r.min_manipulability, 4), "duration_s": _round(r.duration_s, 3),
                      "seconds": _round(r.seconds, 4)})
    return {"out": str(out), "report": str(out / "report.json"), "feasible": program.feasible,
            "method": program.method, "shoe": program.shoe_key, "plan_hash": plan_hash,
            "modules": [str(out / f"{m}.mod") for m in program.modules], "verified": problems is not None,
            "problems": list(problems or []), "paths": paths}


def _round(x: float, digits: int) -> float | None:
    return round(float(x), digits) if x == x and abs(x) != float("inf") else None


def _text(program: ShoeProgram, out: Path, problems: Sequence[str] | None) -> str:
    lines = [f"{program.shoe_key}: {len(program.paths)} paths, method {program.method}, written to {out}"]
    for r in program.paths.values():
        head = f"  step {r.step_index + 1} {r.step:6s} {r.path:10s} {r.tool:11s}"
        if r.feasible:
            lines.append(f"{head} ok  {len(r.targets):4d} points  travel {r.joint_travel:6.2f} rad  "
                         f"clearance {r.min_clearance * 1000:6.1f} mm  manipulability {r.min_manipulability:.3f}  "
                         f"{r.duration_s:5.1f} s  {r.module}.mod")
        else:
            lines.append(f"{head} INFEASIBLE: {r.reason}")
    if problems is not None:
        lines.append("  replay in PyBullet, contact depths measured: " + (
            "every contact at its planned depth, nothing else touched" if not problems
            else f"{len(problems)} problem(s)"))
        lines.extend(f"    {p}" for p in problems)
    return "\n".join(lines)


def _verify(cell: Cell, robot: Any, program: ShoeProgram, mesh: Any) -> list[str]:
    """The twin's replay, its measured depths written into the report's points (`contact_depth_mm`).

    What PyBullet prints (its banner, URDF warnings) goes to stderr, not into --json.
    """
    with _stdout_to_stderr():
        from twin.optimiser.verify import twin_depths_into_report, verify_in_twin

        verification = verify_in_twin(cell, robot, program, mesh)
    twin_depths_into_report(program.report, verification)
    return verification.problems


@contextlib.contextmanager
def _stdout_to_stderr() -> Iterator[None]:
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


# ------------------------------------------------------------------ the command
@contextlib.contextmanager
def _progress(total: int, quiet: bool) -> Iterator[Callable[[str, bool], None]]:
    """A progress bar on stderr, one tick a path (only on a terminal, never with --json)."""
    if quiet or not sys.stderr.isatty():
        yield lambda name, ok: None
        return
    with Progress(TextColumn("optimising"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.description}"),
                  console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task("", total=total)
        yield lambda name, ok: bar.update(task, advance=1, description=f"{name} {'ok' if ok else 'INFEASIBLE'}")


def _run(args: argparse.Namespace) -> int:
    try:
        cell = load_cell(args.config)
        size = validate_size(args.size)
        side = validate_side(args.side)
        if args.tool_paths is not None:
            paths = project_all(cell, args.model, size, side, args.mesh)
            steps, plan_hash = steps_from_pairs(cell, args.tool_paths, paths), None
        elif args.plan is not None:
            steps, plan_hash = steps_from_plan(cell, args.plan, args.model, size, side, args.mesh)
        else:
            raise _Refused("--plan is required (a library plan name or a .plan file)")
        robot = load_robot(cell)
        mesh = shoe_mesh(cell, args.model, size, side, args.mesh)
        key = args.shoe_id or shoe_key(args.model, size, side)
        with _progress(sum(len(s.paths) for s in steps), quiet=args.json) as step_done:
            program = optimise_paths(cell, robot, args.model, size, side, steps, method=args.method, key=key,
                                     mesh=mesh, progress=step_done)
        problems = _verify(cell, robot, program, mesh) if args.verify else None
    except (_Refused, TwinError) as e:
        return fail(str(e), 2)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "report.json").write_text(json.dumps(program.report, indent=1) + "\n", encoding="utf-8")
        for name, text in program.modules.items():
            (args.out / f"{name}.mod").write_text(text, encoding="utf-8")
        (args.out / f"{TOOLS_MODULE}.sys").write_text(tools_module(cell), encoding="utf-8")
    except OSError as e:
        return fail(f"--out {args.out}: {e.strerror or e}", 2)
    emit(_summary(program, args.out, problems, plan_hash), args.json, _text(program, args.out, problems))
    bad = sum(1 for r in program.paths.values() if not r.feasible)
    if bad:
        return fail(f"{bad} of {len(program.paths)} paths are infeasible; {args.out / 'report.json'} says why",
                    _EXIT_INFEASIBLE)
    if problems:
        return fail(f"the twin's replay found {len(problems)} problem(s): a contact off its planned depth or "
                    "something else touched", _EXIT_INFEASIBLE)
    return 0
