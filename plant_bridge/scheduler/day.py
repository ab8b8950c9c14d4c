"""A day of the plant's MES stream: seeded orders with Poisson arrivals, rush orders and due dates.

`DayMix` is `config/day.toml` (shoe types, sizes, plans and their uppers in proportions, the rate,
the promises); `day_orders(mix)` draws the orders (CONTRACT section 2) with `arrival` and `due` in
seconds from the day's start, the clock `finishing-cell schedule` reads. The same seed gives the
same day on every machine (Python's `random.Random`).

- arrivals: a Poisson stream of orders at `shoes_per_hour / shoes per order` (exponential gaps)
  over `hours`;
- each order: a plan by weight, the plan's upper, a shoe type by weight, a size from a normal
  spread clipped to 35..48 (half sizes at `half_fraction`), a pair or a single shoe, rush at
  `rush_fraction`;
- the promise: `due = arrival + (rush_h or normal_h) + uniform(0, spread_h)` hours.
"""

from __future__ import annotations

import math
import random
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from twin.errors import ConfigError

__all__ = ["DayMix", "load_day_mix", "day_orders", "DAY_FILE"]

DAY_FILE = "day.toml"
_DAY_KEYS = {"hours", "shoes_per_hour", "pair_fraction", "rush_fraction", "seed"}


@dataclass(frozen=True)
class DayMix:
    hours: float = 3.0
    shoes_per_hour: float = 44.0
    pair_fraction: float = 1.0
    rush_fraction: float = 0.1
    seed: int = 1
    normal_h: float = 1.5
    rush_h: float = 0.75
    spread_h: float = 0.5
    plans: Mapping[str, float] = field(default_factory=lambda: {"classic-gloss": 1.0})
    uppers: Mapping[str, str] = field(default_factory=dict)
    models: Mapping[str, float] = field(default_factory=lambda: {"oxford": 1.0})
    size_mean: float = 41.0
    size_sd: float = 2.8
    half_fraction: float = 0.15

    def with_(self, **changes: Any) -> DayMix:
        """This mix with some figures changed (None leaves one as it is)."""
        return replace(self, **{k: v for k, v in changes.items() if v is not None})


def _number(table: Mapping[str, Any], key: str, where: str, default: float, lo: float, hi: float) -> float:
    v = table.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= v <= hi:
        raise ConfigError(where, f"`{key}` must be a number from {lo:g} to {hi:g}, got {v!r}")
    return float(v)


def _known_keys(table: Any, keys: set[str], where: str) -> Mapping[str, Any]:
    """`table` itself, checked: a table with none but `keys` (a misspelt key is named, not ignored)."""
    if not isinstance(table, Mapping):
        raise ConfigError(where, f"must be a table with the keys {', '.join(sorted(keys))}")
    unknown = sorted(set(table) - keys)
    if unknown:
        raise ConfigError(where, f"has no key {unknown[0]!r}; known: {', '.join(sorted(keys))}")
    return table


def _weights(table: Any, where: str) -> dict[str, float]:
    if not isinstance(table, Mapping) or not table:
        raise ConfigError(where, "must be a table of name = weight, with at least one name")
    out = {}
    for k, v in table.items():
        if isinstance(v, bool) or not isinstance(v, int | float) or v < 0:
            raise ConfigError(where, f"`{k}` must be a weight of 0 or more, got {v!r}")
        out[str(k)] = float(v)
    if not sum(out.values()) > 0:
        raise ConfigError(where, "the weights must not all be 0")
    return out


