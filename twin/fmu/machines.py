"""The plant's machines as groups of FMU instances, stepped lazily on the plant's clock.

Each group caches its outputs and steps its FMUs only while something in them moves;
an idle FMU is caught up in one step (exact: its inputs were held) before its inputs
change. `step(t0_s, t1_s)` advances a group from t0 to t1; `signals(out)` adds its
flat signals to `out`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from twin.fmu.unit import FmuUnit, Value

__all__ = ["Roller", "CreamMachine", "Storages", "DRIVE", "WEAR", "CREAM", "DRYING_INPUTS", "COATS", "KINDS"]

# The variables the plant itself reads and writes, by unit (config may require more).
DRIVE = {
    "inputs": ("speed_setpoint_rpm", "pressing_depth_mm", "radius_mm"),
    "outputs": ("speed_rpm", "force_n", "torque_nm", "load_torque_nm", "contact_power_w", "overload"),
}
WEAR = {
    "inputs": ("contact_power_w", "wax_feed_command_mm", "wax_refills"),
    "outputs": ("radius_mm", "wax_left_mm", "wax_empty", "feeding"),
}
CREAM = {
    "inputs": ("dose_request_ml", "sponge_on", "container_refills"),
    "outputs": ("stroke_mm", "dosed_ml", "cream_left_ml", "sponge_rev_per_s", "dosing"),
}
DRYING_INPUTS = ("air_temperature_c", "air_humidity")

_MOVING_RPM = 1e-6


class Roller:
    """A felt roller: its drive FMU and its wear-and-wax FMU, coupled at the plant's step."""

    def __init__(self, tool: str, drive: FmuUnit, wear: FmuUnit) -> None:
        self.tool = tool
        self.drive, self.wear = drive, wear
        self._read_drive = drive.reader(DRIVE["outputs"])
        self._read_wear = wear.reader(WEAR["outputs"])
        self._write_drive = drive.writer(("speed_setpoint_rpm", "pressing_depth_mm"))
        self._write_radius = drive.writer(("radius_mm",))
        self._write_power = wear.writer(("contact_power_w",))
        self._write_wax = wear.writer(("wax_feed_command_mm", "wax_refills"))
        self.setpoint_rpm = 0.0
        self.depth_mm = 0.0
        self.feed_command_mm = float(wear.get("wax_feed_command_mm"))
        self.refills = int(wear.get("wax_refills"))
        self._power_set = float(wear.get("contact_power_w"))
        self._wear_out = self._read_wear()
        self._radius_set = float(self._wear_out[0])
        self._write_radius((self._radius_set,))
        self._drive_out = self._read_drive()

    def command(self, t_s: float, setpoint_rpm: float, depth_mm: float) -> None:
        self.drive.advance_to(t_s)
        self.setpoint_rpm, self.depth_mm = setpoint_rpm, depth_mm
        self._write_drive((setpoint_rpm, depth_mm))
        self._drive_out = self._read_drive()

    def wax(self, t_s: float, feed_command_mm: float, refills: int) -> None:
        self.wear.advance_to(t_s)
        self.feed_command_mm, self.refills = feed_command_mm, refills
        self._write_wax((feed_command_mm, refills))
        self._wear_out = self._read_wear()

    def step(self, t0_s: float, t1_s: float) -> None:
        if self.setpoint_rpm > 0.0 or self._drive_out[0] > _MOVING_RPM:
            self.drive.advance_to(t1_s)
            self._drive_out = self._read_drive()
        power = self._drive_out[4]
        if power != self._power_set:
            self.wear.advance_to(t0_s)
            self._write_power((power,))
            self._power_set = power
        if power > 0.0 or self._wear_out[3]:
            self.wear.advance_to(t1_s)
            self._wear_out = self._read_wear()
            radius = self._wear_out[0]
            if abs(radius - self._radius_set) > 1e-6:
                self.drive.advance_to(t1_s)
                self._write_radius((radius,))
                self._radius_set = radius

    @property
    def wax_left_mm(self) -> float:
        return float(self._wear_out[1])

    @property
    def radius_mm(self) -> float:
        return float(self._wear_out[0])

    def retained(self) -> dict[str, float]:
        """What the roller keeps across a restart of the plant: its felt's radius and its wax stick."""
        return {"radius_mm": self.radius_mm, "wax_left_mm": self.wax_left_mm}

    def signals(self, out: dict[str, Value]) -> None:
        d, w, t = self._drive_out, self._wear_out, self.tool
        out[f"{t}.speed_setpoint_rpm"] = self.setpoint_rpm
        out[f"{t}.speed_rpm"] = d[0]
        out[f"{t}.force_n"] = d[1]
        out[f"{t}.torque_nm"] = d[2]
        out[f"{t}.load_torque_nm"] = d[3]
        out[f"{t}.contact_power_w"] = d[4]
        out[f"{t}.overload"] = bool(d[5])
        out[f"{t}.pressing_depth_mm"] = self.depth_mm
        out[f"{t}.radius_mm"] = w[0]
        out[f"{t}.wax_left_mm"] = w[1]
        out[f"{t}.wax_empty"] = bool(w[2])
        out[f"{t}.wax_feeding"] = bool(w[3])

    def units(self) -> Sequence[FmuUnit]:
        return (self.drive, self.wear)


