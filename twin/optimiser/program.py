"""The optimised program of one shoe: every path of every contact step, its RAPID modules, its report.

`optimise_paths` is what the service calls on order acceptance (once a shoe of the pair)
and what `finishing-cell optimise` runs. It takes plain step descriptions (`StepSpec`:
the tool, the force, the projected paths, the speed), so the model layer needs no plan
objects; the command line and the service resolve plans into steps.

RAPID: one module a feasible path, named by `module_name(shoe_key, step_index, path,
content)`: the shoe, the step, the path and a digest that holds the module's text, so that
no two modules of different content share a name (the service gives each shoe's modules the
plan compiler's names for its `run` commands, `ShoeProgram.module_for` finds them).

The module names the stationary tool (tooldata, robhold FALSE: the tool's nominal contact
frame in the base), which it does not declare: it is the task's PERS
in the cell's system module (`twin.cell_tools.tools_module`), so that a measured brush radius
moves every path on it. It declares the robot-held shoe as the work object (wobjdata,
robhold TRUE: the shoe in the flange frame), and one robtarget a point: the nominal TCP in
the shoe's frame at the optimised shoe pose (paper eq. 10's virtual points,
`twin.optimiser.variable_tcp`), with the confdata of the optimised joints.
`twin.virtual_controller.execute(text, robot, q, loaded=[system module])` runs it back
through those joints.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from twin.cell import Cell
from twin.cell_tools import tool_name, tools_module
from twin.geometry import invert
from twin.loads import shoe_load
from twin.optimiser.collision import CollisionModel
from twin.optimiser.errors import StepError, UnknownMethod
from twin.optimiser.optimise import PathOptimiser, PathSolution, path_times
from twin.optimiser.path_result import PathResult
from twin.optimiser.penetration import ShoeSurface
from twin.optimiser.redundancy import Gains
from twin.optimiser.report import shoe_report
from twin.optimiser.tasks import CONTACT, METHODS, StepSpec, path_task, pressing_depth_m, tool_contact
from twin.optimiser.variable_tcp import virtual_targets
from twin.rapid import Approach, Load, confdata, rename_module, robtarget_module, segment_speeds
from twin.rapid_syntax import check_module
from twin.robot import Robot
from twin.shoes import shoe_mesh, validate_side, validate_size
from twin.taught import HOME_SEED
from twin.virtual_controller import run_program

__all__ = [
    "RAPID_NAME_MAX",
    "PathResult",
    "ShoeProgram",
    "shoe_key",
    "module_name",
    "program_cache_key",
    "calibration_digest",
    "code_version",
    "source_digest",
    "mesh_digest",
    "optimise_paths",
]

RAPID_NAME_MAX = 32


def shoe_key(model: str, size_eu: float, side: str) -> str:
    """A short key of one shoe: `oxford-42-R`, `oxford-42.5-L`."""
    return f"{model}-{float(size_eu):g}-{'L' if side == 'left' else 'R'}"


def module_name(shoe_key: str, step_index: int, path: str, content: str | None = None) -> str:
    """The RAPID module name of one path of one step of one shoe (at most 32 characters).

    `<shoe_key>_<step_index>_<path>` with every other character made `_`, a leading `M` if
    it does not start with a letter, cut to leave room for `_` and 6 hex digits of the
    sha256 of the unsanitised triple. The plan compiler (`plant_bridge.plans`) names the
    robot's `run` commands the same way, so with the shoe's id as `shoe_key` the names agree.
    `content` (the module's text): the digest holds it too, so that two modules of different
    content never share a name (what `optimise_paths` names its modules by).
    """
    raw = f"{shoe_key}_{step_index}_{path}"
    base = re.sub(r"[^A-Za-z0-9_]", "_", raw)
    if not base[:1].isascii() or not base[:1].isalpha():
        base = "M" + base
    salt = "" if content is None else "\0" + content
    digest = hashlib.sha256(f"{shoe_key}\0{step_index}\0{path}{salt}".encode()).hexdigest()[:6]
    return f"{base[: RAPID_NAME_MAX - 7]}_{digest}"


# The sources a program depends on (paths relative to `twin/`): a change to any of them is a new code version.
_CODE_SOURCES = ("optimiser/**/*.py", "loads.py", "templates*.py", "templates/**/*.py", "shoes*.py", "shoes/**/*.py",
                 "robot*.py", "robot/**/*.py", "urdf*.py", "opw.py", "geometry.py", "rapid*.py", "taught.py",
                 "paths.py", "trajectory.py", "cell.py", "cell_tools.py", "virtual_controller.py")


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """The package's version and a sha256 of the twin's sources a program depends on: `0.1.0+<12 hex>`."""
    try:
        version = importlib.metadata.version("finishing-cell")
    except importlib.metadata.PackageNotFoundError:
        version = "0+unknown"
    return f"{version}+{source_digest(Path(__file__).resolve().parent.parent)[:12]}"


def source_digest(root: Path) -> str:
    """sha256 (hex) of the sources under `root` (the `twin` package folder) that programs depend on."""
    h = hashlib.sha256()
    files = sorted({f for pattern in _CODE_SOURCES for f in root.glob(pattern) if f.is_file()})
    for f in files:
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


@functools.lru_cache(maxsize=256)
def _file_digest(path: str, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def mesh_digest(mesh_path: str | Path) -> list[Any]:
    """[resolved path, sha256 of the content] of a mesh file (content None when it cannot be read)."""
    p = Path(mesh_path).resolve()
    try:
        st = p.stat()
        digest: str | None = _file_digest(str(p), st.st_size, st.st_mtime_ns)
    except OSError:
        digest = None
    return [str(p), digest]


def _tool_calibration(cell: Cell, names: Iterable[str]) -> dict[str, Any]:
    return {name: {"params": dict(cell.tool(name).params),
                   "machine": cell.machine(cell.tool(name).machine).pose.to_dict()}
            for name in sorted(set(names))}


def calibration_digest(cell: Cell) -> str:
    """sha256 (hex) of every tool's parameters and every machine's pose: the obstacles a program was checked among."""
    doc = {"tools": _tool_calibration(cell, cell.tools),
           "machines": {n: m.pose.to_dict() for n, m in sorted(cell.machines.items())},
           "transfer": cell.transfer.to_dict()}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def program_cache_key(
    cell: Cell,
    model: str,
    size_eu: float,
    side: str,
    plan_hash: str,
    mesh_path: str | Path | None = None,
    method: str = "paper",
    *,
    tools: Iterable[str] | None = None,
    steps: Any = None,
) -> str:
    """sha256 (hex) of everything a shoe's program depends on, for the service's cache and program store.

    The shoe model's table, size, side, the plan's hash, the mesh file (resolved path and
    content hash), the tools the program works with (`tools`; None: every tool) with their
    parameters (a calibrated radius) and their machines' poses, the gripper, the robot's
    configuration, the method, the step descriptions the optimiser gets (`steps`, any
    JSON-able value) and the code version (`code_version`). The other tools and machines
    are obstacles only: a program whose key matches was made among them as they were then
    (`calibration_digest` tells whether to check it again in the twin).
    """
    mesh = mesh_digest(mesh_path) if mesh_path is not None else None
    doc = {
        "model": model, "table": {k: v for k, v in cell.shoe_model(model).items() if not str(k).startswith("_")},
        "size": float(size_eu), "side": side, "plan": plan_hash, "mesh": mesh, "method": method,
        "tools": _tool_calibration(cell, cell.tools if tools is None else tools),
        "gripper": {"shoe_in_flange": cell.gripper.shoe_in_flange.to_dict(), "radius": cell.gripper.radius,
                    "mass_kg": cell.gripper.mass_kg, "cog": list(cell.gripper.cog),
                    "load_density_kg_m3": cell.gripper.load_density_kg_m3},
        "robot": cell.robot_config, "steps": steps,
        "code": code_version(),
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


@dataclass(frozen=True, eq=False)
class ShoeProgram:
    model: str
    size_eu: float
    side: str
    method: str
    shoe_key: str
    paths: Mapping[tuple[int, str], PathResult]
    modules: Mapping[str, str]
    report: dict[str, Any] = field(repr=False)
    # each module's time on the controller from its path's first point to its last [s] (the plan's timing, which
    # the virtual controller's execution of the module keeps: `twin.virtual_controller`)
    durations_s: Mapping[str, float] = field(default_factory=dict)
    # (step index, path) -> the name of its module (names hold a digest of their content: `module_name`)
    names: Mapping[tuple[int, str], str] = field(default_factory=dict)

    def module_for(self, step_index: int, path: str) -> str | None:
        """The name of the module of one path of one step (None: the path has none)."""
        name = self.names.get((step_index, path))
        if name is None and (step_index, path) in self.paths:
            name = self.paths[(step_index, path)].module
        return name

    @property
    def feasible(self) -> bool:
        return all(r.feasible for r in self.paths.values())

    @property
    def reasons(self) -> tuple[str, ...]:
        return tuple(f"step {r.step_index + 1} ({r.step} with {r.tool}): {r.reason}"
                     for r in self.paths.values() if not r.feasible)


STANDOFF_STEPS = (1.0, 1.5, 2.0, 3.0)  # the stand-off tried, in `[motion] standoff`s: the first that frees the shoe


def _approach(cell: Cell, robot: Robot, sol: PathSolution, targets: np.ndarray,
              surface: ShoeSurface | None = None) -> Approach | None:
    """The way onto the path and off it: the shoe at the first and the last point moved straight out of the tool,
    along the contact's normal there (on a roller the radius through the contact point the contact angle chose,
    not the nominal contact's), by `[motion] standoff`, or by more (`STANDOFF_STEPS`) where the shoe's surface
    would still lie in the tool's real surface there (a toe curled round a felt); with the confdata of the joints
    nearest the path's ends. None if the robot cannot reach a stand-off pose."""
    from twin.contact_depth import tool_depths, tool_surface  # here: twin.contact_depth imports this package

    tool = sol.task.tool
    T_tool, T_fs = tool.T_base_contact, cell.T_flange_shoe()
    real = None if surface is None else tool_surface(cell, tool.name)
    ends = []
    for k, X0, q_near in ((0, targets[0], sol.q[0]), (-1, targets[-1], sol.q[-1])):
        n_c = sol.tcp[k][:3, 2]  # the contact's outward normal (base frame): the shoe out of the tool along it
        for step in STANDOFF_STEPS:
            back = np.eye(4)  # in the tool's frame: the target moved into the shoe's side is the shoe moved out
            back[:3, 3] = -step * cell.motion.standoff * (T_tool[:3, :3].T @ n_c)
            X = X0 @ back
            if real is None:
                break
            T_shoe = T_tool @ invert(X)
            if float(tool_depths(surface, real, T_shoe[None])[0]) <= 0.0:  # type: ignore[arg-type]
                break
        q = robot.ik_nearest(T_tool @ invert(X) @ invert(T_fs), q_near)
        if q is None:
            return None
        ends.append((X, confdata(robot, q)))
    return Approach(ends[0], ends[1], cell.motion.approach_speed * 1000.0)


def _module_text(
    cell: Cell, robot: Robot, name: str, sol: PathSolution, step: StepSpec, speed_mm_s: float, key: str,
    carried: Load | None = None, times_s: np.ndarray | None = None, surface: ShoeSurface | None = None,
) -> str | None:
    """The path's module; None if its approach cannot be reached (`surface`: the shoe's, for the stand-off)."""
    tool = sol.task.tool
    T_fs = cell.T_flange_shoe()
    targets = virtual_targets(sol.T_base_shoe, tool.T_base_contact)
    confs = [confdata(robot, q) for q in sol.q]
    approach = _approach(cell, robot, sol, np.asarray(targets), surface)
    if approach is None:
        return None
    comment = (f"{step.step} {sol.task.name} with {tool.name}: shoe {key}, method {sol.method}, "
               f"{len(sol.q)} points, pressing depth {tool.depth_m * 1000:.1f} mm\n"
               "robtargets: the nominal TCP in the shoe's frame (virtual points, paper eq. 10)\n"
               f"pIn, pOut: {cell.motion.standoff * 1000:.0f} mm (or more, till the shoe is clear) out along the "
               f"contact's normal, on and off at "
               f"{approach.speed_mm_s:.0f} mm/s\n"
               f"each MoveL's \\V moves the contact on the shoe at {speed_mm_s:.0f} mm/s (slower where a joint "
               "or the reorientation must)")
    # the tool's tooldata is the task's PERS (the cell's system module, `twin.cell_tools`): not declared here
    return robtarget_module(name, list(targets), confs, tool_name(tool.name), None,
                            "w_shoe", T_fs, speed_mm_s, step.zone_mm, comment, None, carried,
                            None if times_s is None else segment_speeds(targets, times_s), approach)


def _controller_timed(
    cell: Cell, robot: Robot, name: str, sol: PathSolution, step: StepSpec, speed_mm_s: float, key: str,
    carried: Load | None, times: np.ndarray, text: str, system: list[Any], surface: ShoeSurface | None = None,
) -> tuple[np.ndarray, str, float]:
    """The path's times as the controller keeps them, its module, and the module's time [s] from the stand-off before
    the path to the one after it (approach, path, retract).

    `path_times` bounds each joint's speed by its change from point to point; between two points
    the controller's linear move can turn a joint faster than that average, and slows the segment
    (`twin.virtual_controller`). The module is run once on the virtual controller: where it slows a
    segment, that segment gets the controller's time and the module is written again with the
    speeds of those times, so the plan, the module and the controller keep one timing (the contact
    then moves at the plan's speed wherever the plan says so)."""
    motion = run_program(check_module(text, system), robot, sol.q[0])
    arrived = motion.move_times()
    whole = float(arrived[-1] - arrived[0])
    if not motion.slowed:
        return times, text, whole
    on_path = arrived[motion.path_moves()]
    dt = np.maximum(np.diff(times), np.diff(on_path))
    timed = np.concatenate([[times[0]], times[0] + np.cumsum(dt)])
    again = _module_text(cell, robot, name, sol, step, speed_mm_s, key, carried, timed, surface)
    assert again is not None  # the same approach as the first time
    return timed, again, whole + float(timed[-1] - times[-1])


def optimise_paths(
    cell: Cell,
    robot: Robot,
    model: str,
    size_eu: float,
    side: str,
    steps: Sequence[StepSpec],
    mesh_path: str | Path | None = None,
    q_seed: Sequence[float] | None = None,
    method: str = "paper",
    *,
    key: str | None = None,
    gains: Gains | None = None,
    mesh: trimesh.Trimesh | None = None,
    progress: Callable[[str, bool], None] | None = None,
) -> ShoeProgram:
    """Optimise every path of every step for one shoe; feasible paths get a RAPID module.

    `key` names the shoe in the module names (default `shoe_key(model, size_eu, side)`;
    the service passes the shoe's id). `mesh` (the shoe surface in its frame) overrides
    `mesh_path` and the model's last, for callers that have it already. `q_seed` [rad]
    is where the robot's joints are before a path (default: the taught home's seed);
    every path starts with a joint move, so it only breaks ties between configurations.
    Raises `StepError`, `UnknownMethod`, `twin.shoes.ShoeError` or
    `twin.errors.UnknownName` on bad input; an unreachable or colliding path is not an
    error but infeasible, with its reason. `progress(path, feasible)` hears of every path done.
    """
    if method not in METHODS:
        raise UnknownMethod(method, METHODS)
    size = validate_size(size_eu)
    side = validate_side(side)
    key = key or shoe_key(model, size, side)
    surface = mesh if mesh is not None else shoe_mesh(cell, model, size, side, mesh_path)
    felt_gauge = ShoeSurface(surface.vertices, surface.faces)  # the shoe's own surface: depths in the tools
    optimiser = PathOptimiser(robot, CollisionModel(cell, robot, surface), gains, felt_gauge)
    seed = np.asarray(q_seed if q_seed is not None else HOME_SEED, dtype=float)
    carried = shoe_load(cell, surface) if surface.is_volume else None  # a scan with holes: no GripLoad
    results: dict[tuple[int, str], PathResult] = {}
    modules: dict[str, str] = {}
    durations: dict[str, float] = {}
    names: dict[tuple[int, str], str] = {}
    system = functools.cache(lambda: [check_module(tools_module(cell))])  # the task's tools, parsed once
    for step in steps:
        if step.tool not in cell.tools:
            raise StepError(step.index, "tool", step.tool, ", ".join(sorted(cell.tools)))
        depth = pressing_depth_m(cell, step.tool, step.force_n)
        try:
            contact = tool_contact(cell, step.tool, depth)
        except StepError as e:
            raise StepError(step.index, e.what, e.value, e.valid) from None
        speed = float(step.speed_mm_s if step.speed_mm_s is not None else cell.motion.path_speed * 1000.0)
        for path in step.paths:
            task = path_task(cell, path, contact, method, step.orientation_tolerance_deg)
            sol = optimiser.optimise(task, method, seed)
            ev = sol.evaluation
            name = module_name(key, step.index, path.name) if sol.feasible else None  # named by content below
            times = path_times(robot, sol.q, task.points, speed / 1000.0) if sol.feasible else np.zeros(len(task))
            text, module_s, reason = None, 0.0, sol.reason
            if name is not None:
                text = _module_text(cell, robot, name, sol, step, speed, key, carried, times, felt_gauge)
                if text is None:  # the stand-off out of reach: the path cannot be entered
                    name, reason = None, (f"the approach {cell.motion.standoff * 1000:.0f} mm (or more) out along "
                                          f"{step.tool}'s contact normal is out of the robot's reach")
                else:
                    times, text, module_s = _controller_timed(cell, robot, name, sol, step, speed, key, carried,
                                                              times, text, system(), felt_gauge)
                    name = module_name(key, step.index, path.name, content=text)
                    text = rename_module(text, name)
            results[(step.index, path.name)] = PathResult(
                step_index=step.index,
                step=step.step,
                tool=step.tool,
                path=path.name,
                module=name,
                q=sol.q,
                times=times,
                feasible=name is not None,
                reason=reason,
                joint_travel=ev.joint_travel if ev else float("nan"),
                min_clearance=ev.min_clearance if ev else float("nan"),
                min_manipulability=ev.min_manipulability if ev else float("nan"),
                targets=task.points,
                normals=task.true_normals,
                axes=task.axes,
                tolerance_deg=float(np.degrees(task.tolerance_rad)),
                tcp=sol.tcp,
                contact_angles=sol.s[:, CONTACT].copy(),
                method=method,
                iterations=sol.iterations,
                seconds=sol.seconds,
                speed_mm_s=speed,
                depth_m=depth,
                contact_depths_m=ev.contact_depths if ev else None,
            )
            if name is not None and text is not None:
                modules[name] = text
                durations[name] = module_s
                names[(step.index, path.name)] = name
            if progress is not None:
                progress(f"{step.step} {path.name} on {step.tool}", sol.feasible)
    report = shoe_report(robot.name, cell.gripper.shoe_in_flange, list(results.values()))
    return ShoeProgram(model, size, side, method, key, results, modules, report, durations, names)
