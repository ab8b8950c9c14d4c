"""`finishing-cell calibrate`: machine frames, brush radii, the history, the scripted routine.

    calibrate frame --machine NAME --measured X,Y,Z X,Y,Z X,Y,Z [...] [--nominal X,Y,Z ...]
                    [--dry-run] [--confirm-move] [--json] [--config DIR] [--state DIR]
    calibrate brush --brush NAME --radius-mm R [--contact-work-kj W] [--dry-run] [--json] ...
    calibrate history [--machine NAME | --brush NAME] [--json] ...
    calibrate run --sim [--displace NAME:dx,dy,dz,yaw_deg ...] [--noise-mm S] [--seed N]
                  [--machine NAME ...] [--confirm-move] [--dry-run] [--no-ik] [--json] ...

Everything runs offline on the twin (`twin.calibration`); results are kept in
`STATE/calibration.jsonl` (CONTRACT.md sections 5 and 8). Points are metres in the robot
base frame (measured) or the machine frame (nominal).

One module a subcommand: `frame`, `brush`, `history`, `routine` (`run`); `arguments`
and `output` hold what they share on the way in and out. This module builds the parsers.
"""

from __future__ import annotations

import argparse

from plant_bridge.commands.calibrate.arguments import common_options, one_line_errors
from plant_bridge.commands.calibrate.brush import brush
from plant_bridge.commands.calibrate.frame import frame
from plant_bridge.commands.calibrate.history import history
from plant_bridge.commands.calibrate.routine import run

__all__ = ["register"]


def register(subparsers: argparse._SubParsersAction) -> None:
    cal = one_line_errors(
        subparsers.add_parser(
            "calibrate",
            help="calibrate machine frames and brush radii (paper section 9)",
            description="Calibrate machine frames from pointer marks and brush radii from the photocell.",
        )
    )
    sub = cal.add_subparsers(dest="calibrate_command", metavar="WHAT")
    cal.set_defaults(func=lambda a: _help(cal))

    fr = one_line_errors(
        sub.add_parser("frame", help="a machine's pose from measured reference marks (CONTRACT section 8)")
    )
    fr.add_argument("--machine", required=True, help="the machine's name")
    fr.add_argument(
        "--measured", nargs="+", required=True, metavar="X,Y,Z", help="measured marks, robot base frame [m]"
    )
    fr.add_argument(
        "--nominal", nargs="+", metavar="X,Y,Z", help="the marks in the machine frame [m] (default: config)"
    )
    fr.add_argument("--dry-run", action="store_true", help="fit and print, store nothing")
    fr.add_argument("--confirm-move", action="store_true", help="accept a pose far from the last one")
    common_options(fr)
    fr.set_defaults(func=frame)

    br = one_line_errors(
        sub.add_parser("brush", help="record a photocell radius measurement of a felt roller")
    )
    br.add_argument("--brush", required=True, help="the roller's name")
    br.add_argument("--radius-mm", required=True, help="measured radius [mm]")
    br.add_argument(
        "--contact-work-kj",
        default=None,
        help="the roller's cumulative contact work [kJ], for the wear model",
    )
    br.add_argument("--dry-run", action="store_true", help="check and print, store nothing")
    common_options(br)
    br.set_defaults(func=brush)

    hi = one_line_errors(sub.add_parser("history", help="every calibration kept in the state folder"))
    which = hi.add_mutually_exclusive_group()
    which.add_argument("--machine", help="only this machine's frame calibrations")
    which.add_argument("--brush", help="only this roller's radius measurements")
    common_options(hi)
    hi.set_defaults(func=history)

    ru = one_line_errors(sub.add_parser("run", help="the scripted routine: every mark of every machine"))
    mode = ru.add_mutually_exclusive_group(required=True)
    mode.add_argument("--sim", action="store_true", help="measure a simulated plant")
    mode.add_argument(
        "--live", action="store_true", help="drive the real robot (through the running service)"
    )
    ru.add_argument(
        "--displace",
        nargs="+",
        action="extend",
        default=[],
        metavar="NAME:dx,dy,dz,yaw_deg",
        help="move a simulated machine from its configured pose [m, deg] (over STATE/sim-displacements.json)",
    )
    ru.add_argument(
        "--machine", action="append", default=None, help="calibrate only this machine (repeatable)"
    )
    ru.add_argument(
        "--noise-mm", default="0.05", help="pointer measuring noise, one sigma [mm] (default 0.05)"
    )
    ru.add_argument("--seed", default="0", help="random seed of the simulated noise (default 0)")
    ru.add_argument("--confirm-move", action="store_true", help="accept poses far from the last ones")
    ru.add_argument("--dry-run", action="store_true", help="calibrate and print, store nothing")
    ru.add_argument(
        "--no-ik", action="store_true", help="do not check the pointer poses with the robot model"
    )
    common_options(ru)
    ru.set_defaults(func=run)


def _help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2