class CreamMachine:
    """The dosage cylinder and the sponge (one FMU)."""

    def __init__(self, sponge_tool: str, unit: FmuUnit) -> None:
        self.sponge = sponge_tool
        self.unit = unit
        self._read = unit.reader(CREAM["outputs"])
        self._write = unit.writer(CREAM["inputs"])
        self.requested_ml = float(unit.get("dose_request_ml"))
        self.sponge_on = bool(unit.get("sponge_on"))
        self.refills = int(unit.get("container_refills"))
        self._out = self._read()

    def command(
        self,
        t_s: float,
        *,
        requested_ml: float | None = None,
        sponge_on: bool | None = None,
        refills: int | None = None,
    ) -> None:
        self.unit.advance_to(t_s)
        if requested_ml is not None:
            self.requested_ml = requested_ml
        if sponge_on is not None:
            self.sponge_on = sponge_on
        if refills is not None:
            self.refills = refills
        self._write((self.requested_ml, self.sponge_on, self.refills))
        self._out = self._read()

    def step(self, t0_s: float, t1_s: float) -> None:
        if self._out[4] or self.sponge_on or self._out[3] > 1e-9:
            self.unit.advance_to(t1_s)
            self._out = self._read()

    @property
    def dosed_ml(self) -> float:
        return float(self._out[1])

    @property
    def cream_left_ml(self) -> float:
        return float(self._out[2])

    def retained(self) -> dict[str, float]:
        """What the cream machine keeps across a restart of the plant: the cream in its container."""
        return {"cream_left_ml": self.cream_left_ml}

    def signals(self, out: dict[str, Value]) -> None:
        o = self._out
        out["cream.stroke_mm"] = o[0]
        out["cream.dosed_ml"] = o[1]
        out["cream.requested_ml"] = self.requested_ml
        out["cream.left_ml"] = o[2]
        out["cream.dosing"] = bool(o[4])
        out[f"{self.sponge}.rev_per_s"] = o[3]
        out[f"{self.sponge}.running"] = self.sponge_on

    def units(self) -> Sequence[FmuUnit]:
        return (self.unit,)


COATS = {"cream": 1, "solvent": 2}
KINDS = {v: k for k, v in COATS.items()}


