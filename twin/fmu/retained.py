"""What the simulated plant keeps across its own restart, as a real plant does.

A real plant that reboots still has its worn felt rollers, the wax left on their sticks, the
cream in its container and the shoes drying in its storages. `PlantPhysics.retained()` gives
that state as plain JSON-ready data (the simulated PLC keeps it with the floor), and
`PlantPhysics(cell, retained=...)` starts every FMU from it:

    {"time_s": 812.5,
     "rollers": {"hard-brush": {"radius_mm": 74.93, "wax_left_mm": 118.5}},
     "cream": {"cream_left_ml": 4990.0},
     "storages": {"7": {"kind": "cream", "dryness": 0.61}}}

`RetainedPlant.from_dict` refuses anything else with a PlantCommandError naming the field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from twin.fmu.errors import PlantCommandError

__all__ = ["RetainedPlant", "RetainedRoller", "RetainedStorage", "DRYING_KINDS"]

DRYING_KINDS = ("cream", "solvent")


def _number(where: str, value: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PlantCommandError(f"retained {where}", value, "must be a number") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise PlantCommandError(f"retained {where}", value, f"must be a finite number in [{lo}, {hi}]")
    return v


def _table(where: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise PlantCommandError(f"retained {where}", value, "must be a table")
    return value


@dataclass(frozen=True)
class RetainedRoller:
    radius_mm: float  # the felt's radius (the wax unit's radius sensor)
    wax_left_mm: float  # wax left on the present stick


@dataclass(frozen=True)
class RetainedStorage:
    kind: str  # "cream" or "solvent": what dries on the shoe
    dryness: float  # 0 wet .. 1 dry


@dataclass(frozen=True)
class RetainedPlant:
    time_s: float = 0.0  # the plant's simulation time when it was taken [s]
    rollers: Mapping[str, RetainedRoller] = field(default_factory=dict)
    storages: Mapping[int, RetainedStorage] = field(default_factory=dict)  # coated storages by index
    cream_left_ml: float | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "time_s": self.time_s,
            "rollers": {n: {"radius_mm": r.radius_mm, "wax_left_mm": r.wax_left_mm} for n, r in self.rollers.items()},
            "storages": {str(i): {"kind": s.kind, "dryness": s.dryness} for i, s in sorted(self.storages.items())},
        }
        if self.cream_left_ml is not None:
            out["cream"] = {"cream_left_ml": self.cream_left_ml}
        return out

    @staticmethod
    def from_dict(raw: Mapping[str, Any] | RetainedPlant) -> RetainedPlant:
        """The retained state from `to_dict`'s form (as read back from JSON)."""
        if isinstance(raw, RetainedPlant):
            return raw
        raw = _table("plant state", raw)
        rollers = {}
        for name, r in _table("rollers", raw.get("rollers", {})).items():
            r = _table(f"rollers.{name}", r)
            rollers[str(name)] = RetainedRoller(
                _number(f"rollers.{name}.radius_mm", r.get("radius_mm"), 0.0),
                _number(f"rollers.{name}.wax_left_mm", r.get("wax_left_mm"), 0.0),
            )
        storages = {}
        for key, s in _table("storages", raw.get("storages", {})).items():
            s = _table(f"storages.{key}", s)
            try:
                index = int(key)
            except (TypeError, ValueError):
                raise PlantCommandError("retained storages", key, "must be keyed by storage number") from None
            kind = s.get("kind")
            if kind not in DRYING_KINDS:
                raise PlantCommandError(f"retained storages.{key}.kind", kind, f"must be one of {DRYING_KINDS}")
            storages[index] = RetainedStorage(str(kind), _number(f"storages.{key}.dryness", s.get("dryness"), 0.0, 1.0))
        cream = raw.get("cream")
        left = None
        if cream is not None:
            left = _number("cream.cream_left_ml", _table("cream", cream).get("cream_left_ml"), 0.0)
        return RetainedPlant(_number("time_s", raw.get("time_s", 0.0), 0.0), rollers, storages, left)
