"""The simulated plant keeps what a real plant keeps across its own restart.

Felt radius (wear), the wax left on each stick, the cream left in the container and the
dryness of the shoes in the storages survive `PlantPhysics.retained()` -> a new
`PlantPhysics(cell, retained=...)`. Oracles: an uninterrupted run of the same total
duration (the FMUs are exact for held inputs, so the two agree to rounding), the models'
analytic solutions, and a stock OPC UA client reading the plant process's PLC after a
kill -9.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from asyncua import Client

from plant_bridge.devices.sim.opcua_server import namespace_uri
from twin.cell import load_cell
from twin.fmu import FmuUnit, PlantCommandError, PlantPhysics, build_all

TOL = 1e-6  # the FMUs' own tolerance against their analytic solutions (tests/test_fmu.py)


@pytest.fixture(scope="module")
def fmu_cell(tmp_path_factory: pytest.TempPathFactory):
    cell = load_cell()
    raw = dict(cell.fmus_config)
    raw["plant"] = {**raw.get("plant", {}), "cache_dir": str(tmp_path_factory.getbasetemp() / "fmu-cache" / "fmus")}
    return dataclasses.replace(cell, fmus_config=raw)


@pytest.fixture(scope="module")
def fmu_paths(fmu_cell):
    return build_all(fmu_cell)


def drying_rate_per_s(cell) -> float:
    """First-order rate at the reference air: dryness reaches the threshold after the nominal time."""
    th = float(cell.fmus_config["plant"]["dry_threshold"])
    nominal = float(cell.fmus_config["units"]["drying"]["parameters"]["cream_nominal_s"])
    return -math.log(1.0 - th) / nominal


def brush(plant: PlantPhysics, tool: str, depth_mm: float, seconds: float) -> None:
    """Spin up, press for `seconds`, release and spin down (the roller stands when it ends)."""
    plant.set_speed_setpoint(tool, 500.0)
    plant.step(5.0)
    plant.set_pressing(tool, depth_mm)
    plant.step(seconds)
    plant.set_pressing(tool, 0.0)
    plant.set_speed_setpoint(tool, 0.0)
    plant.step(30.0)


def first_part(plant: PlantPhysics) -> None:
    brush(plant, "hard-brush", 19.0, 900.0)  # 40 N
    plant.feed_wax("hard-brush", 3.0)
    plant.dose_cream(2.0)
    plant.start_drying(7, "cream")
    plant.start_drying(12, "solvent")
    plant.step(200.0)


def second_part(plant: PlantPhysics) -> None:
    brush(plant, "hard-brush", 19.0, 600.0)
    plant.feed_wax("hard-brush", 2.0)
    plant.dose_cream(1.5)
    plant.step(100.0)


KEYS = ("hard-brush.radius_mm", "soft-brush.radius_mm", "hard-brush.wax_left_mm", "cream.left_ml",
        "storage.7.dryness", "storage.12.dryness", "storage.7.coat", "storage.12.coat", "plant.time_s")


# ---------------------------------------------------------------- the FMUs' start parameters, analytically
def test_wear_fmu_starts_worn_and_with_a_used_stick(fmu_paths) -> None:
    params = {"initial_radius_mm": 75.0, "wear_rate_mm_per_kj": 2.0e-4, "stick_length_mm": 120.0,
              "stepper_speed_mm_per_s": 2.0, "start_wear_mm": 3.25, "start_wax_fed_mm": 40.0}
    with FmuUnit(fmu_paths["roller-wear"], unit="roller-wear", parameters=params) as u:
        assert u.get("radius_mm") == pytest.approx(75.0 - 3.25, abs=TOL)
        assert u.get("wax_left_mm") == pytest.approx(80.0, abs=TOL)
        assert u.get("feeding") is False  # nothing fed again at start
        u.set("contact_power_w", 500.0)
        u.set("wax_feed_command_mm", 1.5)
        u.do_step(10.0)
        assert u.get("radius_mm") == pytest.approx(75.0 - 3.25 - 2.0e-4 * 5.0, abs=TOL)  # 5 kJ
        assert u.get("wax_left_mm") == pytest.approx(80.0 - 1.5, abs=TOL)


def test_drying_fmu_starts_from_a_given_dryness(fmu_paths, fmu_cell) -> None:
    lam = drying_rate_per_s(fmu_cell)
    with FmuUnit(fmu_paths["drying"], unit="drying", inputs={"storage[3].coat": 1},
                 parameters={"storage[3].start_dryness": 0.4, "storage[4].start_dryness": 0.9}) as u:
        assert u.get("storage[3].dryness") == pytest.approx(0.4, abs=TOL)
        assert u.get("storage[4].dryness") == 0.0  # no coat there: empty
        u.do_step(120.0)
        assert u.get("storage[3].dryness") == pytest.approx(1.0 - 0.6 * math.exp(-lam * 120.0), abs=TOL)


def test_cream_fmu_starts_with_a_used_container(fmu_paths) -> None:
    with FmuUnit(fmu_paths["cream-dosage"], unit="cream-dosage",
                 parameters={"container_ml": 5000.0, "start_cream_used_ml": 1234.5}) as u:
        assert u.get("cream_left_ml") == pytest.approx(5000.0 - 1234.5, abs=TOL)


# ---------------------------------------------------------------- PlantPhysics across a restart
def test_a_restored_plant_goes_on_as_if_it_never_stopped(fmu_cell, fmu_paths) -> None:
    configured = fmu_cell.tool("hard-brush").radius_mm
    with PlantPhysics(fmu_cell, units=fmu_paths) as whole:
        first_part(whole)
        at_cut = {k: whole.signals()[k] for k in KEYS}
        second_part(whole)
        uninterrupted = {k: whole.signals()[k] for k in KEYS}

    with PlantPhysics(fmu_cell, units=fmu_paths) as old:
        first_part(old)
        kept = json.loads(json.dumps(old.retained()))  # as the floor file holds it
        before = {k: old.signals()[k] for k in KEYS}
    assert before == pytest.approx(at_cut, abs=1e-12)  # the same run up to the cut
    assert before["hard-brush.radius_mm"] < configured - 0.01  # the felt did wear

    with PlantPhysics(fmu_cell, units=fmu_paths, retained=kept) as new:
        restored = {k: new.signals()[k] for k in KEYS}
        assert restored == pytest.approx(before, abs=TOL)  # radius, wax, cream, dryness, kinds, clock
        assert restored["hard-brush.radius_mm"] != pytest.approx(configured, abs=0.01)
        assert new.drying_kind(7) == "cream" and new.drying_kind(12) == "solvent" and new.drying_kind(1) is None
        second_part(new)
        after = {k: new.signals()[k] for k in KEYS}
    assert after == pytest.approx(uninterrupted, abs=TOL)
    assert after["hard-brush.radius_mm"] < restored["hard-brush.radius_mm"]  # wears on from the kept radius
    # the wax and cream totals, analytically: 3 + 2 mm fed from a full stick, 2 + 1.5 ml dosed from a full container
    wear = fmu_cell.fmus_config["units"]["roller-wear"]["parameters"]
    assert after["hard-brush.wax_left_mm"] == pytest.approx(float(wear["stick_length_mm"]) - 5.0, abs=TOL)
    container = float(fmu_cell.fmus_config["units"]["cream-dosage"]["parameters"]["container_ml"])
    assert after["cream.left_ml"] == pytest.approx(container - 3.5, abs=TOL)


def test_shoes_dry_on_from_where_they_were_and_while_the_plant_was_off(fmu_cell, fmu_paths) -> None:
    lam = drying_rate_per_s(fmu_cell)
    with PlantPhysics(fmu_cell, units=fmu_paths) as old:
        old.start_drying(5, "cream")
        old.step(150.0)
        d_cut = old.dryness(5)
        kept = old.retained()
    assert d_cut == pytest.approx(1.0 - math.exp(-lam * 150.0), abs=TOL)
    with PlantPhysics(fmu_cell, units=fmu_paths, retained=kept) as new:
        assert new.dryness(5) == pytest.approx(d_cut, abs=TOL)  # not wet again
        assert not new.is_dry(5)
        new.rest(240.0)  # the plant was off for 240 s
        assert new.dryness(5) == pytest.approx(1.0 - math.exp(-lam * 390.0), abs=TOL)
        assert new.time_s == pytest.approx(390.0)
        new.step(300.0)
        assert new.dryness(5) == pytest.approx(1.0 - math.exp(-lam * 690.0), abs=TOL)
        assert new.is_dry(5)  # the nominal 600 s have passed in all
    with PlantPhysics(fmu_cell, units=fmu_paths, retained=kept) as again:
        again.step(10.0)
        est = again.dry_in_s(5)
    nominal = float(fmu_cell.fmus_config["units"]["drying"]["parameters"]["cream_nominal_s"])
    assert est == pytest.approx(nominal - 160.0, abs=1e-3)


def test_a_malformed_retained_state_is_refused_naming_the_field(fmu_cell, fmu_paths) -> None:
    with pytest.raises(PlantCommandError, match=r"storages\.3\.dryness"):
        PlantPhysics(fmu_cell, units=fmu_paths, retained={"storages": {"3": {"kind": "cream", "dryness": 1.5}}})
    with pytest.raises(PlantCommandError, match="kind"):
        PlantPhysics(fmu_cell, units=fmu_paths, retained={"storages": {"3": {"kind": "glue", "dryness": 0.5}}})
    with pytest.raises(PlantCommandError, match=r"rollers\.hard-brush\.radius_mm"):
        PlantPhysics(fmu_cell, units=fmu_paths, retained={"rollers": {"hard-brush": {"radius_mm": "wide"}}})


# ---------------------------------------------------------------- the plant process, through a stock OPC UA client
SCALE = 200.0
RADIUS = 71.234  # mm: no roller of the default cell is made this size


class PlantProcess:
    def __init__(self, tmp: Path, state: Path, run: int, *extra: str, scale: float = SCALE) -> None:
        self.config = tmp / f"live-config-{run}"
        self.log_path = tmp / f"plant-{run}.log"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "plant_bridge.devices.sim", "--write-config", str(self.config),
             "--time-scale", str(scale), "--state", str(state), *extra],
            cwd=tmp, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log_path.open("wb"), text=True)
        ready: list[str] = []
        reader = threading.Thread(target=lambda: ready.append(self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(120)
        if not ready or not ready[0].startswith("ready"):
            self.proc.kill()
            raise AssertionError(f"the simulated plant did not start: {self.log_path.read_text()}")
        text = (self.config / "plant.toml").read_text()
        self.endpoint = next(line.split('"')[1] for line in text.splitlines()
                             if line.startswith("endpoint") and "/plc/" in line)

    def kill(self) -> None:
        self.proc.kill()  # SIGKILL: nothing is saved on the way out
        self.proc.wait(20)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.proc.stdin.close()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.kill()


async def read_plc(endpoint: str, signals: list[str], timeout_s: float = 20.0) -> dict[str, float]:
    """The PLC's signals as a stock asyncua client reads them (waiting until each is published)."""
    deadline = time.monotonic() + timeout_s
    async with Client(endpoint, timeout=4) as client:
        ns = await client.get_namespace_index(namespace_uri("plc"))
        out: dict[str, float] = {}
        while len(out) < len(signals):
            for s in signals:
                if s in out:
                    continue
                with contextlib.suppress(Exception):
                    out[s] = await client.get_node(f"ns={ns};s=plc.Signals.{s}").read_value()
            if len(out) < len(signals):
                if time.monotonic() > deadline:
                    raise AssertionError(f"the PLC never published {sorted(set(signals) - set(out))}")
                await asyncio.sleep(0.05)
        return out


