"""`calibrate brush`: a photocell radius measurement of a felt roller moves its TCP; the wear model."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from plant_bridge.commands.calibrate.arguments import BadInput, cell_and_history, guarded, number
from plant_bridge.commands.calibrate.output import console, fmt, print_json
from twin.calibration import CalibrationHistory, WearModel, calibrate_brush, wear_samples
from twin.cell import Cell

__all__ = ["brush", "wear_summary"]


def wear_summary(cell: Cell, history: CalibrationHistory, tool: str) -> dict[str, Any] | None:
    samples = wear_samples(history, tool)
    if not samples:
        return None
    model = WearModel.fit(cell.tool(tool), samples)
    due = model.next_measurement_due()
    at_min = model.usage_at_minimum()
    return {
        "rate_mm_per_kj": model.rate_mm_per_unit,
        "samples": model.samples,
        "next_measurement_due_kj": None if due is None or not np.isfinite(due) else due,
        "minimum_at_kj": None if at_min is None or not np.isfinite(at_min) else at_min,
    }


@guarded
def brush(args: argparse.Namespace) -> int:
    radius_mm = number(args.radius_mm, "--radius-mm")
    work = None if args.contact_work_kj is None else number(args.contact_work_kj, "--contact-work-kj")
    if work is not None and work < 0:
        raise BadInput("--contact-work-kj must not be negative")
    cell, history = cell_and_history(args)
    cal = calibrate_brush(cell, args.brush, radius_mm)
    if not args.dry_run:
        history.record_brush(
            cal.tool,
            cal.radius_mm,
            previous_radius_mm=cal.previous_radius_mm,
            contact_work_kj=work,
            contact_position=cal.contact_position,
            source="cli",
        )
    wear = wear_summary(cell, history, cal.tool)
    if args.json:
        print_json({**cal.to_dict(), "contact_work_kj": work, "wear": wear, "stored": not args.dry_run})
        return 0
    out = console()
    stored = "dry run: nothing stored" if args.dry_run else f"stored in {history.path}"
    out.print(f"{cal.tool}: radius {cal.radius_mm:.2f} mm (was {cal.previous_radius_mm:.2f} mm; {stored})")
    out.print(
        f"  new contact point (TCP) [{fmt(cal.contact_position)}] m, moved {cal.contact_shift_mm:.2f} mm"
    )
    minimum = f"{cal.min_radius_mm:g} mm" if cal.min_radius_mm is not None else "not configured"
    out.print(f"  new roller {cal.new_radius_mm:g} mm, minimum {minimum}")
    if wear and wear["rate_mm_per_kj"] is not None:
        due = wear["next_measurement_due_kj"]
        out.print(
            f"  wear {wear['rate_mm_per_kj']:.4g} mm/kJ over {wear['samples']} measurements; "
            + (f"next measurement at {due:.1f} kJ" if due is not None else "no measurement due")
        )
    if cal.alarm:
        out.print(f"  ALARM: {cal.alarm}")
    return 0
