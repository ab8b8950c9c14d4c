"""No command prints PyBullet's banner or its `argv[0]=` lines (issue 13, hygiene).

Each check runs a real process and reads its stdout and stderr as a user's terminal
or the service's log would: PyBullet's lines are C `printf`s, invisible to pytest's
capture of Python's streams.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

BANNER = "pybullet build time"
ARGV = "argv[0]="
ROOT = Path(__file__).resolve().parents[1]


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    done = subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    return done


def _assert_quiet(done: subprocess.CompletedProcess[str]) -> None:
    for name, text in (("stdout", done.stdout), ("stderr", done.stderr)):
        assert BANNER not in text, f"PyBullet's banner on {name}: {text!r}"
        assert ARGV not in text, f"PyBullet's argv[0]= line on {name}: {text!r}"


def test_help_neither_prints_the_banner_nor_imports_pybullet(tmp_path: Path) -> None:
    done = _run(["-m", "plant_bridge.cli", "--help"], tmp_path)
    _assert_quiet(done)
    assert "usage: finishing-cell" in done.stdout
    probe = _run(["-c", "import sys; from plant_bridge.cli import build_parser; build_parser(); "
                        "print(sorted(m for m in sys.modules if m.startswith('pybullet')))"], tmp_path)
    assert probe.stdout.strip() == "[]"


def test_building_worlds_is_quiet_and_keeps_the_programs_own_output(tmp_path: Path) -> None:
    script = (
        "import sys\n"
        "print('before', flush=True)\n"
        "from twin.cell import load_cell\n"
        "from twin.robot import load_robot\n"
        "from twin.world import TwinWorld\n"
        "cell = load_cell()\n"
        "urdf = load_robot(cell).urdf()\n"
        "for _ in range(3):\n"
        "    with TwinWorld(cell, urdf) as w:\n"
        "        print('world', w.robot_id >= 0)\n"
        "print('after-err', file=sys.stderr)\n"
    )
    done = _run(["-c", script], tmp_path)
    _assert_quiet(done)
    assert done.stdout.split() == ["before", "world", "True", "world", "True", "world", "True"]
    assert done.stderr.strip() == "after-err"


def test_optimise_with_verification_in_pybullet_is_quiet(tmp_path: Path) -> None:
    done = _run(["-m", "plant_bridge.cli", "optimise", "--model", "oxford", "--size", "42",
                 "--tool-paths", "hard-brush:toe", "--verify", "--out", str(tmp_path / "out")], tmp_path)
    _assert_quiet(done)
    assert "replay in PyBullet" in done.stdout
    assert (tmp_path / "out" / "report.json").is_file()


def test_silenced_block_drops_c_output_even_when_buffered_and_restores_the_streams(tmp_path: Path) -> None:
    # printf without a newline to a pipe stays in C's buffer: the block must flush it to the null device
    script = (
        "import ctypes, os, sys\n"
        "from twin.quiet import c_output_silenced\n"
        "libc = ctypes.CDLL(None)\n"
        "print('py-before')\n"
        "with c_output_silenced():\n"
        "    libc.printf(b'c-hidden ')\n"
        "    os.write(1, b'fd1-hidden ')\n"
        "    os.write(2, b'fd2-hidden ')\n"
        "    with c_output_silenced():\n"
        "        os.write(1, b'nested-hidden ')\n"
        "    os.write(1, b'still-hidden ')\n"
        "libc.printf(b'c-shown\\n')\n"
        "libc.fflush(None)\n"
        "os.write(1, b'fd1-shown\\n')\n"
        "os.write(2, b'fd2-shown\\n')\n"
    )
    done = _run(["-c", script], tmp_path)
    assert done.stdout.split() == ["py-before", "c-shown", "fd1-shown"]
    assert done.stderr.split() == ["fd2-shown"]
