"""`calibrate frame`: a machine's pose from measured reference marks (CONTRACT.md section 8)."""

from __future__ import annotations

import argparse

from rich.table import Table

from plant_bridge.commands.calibrate.arguments import cell_and_history, guarded, point
from plant_bridge.commands.calibrate.output import console, fit_json, fmt, print_json, rpy_deg
from twin.calibration import calibrate_machine, machine_dependents

__all__ = ["frame"]


@guarded
def frame(args: argparse.Namespace) -> int:
    measured = [point(t, "--measured") for t in args.measured]
    nominal = [point(t, "--nominal") for t in args.nominal] if args.nominal else None
    cell, history = cell_and_history(args)
    fit = calibrate_machine(cell, args.machine, measured, nominal, confirm_move=args.confirm_move)
    nominal_used = nominal if nominal is not None else list(cell.machine(args.machine).marks)
    if not args.dry_run:
        history.record_frame(
            fit, measured=measured, nominal=nominal_used, confirmed_move=args.confirm_move, source="cli"
        )
    moves = machine_dependents(cell, args.machine)
    if args.json:
        moved = {"tools": list(moves.tools), "storages": list(moves.storages)}
        print_json({**fit_json(fit), "moves": moved, "stored": not args.dry_run})
        return 0
    out = console()
    roll, pitch, yaw = rpy_deg(fit.pose.quaternion)
    stored = "dry run: nothing stored" if args.dry_run else f"stored in {history.path}"
    out.print(f"{args.machine}: pose from {len(measured)} marks ({stored})")
    out.print(f"  position    [{fmt(fit.pose.position)}] m")
    out.print(f"  quaternion  [{fmt(fit.pose.quaternion, 6)}] (w, x, y, z)")
    out.print(f"  rpy         roll {roll:.3f}, pitch {pitch:.3f}, yaw {yaw:.3f} deg")
    out.print(f"  change      {fit.shift_mm:.2f} mm, {fit.turn_deg:.3f} deg from the last pose")
    table = Table("mark", "nominal (machine) [m]", "measured (base) [m]", "residual [mm]", box=None)
    for i, (n, m, r) in enumerate(zip(nominal_used, measured, fit.residuals_mm, strict=True), start=1):
        table.add_row(str(i), fmt(n, 4), fmt(m, 4), f"{r:.3f}")
    out.print(table)
    out.print(f"  max residual {fit.max_residual_mm:.3f} mm (mark {fit.worst_mark}), rms {fit.rms_mm:.3f} mm")
    storages = ", ".join(str(i) for i in moves.storages) or "none"
    out.print(f"  moves with it: tools {', '.join(moves.tools) or 'none'}; storages {storages}")
    return 0