class Storages:
    """The drying of every storage (one FMU with an array of inputs)."""

    def __init__(self, unit: FmuUnit, count: int, dry_threshold: float) -> None:
        self.unit = unit
        self.count = count
        self.threshold = dry_threshold
        self._names = [f"storage[{i}].dryness" for i in range(1, count + 1)]
        self._read = unit.reader(self._names)
        self._writers = [
            unit.writer((f"storage[{i}].coat", f"storage[{i}].applications")) for i in range(1, count + 1)
        ]
        self._write_air = unit.writer(DRYING_INPUTS)
        self.coat = [int(unit.get(f"storage[{i}].coat")) for i in range(1, count + 1)]
        self.applications = [int(unit.get(f"storage[{i}].applications")) for i in range(1, count + 1)]
        self.air = (float(unit.get(DRYING_INPUTS[0])), float(unit.get(DRYING_INPUTS[1])))
        self._out = self._read()
        self._prev: tuple[float, list[Any]] | None = None
        self._t = 0.0
        self._keys = tuple(
            [f"storage.{i}.{k}" for i in range(1, count + 1)] for k in ("dryness", "dry", "coat")
        )

    def _sample(self, t_s: float) -> None:
        self._prev = (self._t, self._out)
        self._out = self._read()
        self._t = t_s

    def coat_storage(self, t_s: float, index: int, kind: str | None) -> None:
        """A fresh coat of `kind` ("cream", "solvent") in storage `index`, or None: empty it."""
        self.unit.advance_to(t_s)
        k = index - 1
        if kind is None:
            self.coat[k] = 0
        else:
            self.coat[k] = COATS[kind]
            self.applications[k] += 1
        self._writers[k]((self.coat[k], self.applications[k]))
        self._sample(t_s)
        self._prev = None

    def set_air(self, t_s: float, temperature_c: float, humidity: float) -> None:
        self.unit.advance_to(t_s)
        self.air = (temperature_c, humidity)
        self._write_air(self.air)
        self._prev = None

    def step(self, t0_s: float, t1_s: float) -> None:
        if any(self.coat):
            self.unit.advance_to(t1_s)
            self._sample(t1_s)

    def dryness(self, index: int) -> float:
        return float(self._out[index - 1])

    def kind(self, index: int) -> str | None:
        """What dries in storage `index` ("cream", "solvent"), None when it is empty."""
        return KINDS.get(self.coat[index - 1])

    def retained(self) -> dict[str, dict[str, Any]]:
        """Every coated storage (by its index as text): the kind of its coat and its dryness."""
        return {
            str(i): {"kind": KINDS[c], "dryness": float(d)}
            for i, (c, d) in enumerate(zip(self.coat, self._out, strict=True), start=1)
            if c in KINDS
        }

    def is_dry(self, index: int) -> bool:
        return self.coat[index - 1] != 0 and self._out[index - 1] >= self.threshold

    def dry_in_s(self, index: int) -> float | None:
        """Seconds until storage `index` is dry, extrapolating the observed first-order rate.

        0 when dry already; None for an empty storage or before a rate is seen.
        """
        k = index - 1
        if self.coat[k] == 0:
            return None
        d = self._out[k]
        if d >= self.threshold:
            return 0.0
        if self._prev is None or self._t <= self._prev[0]:
            return None
        d0 = self._prev[1][k]
        if d <= d0 or d0 >= 1.0:
            return math.inf
        rate = -math.log((1.0 - d) / (1.0 - d0)) / (self._t - self._prev[0])
        return math.log((1.0 - d) / (1.0 - self.threshold)) / rate

    def signals(self, out: dict[str, Value]) -> None:
        th, coat, dryness = self.threshold, self.coat, self._out
        out.update(zip(self._keys[0], dryness, strict=True))
        out.update(
            zip(self._keys[1], [c != 0 and d >= th for c, d in zip(coat, dryness, strict=True)], strict=True)
        )
        out.update(zip(self._keys[2], coat, strict=True))
        out["air.temperature_c"] = self.air[0]
        out["air.humidity"] = self.air[1]

    def units(self) -> Sequence[FmuUnit]:
        return (self.unit,)