def test_the_plant_process_keeps_radius_and_dryness_across_kill_9(tmp_path: Path) -> None:
    state = tmp_path / "plant"
    state.mkdir()
    floor_file = state / "sim-floor.json"
    kept: dict = {"time_s": 1000.0, "rollers": {"hard-brush": {"radius_mm": RADIUS, "wax_left_mm": 100.0}},
            "storages": {"5": {"kind": "cream", "dryness": 0.5}}}
    storages = {str(i): None for i in range(1, 19)}
    storages["5"] = "S-1"
    floor_file.write_text(json.dumps({"transfer": None, "gripper": None, "joints": None, "storages": storages,
                                      "finished": [], "retained": {"physics": kept}}))
    signals = ["hard-brush.radius_mm", "hard-brush.wax_left_mm", "storage.5.dryness", "storage.5.coat"]
    plant = PlantProcess(tmp_path, state, 1)
    try:
        first = asyncio.run(read_plc(plant.endpoint, signals))
        assert first["hard-brush.radius_mm"] == pytest.approx(RADIUS, abs=1e-9)
        assert first["hard-brush.wax_left_mm"] == pytest.approx(100.0, abs=1e-9)
        assert first["storage.5.coat"] == 1
        assert 0.5 <= first["storage.5.dryness"] < 1.0  # drying on from 0.5, not from wet
        time.sleep(1.0)  # the PLC keeps its state a few times a second
        plant.kill()
    finally:
        plant.close()
    on_disk = json.loads(floor_file.read_text())["retained"]["physics"]
    assert on_disk["rollers"]["hard-brush"]["radius_mm"] == pytest.approx(RADIUS, abs=1e-9)
    assert on_disk["storages"]["5"]["dryness"] >= first["storage.5.dryness"]

    plant = PlantProcess(tmp_path, state, 2)
    try:
        second = asyncio.run(read_plc(plant.endpoint, signals))
    finally:
        plant.close()
    assert second["hard-brush.radius_mm"] == pytest.approx(RADIUS, abs=1e-9)
    assert second["hard-brush.wax_left_mm"] == pytest.approx(100.0, abs=1e-9)
    assert second["storage.5.coat"] == 1
    assert second["storage.5.dryness"] >= on_disk["storages"]["5"]["dryness"] - 1e-12  # not wet again


