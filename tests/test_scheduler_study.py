"""The storage study (`plant_bridge.scheduler.study`) and `finishing-cell schedule --study`.

Oracles: the day's own orders (counted and timed independently of the schedules), Little's law (a
storage count below the average drying load must be full at some moment), the storage count itself
(never more in use), the generated arrivals (no cell finishes shoes faster than they arrive over the
makespan), the PNG read back by matplotlib, and the bottleneck definition applied by hand.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from plant_bridge.cli import main
from plant_bridge.scheduler import CellDurations, jobs_from_orders, library_resolver
from plant_bridge.scheduler.day import DayMix, day_orders, load_day_mix
from plant_bridge.scheduler.durations import TRANSFER, storage_location
from plant_bridge.scheduler.study import StoragePoint, bottleneck_rate, cell_with_storages, storage_study
from twin.cell import default_config_dir, load_cell

CELL = load_cell()
MIX = load_day_mix(default_config_dir(), CELL).with_(hours=0.5, seed=7)
RATES = (30.0, 90.0)
FEW, REAL = 4, 18  # 4 storages cannot hold 90 shoes an hour's drying


@pytest.fixture(scope="module")
def study():
    return storage_study(CELL, MIX, rates=RATES, counts=(FEW, REAL))


def _day_jobs(mix: DayMix, rate: float) -> tuple[list[dict], list]:
    orders = day_orders(mix.with_(shoes_per_hour=rate))
    return orders, jobs_from_orders(orders, CELL, library_resolver(CELL), CellDurations(CELL))


def test_every_point_is_the_same_day_for_every_storage_count(study) -> None:
    assert {(p.shoes_per_hour, p.storages) for p in study.points} == {(r, n) for r in RATES for n in (FEW, REAL)}
    for rate in RATES:
        orders, jobs = _day_jobs(MIX, rate)
        for n in (FEW, REAL):
            p = study.point(rate, n)
            assert (p.orders, p.shoes, p.shoes_done) == (len(orders), len(jobs), len(jobs))


def test_storages_in_use_never_exceed_the_count_and_too_few_fill_up(study) -> None:
    for p in study.points:
        assert 0 < p.peak_storages <= p.storages
    rate = max(RATES)
    p = study.point(rate, FEW)
    _, jobs = _day_jobs(MIX, rate)
    # Little's law: the storages hold at least the drying of every shoe within the makespan, so on average
    # more than FEW - 1 are in use; the peak is a whole number at least the average, so it is FEW
    drying_s = sum(j.drying_s() for j in jobs)
    assert drying_s / p.makespan_s > FEW - 1
    assert p.peak_storages == FEW
    # and the storages bound the throughput: FEW of them hold at most FEW * makespan of drying
    assert p.makespan_s >= drying_s / FEW
    assert p.throughput_per_hour <= 3600.0 * FEW * len(jobs) / drying_s + 1e-9


def test_throughput_never_exceeds_the_arrivals(study) -> None:
    for rate in RATES:
        orders, jobs = _day_jobs(MIX, rate)
        span_s = max(o["arrival"] for o in orders) - min(o["arrival"] for o in orders)
        for n in (FEW, REAL):
            p = study.point(rate, n)
            # every shoe done between the first arrival and the makespan's end, no sooner than the last arrival
            assert p.makespan_s >= span_s
            assert p.throughput_per_hour <= 3600.0 * len(jobs) / span_s + 1e-9
            assert p.throughput_per_hour == pytest.approx(3600.0 * p.shoes_done / p.makespan_s)


def test_png_is_a_real_image(study, tmp_path: Path) -> None:
    import matplotlib.image

    path = study.write_png(tmp_path / "study.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and img.shape[2] in (3, 4) and img.shape[0] >= 300 and img.shape[1] >= 900
    assert img[..., :3].std() > 0.05  # lines and text, not a blank canvas


def _pt(rate: float, n: int, thr: float, flow: float) -> StoragePoint:
    return StoragePoint(rate, n, 1, 2, 2, thr, flow, 0.0, 0, n, 0.5, 3600.0, 0.0)


def test_bottleneck_rate_by_its_definition() -> None:
    pts = [_pt(40, 18, 40.0, 1000.0), _pt(40, 24, 40.8, 950.0),  # +2 %, -5 %: not yet
           _pt(50, 18, 48.0, 1000.0), _pt(50, 24, 48.5, 880.0),  # -12 % flow: here
           _pt(60, 18, 50.0, 1000.0), _pt(60, 24, 55.0, 700.0)]
    assert bottleneck_rate(pts) == 50
    pts[3] = _pt(50, 24, 48.5, 950.0)
    assert bottleneck_rate(pts) == 60  # +10 % throughput
    assert bottleneck_rate(pts[:2]) is None
    assert bottleneck_rate([_pt(40, 18, 40.0, 1000.0), _pt(40, 24, 41.5, 1000.0)]) == 40  # +3.75 % throughput


def test_more_storages_are_copies_of_the_real_poses() -> None:
    big = cell_with_storages(CELL, 24)
    assert [s.index for s in big.storages] == list(range(1, 25))
    assert big.storages[:18] == CELL.storages
    d = CellDurations(big)
    for extra in range(19, 25):
        twin_of = (extra - 1) % 18 + 1
        assert d.transfer_s(TRANSFER, storage_location(extra)) == pytest.approx(
            d.transfer_s(TRANSFER, storage_location(twin_of)))
    assert len(cell_with_storages(CELL, 12).storages) == 12


def test_study_cli_json_and_png(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    png = tmp_path / "study.png"
    assert main(["schedule", "--study", "--hours", "0.5", "--seed", "7", "--json", "--png", str(png)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["rates"] == [float(r) for r in range(20, 91, 10)] and doc["storages"] == [12, 18, 24]
    assert doc["policy"] == "edd" and doc["seed"] == 7 and doc["png"] == str(png)
    assert len(doc["points"]) == 8 * 3
    # the bottleneck rate, recomputed from the points by the definition
    at = {(p["shoes_per_hour"], p["storages"]): p for p in doc["points"]}
    expect = None
    for r in doc["rates"]:
        b, m = at[(r, 18)], at[(r, 24)]
        if m["throughput_per_hour"] >= 1.03 * b["throughput_per_hour"] or m["mean_flow_s"] <= 0.9 * b["mean_flow_s"]:
            expect = r
            break
    assert doc["bottleneck"]["rate_shoes_per_hour"] == expect
    for p in doc["points"]:
        assert p["peak_storages"] <= p["storages"] and p["shoes_done"] == p["shoes"]
        assert math.isfinite(p["mean_flow_s"]) and p["total_lateness_s"] >= 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_study_cli_text(capsys: pytest.CaptureFixture) -> None:
    assert main(["schedule", "--study", "--hours", "0.25"]) == 0
    out = capsys.readouterr().out
    for word in ("throughput", "mean flow", "total lateness", "peak storages", "bottleneck"):
        assert word in out
    for rate in range(20, 91, 10):
        assert f"\n{rate:>14}" in out
