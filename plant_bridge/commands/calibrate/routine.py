"""`calibrate run`: the scripted routine, every mark of every machine, on a simulated plant."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from rich.table import Table

from plant_bridge.commands.calibrate.arguments import BadInput, error_line, guarded, number
from plant_bridge.commands.calibrate.output import console, fit_json, print_json
from twin.calibration import (
    CalibrationHistory,
    CalibrationRoutine,
    Displacement,
    MachineDone,
    MarkVisit,
    RoutineResult,
    SimulatedPointer,
    apply,
    displaced_cell,
    load_sim_displacements,
)
from twin.cell import Cell, default_config_dir, load_cell
from twin.errors import TwinError

__all__ = ["run"]


def _displacements(args: argparse.Namespace) -> dict[str, Displacement]:
    out = load_sim_displacements(args.state)
    for item in args.displace:
        name, sep, values = item.partition(":")
        if not sep or not name:
            raise BadInput(f"--displace {item!r}: give NAME:dx,dy,dz,yaw_deg (metres, degrees)")
        out[name] = Displacement.parse(values)
    return out


def _robot(cell: Cell, err: Console) -> Any:
    try:
        from twin.robot import load_robot
    except ImportError:
        err.print("note: no robot model (twin.robot); pointer poses not checked for reach")
        return None
    try:
        return load_robot(cell)
    except TwinError as e:
        err.print(f"note: robot model unavailable ({e}); pointer poses not checked for reach")
        return None


def _run_json(result: RoutineResult, stored: bool, displacements: dict[str, Displacement]) -> dict[str, Any]:
    machines = {}
    for name, r in result.results.items():
        entry: dict[str, Any] = {"ok": r.ok, "marks": len(r.measured), "skipped": list(r.skipped)}
        if r.fit is not None:
            entry.update(fit_json(r.fit))
        entry["error"] = None if r.error is None else str(r.error)
        machines[name] = entry
    return {
        "ok": result.ok,
        "stored": stored,
        "displacements": {k: [d.dx, d.dy, d.dz, d.yaw_deg] for k, d in displacements.items()},
        "machines": machines,
    }


@guarded
def run(args: argparse.Namespace) -> int:
    if args.live:
        raise BadInput(
            "calibrate run --live drives the real robot through the running service (finishing-cell up); "
            "offline only --sim is available"
        )
    noise_mm = number(args.noise_mm, "--noise-mm")
    if noise_mm < 0:
        raise BadInput("--noise-mm must not be negative")
    try:
        seed = int(args.seed)
    except ValueError:
        raise BadInput(f"--seed {args.seed!r} is not an integer") from None
    config = args.config if args.config is not None else default_config_dir()
    configured = load_cell(config)
    history = CalibrationHistory(args.state)
    cell = apply(configured, history)
    displacements = _displacements(args)
    # The simulated plant: machines where the configuration puts them, moved by the displacements.
    truth = displaced_cell(configured, displacements)
    pointer = SimulatedPointer(cell, truth, noise_mm, np.random.default_rng(seed))
    err = Console(stderr=True, highlight=False, markup=False)
    robot = None if args.no_ik else _robot(cell, err)
    routine = CalibrationRoutine(
        cell, pointer, machines=args.machine, robot=robot, confirm_move=args.confirm_move
    )

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        console=err,
        disable=args.json or not err.is_terminal,  # a bar only for a person watching
        transient=False,
    ) as progress:
        task = progress.add_task("calibrating", total=routine.steps)

        def on_event(ev: MarkVisit | MachineDone) -> None:
            if isinstance(ev, MarkVisit):
                progress.update(
                    task, completed=ev.step, description=f"{ev.machine} mark {ev.mark}/{ev.marks}"
                )
            else:
                progress.update(task, description="calibrated" if ev.machines_done == ev.machines else "")

        result = routine.run(on_event)

    stored = not args.dry_run
    if stored:
        for r in result.results.values():
            if r.fit is not None:
                history.record_frame(
                    r.fit,
                    measured=r.measured,
                    nominal=r.nominal,
                    confirmed_move=args.confirm_move,
                    source="routine-sim",
                )
    if args.json:
        print_json(_run_json(result, stored, displacements))
    else:
        out = console()
        t = Table("machine", "marks", "change [mm]", "turn [deg]", "max res. [mm]", "result", box=None)
        t.title = "calibration run (simulated)" + ("" if stored else ", dry run: nothing stored")
        for name, r in result.results.items():
            if r.fit is not None:
                t.add_row(
                    name,
                    str(len(r.measured)),
                    f"{r.fit.shift_mm:.2f}",
                    f"{r.fit.turn_deg:.3f}",
                    f"{r.fit.max_residual_mm:.3f}",
                    "ok" + (f" (skipped {list(r.skipped)})" if r.skipped else ""),
                )
            else:
                t.add_row(name, str(len(r.measured)), "", "", "", f"refused: {r.error}")
        out.print(t)
    failed = [n for n, r in result.results.items() if not r.ok]
    if failed:
        first = result.results[failed[0]]
        return error_line(
            f"{len(failed)} of {len(result.results)} machines not calibrated: {failed[0]}: {first.error}"
        )
    return 0
