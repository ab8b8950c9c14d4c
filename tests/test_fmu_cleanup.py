"""Extracted FMU folders do not outlive their instances (issue 13, hygiene).

Every check runs real processes with a private temp folder (`TMPDIR`) and counts what
is left in it from outside. The oracles: an open unit's folder holds exactly the files
of its own archive; a plant holds one folder per FMU instance the cell's config asks
for (two per roller, one cream machine, one drying unit); a process's exit or death is
seen by the operating system, not by the code under test.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from twin.cell import load_cell
from twin.fmu import build_all

UNIT_SCRIPT = """
import json, os, sys, tempfile
from twin.fmu import FmuUnit
path, close = sys.argv[1], sys.argv[2] == "close"
def folders():
    return sorted(p for p in os.listdir(tempfile.gettempdir()) if p.startswith("fmu-"))
u = FmuUnit(path, unit="drying", instance="drying")
u.open()
u.do_step(1.0)
opened = folders()
files = sorted(os.path.relpath(os.path.join(d, f), os.path.join(tempfile.gettempdir(), opened[0]))
               for d, _, fs in os.walk(os.path.join(tempfile.gettempdir(), opened[0])) for f in fs)
if close:
    u.close()
print(json.dumps({"opened": opened, "files": files, "after": folders()}))
"""

PLANT_SCRIPT = """
import json, os, sys, tempfile, time
from twin.cell import load_cell
from twin.fmu import PlantPhysics
mode = sys.argv[1]
plant = PlantPhysics(load_cell())
plant.set_speed_setpoint("hard-brush", 500.0)
plant.dose_cream(1.5)
plant.step(2.0)
n = len([p for p in os.listdir(tempfile.gettempdir()) if p.startswith("fmu-")])
print(json.dumps({"folders": n, "speed": plant.signals()["hard-brush.speed_rpm"]}), flush=True)
if mode == "close":
    plant.close()
elif mode == "hold":
    sys.stdin.readline()  # the test kills or releases us here
    plant.step(1.0)
    print(json.dumps({"stepped": plant.time_s}), flush=True)
"""


@pytest.fixture(scope="module")
def drying_fmu() -> Path:
    return build_all(load_cell())["drying"]


@pytest.fixture(scope="module")
def units_per_plant() -> int:
    cell = load_cell()
    rollers = [t for t in cell.tools.values() if t.kind == "roller"]
    return 2 * len(rollers) + 1 + 1  # drive and wear per roller, the cream machine, the drying


def _env(tmp: Path) -> dict[str, str]:
    tmp.mkdir(exist_ok=True)
    return {**os.environ, "TMPDIR": str(tmp)}


def _run(tmp: Path, script: str, *args: str) -> dict:
    done = subprocess.run([sys.executable, "-c", script, *args], env=_env(tmp), capture_output=True, text=True,
                          timeout=180)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def _left(tmp: Path) -> list[str]:
    return sorted(p.name for p in tmp.iterdir())


def test_a_freed_unit_removes_its_folder(tmp_path: Path, drying_fmu: Path) -> None:
    tmp = tmp_path / "tmp"
    out = _run(tmp, UNIT_SCRIPT, str(drying_fmu), "close")
    assert len(out["opened"]) == 1
    with zipfile.ZipFile(drying_fmu) as z:
        archive = sorted(n for n in z.namelist() if not n.endswith("/"))
    assert [f for f in out["files"] if not f.startswith(".owner.lock")] == archive
    assert out["after"] == []
    assert _left(tmp) == []


def test_a_unit_never_freed_is_removed_when_its_process_exits(tmp_path: Path, drying_fmu: Path) -> None:
    tmp = tmp_path / "tmp"
    out = _run(tmp, UNIT_SCRIPT, str(drying_fmu), "keep")
    assert len(out["opened"]) == 1 and out["after"] == out["opened"]
    assert _left(tmp) == []


@pytest.mark.parametrize("mode", ["close", "exit"])
def test_a_simulated_plant_leaves_nothing_in_its_temp_folder(tmp_path: Path, units_per_plant: int, mode: str) -> None:
    tmp = tmp_path / "tmp"
    out = _run(tmp, PLANT_SCRIPT, mode)
    assert out["folders"] == units_per_plant
    assert out["speed"] > 0.0
    assert _left(tmp) == []


def _hold_plant(tmp: Path) -> tuple[subprocess.Popen, dict]:
    proc = subprocess.Popen([sys.executable, "-c", PLANT_SCRIPT, "hold"], env=_env(tmp), stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line, proc.stderr.read() if proc.stderr else ""
    return proc, json.loads(line)


def test_folders_of_a_killed_process_go_with_the_next_unit_and_a_live_ones_stay(
    tmp_path: Path, drying_fmu: Path, units_per_plant: int
) -> None:
    tmp = tmp_path / "tmp"
    killed, first = _hold_plant(tmp)
    assert first["folders"] == units_per_plant
    killed.send_signal(signal.SIGKILL)
    killed.communicate(timeout=30)
    assert len([n for n in _left(tmp) if n.startswith("fmu-")]) == units_per_plant  # kill -9 runs no clean-up

    live, second = _hold_plant(tmp)  # its own units sweep the dead process's folders away
    try:
        assert second["folders"] == units_per_plant
        assert len(_left(tmp)) == units_per_plant
        out = _run(tmp, UNIT_SCRIPT, str(drying_fmu), "close")  # another process sweeps while `live` runs
        assert len(out["opened"]) == 1 + units_per_plant
        assert len(_left(tmp)) == units_per_plant  # the live plant's folders are untouched
        assert live.stdin is not None and live.stdout is not None
        live.stdin.write("\n")
        live.stdin.flush()
        assert json.loads(live.stdout.readline())["stepped"] == pytest.approx(3.0)  # and it still runs
        live.wait(timeout=60)
        assert live.returncode == 0
    finally:
        if live.poll() is None:
            live.kill()
            live.communicate()
    assert _left(tmp) == []
