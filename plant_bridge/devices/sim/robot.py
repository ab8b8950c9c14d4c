"""The simulated robot controller (an IRB 2400/16 with its shoe gripper).

It executes macro commands of the kind the paper names ('take shoe from storage 2',
'brush using trajectory test.mod') by moving its joints along real joint-space
trajectories on the simulation clock, publishing its status as it goes. It is reached
through its line protocol (`sim.line_server`); RAPID modules arrive by FTP in `modules_dir`.

Macro commands (args):
- `take` {"source": "transfer"|"storage", "storage": n, "shoe_id"}: approach, descend, grip, lift;
- `put` {"target": "transfer"|"storage", "storage": n, "shoe_id"}: the reverse;
- `load` {"module": name}: load `<modules_dir>/<name>.mod` as a controller does: checked
  (`twin.rapid_syntax.check_module`: syntax, declarations, data; an error names its line) and
  linked with the system modules loaded (a module `MODULE name(SYSMODULE)`, such as the cell's
  `cell_tools` of brush tooldata, stays loaded and its global data serve every other module;
  the system modules in `modules_dir` are loaded again when the controller starts);
- `tooldata` {"name", "value"}: write a system module's `PERS tooldata` (a RAPID tooldata
  `[FALSE,[[x,y,z],[q1..q4]],[load]]`), as `SetDataVal` or Robot Web Services do; the module
  file keeps the value, and every path module on that tool follows it at its next run;
- `run` {"module": name, "tool", "path", "depth_mm", "shoe"}: (re)load the module if its file
  changed, and run its procedure on the virtual controller (`twin.virtual_controller`: the
  MoveJ onto the path, each MoveL linear in the shoe's frame at its own speed, the joint
  limits), playing the sampled joints on the simulation clock. On a roller or the sponge the shoe presses as
  deep as the geometry says: at every point the robot reaches, how deep the shoe's mesh lies in
  the tool's real surface (the felt at its true, worn radius; the sponge's face disc;
  `twin.contact_depth`) is the floor's contact depth, from which the PLC's physics makes the
  force and torque. `shoe` {"model", "size_eu", "side", "mesh"} names the shoe held (its mesh
  is made once and kept); without it the robot cannot know the shoe's surface and presses the
  commanded `depth_mm` (plus what the cell's idea of the felt's radius misses);
  Without a `tool` (a transit, `plant_bridge.robot_moves`) the module's motion is played as it is:
  no shoe needed, no contact;
- `home` {}.
Replies of take, put and run carry `joints`, where the robot stands after the command.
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
from twin.loads import load_from_record
from twin.rapid import Load
from twin.rapid_syntax import RapidError, RapidProgram, check_module, instruction
from twin.robot import Robot
from twin.shoes import shoe_mesh
from twin.taught import TaughtPositions
from twin.virtual_controller import Motion, main_procedure, run_program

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
        # name -> (checked program, (mtime_ns, size), the system modules' version it was linked with)
        self.modules: dict[str, tuple[RapidProgram, tuple[int, int], int]] = {}
        self.system: dict[str, RapidProgram] = {}  # the loaded system modules, by name
        self._system_version = 0  # counts the changes to them: a path module is linked again after one
        self.last_motion: Motion | None = None  # what the virtual controller made of the last run
        self.presses: list[tuple[int, int, float]] = []  # the last run's pressing: (first, last sample, depth mm)
        self.payload: Load | None = None  # what GripLoad set at the take (None: load0, the gripper empty)
        self._load_system_modules()
        self.io_rate_hz = float(cell.sim.get("io_rate_hz", 20.0))
        self.max_wall_rate_hz = 60.0
        self.fraction = cell.motion.transfer_speed_fraction
        self._gauges: dict[tuple[str, float, str, str | None], ContactGauge] = {}  # by shoe, latest last
        self._until: float | None = None  # the plant's time at the last sample of the window `_follow` plays

    async def run(self) -> None:
        self.publish("joints", self.q.tolist())
        self.publish("busy", False)
        self.publish("holding", self.floor.gripper)
        self.publish("payload_kg", 0.0 if self.payload is None else self.payload.mass_kg)
        self.publish("tool", None)
        while True:
            await asyncio.sleep(1.0)
            if self.executing is None:
                self.publish("joints", self.q.tolist())

    # ------------------------------------------------------------------ motion
    async def _follow(self, times: np.ndarray, Q: np.ndarray,
                      reached: Callable[[int, int], None] | None = None) -> None:
        """Play a sampled joint trajectory on the simulation clock, publishing the joints.

        `reached(i, j)` hears the index of the last sample passed (a path's progress, kept retentive) and of
        the last one the robot will pass before it next looks (at a large time scale a step of the loop may
        cover a whole path: what happens meanwhile is the samples i to j)."""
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
                    ahead = t + period_wall * self.clock.time_scale
                    j = min(int(np.searchsorted(times, ahead, side="right")), len(times) - 1)
                    self._until = t_start + float(times[j])  # the plant's time at the window's last sample
                    reached(i, j)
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
            if command == "tooldata":
                return self.write_tooldata(args)
            if command == "probe":
                return await self._probe(args)
            if command == "home":
                await self._move_to(self.taught.q_home)
                return {"joints": self.q.tolist()}
            raise self.refuse(command, "unknown command; known: take, put, load, run, tooldata, probe, home")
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

    def _grip_load(self, load: Load | None) -> None:
        """GripLoad: the payload the controller's dynamics (and the next path module's GripLoad) start from."""
        self.payload = load
        self.publish("payload_kg", 0.0 if load is None else load.mass_kg)

    async def _take(self, args: dict[str, Any]) -> dict[str, Any]:
        place = self._place_name("take", args.get("source"), args.get("storage"))
        expected = args.get("shoe_id")
        try:  # the shoe on its last as loaddata (GripLoad at the grip); none given: load0 (an older cell)
            load = None if args.get("load") is None else load_from_record(args["load"])
        except ValueError as e:
            raise self.refuse("take", str(e)) from None
        if self.resume is not None and expected and self.floor.gripper == expected:
            # the power failed after the grip: the shoe is in the gripper, only the lift is left
            self._grip_load(load)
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
        self._grip_load(load)
        await self._move_to(p.q_approach, 0.3)
        return {"shoe_id": shoe, "from": place, "joints": self.q.tolist()}

    async def _put(self, args: dict[str, Any]) -> dict[str, Any]:
        place = self._place_name("put", args.get("target"), args.get("storage"))
        shoe = self.floor.gripper
        expected = args.get("shoe_id")
        if self.resume is not None and shoe is None and expected and self._at(place, expected):
            # the power failed after the release: the shoe is where it was put, only the retreat is left
            self._grip_load(None)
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
        self._grip_load(None)  # GripLoad load0
        self.publish("placed", {"shoe_id": shoe, "location": location})
        await self._move_to(p.q_approach, 0.3)
        return {"shoe_id": shoe, "to": place, "joints": self.q.tolist()}

    def _at(self, place: str, shoe: str) -> bool:
        if place == "transfer":
            return shoe in self.floor.finished
        return self.floor.storages.get(int(place.split(":")[1])) == shoe

    def _module_file(self, command: str, name: Any) -> Path:
        if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
            raise self.refuse(command, f"module must be a module name, got {name!r}")
        return self.modules_dir / f"{name}.mod"

    def _load_system_modules(self) -> None:
        """At start, the system modules the controller had (their files), as a warm start keeps them."""
        for path in sorted(self.modules_dir.glob("*.mod")) if self.modules_dir.is_dir() else ():
            try:
                with path.open(encoding="utf-8") as f:
                    head = f.readline()
                if "SYSMODULE" in head.upper():
                    program = check_module(path.read_text(encoding="utf-8"))
                    self.system[program.name.lower()] = program
            except (OSError, UnicodeDecodeError, RapidError):
                continue  # a broken file stays unloaded; loading it by name says why
        self._system_version += 1

    def _loaded(self) -> list[RapidProgram]:
        return list(self.system.values())

    def _load(self, command: str, name: Any) -> dict[str, Any]:
        path = self._module_file(command, name)
        try:
            st = path.stat()
            text = path.read_text(encoding="utf-8")
        except OSError:
            raise self.refuse(command, f"module {name!r} is not on the controller (upload {name}.mod first)") from None
        stamp = (st.st_mtime_ns, st.st_size)
        known = self.modules.get(name)
        if known is not None and known[1] == stamp and known[2] == self._system_version:
            program = known[0]
        else:
            try:
                program = check_module(text, self._loaded())
                if "SYSMODULE" not in program.attributes:
                    run_program(program, self.robot, self.q)  # every target reachable, in its configuration
            except RapidError as e:
                raise self.refuse(command, f"module {name}: {e}") from None
            if program.name != name:
                raise self.refuse(command, f"{name}.mod defines MODULE {program.name}, not {name}")
            if "SYSMODULE" in program.attributes:
                self.system[program.name.lower()] = program
                self._system_version += 1
            self.modules[name] = (program, stamp, self._system_version)
            self.publish("modules", sorted(self.modules))
        moves = sum(1 for proc in program.procedures.values() for c in proc.calls if c.name.lower().startswith("move"))
        return {"module": name, "points": moves, "bytes": st.st_size}

    def write_tooldata(self, args: dict[str, Any]) -> dict[str, Any]:
        """Write a system module's PERS tooldata (and its file, so that the value outlives a restart)."""
        name, value = args.get("name"), args.get("value")
        if not isinstance(name, str) or not isinstance(value, str):
            raise self.refuse("tooldata", f"needs 'name' and 'value' (RAPID text), got {args!r}")
        owner = next((m for m in self.system.values()
                      if (d := m.declarations.get(name.lower())) is not None and d.type == "tooldata"
                      and d.storage == "PERS" and not d.local), None)
        if owner is None:
            raise self.refuse("tooldata", f"{name} is not a PERS tooldata of a loaded system module "
                                          f"({', '.join(sorted(self.system)) or 'none is loaded'})")
        try:
            check_module(f"MODULE check\n  VAR tooldata v := {value};\nENDMODULE\n")
        except RapidError as e:
            raise self.refuse("tooldata", f"{name}: the value is not a tooldata: {e}") from None
        path = self.modules_dir / f"{owner.name}.mod"
        try:
            lines = path.read_text(encoding="utf-8").splitlines()
            decl = owner.declarations[name.lower()]
            indent = lines[decl.line - 1][: len(lines[decl.line - 1]) - len(lines[decl.line - 1].lstrip())]
            lines[decl.line - 1] = f"{indent}PERS tooldata {decl.name} := {value};"
            text = "\n".join(lines) + "\n"
            program = check_module(text)
            path.write_text(text, encoding="utf-8")
            st = path.stat()
        except (OSError, IndexError, RapidError) as e:
            raise self.refuse("tooldata", f"{name}: {owner.name}.mod cannot take the value: {e}") from None
        self.system[program.name.lower()] = program
        self._system_version += 1
        self.modules[owner.name] = (program, (st.st_mtime_ns, st.st_size), self._system_version)
        self.record("tooldata", None, name)
        return {"name": decl.name, "module": owner.name, "value": value}

    async def _run_module(self, args: dict[str, Any]) -> dict[str, Any]:
        name = args.get("module")
        self._load("run", name)
        program = self.modules[str(name)][0]
        if args.get("tool") is None:
            return await self._run_free(str(name), program)
        if self.floor.gripper is None:
            raise self.refuse("run", "the gripper holds no shoe")
        tool = str(args.get("tool"))
        depth = float(args.get("depth_mm", 0.0) or 0.0)
        now_r = args.get("radius_mm")
        kind = self.cell.tool(tool).kind
        gauge = self._gauge(args.get("shoe")) if kind in ("roller", "sponge") else None
        if gauge is None and kind == "roller":
            # the felt the shoe meets: commanded depth, plus what the cell's idea of the radius misses
            believed = float(now_r if now_r is not None else self.cell.tool(tool).radius_mm)
            depth = max(0.0, depth + self.true_radius_mm(tool) - believed)
        # a pass the power cut short goes on from the last point the controller kept, not from the start
        motion, first = self._motion(str(name), program)
        self.last_motion, self.presses = motion, []
        if first:
            self.record("pass-resumed", self.floor.gripper, f"{name}@{first}")
        # how deep the shoe lies in the tool at every sample of the motion from the stand-off on (one call a
        # path), or the commanded depth throughout (on the path; none on the approach's and retract's ends)
        onto = int(motion.ends[0])  # the joint move onto the path's first point (or its stand-off)
        at = motion.q[onto:]
        measured = None if gauge is None else gauge.depths_mm(
            tool, at, self.true_radius_mm(tool) if kind == "roller" else None)
        depths = np.full(len(at), depth) if measured is None else np.nan_to_num(measured, nan=0.0)
        at_points = depths[motion.ends - onto]
        path_moves = motion.path_moves()
        on_path = np.zeros(len(at), dtype=bool)  # the samples from the arrival at the path's first point to its last
        if len(path_moves):
            on_path[int(motion.ends[path_moves[0]]) - onto: int(motion.ends[path_moves[-1]]) - onto + 1] = True
        await self._follow(motion.times[: onto + 1], motion.q[: onto + 1])
        self.publish("tool", tool)

        def reached(k: int, ahead: int) -> None:
            self.note_progress({"point": first + int(motion.move[onto + k])})
            # the floor holds one depth until the robot next looks (the physics integrates it meanwhile): the
            # path's, where the samples until then reach the path, else the approach's or retract's mean
            window = slice(k, ahead + 1)
            pressed = depths[window][on_path[window]] if on_path[window].any() else depths[window]
            self.presses.append((onto + k, onto + ahead, float(np.mean(pressed))))
            self._press(tool, self.presses[-1][2])

        t0 = time.monotonic()
        try:
            times = motion.times[onto:] - motion.times[onto]
            await self._follow(times, motion.q[onto:], reached=reached)
        finally:
            self.floor.contact = None
            self.floor.changed("contact")
            self.publish("tool", None)
        self.record("pass", self.floor.gripper, str(name), float(len(motion.ends)))
        on_path = at_points[motion.path_moves()] if len(motion.path_moves()) else at_points
        return {"module": name, "points": first + len(motion.ends), "duration_s": float(times[-1]),
                "depth_mm": round(float(np.mean(on_path)), 3), "measured": measured is not None,
                "depth_range_mm": [round(float(on_path.min()), 3), round(float(on_path.max()), 3)],
                "wall_s": time.monotonic() - t0, "resumed_at": first, "slowed_lines": list(motion.slowed),
                "joints": self.q.tolist()}

    def _motion(self, name: str, program: RapidProgram) -> tuple[Motion, int]:
        """The virtual controller's motion of a module from the joints now, with the tooldata as the system
        module holds it now, and the move it starts at: a pass the power cut short goes on from the last point
        the controller kept, not from the start."""
        moves = sum(1 for c in main_procedure(program).calls if instruction(c) in ("MoveJ", "MoveL", "MoveAbsJ"))
        first = min(max(int((self.resume or {}).get("point", 0)), 0), max(moves - 1, 0))
        try:
            return run_program(program, self.robot, self.q, start_move=first), first
        except RapidError as e:
            raise self.refuse("run", f"module {name}: {e}") from None

    async def _run_free(self, name: str, program: RapidProgram) -> dict[str, Any]:
        """A module run with no tool (a transit): its motion on the virtual controller, touching nothing."""
        motion, first = self._motion(name, program)
        self.last_motion, self.presses = motion, []
        t0 = time.monotonic()
        await self._follow(motion.times, motion.q,
                           reached=lambda k, _ahead: self.note_progress({"point": first + max(int(motion.move[k]), 0)}))
        self.record("transit", self.floor.gripper, name, float(len(motion.ends)))
        return {"module": name, "points": first + len(motion.ends), "duration_s": float(motion.times[-1]),
                "wall_s": time.monotonic() - t0, "resumed_at": first, "joints": self.q.tolist()}

    def _press(self, tool: str, depth_mm: float) -> None:
        """The floor's contact: the shoe `depth_mm` deep in `tool` (the PLC's physics hears it)."""
        now = self.floor.contact
        later = self._until != self.floor.contact_until  # a new window: the PLC presses again (it may have let go)
        self.floor.contact_until = self._until
        if now is None or now[0] != tool or abs(now[1] - depth_mm) >= _CONTACT_STEP_MM or later:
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
