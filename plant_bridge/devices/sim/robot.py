"""The simulated robot controller (an IRB 2400/16 with its shoe gripper).

It executes macro commands of the kind the paper names ('take shoe from storage 2',
'brush using trajectory test.mod') by moving its joints along real joint-space
trajectories on the simulation clock, publishing its status as it goes. It is reached
through its line protocol (`sim.line_server`); RAPID modules arrive by FTP in `modules_dir`.

Macro commands (args):
- `take` {"source": "transfer"|"storage", "storage": n, "shoe_id"}: approach, descend, grip, lift;
- `put` {"target": "transfer"|"storage", "storage": n, "shoe_id"}: the reverse;
- `load` {"module": name}: load `<modules_dir>/<name>.mod` (parsed with `read_module`);
- `run` {"module": name, "tool", "path", "depth_mm", "shoe"}: (re)load the module if its file
  changed, move to the path's start, follow it. On a roller or the sponge the shoe presses as
  deep as the geometry says: at every point the robot reaches, how deep the shoe's mesh lies in
  the tool's real surface (the felt at its true, worn radius; the sponge's face disc;
  `twin.contact_depth`) is the floor's contact depth, from which the PLC's physics makes the
  force and torque. `shoe` {"model", "size_eu", "side", "mesh"} names the shoe held (its mesh
  is made once and kept); without it the robot cannot know the shoe's surface and presses the
  commanded `depth_mm` (plus what the cell's idea of the felt's radius misses);
- `home` {}.
Status: `joints` (6 floats, rad), `busy`, `holding` (shoe id or null), `tool` (the tool
being pressed, or null), `placed` {"shoe_id", "location"}, `modules` (names).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from plant_bridge.clock import SimClock
from plant_bridge.devices.sim.base import SimDevice
from plant_bridge.devices.sim.floor import Floor
from twin.calibration.photocell import probe_sweep_to_dict
from twin.cell import Cell
from twin.contact_depth import ContactGauge
from twin.errors import TwinError
from twin.geometry import quat_to_matrix
from twin.rapid import RapidError, read_module
from twin.robot import Robot
from twin.shoes import shoe_mesh
from twin.taught import TaughtPositions
from twin.trajectory import path_times

__all__ = ["SimRobot"]

GAUGES_KEPT = 8  # shoes whose sampled surface the robot keeps (a pair, a few orders in the cell)
_CONTACT_STEP_MM = 1e-3  # the floor hears a new contact depth when it changed by this much


class SimRobot(SimDevice):
    name = "robot"

    def __init__(self, clock: SimClock, floor: Floor, cell: Cell, robot: Robot, taught: TaughtPositions,
                 modules_dir: Path, true_radius_mm: Callable[[str], float] | None = None, seed: int = 0) -> None:
        super().__init__(clock)
        self.modules_dir = Path(modules_dir)
        self.true_radius_mm = true_radius_mm or (lambda tool: cell.tool(tool).radius_mm)
        self.rng = np.random.default_rng(seed)
        self.floor = floor
        self.cell = cell
        self.robot = robot
        self.taught = taught
        self.q = taught.q_home.copy() if floor.joints is None else np.asarray(floor.joints, dtype=float)
        self.modules: dict[str, tuple[Any, tuple[int, int]]] = {}  # name -> (module, (mtime_ns, size))
        self.io_rate_hz = float(cell.sim.get("io_rate_hz", 20.0))
        self.max_wall_rate_hz = 60.0
        self.fraction = cell.motion.transfer_speed_fraction
        self._gauges: dict[tuple[str, float, str, str | None], ContactGauge] = {}  # by shoe, latest last

    async def run(self) -> None:
        self.publish("joints", self.q.tolist())
        self.publish("busy", False)
        self.publish("holding", self.floor.gripper)
        self.publish("tool", None)
        while True:
            await asyncio.sleep(1.0)
            if self.executing is None:
                self.publish("joints", self.q.tolist())

    # ------------------------------------------------------------------ motion
    async def _follow(self, times: np.ndarray, Q: np.ndarray, reached: Callable[[int], None] | None = None) -> None:
        """Play a sampled joint trajectory on the simulation clock, publishing the joints.

        `reached(i)` hears the index of the last sample passed (a path's progress, kept retentive)."""
        if len(times) == 0:
            return
        t_start = self.clock.elapsed()
        period_wall = max(1.0 / (self.io_rate_hz * self.clock.time_scale), 1.0 / self.max_wall_rate_hz)
        T = float(times[-1])
        last = -1
        while True:
            t = self.clock.elapsed() - t_start
            if t >= T:
                break
            q = np.array([np.interp(t, times, Q[:, j]) for j in range(6)])
            self.q = q
            self.publish("joints", q.tolist())
            if reached is not None:
                i = int(np.searchsorted(times, t, side="right")) - 1
                if i != last:
                    last = i
                    reached(i)
            await asyncio.sleep(min(period_wall, self.clock.wall(T - t)))
        self.q = Q[-1].copy()
        self.floor.joints = self.q.tolist()
        self.publish("joints", self.q.tolist())

    async def _move_to(self, q_goal: np.ndarray, fraction: float | None = None) -> None:
        times, Q = self.robot.joint_trajectory(self.q, q_goal, fraction or self.fraction, dt=0.05)
        await self._follow(times, Q)

    # ------------------------------------------------------------------ commands
    async def execute(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        self.publish("busy", True)
        try:
            if command == "take":
                return await self._take(args)
            if command == "put":
                return await self._put(args)
            if command == "load":
                return self._load(command, args.get("module"))
            if command == "run":
                return await self._run_module(args)
            if command == "probe":
                return await self._probe(args)
            if command == "home":
                await self._move_to(self.taught.q_home)
                return {"joints": self.q.tolist()}
            raise self.refuse(command, "unknown command; known: take, put, load, run, probe, home")
        finally:
            self.publish("busy", False)

    def _place_name(self, command: str, kind: Any, storage: Any) -> str:
        if kind == "transfer":
            return "transfer"
        if kind == "storage":
            if not isinstance(storage, int) or not 1 <= storage <= len(self.cell.storages):
                raise self.refuse(command, f"storage must be 1 to {len(self.cell.storages)}, got {storage!r}")
            return f"storage:{storage}"
        raise self.refuse(command, f"place must be 'transfer' or 'storage', got {kind!r}")

    async def _take(self, args: dict[str, Any]) -> dict[str, Any]:
        place = self._place_name("take", args.get("source"), args.get("storage"))
        expected = args.get("shoe_id")
        if self.resume is not None and expected and self.floor.gripper == expected:
            # the power failed after the grip: the shoe is in the gripper, only the lift is left
            await self._move_to(self.taught.place(place).q_approach, 0.3)
            return {"shoe_id": expected, "from": place}
        if self.floor.gripper is not None:
            raise self.refuse("take", f"the gripper already holds {self.floor.gripper}")
        if place == "transfer":
            shoe = self.floor.transfer
        else:
            shoe = self.floor.storages.get(int(place.split(":")[1]))
        if shoe is None:
            raise self.refuse("take", f"there is no shoe at {place}")
        if expected and expected != shoe:
            raise self.refuse("take", f"{place} holds {shoe}, not {expected}")
        p = self.taught.place(place)
        await self._move_to(p.q_approach)
        await self._move_to(p.q_at, 0.3)
        await self.clock.sleep(self.cell.motion.settle_s)
        if place == "transfer":
            self.floor.transfer = None
        else:
            self.floor.storages[int(place.split(":")[1])] = None
        self.floor.gripper = shoe
        self.floor.changed("transfer" if place == "transfer" else "storages")
        self.publish("holding", shoe)
        await self._move_to(p.q_approach, 0.3)
        return {"shoe_id": shoe, "from": place}

    async def _put(self, args: dict[str, Any]) -> dict[str, Any]:
        place = self._place_name("put", args.get("target"), args.get("storage"))
        shoe = self.floor.gripper
        expected = args.get("shoe_id")
        if self.resume is not None and shoe is None and expected and self._at(place, expected):
            # the power failed after the release: the shoe is where it was put, only the retreat is left
            await self._move_to(self.taught.place(place).q_approach, 0.3)
            return {"shoe_id": expected, "to": place}
        if shoe is None:
            raise self.refuse("put", "the gripper holds no shoe")
        if place.startswith("storage:") and self.floor.storages.get(int(place.split(":")[1])) is not None:
            raise self.refuse("put", f"{place} is occupied by {self.floor.storages[int(place.split(':')[1])]}")
        p = self.taught.place(place)
        await self._move_to(p.q_approach)
        await self._move_to(p.q_at, 0.3)
        await self.clock.sleep(self.cell.motion.settle_s)
        self.floor.gripper = None
        if place == "transfer":
            self.floor.finished.append(shoe)
            location = "out"
        else:
            self.floor.storages[int(place.split(":")[1])] = shoe
            location = place
        self.floor.changed("storages")
        self.record("put", shoe, place)
        self.publish("holding", None)
        self.publish("placed", {"shoe_id": shoe, "location": location})
        await self._move_to(p.q_approach, 0.3)
        return {"shoe_id": shoe, "to": place}

    def _at(self, place: str, shoe: str) -> bool:
        if place == "transfer":
            return shoe in self.floor.finished
        return self.floor.storages.get(int(place.split(":")[1])) == shoe

    def _load(self, command: str, name: Any) -> dict[str, Any]:
        if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
            raise self.refuse(command, f"module must be a module name, got {name!r}")
        path = self.modules_dir / f"{name}.mod"
        try:
            st = path.stat()
            text = path.read_text(encoding="utf-8")
        except OSError:
            raise self.refuse(command, f"module {name!r} is not on the controller (upload {name}.mod first)") from None
        stamp = (st.st_mtime_ns, st.st_size)
        known = self.modules.get(name)
        if known is not None and known[1] == stamp:
            module = known[0]
        else:
            try:
                module = read_module(text, self.robot, self.q)
            except RapidError as e:
                raise self.refuse(command, f"module {name}: {e}") from None
            if module.name != name:
                raise self.refuse(command, f"{name}.mod defines MODULE {module.name}, not {name}")
            self.modules[name] = (module, stamp)
            self.publish("modules", sorted(self.modules))
        return {"module": name, "points": len(module.q), "bytes": st.st_size}

    async def _run_module(self, args: dict[str, Any]) -> dict[str, Any]:
        name = args.get("module")
        self._load("run", name)
        if self.floor.gripper is None:
            raise self.refuse("run", "the gripper holds no shoe")
        module, _ = self.modules[str(name)]
        tool = str(args.get("tool"))
        depth = float(args.get("depth_mm", 0.0) or 0.0)
        q_path = module.q
        plan_r, now_r = args.get("plan_radius_mm"), args.get("radius_mm")
        if plan_r is not None and now_r is not None and abs(float(plan_r) - float(now_r)) > 1e-6:
            # the brush TCP moved since the module was made (wear): follow it, as a tooldata update does
            q_path = self._shift_along_contact(q_path, tool, (float(plan_r) - float(now_r)) / 1000.0)
        kind = self.cell.tool(tool).kind
        gauge = self._gauge(args.get("shoe")) if kind in ("roller", "sponge") else None
        if gauge is None and kind == "roller":
            # the felt the shoe meets: commanded depth, plus what the cell's idea of the radius misses
            believed = float(now_r if now_r is not None else self.cell.tool(tool).radius_mm)
            depth = max(0.0, depth + self.true_radius_mm(tool) - believed)
        # a pass the power cut short goes on from the last point the controller kept, not from the start
        first = int((self.resume or {}).get("point", 0))
        first = min(max(first, 0), len(q_path) - 1)
        if first:
            self.record("pass-resumed", self.floor.gripper, f"{name}@{first}")
        rest = q_path[first:]
        # how deep the shoe lies in the tool at every point it will reach (one call a path: the surface's
        # samples are picked once per chunk of points), or the commanded depth throughout
        measured = None if gauge is None else gauge.depths_mm(
            tool, rest, self.true_radius_mm(tool) if kind == "roller" else None)
        depths = np.full(len(rest), depth) if measured is None else np.nan_to_num(measured, nan=0.0)
        await self._move_to(rest[0])
        self.publish("tool", tool)
        self._press(tool, float(depths[0]))

        def reached(i: int) -> None:
            self.note_progress({"point": first + i})
            self._press(tool, float(depths[i]))

        t0 = time.monotonic()
        try:
            flanges = [self.robot.fk(q) for q in rest]
            times = path_times(self.robot, rest, flanges, module.speed_mm_s / 1000.0)
            await self._follow(times, rest, reached=reached)
        finally:
            self.floor.contact = None
            self.floor.changed("contact")
            self.publish("tool", None)
        self.record("pass", self.floor.gripper, str(name), float(len(q_path) - first))
        return {"module": name, "points": len(q_path), "duration_s": float(times[-1]),
                "depth_mm": round(float(np.mean(depths)), 3), "measured": measured is not None,
                "depth_range_mm": [round(float(depths.min()), 3), round(float(depths.max()), 3)],
                "wall_s": time.monotonic() - t0, "resumed_at": first}

    def _press(self, tool: str, depth_mm: float) -> None:
        """The floor's contact: the shoe `depth_mm` deep in `tool` (the PLC's physics hears it)."""
        now = self.floor.contact
        if now is None or now[0] != tool or abs(now[1] - depth_mm) >= _CONTACT_STEP_MM:
            self.floor.contact = (tool, depth_mm)
            self.floor.changed("contact")

    def _gauge(self, shoe: Any) -> ContactGauge | None:
        """The held shoe's surface, gauged against the tools (made once a shoe); None if `shoe` is not given."""
        if shoe is None:
            return None
        try:
            key = (str(shoe["model"]), float(shoe["size_eu"]), str(shoe.get("side") or "right"),
                   None if shoe.get("mesh") is None else str(shoe["mesh"]))
        except (KeyError, TypeError, ValueError, AttributeError):
            raise self.refuse("run", f"shoe must be {{'model', 'size_eu', 'side', 'mesh'}}, got {shoe!r}") from None
        gauge = self._gauges.pop(key, None)
        if gauge is None:
            try:
                mesh = shoe_mesh(self.cell, *key)
            except TwinError as e:
                raise self.refuse("run", f"shoe {key[0]} {key[1]:g} {key[2]}: {e}") from None
            gauge = ContactGauge(self.cell, self.robot, np.asarray(mesh.vertices), np.asarray(mesh.faces))
        self._gauges[key] = gauge  # the latest last
        while len(self._gauges) > GAUGES_KEPT:
            del self._gauges[next(iter(self._gauges))]
        return gauge

    def _shift_along_contact(self, Q: np.ndarray, tool: str, toward_m: float) -> np.ndarray:
        """Each point moved `toward_m` along the tool's contact direction into the tool (shoe follows the TCP)."""
        z = self.cell.T_base_contact(tool)[:3, 2]
        out, prev = [], Q[0]
        for q in Q:
            T = self.robot.fk(q)
            T[:3, 3] -= toward_m * z
            qn = self.robot.ik_nearest(T, prev)
            if qn is None:
                raise self.refuse("run", f"the TCP update of {tool} by {toward_m * 1000:.2f} mm leaves the reach")
            out.append(qn)
            prev = qn
        return np.asarray(out)

    async def _probe(self, args: dict[str, Any]) -> dict[str, Any]:
        """Sweep the gripper's photocell across a roller; report where the beam broke (paper section 9)."""
        from twin.calibration import simulate_probe_sweep

        tool = args.get("tool")
        if tool not in self.cell.tools or self.cell.tool(str(tool)).kind != "roller":
            rollers = sorted(n for n, t in self.cell.tools.items() if t.kind == "roller")
            raise self.refuse("probe", f"tool must be a felt roller, one of {rollers}")
        if self.floor.gripper is not None:
            raise self.refuse("probe", f"the gripper holds {self.floor.gripper}; the probe needs it empty")
        believed = float(args.get("radius_mm") or self.cell.tool(str(tool)).radius_mm)
        sweep = simulate_probe_sweep(self.cell.with_tool_radius(str(tool), believed), str(tool),
                                     self.true_radius_mm(str(tool)), 0.02, self.rng)
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(sweep.passes[0].flange_quaternion)
        T[:3, 3] = sweep.passes[0].flange_start
        q = self.robot.ik_nearest(T, self.q)
        if q is not None:
            await self._move_to(q)
        await self.clock.sleep(2.0 * len(sweep.passes))  # the passes at probing speed
        await self._move_to(self.taught.q_home)
        return {"tool": tool, "sweep": probe_sweep_to_dict(sweep)}
