"""`config/fmus.toml` as data: the plant's co-simulation units and what each must provide."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twin.defaults import shipped_dir
from twin.errors import ConfigError

__all__ = ["UnitConfig", "FmusConfig", "UNIT_NAMES", "default_sources_dir", "default_cache_dir"]

# The plant's roles; each is one [units.<name>] table.
UNIT_NAMES: tuple[str, ...] = ("brush-drive", "roller-wear", "cream-dosage", "drying")

Scalar = float | int | bool


def default_sources_dir() -> Path:
    """The checkout's top-level `fmus/` folder, else the copy inside the wheel."""
    return shipped_dir("fmus")


def default_cache_dir() -> Path:
    """`$FINISHING_CELL_CACHE/fmus`, else `$XDG_CACHE_HOME` or `~/.cache`, `/finishing-cell/fmus`."""
    root = os.environ.get("FINISHING_CELL_CACHE")
    if root:
        return Path(root) / "fmus"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "finishing-cell" / "fmus"


def _expand(names: list[str], storages: int) -> tuple[str, ...]:
    out: list[str] = []
    for n in names:
        if "{i}" in n:
            out += [n.replace("{i}", str(i)) for i in range(1, storages + 1)]
        else:
            out.append(n)
    return tuple(out)


@dataclass(frozen=True)
class UnitConfig:
    """One unit: where its FMU is, the variables the plant needs, the values it sets."""

    name: str
    path: Path | None  # None: build ours from the sources
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    parameters: Mapping[str, Scalar] = field(default_factory=dict)
    from_tool: Mapping[str, str] = field(default_factory=dict)  # FMU parameter -> tool key

    def required(self) -> tuple[tuple[str, str], ...]:
        """(variable, causality) pairs the FMU must have."""
        return (
            tuple((n, "input") for n in self.inputs)
            + tuple((n, "output") for n in self.outputs)
            + tuple((n, "parameter") for n in self.parameters)
            + tuple((n, "parameter") for n in self.from_tool)
        )

    def parameters_for(self, tool_params: Mapping[str, Any] | None = None) -> dict[str, Scalar]:
        """The parameter values of one instance: the table, then the tool's figures."""
        out: dict[str, Scalar] = dict(self.parameters)
        for fmu_name, key in self.from_tool.items():
            if tool_params is None or key not in tool_params:
                raise ConfigError(f"fmus.toml [units.{self.name}.from_tool]", f"the tool has no {key!r}")
            out[fmu_name] = float(tool_params[key])
        return out


@dataclass(frozen=True)
class FmusConfig:
    step_s: float
    dry_threshold: float
    air_temperature_c: float
    air_humidity: float
    sources_dir: Path
    cache_dir: Path
    units: Mapping[str, UnitConfig]

    def unit(self, name: str) -> UnitConfig:
        try:
            return self.units[name]
        except KeyError:
            raise ConfigError("fmus.toml", f"no [units.{name}]; units: {', '.join(self.units)}") from None

    @staticmethod
    def from_mapping(raw: Mapping[str, Any], config_dir: Path, storages: int) -> FmusConfig:
        """Read the raw `fmus.toml` table; relative paths are taken from `config_dir`."""
        where = str(config_dir / "fmus.toml")
        plant = raw.get("plant", {})
        air = raw.get("air", {})

        def num(d: Mapping[str, Any], key: str, default: float, lo: float, hi: float, w: str) -> float:
            try:
                v = float(d.get(key, default))
            except (TypeError, ValueError):
                raise ConfigError(w, f"{key!r} must be a number") from None
            if not lo <= v <= hi:
                raise ConfigError(w, f"{key!r} must lie in [{lo}, {hi}], is {v}")
            return v

        def folder(key: str, default: Path) -> Path:
            v = str(plant.get(key, "") or "")
            return (config_dir / v).resolve() if v else default

        units: dict[str, UnitConfig] = {}
        table = raw.get("units", {})
        for name in UNIT_NAMES:
            u = table.get(name, {})
            w = f"{where} [units.{name}]"
            p = str(u.get("path", "") or "")
            params = u.get("parameters", {})
            for k, v in params.items():
                if not isinstance(v, (int, float, bool)):
                    raise ConfigError(w, f"parameter {k!r} must be a number or a boolean")
            for key in ("inputs", "outputs"):
                if not all(isinstance(n, str) for n in u.get(key, [])):
                    raise ConfigError(w, f"{key!r} must be a list of variable names")
            units[name] = UnitConfig(
                name=name,
                path=(config_dir / p).resolve() if p else None,
                inputs=_expand(list(u.get("inputs", [])), storages),
                outputs=_expand(list(u.get("outputs", [])), storages),
                parameters=dict(params),
                from_tool={str(k): str(v) for k, v in u.get("from_tool", {}).items()},
            )
        unknown = sorted(set(table) - set(UNIT_NAMES))
        if unknown:
            raise ConfigError(where, f"unknown units {unknown}; the plant has {list(UNIT_NAMES)}")
        return FmusConfig(
            step_s=num(plant, "step_s", 0.1, 1e-4, 10.0, f"{where} [plant]"),
            dry_threshold=num(plant, "dry_threshold", 0.95, 0.01, 0.9999, f"{where} [plant]"),
            air_temperature_c=num(air, "temperature_c", 22.0, -20.0, 80.0, f"{where} [air]"),
            air_humidity=num(air, "humidity", 0.5, 0.0, 1.0, f"{where} [air]"),
            sources_dir=folder("sources_dir", default_sources_dir()),
            cache_dir=folder("cache_dir", default_cache_dir()),
            units=units,
        )

    @staticmethod
    def of(cell: Any) -> FmusConfig:
        """The configuration of a `twin.cell.Cell` (its `fmus_config` table)."""
        return FmusConfig.from_mapping(cell.fmus_config, Path(cell.config_dir), len(cell.storages))
