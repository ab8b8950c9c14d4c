"""`PlantPhysics`: the co-simulation of the cell's machines, stepped on the simulation clock.

The brushing machine's two felt rollers (a drive FMU and a wear-and-wax FMU each), the
cream machine (dosage cylinder and sponge) and the drying of every storage (one FMU),
built or taken from config/fmus.toml. The simulated PLC calls the commands as it
receives set points, `step(dt_s)` as its clock advances, and publishes `signals()` as
`P/io/plc/<signal>`; the twin and the scheduler read dryness from it.

    with PlantPhysics(cell) as plant:
        plant.set_speed_setpoint("hard-brush", 500)
        plant.set_pressing("hard-brush", 19.0)     # 2.1 N/mm: 40 N
        plant.step(5.0)
        plant.signals()["hard-brush.torque_nm"]

What a real plant keeps across its own restart (felt radius, wax, the cream container, the
shoes drying in the storages, its clock) is `plant.retained()`; `PlantPhysics(cell,
retained=...)` starts every FMU from it (their start parameters `start_wear_mm`,
`start_wax_fed_mm`, `start_cream_used_ml`, `storage[i].start_dryness`), and `rest(dt_s)`
lets the time pass that the plant was off.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

from twin.errors import ConfigError, UnknownName
from twin.fmu.build import Progress, resolve_units
from twin.fmu.config import UNIT_NAMES, FmusConfig, UnitConfig
from twin.fmu.errors import PlantCommandError
from twin.fmu.machines import COATS, CREAM, DRIVE, DRYING_INPUTS, WEAR, CreamMachine, Roller, Storages
from twin.fmu.retained import DRYING_KINDS, RetainedPlant, RetainedRoller, RetainedStorage
from twin.fmu.unit import FmuUnit, Value, check_fmu

__all__ = ["PlantPhysics", "DRYING_KINDS"]

log = logging.getLogger(__name__)


def _required(u: UnitConfig, own: dict[str, tuple[str, ...]]) -> list[tuple[str, str]]:
    req = list(u.required())
    req += [(n, "input") for n in own.get("inputs", ())] + [(n, "output") for n in own.get("outputs", ())]
    return list(dict.fromkeys(req))


class PlantPhysics:
    """The simulated plant's physics: every FMU instance, one clock (seconds from 0).

    `units` maps unit names to FMU paths and overrides config; the rest are built or
    found in the cache. A unit that is missing, broken or lacks a variable raises
    UnitError here, naming the variable and the FMU. Not thread-safe: the simulated PLC
    drives it from one thread (or under its own lock).

    `retained` (what `retained()` gave, or its dict form read back from JSON) starts the
    plant where a previous one stopped: its clock, each roller's radius and wax, the cream
    left and every coated storage's dryness. A malformed one raises PlantCommandError.
    """

    def __init__(
        self,
        cell: Any,
        units: dict[str, Path | str] | None = None,
        *,
        progress: Progress | None = None,
        retained: Mapping[str, Any] | RetainedPlant | None = None,
    ) -> None:
        cfg = FmusConfig.of(cell)
        if units:
            unknown = sorted(set(units) - set(UNIT_NAMES))
            if unknown:
                raise UnknownName("co-simulation unit", unknown[0], UNIT_NAMES)
            cfg = dataclasses.replace(
                cfg,
                units={
                    n: dataclasses.replace(u, path=Path(units[n]).resolve()) if n in units else u
                    for n, u in cfg.units.items()
                },
            )
        kept = RetainedPlant.from_dict(retained) if retained is not None else RetainedPlant()
        self.config = cfg
        self.paths = resolve_units(cfg, progress=progress)
        self.step_s = cfg.step_s
        self._t = 0.0  # the FMUs' own time axis (each starts at 0)
        self._t0 = kept.time_s  # the plant's clock when they started
        self._restored: list[str] = []
        self._open: list[FmuUnit] = []
        rollers = [t for t in cell.tools.values() if t.kind == "roller"]
        sponges = [t for t in cell.tools.values() if t.kind == "sponge"]
        if not sponges:
            raise ConfigError(str(cell.config_dir / "cell.toml"), "the plant needs a tool of kind 'sponge'")
        try:
            self.rollers = {
                t.name: Roller(
                    t.name,
                    self._unit("brush-drive", DRIVE, t.name, t.params),
                    self._unit("roller-wear", WEAR, t.name, t.params,
                               extra=self._roller_start(t.params, kept.rollers.get(t.name))),
                )
                for t in rollers
            }
            sponge = sponges[0]
            self.cream = CreamMachine(
                sponge.name,
                self._unit("cream-dosage", CREAM, "cream", sponge.params,
                           extra=self._cream_start(sponge.params, kept.cream_left_ml)),
            )
            coats = {i: s for i, s in kept.storages.items() if 1 <= i <= len(cell.storages)}
            drying = self._unit(
                "drying",
                {"inputs": DRYING_INPUTS},
                "drying",
                None,
                inputs={"air_temperature_c": cfg.air_temperature_c, "air_humidity": cfg.air_humidity,
                        **{f"storage[{i}].coat": COATS[s.kind] for i, s in coats.items()}},
                extra={"dry_threshold": cfg.dry_threshold,
                       **{f"storage[{i}].start_dryness": s.dryness for i, s in coats.items()}},
            )
            self.storages = Storages(drying, len(cell.storages), cfg.dry_threshold)
        except BaseException:
            self.close()
            raise
        self._machines: tuple[Any, ...] = (*self.rollers.values(), self.cream, self.storages)
        if self._restored:
            log.warning("plant restarted from retained state without %s: those FMUs lack the start parameter",
                        ", ".join(self._restored))

    def _start_value(self, name: str, tool_params: Any, variable: str) -> float | None:
        """A parameter's value for one instance: config's, else the FMU's start value (None: it has none)."""
        params = self.config.unit(name).parameters_for(tool_params)
        if variable in params:
            return float(params[variable])
        md = check_fmu(name, self.paths[name])
        v = next((v for v in md.modelVariables if v.name == variable), None)
        return None if v is None or v.start is None else float(v.start)

    def _wants(self, name: str, variables: Mapping[str, float]) -> dict[str, Value]:
        """`variables` the unit's FMU has (the rest are noted: that part of the state is not restored)."""
        names = {v.name for v in check_fmu(name, self.paths[name]).modelVariables}
        self._restored += [f"{name}.{k}" for k in variables if k not in names]
        return {k: v for k, v in variables.items() if k in names}

    def _roller_start(self, tool_params: Any, kept: RetainedRoller | None) -> dict[str, Value]:
        if kept is None:
            return {}
        new = self._start_value("roller-wear", tool_params, "initial_radius_mm")
        stick = self._start_value("roller-wear", tool_params, "stick_length_mm")
        start: dict[str, float] = {}
        if new is not None:
            start["start_wear_mm"] = new - kept.radius_mm
        if stick is not None:
            start["start_wax_fed_mm"] = min(stick, max(0.0, stick - kept.wax_left_mm))
        return self._wants("roller-wear", start)

    def _cream_start(self, tool_params: Any, left_ml: float | None) -> dict[str, Value]:
        full = self._start_value("cream-dosage", tool_params, "container_ml")
        if left_ml is None or full is None:
            return {}
        return self._wants("cream-dosage", {"start_cream_used_ml": min(full, max(0.0, full - left_ml))})

    def _unit(
        self,
        name: str,
        own: dict[str, tuple[str, ...]],
        instance: str,
        tool_params: Any,
        *,
        inputs: dict[str, Value] | None = None,
        extra: dict[str, Value] | None = None,
    ) -> FmuUnit:
        u = self.config.unit(name)
        path = self.paths[name]
        params = u.parameters_for(tool_params)
        unit = FmuUnit(
            path,
            unit=name,
            instance=f"{name}:{instance}",
            required=_required(u, own),
            parameters=params,
            inputs=inputs,
            optional={k: v for k, v in (extra or {}).items() if k not in params},
        )
        unit.open()
        self._open.append(unit)
        return unit

    # ------------------------------------------------------------- life cycle
    def __enter__(self) -> PlantPhysics:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        while self._open:
            self._open.pop().close()

    @property
    def time_s(self) -> float:
        """The plant's simulation time, seconds since it first started (a restored plant goes on counting)."""
        return self._t0 + self._t

    def retained(self) -> dict[str, Any]:
        """What a real plant keeps across its own restart, JSON-ready (see twin.fmu.retained)."""
        return RetainedPlant(
            time_s=self.time_s,
            rollers={n: RetainedRoller(**r.retained()) for n, r in self.rollers.items()},
            storages={int(i): RetainedStorage(**s) for i, s in self.storages.retained().items()},
            cream_left_ml=self.cream.retained()["cream_left_ml"],
        ).to_dict()

    def drying_kind(self, storage: int) -> str | None:
        """What dries in `storage` ("cream", "solvent"), None when it is empty."""
        return self.storages.kind(self._storage(storage))

    # ------------------------------------------------------------- commands
    def _roller(self, tool: str) -> Roller:
        try:
            return self.rollers[tool]
        except KeyError:
            raise UnknownName("roller", tool, list(self.rollers)) from None

    def _storage(self, index: int) -> int:
        if not 1 <= int(index) <= self.storages.count:
            raise UnknownName("storage", str(index), [str(i) for i in range(1, self.storages.count + 1)])
        return int(index)

    @staticmethod
    def _finite(name: str, v: float) -> float:
        v = float(v)
        if not math.isfinite(v):
            raise PlantCommandError(name, v, "must be a finite number")
        return v

    def set_speed_setpoint(self, tool: str, rpm: float) -> float:
        """The roller's speed set point; returns the one applied (negative becomes 0)."""
        r = self._roller(tool)
        applied = max(0.0, self._finite("speed set point", rpm))
        r.command(self._t, applied, r.depth_mm)
        return applied

    def set_pressing(self, tool: str, depth_mm: float) -> float:
        """The robot's actual pressing depth into the roller's felt (<= 0: no contact)."""
        r = self._roller(tool)
        applied = self._finite("pressing depth", depth_mm)
        r.command(self._t, r.setpoint_rpm, applied)
        return applied

    def feed_wax(self, tool: str, feed_mm: float) -> float:
        """Feed the roller's wax stick by `feed_mm`; returns the feed the stick can give."""
        r = self._roller(tool)
        feed = max(0.0, self._finite("wax feed", feed_mm))
        r.wax(self._t, r.feed_command_mm + feed, r.refills)
        return min(feed, r.wax_left_mm)

    def refill_wax(self, tool: str) -> None:
        """A new wax stick in the roller's wax unit."""
        r = self._roller(tool)
        r.wax(self._t, r.feed_command_mm, r.refills + 1)

    def dose_cream(self, amount_ml: float) -> float:
        """Dose `amount_ml` of cream onto the sponge; returns the amount requested."""
        amount = max(0.0, self._finite("cream amount", amount_ml))
        self.cream.command(self._t, requested_ml=self.cream.requested_ml + amount)
        return amount

    def set_sponge(self, running: bool) -> bool:
        self.cream.command(self._t, sponge_on=bool(running))
        return bool(running)

    def refill_cream(self) -> None:
        self.cream.command(self._t, refills=self.cream.refills + 1)

    def start_drying(self, storage: int, kind: str) -> None:
        """A shoe with a fresh coat of `kind` ("cream" or "solvent") hangs in `storage`."""
        if kind not in DRYING_KINDS:
            raise UnknownName("drying kind", kind, DRYING_KINDS)
        self.storages.coat_storage(self._t, self._storage(storage), kind)

    def clear_storage(self, storage: int) -> None:
        """The storage is empty again."""
        self.storages.coat_storage(self._t, self._storage(storage), None)

    def set_air(self, temperature_c: float | None = None, humidity: float | None = None) -> None:
        t, h = self.storages.air
        t = t if temperature_c is None else self._finite("air temperature", temperature_c)
        h = h if humidity is None else min(1.0, max(0.0, self._finite("air humidity", humidity)))
        self.storages.set_air(self._t, t, h)

    # ------------------------------------------------------------- stepping and reading
    def step(self, dt_s: float) -> float:
        """Advance the plant by `dt_s` seconds in equal steps of at most `step_s`; returns the time."""
        dt = self._finite("step", dt_s)
        if dt < 0.0:
            raise PlantCommandError("step", dt, "cannot step back in time")
        if dt == 0.0:
            return self._t
        n = max(1, math.ceil(dt / self.step_s - 1e-9))
        h = dt / n
        t0 = self._t
        machines = self._machines
        for k in range(1, n + 1):
            t1 = t0 + k * h
            ta = t0 + (k - 1) * h
            for m in machines:
                m.step(ta, t1)
        self._t = t0 + dt
        return self.time_s

    def rest(self, dt_s: float) -> float:
        """Let `dt_s` seconds pass on a plant at rest (switched off): the shoes dry on, nothing else moves.

        With no roller turning or pressed every machine is uncoupled and exact for any step,
        so the whole time passes in one step; otherwise this is `step(dt_s)`. Returns the time.
        """
        dt = self._finite("rest", dt_s)
        if dt < 0.0:
            raise PlantCommandError("rest", dt, "cannot step back in time")
        if any(r.setpoint_rpm > 0.0 or r.depth_mm > 0.0 for r in self.rollers.values()):
            return self.step(dt)
        t0, t1 = self._t, self._t + dt
        for m in self._machines:
            m.step(t0, t1)
        self._t = t1
        return self.time_s

    def dryness(self, storage: int) -> float:
        return self.storages.dryness(self._storage(storage))

    def is_dry(self, storage: int) -> bool:
        """The drying FMU says the coat in `storage` is dry (dryness >= the configured threshold)."""
        return self.storages.is_dry(self._storage(storage))

    def dry_in_s(self, storage: int) -> float | None:
        """Estimated seconds until `storage` is dry (0 if dry, None if empty or not yet known)."""
        return self.storages.dry_in_s(self._storage(storage))

    def signals(self) -> dict[str, Value]:
        """Every published signal by flat name, e.g. `hard-brush.speed_rpm`, `storage.7.dry`."""
        out: dict[str, Value] = {"plant.time_s": self.time_s}
        for m in self._machines:
            m.signals(out)
        return out
