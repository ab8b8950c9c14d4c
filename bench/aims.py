"""Figures, their aims and their baselines: what every bench prints last, and what `--check` checks.

A bench builds a list of `Figure`s: the value it measured, the aim it must meet (a comparison
with a bound, never loosened here), and the baseline measured in the same run with their ratio.
`finish` prints them as one table, writes them as JSON for bench/all.py when asked, and with
`--check` exits non-zero when any aim is missed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass

__all__ = ["Figure", "add_flags", "finish", "table", "FIGURES_MARK", "NAN"]

NAN = math.nan  # the bound of a figure with no aim of its own ("info")

FIGURES_MARK = "BENCH-FIGURES "  # the line bench/all.py reads: this mark, then the figures as JSON

_OPS = {"<": lambda v, b: v < b, "<=": lambda v, b: v <= b, ">": lambda v, b: v > b, ">=": lambda v, b: v >= b,
        "==": lambda v, b: v == b, "info": lambda v, b: True}


@dataclass(frozen=True)
class Figure:
    """One measured figure: `value` against the aim `op bound`, beside `baseline` (same run)."""

    bench: str
    name: str
    value: float
    unit: str
    op: str  # one of < <= > >= ==, or "info": a figure with no aim of its own (shown beside its baseline)
    bound: float = math.nan
    baseline: float | None = None
    baseline_name: str = ""

    @property
    def met(self) -> bool:
        return self.op == "info" or (math.isfinite(self.value) and _OPS[self.op](self.value, self.bound))

    @property
    def ratio(self) -> float | None:
        """value / baseline (None without a baseline)."""
        if self.baseline is None or self.baseline == 0:
            return None
        return self.value / self.baseline

    def to_json(self) -> dict:
        d = {**asdict(self), "met": self.met, "ratio": self.ratio}
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}

    @classmethod
    def from_json(cls, d: dict) -> Figure:
        bound = math.nan if d.get("bound") is None else float(d["bound"])
        return cls(d["bench"], d["name"], float(d["value"]), d["unit"], d["op"], bound,
                   None if d.get("baseline") is None else float(d["baseline"]), d.get("baseline_name", ""))


def _num(v: float | None) -> str:
    if v is None:
        return "-"
    if not math.isfinite(v):
        return str(v)
    a = abs(v)
    return f"{v:.3g}" if a < 1000 else f"{v:,.0f}"


def table(figures: Sequence[Figure]) -> str:
    rows = [("bench", "figure", "value", "aim", "baseline", "ratio", "met?")]
    for f in figures:
        base = "-" if f.baseline is None else f"{_num(f.baseline)} {f.unit} ({f.baseline_name})"
        aim = "-" if f.op == "info" else f"{f.op} {_num(f.bound)} {f.unit}"
        met = "-" if f.op == "info" else "yes" if f.met else "NO"
        rows.append((f.bench, f.name, f"{_num(f.value)} {f.unit}", aim, base,
                     "-" if f.ratio is None else f"{f.ratio:.3g}x", met))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def add_flags(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--check", action="store_true", help="exit non-zero when an aim is missed")
    ap.add_argument("--figures-json", action="store_true", help=f"also print '{FIGURES_MARK}<json>' (bench/all.py)")


def finish(figures: Sequence[Figure], args: argparse.Namespace) -> None:
    """Print the table (and the JSON line); with --check exit 1 if an aim is missed."""
    print(table(figures), flush=True)
    if getattr(args, "figures_json", False):
        print(FIGURES_MARK + json.dumps([f.to_json() for f in figures]), flush=True)
    missed = [f for f in figures if not f.met]
    if missed:
        print(f"aims NOT met: {', '.join(f'{f.bench}: {f.name}' for f in missed)}", file=sys.stderr)
        if getattr(args, "check", False):
            sys.exit(1)
