"""`finishing-cell`: the one console script (CONTRACT.md section 5).

Each subcommand family lives in `plant_bridge/commands/<name>.py` and exposes
`register(subparsers)`, which adds its parser and sets `func` (returning an exit code).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import NoReturn

__all__ = ["main", "build_parser"]

# Subcommand modules under plant_bridge.commands, in the order `--help` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "up",
    "order",
    "plan",
    "optimise",
    "templates",
    "schedule",
    "calibrate",
    "fmus",
    "config",
    "replay",
    "router",
)


class OneLineParser(argparse.ArgumentParser):
    """Bad arguments end in one line on stderr: `finishing-cell: error: <reason>` (CONTRACT.md section 5)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"finishing-cell: error: {self.prog.removeprefix('finishing-cell').strip() or 'usage'}: "
                     f"{' '.join(message.split())} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="finishing-cell",
        description="Plant-integration service and digital twin of a robotic shoe-finishing cell.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for name in COMMAND_MODULES:
        importlib.import_module(f"plant_bridge.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
