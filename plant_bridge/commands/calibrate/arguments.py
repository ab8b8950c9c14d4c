"""What every `calibrate` subcommand shares on the way in: one-line errors, points, numbers, the cell.

Bad input ends as one line on stderr, `finishing-cell: error: <reason>`, exit 2
(CONTRACT.md section 5): argparse's own errors (`one_line_errors`) and the handlers'
(`guarded` turns a `BadInput`, a `TwinError` or an `OSError` into that line).
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

import numpy as np

from twin.calibration import DEFAULT_STATE_DIR, CalibrationHistory, apply
from twin.cell import Cell, default_config_dir, load_cell
from twin.errors import TwinError

__all__ = [
    "PROG",
    "BadInput",
    "error_line",
    "one_line_errors",
    "point",
    "number",
    "common_options",
    "guarded",
    "cell_and_history",
]

PROG = "finishing-cell"
# Lets argparse take "-0.5,0.2,0.9" as a value, not an option.
_NEGATIVE_VALUE = re.compile(r"^-\.?\d[\d.,eE+-]*$")

Handler = Callable[[argparse.Namespace], int]


class BadInput(Exception):
    """A value on the command line that cannot be used; the message says what to give."""


def error_line(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return 2


def one_line_errors(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Make argparse report bad input as one line on stderr (no usage dump)."""

    def error(message: str) -> NoReturn:
        error_line(f"{parser.prog.removeprefix(PROG + ' ')}: {message}")
        raise SystemExit(2)

    parser.error = error  # type: ignore[method-assign]
    parser._negative_number_matcher = _NEGATIVE_VALUE  # type: ignore[attr-defined]
    return parser


def point(text: str, option: str) -> tuple[float, float, float]:
    """`X,Y,Z` in metres."""
    parts = text.split(",")
    try:
        v = tuple(float(p) for p in parts)
    except ValueError:
        raise BadInput(f"{option} {text!r}: give X,Y,Z in metres") from None
    if len(v) != 3 or not all(np.isfinite(v)):
        raise BadInput(f"{option} {text!r}: give X,Y,Z in metres (three finite numbers)")
    return v  # type: ignore[return-value]


def number(text: str, option: str) -> float:
    """A finite number."""
    try:
        v = float(text)
    except ValueError:
        raise BadInput(f"{option} {text!r} is not a number") from None
    if not np.isfinite(v):
        raise BadInput(f"{option} must be a finite number")
    return v


def common_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument("--config", type=Path, default=None, help="config folder (default: the cell's config/)")
    p.add_argument(
        "--state", type=Path, default=DEFAULT_STATE_DIR, help=f"state folder (default ./{DEFAULT_STATE_DIR})"
    )


def guarded(handler: Handler) -> Handler:
    def run(args: argparse.Namespace) -> int:
        try:
            return handler(args)
        except (BadInput, TwinError, OSError) as e:
            return error_line(str(e))

    return run


def cell_and_history(args: argparse.Namespace) -> tuple[Cell, CalibrationHistory]:
    """The configured cell with every calibration kept in `--state` applied, and that history."""
    config = args.config if args.config is not None else default_config_dir()
    history = CalibrationHistory(args.state)
    return apply(load_cell(config), history), history