def test_a_plant_on_the_cells_clock_lets_the_shoes_dry_for_the_time_it_was_down(tmp_path: Path) -> None:
    """Kept 300 simulation seconds before the shared clock's reference: the shoe dried meanwhile."""
    lam = drying_rate_per_s(load_cell())
    state = tmp_path / "plant"
    state.mkdir()
    t_sim, t_mono = 1.7e9, time.monotonic()
    storages = {str(i): None for i in range(1, 19)}
    storages["9"] = "S-2"
    kept = {"time_s": 50.0, "storages": {"9": {"kind": "cream", "dryness": 0.5}}}
    (state / "sim-floor.json").write_text(json.dumps({
        "transfer": None, "gripper": None, "joints": None, "storages": storages, "finished": [],
        "retained": {"physics": kept, "physics_ts": t_sim - 300.0}}))
    plant = PlantProcess(tmp_path, state, 1, "--clock", f"1.0:{t_sim!r}:{t_mono!r}", scale=1.0)
    try:
        d = asyncio.run(read_plc(plant.endpoint, ["storage.9.dryness"]))["storage.9.dryness"]
        since_reference_s = time.monotonic() - t_mono
    finally:
        plant.close()
    assert d >= 1.0 - 0.5 * math.exp(-lam * 300.0) - TOL
    assert d <= 1.0 - 0.5 * math.exp(-lam * (300.0 + since_reference_s)) + TOL
