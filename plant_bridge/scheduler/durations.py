"""How long the cell takes for each robot move and each finishing step.

Locations are named `"transfer"`, `"tool:<name>"` and `"storage:<n>"`. Transfer times
come from joint-space travel between the taught positions when `twin.robot` is
available, and from a conservative Cartesian estimate otherwise. Contact steps take
their path length over the cell's path speed; roller speed and wax changes on the
brushing machine cost a set-up time.

Moves follow the simulated robot (`plant_bridge.devices.sim.robot`): between places the
robot travels joint-space at `motion.transfer_speed_fraction` between the taught approach
poses (`twin.taught`), and at a place it descends, grips or releases, and lifts at 0.3 of
its speed; a contact step starts with the machine's set points (cream dose, wax feed),
then runs each path. Without `twin.robot` the moves are Cartesian estimates.

Optional `[scheduler]` keys of `cell.toml` (defaults in brackets):
`cartesian_speed` [0.5 m/s] and `approach_speed` [0.1 m/s] for the Cartesian estimate,
`path_move_s` [1.0 s: from one path's end to the next path's start], `speed_change_s`
[2.5 s: a roller reaching a new speed], `wax_feed_s` [1.0 s: the wax unit's stroke,
every brushing step that names a wax], `wax_change_s` [2.0 s: another wax than the
roller's last], `dose_base_s` [0.5 s] and `dose_s_per_mm` [0.05 s/mm] for the cream
dose, `shoe_offset_m` [0.08 m: the shoe's centre in front of a tool's contact frame],
`line_delay_s` [4.0 s: the line bringing a requested shoe to the transfer].
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from plant_bridge.scheduler.errors import SchedulerError
from twin.cell import Cell
from twin.geometry import invert

__all__ = [
    "CellDurations",
    "DEFAULT_TEMPLATE_LENGTH_M",
    "TRANSFER",
    "storage_location",
    "tool_location",
    "parse_location",
]

TRANSFER = "transfer"

# Path length of a template on a size-42 shoe when the shoe model does not say [m].
DEFAULT_TEMPLATE_LENGTH_M: Mapping[str, float] = {"toe": 0.5, "vamp": 0.6, "quarter": 0.9, "heel": 0.5}
_OTHER_TEMPLATE_LENGTH_M = 0.6
_REFERENCE_SIZE_EU = 42.0


def storage_location(n: int) -> str:
    return f"storage:{n}"


def tool_location(tool: str) -> str:
    return f"tool:{tool}"


def parse_location(location: str) -> tuple[str, str | int | None]:
    """`"transfer"` -> ("transfer", None); `"tool:sponge"` -> ("tool", "sponge"); `"storage:3"` -> ("storage", 3)."""
    if location == TRANSFER:
        return TRANSFER, None
    kind, _, name = location.partition(":")
    if kind == "tool" and name:
        return "tool", name
    if kind == "storage" and name.isdigit():
        return "storage", int(name)
    raise SchedulerError(f"bad location {location!r}: expected transfer, tool:<name> or storage:<n>")


class CellDurations:
    """The duration model of one cell: moves, handling at places, contact steps, set-ups [s].

    A location's *pose* is where the robot waits there: above a storage or the transfer
    (the taught approach), in front of a tool. `transfer_s(a, b)` is the move between two
    such poses; `handle_s(place)` the descent, grip or release, and lift at a place."""

    def __init__(self, cell: Cell, *, use_robot: bool = True) -> None:
        self.cell = cell
        cfg: Mapping[str, Any] = dict(cell.raw.get("scheduler", {})) if cell.raw else {}
        self.cartesian_speed = float(cfg.get("cartesian_speed", 0.5))
        self.approach_speed = float(cfg.get("approach_speed", 0.1))
        self.path_move_s = float(cfg.get("path_move_s", 1.0))
        self.speed_change_s = float(cfg.get("speed_change_s", 2.5))
        self.wax_feed_s = float(cfg.get("wax_feed_s", 1.0))
        self.wax_change_s = float(cfg.get("wax_change_s", 2.0))
        self.dose_base_s = float(cfg.get("dose_base_s", 0.5))
        self.dose_s_per_mm = float(cfg.get("dose_s_per_mm", 0.05))
        self.shoe_offset_m = float(cfg.get("shoe_offset_m", 0.08))
        self.line_delay_s = float(cfg.get("line_delay_s", 4.0))
        self.settle_s = float(cell.motion.settle_s)
        self.fraction = float(cell.motion.transfer_speed_fraction)
        self._positions = {k: T[:3, 3].copy() for k, T in self._shoe_frames().items()}
        self._q: dict[str, np.ndarray] = {}  # the pose's joints
        self._handle: dict[str, float] = {}  # descend + lift at a place, joint space
        self._robot: Any = self._load_robot() if use_robot else None
        self._cache: dict[tuple[str, str], float] = {}
        self.source = "joint-space" if self._robot is not None else "cartesian"

    # ------------------------------------------------------------- locations
    @property
    def locations(self) -> tuple[str, ...]:
        return tuple(self._positions)

    def _shoe_frames(self) -> dict[str, np.ndarray]:
        cell = self.cell
        frames = {TRANSFER: cell.T_base_transfer_shoe()}
        for name in cell.tools:
            T_contact = cell.T_base_contact(name)
            T = np.eye(4)
            T[:3, 3] = T_contact[:3, 3] + self.shoe_offset_m * T_contact[:3, 2]
            frames[tool_location(name)] = T
        for s in cell.storages:
            frames[storage_location(s.index)] = cell.T_base_storage_shoe(s.index)
        return frames

    @staticmethod
    def is_place(location: str) -> bool:
        """A storage or the transfer (handled from above), not a tool."""
        return not location.startswith("tool:")

    def _check(self, location: str) -> None:
        if location not in self._positions:
            parse_location(location)
            raise SchedulerError(f"unknown location {location!r}; known: {', '.join(self._positions)}")

    # ------------------------------------------------------------- joint space
    def _load_robot(self) -> Any:
        try:
            from twin.robot import load_robot
            from twin.taught import TaughtPositions
        except ImportError:
            return None
        try:
            robot = load_robot(self.cell)
            taught = TaughtPositions(self.cell, robot)
            for name, place in taught.places.items():
                self._q[name] = np.asarray(place.q_approach, dtype=float)
                down = float(robot.travel_time(place.q_approach, place.q_at, 0.3))
                self._handle[name] = 2.0 * down
            T_shoe_flange = invert(self.cell.T_flange_shoe())
            for loc, T in self._shoe_frames().items():
                if not self.is_place(loc):
                    q = robot.ik_nearest(T @ T_shoe_flange, taught.q_home)
                    if q is not None:
                        self._q[loc] = np.asarray(q, dtype=float)
        except Exception:  # a robot model that cannot answer (limits, reach): keep the Cartesian estimate
            self._q.clear()
            self._handle.clear()
            return None
        return robot

    def _above(self, location: str) -> np.ndarray:
        p = self._positions[location].copy()
        if self.is_place(location):
            p[2] += self.cell.motion.approach_height
        return p

    # ------------------------------------------------------------- public model
    def transfer_s(self, a: str, b: str) -> float:
        """The robot's move from location `a`'s pose to `b`'s [s]; empty or holding a shoe alike."""
        key = (a, b)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        self._check(a)
        self._check(b)
        if a == b:
            t = 0.0
        elif self._robot is not None and a in self._q and b in self._q:
            t = float(self._robot.travel_time(self._q[a], self._q[b], self.fraction))
        else:
            t = float(np.linalg.norm(self._above(a) - self._above(b))) / self.cartesian_speed
        self._cache[key] = self._cache[(b, a)] = t
        return t

    def handle_s(self, place: str) -> float:
        """Taking or putting a shoe at a storage or the transfer, from its approach pose: down,
        grip or release, up [s]."""
        self._check(place)
        if not self.is_place(place):
            return self.settle_s
        down_up = self._handle.get(place)
        if down_up is None:
            down_up = 2.0 * self.cell.motion.approach_height / self.approach_speed
        return down_up + self.settle_s

    def template_names(self, model: str) -> tuple[str, ...]:
        tpl = self._templates(model)
        return tuple(tpl) if tpl else tuple(DEFAULT_TEMPLATE_LENGTH_M)

    def _templates(self, model: str) -> dict[str, Any]:
        raw = self.cell.shoe_models.get(model, {}) if self.cell.shoe_models else {}
        tpl = raw.get("templates", {})
        if isinstance(tpl, list):
            return {str(t.get("name", i)): t for i, t in enumerate(tpl) if isinstance(t, Mapping)}
        return dict(tpl) if isinstance(tpl, Mapping) else {}

    def path_length_m(self, model: str, template: str, size_eu: float) -> float:
        """The length of one template's path on a shoe of this model and size [m]: its waypoints'
        polyline (`length_m` if the template gives one) scaled from size 42."""
        t = self._templates(model).get(template)
        scale = float(size_eu) / _REFERENCE_SIZE_EU
        if isinstance(t, Mapping):
            if "length_m" in t:
                return float(t["length_m"]) * scale
            pts = t.get("points")
            if isinstance(pts, Sequence) and len(pts) >= 2 and all(isinstance(p, Sequence) for p in pts):
                a = np.asarray(pts, dtype=float)
                return float(np.linalg.norm(np.diff(a, axis=0), axis=1).sum()) * scale
        return DEFAULT_TEMPLATE_LENGTH_M.get(template, _OTHER_TEMPLATE_LENGTH_M) * scale

    def step_paths(self, step: Mapping[str, Any], model: str) -> list[str]:
        paths: list[str] = []
        for p in step.get("paths") or ["all"]:
            for name in self.template_names(model) if p == "all" else (str(p),):
                if name not in paths:
                    paths.append(name)
        return paths

    def contact_step_s(self, step: Mapping[str, Any], model: str, size_eu: float) -> float:
        """One contact step (cream, brush, spray, polish) at its tool, from the robot's arrival in
        front of it [s]: the machine's set points (cream dose, wax feed), then every path at the
        cell's path speed with the moves between paths. Roller speed changes are `setup_s`.

        A step whose paths were optimised carries `path_s` {path: seconds}: the time its module runs
        on the controller (the plan's timing, `twin.optimiser.ShoeProgram.durations_s`), which is
        taken instead of the template's length at the cell's path speed."""
        paths = self.step_paths(step, model)
        known = step.get("path_s") if isinstance(step.get("path_s"), Mapping) else {}
        t = sum(float(known[p]) if p in known else self.path_length_m(model, p, size_eu) / self.cell.motion.path_speed
                for p in paths)
        t += self.path_move_s * max(len(paths) - 1, 0)
        kind = str(step.get("step", ""))
        if kind == "cream":
            ml = float(step.get("amount_ml") or 0.0)
            tool = self.cell.tools.get(str(step.get("tool") or "sponge"))
            per_mm = float(tool.params.get("dose_ml_per_mm", 0.25)) if tool is not None else 0.25
            t += self.dose_base_s + self.dose_s_per_mm * ml / per_mm
        elif kind in ("brush", "polish") and step.get("wax"):
            t += self.wax_feed_s
        return t

    def setup_s(self, prev_step: Mapping[str, Any] | None, step: Mapping[str, Any]) -> float:
        """The tool's set-up before `step` when `prev_step` was the tool's last step (None: never
        used yet) [s]: a roller's speed change and a change of wax; nothing for other tools."""
        tool = self.cell.tools.get(str(step.get("tool") or ""))
        if tool is None or tool.kind != "roller":
            return 0.0
        if prev_step is None:
            return self.speed_change_s
        t = 0.0
        if prev_step.get("speed_rpm") != step.get("speed_rpm"):
            t += self.speed_change_s
        if step.get("wax") and prev_step.get("wax") and prev_step.get("wax") != step.get("wax"):
            t += self.wax_change_s
        return t

    def machine_of(self, tool: str) -> str:
        t = self.cell.tools.get(tool)
        if t is None:
            raise SchedulerError(f"unknown tool {tool!r}; known: {', '.join(sorted(self.cell.tools))}")
        return t.machine
