"""Every bench under bench/, quick settings, one after the other; one table of every figure.

Each bench runs in its own process (`--quick --figures-json`) and measures its baseline in the
same run; this prints every figure with its aim, its baseline, their ratio and whether the aim is
met. `--check` exits non-zero if any aim is missed or any bench fails to run.

    python bench/all.py [--check] [--only mirror,load] [--skip ui]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.aims import FIGURES_MARK, Figure, table  # noqa: E402

REPO = Path(__file__).resolve().parent.parent

# (name, script and its quick arguments)
BENCHES: tuple[tuple[str, list[str]], ...] = (
    ("plans", ["bench/plans.py", "--quick"]),
    ("ik", ["bench/ik.py", "--quick"]),
    ("fmus", ["bench/fmus.py", "--quick"]),
    ("optimise", ["bench/optimise.py", "--quick"]),
    ("schedule", ["bench/schedule.py", "--quick"]),
    ("bridge", ["bench/bridge.py", "--quick"]),
    ("mirror", ["bench/mirror.py", "--quick"]),
    ("mirror-under-load", ["bench/mirror.py", "--under-load", "--n", "300", "--max-s", "180"]),
    ("ui", ["bench/ui.py", "--quick"]),
    ("load", ["bench/load.py", "--quick"]),
)


def run_one(name: str, argv: list[str], timeout_s: float) -> tuple[list[Figure], float, str | None]:
    """(figures, wall seconds, why it failed or None)."""
    t0 = time.monotonic()
    try:
        p = subprocess.run([sys.executable, *argv, "--figures-json"], cwd=REPO, capture_output=True, text=True,
                           timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return [], time.monotonic() - t0, f"no answer in {timeout_s:.0f} s"
    wall = time.monotonic() - t0
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith(FIGURES_MARK)]
    if not lines:
        tail = (p.stderr or p.stdout).strip().splitlines()[-3:]
        return [], wall, f"exit {p.returncode}, no figures: {' | '.join(tail)}"
    return [Figure.from_json(d) for d in json.loads(lines[-1][len(FIGURES_MARK):])], wall, None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit non-zero if an aim is missed or a bench fails")
    ap.add_argument("--only", default="", help="comma-separated bench names")
    ap.add_argument("--skip", default="", help="comma-separated bench names")
    ap.add_argument("--timeout", type=float, default=1200.0, help="seconds a bench may take")
    args = ap.parse_args()
    only = {s for s in args.only.split(",") if s}
    skip = {s for s in args.skip.split(",") if s}
    figures: list[Figure] = []
    failed: list[str] = []
    for name, argv in BENCHES:
        if (only and name not in only) or name in skip:
            continue
        print(f"running {name} ...", file=sys.stderr, flush=True)
        figs, wall, why = run_one(name, argv, args.timeout)
        print(f"  {name}: {len(figs)} figures in {wall:.0f} s" + (f"; FAILED: {why}" if why else ""),
              file=sys.stderr, flush=True)
        if why:
            failed.append(name)
            figures.append(Figure(name, f"ran ({why[:60]})", 0.0, "bool", "==", 1))
        figures += figs
    print(table(figures))
    missed = [f for f in figures if not f.met]
    print(f"\n{len(figures) - len(missed)} of {len(figures)} figures meet their aim"
          + (f"; missed: {', '.join(f'{f.bench}: {f.name}' for f in missed)}" if missed else ""))
    return 1 if args.check and (missed or failed) else 0


if __name__ == "__main__":
    sys.exit(main())
