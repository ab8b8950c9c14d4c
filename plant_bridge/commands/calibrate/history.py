"""`calibrate history`: every calibration kept in the state folder, frame drift and brush wear."""

from __future__ import annotations

import argparse
from datetime import datetime

from rich.table import Table

from plant_bridge.commands.calibrate.arguments import cell_and_history, guarded
from plant_bridge.commands.calibrate.brush import wear_summary
from plant_bridge.commands.calibrate.output import console, fmt, no_wrap, print_json
from twin.calibration import BrushRecord, FrameRecord, frame_drift

__all__ = ["history"]


def _when(ts: float) -> str:
    return datetime.fromtimestamp(ts).strftime("%Y-%m-%d %H:%M")


@guarded
def history(args: argparse.Namespace) -> int:
    cell, history = cell_and_history(args)
    if args.machine is not None:
        cell.machine(args.machine)
        entries = history.entries(kind="frame", name=args.machine)
    elif args.brush is not None:
        cell.tool(args.brush)
        entries = history.entries(kind="brush", name=args.brush)
    else:
        entries = history.entries()
    if args.json:
        print_json([e.to_dict() for e in entries])
        return 0
    out = console(width=150)
    if not entries:
        out.print(f"no calibrations in {history.path}")
        return 0
    frames = [e for e in entries if isinstance(e, FrameRecord)]
    brushes = [e for e in entries if isinstance(e, BrushRecord)]
    if frames:
        drift: dict[int, float] = {}
        for machine in dict.fromkeys(e.machine for e in frames):
            if machine in cell.machines:
                mine = [e for e in frames if e.machine == machine]
                for e, d in zip(mine, frame_drift(cell, history, machine), strict=False):
                    drift[id(e)] = d.shift_from_first_mm
        t = Table(
            "time",
            "machine",
            "position [m]",
            "change [mm]",
            "drift [mm]",
            "max res. [mm]",
            "source",
            box=None,
        )
        t.title = "frames"
        for e in frames:
            change = (
                "" if e.shift_mm is None else f"{e.shift_mm:.2f}" + (" (moved)" if e.confirmed_move else "")
            )
            d = drift.get(id(e))
            t.add_row(
                _when(e.ts),
                e.machine,
                fmt(e.position, 4),
                change,
                "" if d is None else f"{d:.2f}",
                f"{e.max_residual_mm:.3f}",
                e.source,
            )
        out.print(no_wrap(t))
    if brushes:
        t = Table("time", "brush", "radius [mm]", "change [mm]", "work [kJ]", "source", box=None)
        t.title = "brushes"
        for e in brushes:
            change = "" if e.previous_radius_mm is None else f"{e.radius_mm - e.previous_radius_mm:+.2f}"
            work = "" if e.contact_work_kj is None else f"{e.contact_work_kj:.1f}"
            t.add_row(_when(e.ts), e.tool, f"{e.radius_mm:.2f}", change, work, e.source)
        out.print(no_wrap(t))
        for tool in dict.fromkeys(e.tool for e in brushes):
            wear = wear_summary(cell, history, tool) if tool in cell.tools else None
            if wear and wear["rate_mm_per_kj"] is not None:
                due, at_min = wear["next_measurement_due_kj"], wear["minimum_at_kj"]
                out.print(
                    f"{tool}: wear {wear['rate_mm_per_kj']:.4g} mm/kJ; next measurement "
                    + (f"at {due:.1f} kJ" if due is not None else "not due")
                    + (f"; minimum radius at {at_min:.0f} kJ" if at_min is not None else "")
                )
    return 0
