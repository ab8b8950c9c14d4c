"""The simulated brushing-machine PLC (with the cream machine's and spray cabin's I/O).

It controls the felt rollers' main motor speed, the suction motors and the wax unit
(paper section 4), the cream dosage cylinder and the sponge, and the spray valve; its
physics (`physics`) is stepped on the simulation clock with the robot's actual pressing
depth as input (how deep the shoe lies in the tool, `Floor.contact`), and every signal is
published as `P/io/plc/<signal>`. The felt rollers' force and torque are the drive FMU's; the
sponge's foam is a spring: `<sponge>.force_n` = its compliance x `<sponge>.pressing_depth_mm`.

Commands (`P/cmd/plc/<command>`): `roller_speed` {"tool", "speed_rpm"} (acks at speed),
`wax_feed` {"tool", "wax", "feed_mm"}, `suction` {"on"}, `cream_dose` {"cream", "amount_ml",
"stroke_mm"}, `sponge` {"on"}, `spray` {"solvent", "on"}, `hold` / `unhold` {"machine"}.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any, Protocol

from plant_bridge.clock import SimClock
from plant_bridge.devices.sim.base import SimDevice
from plant_bridge.devices.sim.floor import Floor
from twin.cell import Cell

__all__ = ["SimPlc", "Physics"]


class Physics(Protocol):
    def set_speed_setpoint(self, tool: str, rpm: float) -> None: ...
    def set_pressing(self, tool: str, depth_mm: float) -> None: ...
    def feed_wax(self, tool: str, feed_mm: float) -> None: ...
    def dose_cream(self, amount_ml: float) -> None: ...
    def set_sponge(self, running: bool) -> None: ...
    def start_drying(self, storage: int, kind: str) -> None: ...
    def clear_storage(self, storage: int) -> None: ...
    def step(self, dt_s: float) -> None: ...
    def signals(self) -> dict[str, Any]: ...
    def retained(self) -> dict[str, Any]: ...
    def drying_kind(self, storage: int) -> str | None: ...


RETAIN_EVERY_S = 0.25  # wall seconds between two saves of the physics' retained state with the floor


class SimPlc(SimDevice):
    name = "plc"

    def __init__(self, clock: SimClock, floor: Floor, cell: Cell, physics: Physics, resume: bool = True) -> None:
        super().__init__(clock)
        self.floor = floor
        self.cell = cell
        self.physics = physics
        self.rollers = {n: t for n, t in cell.tools.items() if t.kind == "roller"}
        self.sponges = {n: t for n, t in cell.tools.items() if t.kind == "sponge"}
        self.outputs: dict[str, Any] = {"suction": False, "sponge.on": False, "spray.on": False, "spray.solvent": None}
        for n in self.sponges:
            self.outputs[f"{n}.pressing_depth_mm"] = 0.0
            self.outputs[f"{n}.force_n"] = 0.0
        for n in self.rollers:
            self.outputs[f"{n}.wax"] = None
        self.held: set[str] = set()
        self.contact_work_kj = {n: 0.0 for n in self.rollers}
        self._published: dict[str, Any] = {}
        self._last_full = 0.0
        self._storage_kind: dict[int, str] = {}
        self._last_coat = "cream"  # what a shoe put in a storage dries: cream or solvent
        self._last_retained = time.monotonic()
        self._stepped = clock.elapsed()  # [s] the clock's time the physics has been stepped to
        self._pressing: tuple[str, float] | None = None  # the contact the physics presses with now
        floor.listeners.append(self._on_floor)
        if resume:
            # the plant starts with shoes already hanging (the service restarted): they dry on from now
            self.contact_work_kj.update({n: float(w) for n, w in floor.retained.get("contact_work_kj", {}).items()
                                         if n in self.contact_work_kj})
            if floor.retained.get("last_coat") in ("cream", "solvent"):
                self._last_coat = str(floor.retained["last_coat"])
            self._adopt_drying()
            self._on_floor("storages")

    def _adopt_drying(self) -> None:
        """Shoes whose coat the physics kept (a restarted plant) dry on from where they were, not from wet."""
        for idx, shoe in self.floor.storages.items():
            kind = self.physics.drying_kind(idx)
            if kind is None:
                continue
            if shoe is None:  # the floor says the shoe left: its coat left with it
                self.physics.clear_storage(idx)
            else:
                self._storage_kind[idx] = kind

    def close(self) -> None:
        if self._on_floor in self.floor.listeners:
            self.floor.listeners.remove(self._on_floor)
            self._retain()  # the latest state, not the last periodic save (reads cached outputs only)

    def restarted(self) -> SimPlc:
        """The same PLC after a power cycle: set points and outputs lost, retentive data kept."""
        self.close()
        for n in self.rollers:
            self.physics.set_speed_setpoint(n, 0.0)
        self.physics.set_sponge(False)
        new = SimPlc(self.clock, self.floor, self.cell, self.physics, resume=False)
        new._storage_kind = dict(self._storage_kind)  # what dries where is physical, not PLC memory
        new._last_coat = self._last_coat
        if hasattr(self, "contact_work_kj"):
            new.contact_work_kj = dict(self.contact_work_kj)  # a retentive counter
        return new

    # ------------------------------------------------------------------ floor
    def _press(self, contact: tuple[str, float] | None) -> None:
        """The physics' pressing: the shoe `contact[1]` mm deep in tool `contact[0]` (None: in none)."""
        self._pressing = contact
        for n in self.rollers:
            self.physics.set_pressing(n, contact[1] if contact and contact[0] == n else 0.0)
        for n, t in self.sponges.items():
            depth = max(float(contact[1]), 0.0) if contact and contact[0] == n else 0.0
            self.outputs[f"{n}.pressing_depth_mm"] = depth
            self.outputs[f"{n}.force_n"] = t.compliance_n_per_mm * depth

    # ------------------------------------------------------------------ floor
    def _on_floor(self, what: str) -> None:
        if what == "contact":
            self._advance()  # the physics to the moment of the change, then the new depth
            self._press(self.floor.contact)
        elif what == "storages":
            for idx, shoe in self.floor.storages.items():
                if shoe is None and idx in self._storage_kind:
                    del self._storage_kind[idx]
                    self.physics.clear_storage(idx)
                elif shoe is not None and idx not in self._storage_kind:
                    self._storage_kind[idx] = self._last_coat
                    self.physics.start_drying(idx, self._storage_kind[idx])

    # ------------------------------------------------------------------ commands
    def _roller(self, command: str, args: dict[str, Any]) -> str:
        tool = args.get("tool")
        if tool not in self.rollers:
            raise self.refuse(command, f"tool must be one of {sorted(self.rollers)}, got {tool!r}")
        if self.rollers[tool].machine in self.held:
            raise self.refuse(command, f"{self.rollers[tool].machine} is on Hold")
        return str(tool)

    async def execute(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        if command == "roller_speed":
            tool = self._roller(command, args)
            try:
                rpm = float(args.get("speed_rpm"))  # type: ignore[arg-type]
            except (TypeError, ValueError):
                raise self.refuse(command, "speed_rpm must be a number") from None
            rpm = min(max(rpm, 0.0), 1000.0)  # the drive's range
            self.physics.set_speed_setpoint(tool, rpm)
            t_end = self.clock.now() + 30.0
            while self.clock.now() < t_end:
                if abs(float(self.physics.signals().get(f"{tool}.speed_rpm", 0.0)) - rpm) <= max(0.02 * rpm, 2.0):
                    break
                await self.clock.sleep(0.1)
            else:
                raise self.refuse(command, f"{tool} did not reach {rpm:.0f} rpm within 30 s")
            return {"tool": tool, "speed_rpm": rpm}
        if command == "wax_feed":
            tool = self._roller(command, args)
            feed = float(args.get("feed_mm", 0.5) or 0.0)
            self.physics.feed_wax(tool, feed)
            self.outputs[f"{tool}.wax"] = args.get("wax")
            await self.clock.sleep(1.0)  # the stepper's stroke
            return {"tool": tool, "wax": args.get("wax"), "feed_mm": feed}
        if command == "suction":
            self.outputs["suction"] = bool(args.get("on", True))
            return {"on": self.outputs["suction"]}
        if command == "cream_dose":
            self._last_coat = "cream"
            amount = float(args.get("amount_ml", 0.0) or 0.0)
            sponge = self.cell.tools.get("sponge")
            max_stroke = float(sponge.params.get("max_stroke_mm", 20.0)) if sponge else 20.0
            per_mm = float(sponge.params.get("dose_ml_per_mm", 0.25)) if sponge else 0.25
            stroke = float(args.get("stroke_mm", amount / per_mm) or 0.0)
            if not 0.0 < stroke <= max_stroke:
                raise self.refuse(command, f"stroke must be in (0, {max_stroke}] mm, got {stroke:.2f}")
            dosed = self.resume is not None and self.cmd_id is not None and self.journal.recorded("cream_ml",
                                                                                                  self.cmd_id)
            if not dosed:  # a dose the PLC began before it lost power was given: never twice
                self.record("cream_ml", self.floor.gripper, args.get("cream"), stroke * per_mm)
                self.physics.dose_cream(stroke * per_mm)
            await self.clock.sleep(0.5 + stroke * 0.05)
            return {"amount_ml": stroke * per_mm, "stroke_mm": stroke}
        if command == "sponge":
            self.outputs["sponge.on"] = bool(args.get("on", True))
            self.physics.set_sponge(self.outputs["sponge.on"])
            return {"on": self.outputs["sponge.on"]}
        if command == "spray":
            self.outputs["spray.on"] = bool(args.get("on", True))
            self.outputs["spray.solvent"] = args.get("solvent") if self.outputs["spray.on"] else None
            if self.outputs["spray.on"]:
                self._last_coat = "solvent"
            return {"on": self.outputs["spray.on"], "solvent": self.outputs["spray.solvent"]}
        if command in ("hold", "unhold"):
            machine = args.get("machine", "brushing-machine")
            if machine not in self.cell.machines:
                raise self.refuse(command, f"machine must be one of {sorted(self.cell.machines)}")
            (self.held.add if command == "hold" else self.held.discard)(machine)
            self.publish(f"{machine}.hold", machine in self.held)
            return {"machine": machine, "hold": machine in self.held}
        raise self.refuse(command, "unknown command; known: roller_speed, wax_feed, suction, cream_dose, sponge, "
                                   "spray, hold, unhold")

    # ------------------------------------------------------------------ physics and signals
    async def run(self) -> None:
        step_sim = 1.0 / float(self.cell.sim.get("io_rate_hz", 20.0))
        min_wall = 0.02
        while True:
            await asyncio.sleep(max(self.clock.wall(step_sim), min_wall))
            self._advance()
            if time.monotonic() - self._last_retained >= RETAIN_EVERY_S:
                self._retain()
            self._publish_changes()

    def _advance(self) -> None:
        """The physics stepped to now: at every scan, and whenever the contact changes (the felt presses exactly
        while the robot does, not from the scan before). A contact presses until the robot passes the last
        sample its depth stands for (`Floor.contact_until`): a robot that looks late (a loaded machine) holds
        the depth longer than it presses, and the felt does not wear for it."""
        now = self.clock.elapsed()
        last, dt = self._stepped, now - self._stepped
        if dt <= 0.0:
            return
        until = self.floor.contact_until
        pressed = dt if until is None or self._pressing is None else min(max(until - last, 0.0), dt)
        power: dict[str, float] = {}
        if pressed > 0.0:
            self.physics.step(pressed)
            signals = self.physics.signals()  # the power while pressed (after it, the contact's let go)
            power = {n: float(signals.get(f"{n}.contact_power_w", 0.0)) for n in self.rollers}
        if pressed < dt:
            self._press(None)  # until the robot's next window (its `changed("contact")`)
            self.physics.step(dt - pressed)
        for n in self.rollers:  # the drive's energy counter: contact work, for the wear model
            self.contact_work_kj[n] += power.get(n, 0.0) * pressed / 1000.0
        self.floor.retained["contact_work_kj"] = dict(self.contact_work_kj)  # retentive: kept with the floor
        self._stepped = now

    def _retain(self) -> None:
        """Keep what the plant's physics keeps across a restart (felt, wax, cream, drying) with the floor."""
        self._last_retained = time.monotonic()
        self.floor.retained["physics"] = self.physics.retained()
        self.floor.retained["physics_ts"] = self.clock.now()  # when: a restarted plant lets the gap pass
        self.floor.retained["last_coat"] = self._last_coat
        self.floor.save()

    def _publish_changes(self) -> None:
        values = dict(self.physics.signals())
        values.update(self.outputs)
        for n, w in self.contact_work_kj.items():
            values[f"{n}.contact_work_kj"] = round(w, 4)
        for idx, shoe in self.floor.storages.items():
            values[f"storage.{idx}.occupied"] = shoe is not None
        ts = self.clock.now()  # one scan, one time: its values are sampled together
        full = time.monotonic() - self._last_full > 1.0
        if full:
            self._last_full = time.monotonic()
        for k, v in values.items():
            old = self._published.get(k, object())
            if full or not _close(old, v):
                self._published[k] = v
                self.publish(k, v, ts)


def _close(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return abs(a - b) <= 1e-3 * max(1.0, abs(b))
    return a == b