def load_day_mix(config_dir: str | Path, cell: Any = None) -> DayMix:
    """`<config_dir>/day.toml`; with `cell`, its plan and shoe-type names are checked against the cell's."""
    path = Path(config_dir) / DAY_FILE
    where = str(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(where, "missing: a day's mix of orders lives here (see config/day.toml)") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(where, f"not valid TOML: {e}") from None
    day = raw.get("day", {})
    unknown = sorted(set(day) - _DAY_KEYS - {"due", "plans", "uppers", "models", "sizes"})
    if unknown:
        raise ConfigError(where, f"[day] has no key {unknown[0]!r}; known: {', '.join(sorted(_DAY_KEYS))}")
    due = _known_keys(day.get("due", {}), {"normal_h", "rush_h", "spread_h"}, f"{where} [day.due]")
    sizes = _known_keys(day.get("sizes", {}), {"mean", "sd", "half_fraction"}, f"{where} [day.sizes]")
    seed = day.get("seed", 1)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(where, f"[day] seed must be a whole number, got {seed!r}")
    plans = _weights(day.get("plans"), f"{where} [day.plans]")
    models = _weights(day.get("models"), f"{where} [day.models]")
    uppers = day.get("uppers", {})
    if not isinstance(uppers, Mapping) or not all(isinstance(v, str) for v in uppers.values()):
        raise ConfigError(where, "[day.uppers] maps each plan to its upper (leather, suede, fabric)")
    for plan in plans:
        if uppers.get(plan) not in ("leather", "suede", "fabric"):
            raise ConfigError(where, f"[day.uppers] needs the upper of plan {plan!r}: leather, suede or fabric")
    if cell is not None:
        known_models = set(getattr(cell, "shoe_models", {}) or {})
        for m in models:
            if known_models and m not in known_models:
                raise ConfigError(where, f"[day.models] {m!r} is not a shoe type of the cell; known: "
                                         f"{', '.join(sorted(known_models))}")
    return DayMix(
        hours=_number(day, "hours", where, 3.0, 0.01, 24.0),
        shoes_per_hour=_number(day, "shoes_per_hour", where, 44.0, 0.1, 1000.0),
        pair_fraction=_number(day, "pair_fraction", where, 1.0, 0.0, 1.0),
        rush_fraction=_number(day, "rush_fraction", where, 0.1, 0.0, 1.0),
        seed=int(seed),
        normal_h=_number(due, "normal_h", f"{where} [day.due]", 1.5, 0.0, 240.0),
        rush_h=_number(due, "rush_h", f"{where} [day.due]", 0.75, 0.0, 240.0),
        spread_h=_number(due, "spread_h", f"{where} [day.due]", 0.5, 0.0, 240.0),
        plans=plans, uppers=dict(uppers), models=models,
        size_mean=_number(sizes, "mean", f"{where} [day.sizes]", 41.0, 35.0, 48.0),
        size_sd=_number(sizes, "sd", f"{where} [day.sizes]", 2.8, 0.0, 20.0),
        half_fraction=_number(sizes, "half_fraction", f"{where} [day.sizes]", 0.15, 0.0, 1.0),
    )


def _size(rng: random.Random, mix: DayMix) -> float:
    s = min(48.0, max(35.0, rng.gauss(mix.size_mean, mix.size_sd)))
    if rng.random() < mix.half_fraction:
        return min(47.5, math.floor(s) + 0.5)
    return float(round(s))


def day_orders(mix: DayMix, prefix: str = "DAY") -> list[dict[str, Any]]:
    """The day's orders (CONTRACT section 2) with `arrival` and `due` [s from the day's start], in arrival order."""
    rng = random.Random(mix.seed)
    shoes_per_order = 2.0 * mix.pair_fraction + (1.0 - mix.pair_fraction)
    rate_s = mix.shoes_per_hour / shoes_per_order / 3600.0  # orders a second
    plans, plan_w = list(mix.plans), list(mix.plans.values())
    models, model_w = list(mix.models), list(mix.models.values())
    orders: list[dict[str, Any]] = []
    t = rng.expovariate(rate_s)
    while t < 3600.0 * mix.hours:
        plan = rng.choices(plans, weights=plan_w)[0]
        rush = rng.random() < mix.rush_fraction
        promise_h = (mix.rush_h if rush else mix.normal_h) + rng.uniform(0.0, mix.spread_h)
        orders.append({
            "order_id": f"{prefix}-{len(orders) + 1:04d}",
            "shoe": {"model": rng.choices(models, weights=model_w)[0], "size_eu": _size(rng, mix),
                     "upper": mix.uppers.get(plan, "leather"), "colour": "black"},
            "pair": rng.random() < mix.pair_fraction,
            "plan": plan,
            "plan_text": None,
            "mesh": None,
            "priority": 1 if rush else 0,
            "arrival": round(t, 1),
            "due": round(t + 3600.0 * promise_h, 1),
        })
        t += rng.expovariate(rate_s)
    return orders
