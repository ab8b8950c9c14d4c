"""`finishing-cell config`: the default cell configuration, for a plant engineer to start from.

    finishing-cell config export DIR [--force] [--json]

Writes the configuration shipped with the package (cell.toml, robot.toml, plant.toml, fmus.toml, shoes/,
plans/) into DIR: the checkout's `config/`, or the wheel's copy of it, whatever `$FINISHING_CELL_CONFIG`
says. Edit the files there, then run `finishing-cell up --config DIR` (any command takes `--config DIR`).
An existing file is never overwritten without `--force`; with any in the way, nothing is written.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path
from typing import Any

from plant_bridge.commands._common import emit, fail
from twin.defaults import shipped_dir, shipped_files

__all__ = ["register"]


def register(sub: Any) -> None:
    p = sub.add_parser("config", help="the default cell configuration: export it to edit")
    ps = p.add_subparsers(dest="config_command", metavar="SUBCOMMAND")

    def _help(_: argparse.Namespace) -> int:
        p.print_help()
        return 2

    p.set_defaults(func=_help)
    e = ps.add_parser(
        "export",
        help="write the default configuration into DIR, to edit and use with --config DIR",
        description="Write the configuration shipped with the package (cell.toml, robot.toml, plant.toml, "
        "fmus.toml, shoes/, plans/) into DIR, for a plant engineer to edit; then run any command with "
        "--config DIR. $FINISHING_CELL_CONFIG does not change what is written. Existing files are kept "
        "unless --force; with any in the way, nothing is written.",
    )
    e.add_argument("dir", type=Path, metavar="DIR", help="folder to write into (created if missing)")
    e.add_argument("--force", action="store_true", help="overwrite files that already exist in DIR")
    e.add_argument("--json", action="store_true", help='print {"from", "to", "written", "overwritten"} as JSON')
    e.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
    src = shipped_dir("config")
    files = shipped_files("config")
    if not files:
        return fail(f"config export: no default configuration at {src} (a broken install?)")
    dest: Path = args.dir
    if dest.exists() and not dest.is_dir():
        return fail(f"config export: {dest} is not a folder")
    existing = [f for f in files if (dest / f).exists()]
    if existing and not args.force:
        shown = ", ".join(str(dest / f) for f in existing[:3]) + (" ..." if len(existing) > 3 else "")
        return fail(f"config export: {len(existing)} of {len(files)} files already exist ({shown}); "
                    "nothing written; --force overwrites them")
    try:
        for f in files:
            (dest / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src / f, dest / f)  # the content only: an installed file's read-only mode stays behind
    except OSError as exc:
        return fail(f"config export: {exc}")
    over = set(existing)
    summary = {"from": str(src), "to": str(dest), "written": [str(dest / f) for f in files],
               "overwritten": [str(dest / f) for f in existing]}
    lines = [f"wrote {dest / f}" + (" (overwritten)" if f in over else "") for f in files]
    text = "\n".join([*lines, f"{len(files)} files from {src}; edit them, then run with --config {dest}"])
    emit(summary, args.json, text)
    return 0
