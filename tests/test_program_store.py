"""The program store: what it keeps survives a round trip, and a program's key follows everything it depends on."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from plant_bridge.messages import decode_order
from plant_bridge.planner import Planner, PlanningError
from plant_bridge.program_store import ProgramStore
from tests.test_service import TOE_PLAN
from twin.cell import load_cell
from twin.geometry import Pose
from twin.optimiser import PathResult
from twin.optimiser import program as program_module
from twin.optimiser.program import calibration_digest, program_cache_key, source_digest

TWIN = Path(program_module.__file__).resolve().parent.parent

CELL = load_cell()


def _order(order_id: str = "ST-1", size: float = 42, mesh: str | None = None):  # noqa: ANN202
    return decode_order(json.dumps({
        "order_id": order_id, "shoe": {"model": "oxford", "size_eu": size, "upper": "leather", "colour": "black"},
        "pair": True, "plan": None, "plan_text": TOE_PLAN, "mesh": mesh, "priority": 0}).encode())


@pytest.fixture(scope="module")
def toe_program():  # noqa: ANN201 - a ShoeProgram made by the optimiser
    planner = Planner(CELL)
    order = _order()
    return planner._program(order, "right", planner.resolve_plan(order))


# ---------------------------------------------------------------------- round trip
def test_a_stored_program_reads_back_the_same(tmp_path: Path, toe_program) -> None:  # noqa: ANN001
    store = ProgramStore(tmp_path / "programs")
    key = "ab" * 32
    path = store.put(key, toe_program, "calib")
    assert path == tmp_path / "programs" / f"{key}.msgpack"
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary file left behind
    stored = store.get(key)
    assert stored is not None and stored.key == key and stored.calibration == "calib"
    got, want = stored.program, toe_program
    assert (got.model, got.size_eu, got.side, got.method, got.shoe_key) == \
        (want.model, want.size_eu, want.side, want.method, want.shoe_key)
    assert dict(got.modules) == dict(want.modules) and got.modules
    assert got.report == json.loads(json.dumps(want.report))  # the report is JSON data: JSON is its oracle
    assert list(got.paths) == list(want.paths)
    for k, r in want.paths.items():
        g = got.paths[k]
        for f in dataclasses.fields(PathResult):
            a, b = getattr(g, f.name), getattr(r, f.name)
            if isinstance(b, np.ndarray):
                assert a.dtype == b.dtype and a.shape == b.shape, f.name
                assert np.array_equal(a, b, equal_nan=True), f.name
            elif isinstance(b, float) and np.isnan(b):
                assert np.isnan(a), f.name
            else:
                assert a == b, f.name
    assert got.feasible == want.feasible and store.keys() == [key]
    slim = store.get(key, modules=True)  # what the service keeps in memory
    assert slim is not None and slim.calibration == "calib"
    assert dict(slim.program.modules) == dict(want.modules) and slim.program.paths == {} and slim.program.report == {}
    assert (slim.program.model, slim.program.size_eu, slim.program.side) == (want.model, want.size_eu, want.side)


def test_a_damaged_or_foreign_file_is_no_program(tmp_path: Path, toe_program) -> None:  # noqa: ANN001
    store = ProgramStore(tmp_path)
    key, other = "cd" * 32, "ef" * 32
    path = store.put(key, toe_program, "calib")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # cut short, as by a full disk
    assert store.get(key) is None
    store.path(other).write_bytes(data)  # the right format under another program's name
    assert store.get(other) is None
    assert store.get("12" * 32) is None  # never stored
    with pytest.raises(ValueError):
        store.path("../../etc/passwd")


# ---------------------------------------------------------------------- the key
def test_the_key_changes_with_every_input() -> None:
    base = program_cache_key(CELL, "oxford", 42, "right", "abc", tools={"sponge", "hard-brush"})
    same = program_cache_key(CELL, "oxford", 42.0, "right", "abc", tools=["hard-brush", "sponge"])
    assert base == same
    moved = Pose((0.95, 0.01, 0.0), (1.0, 0.0, 0.0, 0.0))
    variants = {
        "size": program_cache_key(CELL, "oxford", 42.5, "right", "abc", tools={"sponge", "hard-brush"}),
        "side": program_cache_key(CELL, "oxford", 42, "left", "abc", tools={"sponge", "hard-brush"}),
        "plan": program_cache_key(CELL, "oxford", 42, "right", "abd", tools={"sponge", "hard-brush"}),
        "radius": program_cache_key(CELL.with_tool_radius("hard-brush", 74.0), "oxford", 42, "right", "abc",
                                    tools={"sponge", "hard-brush"}),
        "machine": program_cache_key(CELL.with_machine_pose("brushing-machine", moved), "oxford", 42, "right",
                                     "abc", tools={"sponge", "hard-brush"}),
        "steps": program_cache_key(CELL, "oxford", 42, "right", "abc", tools={"sponge", "hard-brush"}, steps=[1]),
        "method": program_cache_key(CELL, "oxford", 42, "right", "abc", "fixed-tcp", tools={"sponge", "hard-brush"}),
    }
    for what, key in variants.items():
        assert key != base, what
    assert len(set(variants.values())) == len(variants)


def test_the_key_ignores_the_calibration_of_tools_and_machines_the_program_does_not_use() -> None:
    tools = {"sponge", "hard-brush"}
    base = program_cache_key(CELL, "oxford", 42, "right", "abc", tools=tools)
    worn = CELL.with_tool_radius("soft-brush", 70.0)
    cabin = CELL.with_machine_pose("spray-cabin", Pose((0.31, -0.85, 0.0), (1.0, 0.0, 0.0, 0.0)))
    assert program_cache_key(worn, "oxford", 42, "right", "abc", tools=tools) == base
    assert program_cache_key(cabin, "oxford", 42, "right", "abc", tools=tools) == base
    # ... while the digest of every obstacle (stored beside the program) sees both
    digests = {calibration_digest(CELL), calibration_digest(worn), calibration_digest(cabin)}
    assert len(digests) == 3
    # without a tool list every tool counts, as before
    assert program_cache_key(worn, "oxford", 42, "right", "abc") != program_cache_key(CELL, "oxford", 42, "right",
                                                                                          "abc")


def test_the_planner_keys_a_program_by_the_tools_its_plan_uses() -> None:
    planner = Planner(CELL)
    order = _order()
    plan = planner.resolve_plan(order)
    key = planner.job(order, "right", plan).key
    assert planner.job(order, "right", plan, CELL.with_tool_radius("soft-brush", 70.0)).key == key  # not in the plan
    assert planner.job(order, "right", plan, CELL.with_tool_radius("hard-brush", 70.0)).key != key  # brush hard
    sponge_arm = Pose((0.30, 0.86, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert planner.job(order, "right", plan, CELL.with_machine_pose("cream-machine", sponge_arm)).key != key
    assert planner.job(order, "left", plan).key != key
    assert planner.job(_order(size=43), "right", plan).key != key


def test_the_key_follows_the_mesh_content_not_its_timestamp(tmp_path: Path) -> None:
    mesh = tmp_path / "shoe.stl"
    mesh.write_bytes(b"solid a\nendsolid a\n")
    base = program_cache_key(CELL, "oxford", 42, "right", "abc", mesh)
    os.utime(mesh, ns=(1_000_000_000, 1_000_000_000))  # touched, same bytes
    assert program_cache_key(CELL, "oxford", 42, "right", "abc", mesh) == base
    mesh.write_bytes(b"solid b\nendsolid b\n")
    assert program_cache_key(CELL, "oxford", 42, "right", "abc", mesh) != base
    assert program_cache_key(CELL, "oxford", 42, "right", "abc", None) != base


def test_the_code_version_follows_the_sources_programs_depend_on(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    copy = tmp_path / "twin"
    shutil.copytree(TWIN, copy, ignore=shutil.ignore_patterns("__pycache__"))
    base = source_digest(copy)
    assert source_digest(copy) == base
    (copy / "world.py").write_text((copy / "world.py").read_text() + "\n# the twin's viewer\n")
    assert source_digest(copy) == base  # no program depends on the viewer
    for changed in ("optimiser/redundancy.py", "templates.py", "robot.py"):
        f = copy / changed
        text = f.read_text()
        f.write_text(text + "\n# changed\n")
        assert source_digest(copy) != base, changed
        f.write_text(text)
        assert source_digest(copy) == base
    key = program_cache_key(CELL, "oxford", 42, "right", "abc")
    monkeypatch.setattr(program_module, "code_version", lambda: "0.2.0+000000000000")
    assert program_cache_key(CELL, "oxford", 42, "right", "abc") != key


# ---------------------------------------------------------------------- reuse through the planner
def test_a_repeated_order_and_a_new_planner_reuse_the_stored_program(tmp_path: Path) -> None:
    store = ProgramStore(tmp_path / "programs")
    heard: list[tuple[str, str, str | None]] = []
    first = Planner(CELL, store, on_program=lambda *a: heard.append(a))
    runs = first.plan_order(_order("R-1"))
    assert first.optimiser_calls == 2 and [c for c, _, _ in heard] == ["optimised", "optimised"]
    assert len(store.keys()) == 2
    first.plan_order(_order("R-2"))  # the same shoes: from memory
    assert first.optimiser_calls == 2 and [c for c, _, _ in heard[2:]] == ["program-reused"] * 2
    again = Planner(CELL, store)  # as after a restart
    runs2 = again.plan_order(_order("R-1"))
    assert again.optimiser_calls == 0 and again.reused == 2
    assert [r.modules for r in runs2] == [r.modules for r in runs]


def test_a_moved_machine_the_program_does_not_use_is_checked_in_the_twin_not_optimised(tmp_path: Path) -> None:
    store = ProgramStore(tmp_path / "programs")
    order = _order("M-1")
    Planner(CELL, store).plan_order(order)
    # the spray cabin (the toe plan does not spray) 20 cm nearer: the key is the same, the obstacles are not
    near = CELL.with_machine_pose("spray-cabin", Pose((0.30, -0.65, 0.0), (1.0, 0.0, 0.0, 0.0)))
    checked = Planner(near, store)
    checked.plan_order(order)
    assert checked.optimiser_calls == 0 and checked.reused == 2
    # 60 cm nearer, the cabin stands where the robot works: the stored program touches it and is made again
    inside = CELL.with_machine_pose("spray-cabin", Pose((0.30, -0.25, 0.0), (1.0, 0.0, 0.0, 0.0)))
    replanned = Planner(inside, store)
    try:
        replanned.plan_order(order)
    except PlanningError:
        pass  # the optimiser may find no way round it: what counts is that it was asked
    assert replanned.optimiser_calls >= 1
