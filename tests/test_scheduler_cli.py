"""`finishing-cell schedule`: text, JSON (CONTRACT section 6), Gantt files, one-line errors."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from plant_bridge.cli import main
from plant_bridge.scheduler import CellDurations, jobs_from_orders, library_resolver, validate
from plant_bridge.scheduler.samples import sample_orders
from twin.cell import load_cell

CELL = load_cell()


@pytest.fixture
def orders_file(tmp_path: Path) -> Path:
    orders = sample_orders(4, seed=5, arrival_window_s=300.0)
    path = tmp_path / "orders.json"
    path.write_text(json.dumps(orders))
    return path


def test_json_output_follows_the_contract_and_validates(orders_file: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["schedule", str(orders_file), "--json", "--time-limit", "0.3"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"makespan", "throughput_per_hour", "max_storages_used", "operations"} <= set(doc)
    orders = json.loads(orders_file.read_text())
    jobs = jobs_from_orders(orders, CELL, library_resolver(CELL), CellDurations(CELL))
    assert validate(doc, jobs, CELL) == []
    assert {o["shoe_id"] for o in doc["operations"]} == {j.shoe_id for j in jobs}
    assert doc["makespan"] >= doc["lower_bounds"]["best"] - 1e-6


def test_text_summary_and_fifo(orders_file: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["schedule", str(orders_file), "--policy", "fifo"]) == 0
    out = capsys.readouterr().out
    for word in ("makespan", "throughput", "storages used", "robot utilisation", "mean flow time", "fifo"):
        assert word in out


@pytest.mark.parametrize("suffix", [".png", ".html"])
def test_gantt_files(orders_file: Path, tmp_path: Path, suffix: str, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / f"gantt{suffix}"
    assert main(["schedule", str(orders_file), "--gantt", str(out), "--time-limit", "0.2"]) == 0
    data = out.read_bytes()
    if suffix == ".png":
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
    else:
        text = data.decode()
        assert "<svg" in text and "storage" in text and "robot" in text


def test_storages_out_of_service(orders_file: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["schedule", str(orders_file), "--json", "--out-of-service", "1,2,3,10", "--time-limit", "0.2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert not {o["storage"] for o in doc["operations"]} & {1, 2, 3, 10}


@pytest.mark.parametrize(("content", "args", "reason"), [
    (None, [], "no such file"),
    ("{not json", [], "not valid JSON"),
    ('{"order_id": "A"}', [], "expected a JSON list"),
    ("[]", [], "no orders"),
    ('[{"order_id": "A", "shoe": {"model": "oxford", "size_eu": 60}, "plan": "classic-gloss"}]', [], "35 to 48"),
    ('[{"order_id": "A", "shoe": {"model": "oxford", "size_eu": 42}, "plan": "nope"}]', [], "nope"),
    ("VALID", ["--out-of-service", "0"], "out-of-service"),
    ("VALID", ["--gantt", "x.pdf"], ".png or .html"),
    ("VALID", ["--time-limit", "-1"], "time-limit"),
])
def test_bad_input_is_one_line_on_stderr(tmp_path: Path, capsys: pytest.CaptureFixture, content: str | None,
                                        args: list[str], reason: str) -> None:
    path = tmp_path / "orders.json"
    if content == "VALID":
        content = json.dumps(sample_orders(1, seed=1))
    if content is not None:
        path.write_text(content)
    assert main(["schedule", str(path), *args]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("finishing-cell: error: ") and reason in err[0]


# ---------------------------------------------------------------- --day: a generated day, every policy
def _tight_config(tmp_path: Path) -> Path:
    """The cell's config with day.toml's promises made tight, so that some orders are late."""
    import shutil

    from twin.cell import default_config_dir

    cfg = tmp_path / "config"
    shutil.copytree(default_config_dir(), cfg)
    day = (cfg / "day.toml").read_text()
    for key, value in (("normal_h", "0.3"), ("rush_h", "0.2"), ("spread_h", "0.1")):
        day = re.sub(rf"^{key} = [0-9.]+", f"{key} = {value}", day, count=1, flags=re.M)
    (cfg / "day.toml").write_text(day)
    return cfg


def _late_from_operations(doc: dict, orders: list[dict]) -> tuple[float, int, float, float]:
    """(total lateness, late orders, max lateness, sum of flow times) [s], from the operations alone: an
    order is done at the end of the last `put` of its shoes (on the transfer), times from the first arrival."""
    origin = min(o["arrival"] for o in orders)
    finish: dict[str, float] = {}
    for op in doc["operations"]:
        if op["step"] == "put":
            oid = op["shoe_id"].rsplit("-", 1)[0]
            finish[oid] = max(finish.get(oid, 0.0), origin + op["end"])
    assert set(finish) == {o["order_id"] for o in orders}
    late = [max(0.0, finish[o["order_id"]] - o["due"]) for o in orders]
    flow = sum(finish[o["order_id"]] - o["arrival"] for o in orders)
    return sum(late), sum(1 for x in late if x > 1e-3), max(late), flow


@pytest.fixture(scope="module")
def day_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, list[dict], Path, Path]:
    tmp = tmp_path_factory.mktemp("day")
    cfg = _tight_config(tmp)
    orders_path = tmp / "day-orders.json"
    out = tmp / "out.json"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["schedule", "--day", "--json", "--hours", "0.5", "--rate", "30", "--time-limit", "2",
                   "--config", str(cfg), "--write-orders", str(orders_path)])
    assert rc == 0
    out.write_text(buf.getvalue())
    return json.loads(buf.getvalue()), json.loads(orders_path.read_text()), orders_path, cfg


def test_day_json_every_policy_valid_lateness_recomputed(day_run: tuple[dict, list[dict], Path, Path]) -> None:
    doc, orders, _, cfg = day_run
    cell = load_cell(cfg)
    assert set(doc["policies"]) == {"fifo", "edd", "optimised"}
    assert doc["day"]["shoes_per_hour"] == 30 and doc["day"]["hours"] == 0.5 and doc["day"]["due"]["normal_h"] == 0.3
    assert doc["orders"] == len(orders) == doc["day"]["orders"]
    jobs = jobs_from_orders(orders, cell, library_resolver(cell), CellDurations(cell))
    assert doc["shoes"] == len(jobs)
    lb, fb = doc["bounds"]["total_lateness"], doc["bounds"]["flow"]
    some_late = False
    for name, p in doc["policies"].items():
        assert p["policy"] == name and validate(p, jobs, cell) == [], name
        total, n_late, worst, flow = _late_from_operations(p, orders)
        assert p["total_lateness_s"] == pytest.approx(total, abs=0.05), name
        assert p["late_orders"] == n_late and p["max_lateness_s"] == pytest.approx(worst, abs=0.05), name
        assert p["mean_flow_time"] == pytest.approx(flow / len(orders), abs=0.05), name
        some_late = some_late or total > 0
        # the bounds hold for every policy, and the gaps are what they say
        assert lb["bound"] <= total + 0.05 and fb["bound"] <= flow + 0.05, name
        for g, value, bound in (("gap_lateness", total, lb["bound"]), ("gap_flow", flow, fb["bound"])):
            assert 0.0 <= p[g] <= 1.0
            expect = 0.0 if value <= max(bound, 0.0) else (value - bound) / value
            assert p[g] == pytest.approx(expect, abs=1e-3), (name, g)
    assert some_late, "the tight promises make some order late: else the lateness oracle proves little"
    assert fb["mean_flow_time"] == pytest.approx(fb["bound"] / len(orders), abs=1e-2)
    assert lb["status"] in ("OPTIMAL", "FEASIBLE", "UNKNOWN") and fb["status"] in ("OPTIMAL", "FEASIBLE", "UNKNOWN")


def test_day_orders_file_reads_back_to_the_same_fifo_schedule(day_run: tuple[dict, list[dict], Path, Path],
                                                               capsys: pytest.CaptureFixture) -> None:
    doc, orders, orders_path, cfg = day_run
    assert all("due" in o and "arrival" in o for o in orders)
    assert main(["schedule", str(orders_path), "--json", "--policy", "fifo", "--config", str(cfg)]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["operations"] == doc["policies"]["fifo"]["operations"]


def test_day_text_table(capsys: pytest.CaptureFixture) -> None:
    assert main(["schedule", "--day", "--hours", "0.25", "--rate", "20", "--time-limit", "1", "--seed", "4"]) == 0
    out = capsys.readouterr().out
    for word in ("seed 4", "fifo", "edd", "optimised", "total lateness", "late orders", "max lateness", "mean flow",
                 "makespan", "throughput", "peak storages", "robot utilisation", "gap, lateness", "gap, flow",
                 "proven bounds"):
        assert word in out, word


@pytest.mark.parametrize(("args", "reason"), [
    (["--day", "ORDERS"], "not both"),
    (["--day", "--study"], "not both"),
    ([], "ORDERS.json"),
    (["ORDERS", "--seed", "3"], "--seed"),
    (["--day", "--rate", "0"], "--rate"),
    (["--day", "--hours", "30"], "--hours"),
    (["--day", "--policy", "fifo"], "every policy"),
    (["--day", "--gantt", "x.png"], "--gantt"),
    (["--day", "--png", "x.png"], "--study"),
    (["--study", "--rate", "40"], "--rate"),
    (["--study", "--png", "x.pdf"], ".png"),
    (["--day", "--time-limit", "0"], "time-limit"),
    (["--day", "--out-of-service", "19"], "out-of-service"),
    (["--day", "--rate", "0.1", "--hours", "0.01"], "no orders"),
    (["--day", "--config", "BADDAY"], "normal_hours"),
])
def test_day_and_study_bad_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture, args: list[str],
                                            reason: str) -> None:
    import shutil

    from twin.cell import default_config_dir

    path = tmp_path / "orders.json"
    path.write_text(json.dumps(sample_orders(1, seed=1)))
    if "BADDAY" in args:
        cfg = tmp_path / "config"
        shutil.copytree(default_config_dir(), cfg)
        day = (cfg / "day.toml").read_text().replace("normal_h = ", "normal_hours = ", 1)
        (cfg / "day.toml").write_text(day)
    args = [str(path) if a == "ORDERS" else str(tmp_path / "config") if a == "BADDAY" else a for a in args]
    assert main(["schedule", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("finishing-cell: error: ") and reason in err[0], err
