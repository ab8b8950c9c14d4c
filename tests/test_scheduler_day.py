"""The day generator (`plant_bridge.scheduler.day`): seeded, Poisson arrivals at the configured rate, the
configured proportions, sizes and promises; a malformed day.toml names what is wrong.

Oracles: the Poisson and binomial distributions (scipy's quantiles, 99.9 % intervals), the exponential
distribution of the gaps (a Kolmogorov-Smirnov test), and the mix's own figures.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path

import pytest
from scipy import stats

from plant_bridge.scheduler import CellDurations, jobs_from_orders, library_resolver
from plant_bridge.scheduler.day import DayMix, day_orders, load_day_mix
from twin.cell import default_config_dir, load_cell
from twin.errors import ConfigError

CELL = load_cell()
P = 0.999  # every interval below holds with this probability

LONG = DayMix(hours=24.0, shoes_per_hour=100.0, pair_fraction=0.7, rush_fraction=0.15, seed=11,
              normal_h=1.5, rush_h=0.75, spread_h=0.5,
              plans={"classic-gloss": 4.0, "quick-shine": 3.0, "suede-refresh": 1.5, "fabric-care": 1.5},
              uppers={"classic-gloss": "leather", "quick-shine": "leather", "suede-refresh": "suede",
                      "fabric-care": "fabric"},
              models={"oxford": 6.0, "sneaker": 4.0}, size_mean=41.0, size_sd=2.8, half_fraction=0.15)


@pytest.fixture(scope="module")
def long_day() -> list[dict]:
    return day_orders(LONG)


def test_same_seed_same_day_other_seed_another() -> None:
    mix = LONG.with_(hours=2.0)
    assert day_orders(mix) == day_orders(mix)
    assert day_orders(mix.with_(seed=12)) != day_orders(mix)


def test_order_count_is_poisson_at_the_configured_rate(long_day: list[dict]) -> None:
    shoes_per_order = 2 * LONG.pair_fraction + (1 - LONG.pair_fraction)
    mean = LONG.shoes_per_hour / shoes_per_order * LONG.hours
    lo, hi = stats.poisson.interval(P, mean)
    assert lo <= len(long_day) <= hi, (len(long_day), lo, hi)


def test_arrival_gaps_are_exponential_with_the_configured_rate(long_day: list[dict]) -> None:
    arrivals = [o["arrival"] for o in long_day]
    assert arrivals == sorted(arrivals) and 0 < arrivals[0] and arrivals[-1] < 3600 * LONG.hours
    gaps = [b - a for a, b in zip([0.0, *arrivals], arrivals, strict=False)]
    shoes_per_order = 2 * LONG.pair_fraction + (1 - LONG.pair_fraction)
    mean_gap = 3600.0 * shoes_per_order / LONG.shoes_per_hour
    z = stats.norm.ppf(0.5 + P / 2)  # the sample mean of n exponential gaps: sd mean/sqrt(n)
    assert abs(statistics.fmean(gaps) - mean_gap) <= z * mean_gap / math.sqrt(len(gaps))
    assert stats.kstest(gaps, "expon", args=(0.0, mean_gap)).pvalue > 1 - P


def _within_binomial(count: int, n: int, p: float) -> bool:
    lo, hi = stats.binom.interval(P, n, p)
    return lo <= count <= hi


def test_proportions_of_plans_models_pairs_and_rush(long_day: list[dict]) -> None:
    n = len(long_day)
    for key, weights in (("plan", LONG.plans), ("model", LONG.models)):
        total = sum(weights.values())
        for name, w in weights.items():
            count = sum(1 for o in long_day if (o["plan"] if key == "plan" else o["shoe"]["model"]) == name)
            assert _within_binomial(count, n, w / total), (key, name, count, n)
    assert _within_binomial(sum(o["pair"] for o in long_day), n, LONG.pair_fraction)
    assert _within_binomial(sum(o["priority"] > 0 for o in long_day), n, LONG.rush_fraction)
    assert all(o["shoe"]["upper"] == LONG.uppers[o["plan"]] for o in long_day)


def test_sizes_are_eu_half_sizes_from_35_to_48(long_day: list[dict]) -> None:
    sizes = [o["shoe"]["size_eu"] for o in long_day]
    assert all(35 <= s <= 48 and (2 * s) == int(2 * s) for s in sizes)
    halves = sum(1 for s in sizes if s != int(s))
    assert _within_binomial(halves, len(sizes), LONG.half_fraction)


def test_due_is_the_promise_after_the_arrival(long_day: list[dict]) -> None:
    for o in long_day:
        promise_s = 3600 * (LONG.rush_h if o["priority"] > 0 else LONG.normal_h)
        wait = o["due"] - o["arrival"]
        assert promise_s - 0.1 <= wait <= promise_s + 3600 * LONG.spread_h + 0.1, o  # both rounded to 0.1 s
    # the spread is used: the promises after the base spread over most of [0, spread]
    extra = [o["due"] - o["arrival"] - 3600 * (LONG.rush_h if o["priority"] else LONG.normal_h) for o in long_day]
    assert min(extra) < 0.05 * 3600 * LONG.spread_h and max(extra) > 0.95 * 3600 * LONG.spread_h


def test_the_configured_day_is_orders_the_cell_can_make() -> None:
    mix = load_day_mix(default_config_dir(), CELL)
    orders = day_orders(mix.with_(hours=1.0))
    jobs = jobs_from_orders(orders, CELL, library_resolver(CELL), CellDurations(CELL))
    assert {j.order_id for j in jobs} == {o["order_id"] for o in orders}
    assert all(j.due_s == next(o["due"] for o in orders if o["order_id"] == j.order_id) for j in jobs)


GOOD = """
[day]
hours = 2.0
shoes_per_hour = 40
seed = 3
[day.due]
normal_h = 1.0
rush_h = 0.5
spread_h = 0.25
[day.plans]
classic-gloss = 1
quick-shine = 1
[day.uppers]
classic-gloss = "leather"
quick-shine = "leather"
[day.models]
oxford = 1
[day.sizes]
mean = 41.0
"""


def _config(tmp_path: Path, text: str) -> Path:
    (tmp_path / "day.toml").write_text(text)
    return tmp_path


def test_a_good_day_toml_reads_as_written(tmp_path: Path) -> None:
    mix = load_day_mix(_config(tmp_path, GOOD), CELL)
    assert (mix.hours, mix.shoes_per_hour, mix.seed, mix.normal_h, mix.rush_h, mix.spread_h) == \
        (2.0, 40.0, 3, 1.0, 0.5, 0.25)
    assert dict(mix.plans) == {"classic-gloss": 1.0, "quick-shine": 1.0} and dict(mix.models) == {"oxford": 1.0}


@pytest.mark.parametrize(("old", "new", "named"), [
    ("seed = 3", "seed = 3\nshoes_an_hour = 40", "shoes_an_hour"),  # unknown key in [day]
    ("spread_h = 0.25", "spread_h = 0.25\nnormal_hours = 2", "normal_hours"),  # unknown key in [day.due]
    ("mean = 41.0", "mean = 41.0\nmedian = 41", "median"),  # unknown key in [day.sizes]
    ("quick-shine = 1\n[day.uppers]", "quick-shine = -1\n[day.uppers]", "quick-shine"),  # a negative weight
    ('quick-shine = "leather"\n', "", "quick-shine"),  # a plan without its upper
    ("oxford = 1", "oxford = 1\nclog = 1", "clog"),  # a shoe model the cell does not have
    ("normal_h = 1.0", "normal_h = -1.0", "normal_h"),  # a negative promise
    ("shoes_per_hour = 40", 'shoes_per_hour = "many"', "shoes_per_hour"),
])
def test_a_malformed_day_toml_names_the_key(tmp_path: Path, old: str, new: str, named: str) -> None:
    assert old in GOOD
    with pytest.raises(ConfigError) as e:
        load_day_mix(_config(tmp_path, GOOD.replace(old, new, 1)), CELL)
    assert named in str(e.value) and "day.toml" in str(e.value)


def test_a_missing_or_broken_day_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="missing"):
        load_day_mix(tmp_path, CELL)
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_day_mix(_config(tmp_path, "[day\nhours = 1"), CELL)
