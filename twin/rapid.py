"""RAPID modules for the IRB 2400: writing paths and reading them back.

`joint_module` writes one module a path (`MODULE ... ENDMODULE`) of jointtargets and
MoveAbsJ; `robtarget_module` writes what the optimiser sends: a stationary tool
(tooldata with robhold FALSE) and the robot-held shoe as the work object (wobjdata with
robhold TRUE), robtargets with quaternions and the confdata of the optimised joints,
a MoveJ to the first point and MoveL along the path. Either module's procedure has the
module's name.

`read_module` parses what a controller would execute (the simulated robot runs the
joints it reads, so it executes what was uploaded). Robtargets are resolved as the
controller does: the flange pose from the tooldata, the wobjdata and the robtarget,
then the inverse kinematics solution whose confdata (cf1, cf4, cf6: the quadrants of
joints 1, 4 and 6; cfx: the arm and wrist configuration, `confdata`) matches.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from twin.geometry import invert, matrix_to_quat, quat_to_matrix, transform
from twin.rapid_syntax import ZONES, Call, RapidError, RapidProgram, Ref, check_module, instruction

if TYPE_CHECKING:
    from twin.robot import Robot

__all__ = [
    "Approach",
    "PATH_TARGET",
    "Load",
    "MIN_TCP_SPEED_MM_S",
    "V_ORI_DEG_S",
    "segment_speeds",
    "RapidError",
    "RapidModule",
    "joint_module",
    "robtarget_module",
    "read_module",
    "rapid_identifier",
    "pose_text",
    "confdata",
    "conf_matches",
    "zone_name",
]

_IDENT = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}")
_MODULE = re.compile(r"^\s*MODULE\s+([A-Za-z][A-Za-z0-9_]*)", re.M)


@dataclass(frozen=True)
class Load:
    """A RAPID loaddata: mass [kg], centre of gravity [m] and the inertial axes' orientation (w, x, y, z) in the
    frame that carries it (tool0 for a tool's tload and a GripLoad), moments of inertia about them [kg m^2]."""

    mass_kg: float
    cog: tuple[float, float, float]
    aom: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def text(self) -> str:
        c = np.asarray(self.cog) * 1000.0
        return (f"[{self.mass_kg:.3f},[{c[0]:.1f},{c[1]:.1f},{c[2]:.1f}],"
                f"[{self.aom[0]:.6f},{self.aom[1]:.6f},{self.aom[2]:.6f},{self.aom[3]:.6f}],"
                f"{self.inertia[0]:.5f},{self.inertia[1]:.5f},{self.inertia[2]:.5f}]")


_PLACEHOLDER_TLOAD = "[1,[0,0,1],[1,0,0,0],0,0,0]"
MIN_TCP_SPEED_MM_S = 0.1  # a MoveL's \V below this is written as this
V_ORI_DEG_S = 500.0  # the reorientation speed of the modules' speeddata (vPath's v_ori, the controller's default)


@dataclass(frozen=True)
class Approach:
    """A contact path's way on and off: the TCP (in the work object's frame) and confdata at the stand-off before
    the first point and after the last, and the speed [mm/s] of those two linear moves."""

    start: tuple[np.ndarray, tuple[int, int, int, int]]
    end: tuple[np.ndarray, tuple[int, int, int, int]]
    speed_mm_s: float


PATH_TARGET = re.compile(r"p\d+", re.I)  # the robtargets of a path's points (pIn, pOut: its approach and retract)


@dataclass(frozen=True)
class RapidModule:
    name: str
    q: np.ndarray  # (N, 6) joint path [rad], in execution order
    speed_mm_s: float
    kind: str = "joint"  # "joint" (MoveAbsJ) | "cartesian" (MoveL/MoveJ to robtargets)
    zones: tuple[str, ...] = ()
    tool: str | None = None
    wobj: str | None = None
    grip_load_kg: float | None = None  # the mass the last GripLoad set (None: no GripLoad)
    speeds_mm_s: tuple[float, ...] = ()  # each move's TCP speed: its \V, else its speeddata's v_tcp


def rapid_identifier(text: str) -> str:
    """A valid RAPID identifier (letter first, letters/digits/underscore, at most 32 characters)."""
    s = re.sub(r"[^A-Za-z0-9_]", "_", text)
    if not s or not s[0].isalpha():
        s = "m" + s
    return s[:32]


def joint_module(name: str, q: Sequence[Sequence[float]], speed_mm_s: float = 100.0, comment: str = "") -> str:
    if not _IDENT.fullmatch(name):
        raise RapidError(f"{name!r} is not a RAPID identifier (letter first, [A-Za-z0-9_], at most 32)")
    lines = [f"MODULE {name}"]
    if comment:
        lines.append(f"  ! {comment}")
    lines.append(f"  CONST speeddata vpath := [{speed_mm_s:.1f},500,5000,1000];")
    for i, qi in enumerate(q):
        deg = ",".join(f"{v:.4f}" for v in np.degrees(np.asarray(qi, dtype=float)))
        lines.append(f"  CONST jointtarget jt{i} := [[{deg}],[9E9,9E9,9E9,9E9,9E9,9E9]];")
    lines.append(f"  PROC {name}()")
    n = len(q)
    for i in range(n):
        zone = "fine" if i in (0, n - 1) else "z1"
        lines.append(f"    MoveAbsJ jt{i}, vpath, {zone}, tool0;")
    lines += ["  ENDPROC", "ENDMODULE", ""]
    return "\n".join(lines)


def read_module(text: str, robot: Robot | None = None, q_seed: Sequence[float] | None = None,
                loaded: Sequence[RapidProgram] = ()) -> RapidModule:
    """The joints a controller would run for a module's moves, in order.

    The module is parsed and checked first (`twin.rapid_syntax.check_module`: syntax, names,
    data shapes, instructions; an error names its line). MoveAbsJ gives its jointtarget;
    MoveL/MoveJ are resolved through their tooldata, wobjdata, robtargets and confdata with
    `robot`'s inverse kinematics (default: the robot of the default cell configuration),
    starting next to `q_seed`: a target out of reach, or reached only in another configuration
    than its confdata, fails with the line of its move. `loaded`: the task's other modules (the
    cell's system module of tooldata, `twin.cell_tools`), whose global data the module may use.
    """
    program = check_module(text, loaded)
    moves = [c for proc in program.procedures.values() for c in proc.calls
             if instruction(c) in ("MoveJ", "MoveL", "MoveAbsJ")]
    if not moves:
        raise RapidError(f"module {program.name} has no MoveAbsJ, MoveL or MoveJ")
    speed = next((float(program.value(d.value)[0]) for d in program.declarations.values()
                  if d.type == "speeddata" and d.value is not None), 100.0)
    grips = [c for proc in program.procedures.values() for c in proc.calls if instruction(c) == "GripLoad"]
    grip = float(program.value(grips[-1].args[0])[0]) if grips else None
    speeds = tuple(float(next((v for k, v in c.optional.items() if k.lower() == "v"), program.value(c.args[1])[0]))
                   for c in moves)
    if all(instruction(c) == "MoveAbsJ" for c in moves):
        q = [np.radians(program.value(c.args[0])[0]) for c in moves]
        return RapidModule(program.name, np.asarray(q), speed, grip_load_kg=grip, speeds_mm_s=speeds)
    return dataclasses.replace(_read_cartesian(program, moves, robot, q_seed, speed), grip_load_kg=grip,
                               speeds_mm_s=speeds)


# ----------------------------------------------------------------- robtarget modules
_ZONES = {name: z[1] for name, z in ZONES.items() if name != "fine"}  # ABB's predefined zones: their pzone_tcp [mm]


def zone_name(zone_mm: float) -> str:
    """The predefined zonedata nearest `zone_mm` ('fine' for 0)."""
    if zone_mm <= 0.0:
        return "fine"
    return min(_ZONES, key=lambda z: abs(_ZONES[z] - zone_mm))


def _quadrant(a: float) -> int:
    return int(math.floor(a / (math.pi / 2) + 1e-12))


def confdata(robot: Robot, q: Sequence[float]) -> tuple[int, int, int, int]:
    """ABB confdata [cf1, cf4, cf6, cfx] of joints q for this ortho-parallel robot.

    cf1, cf4, cf6: the quadrants of joints 1, 4 and 6 (floor(angle / 90 deg)); cfx:
    4 if the wrist centre is behind axis 1, + 2 if it is behind the lower arm (elbow
    configuration), + 1 if joint 5 is negative (ABB's table for serial robots; 0 at
    ABB's calibration position).
    """
    p = robot.spec.opw
    t = np.asarray(q, dtype=float) * np.asarray(p.signs, dtype=float) + np.asarray(p.offsets)
    psi3 = math.atan2(p.a2, p.c3)
    k = math.hypot(p.a2, p.c3)
    reach = p.a1 + p.c2 * math.sin(t[1]) + k * math.sin(t[1] + t[2] + psi3)
    behind_axis1 = reach < 0.0
    behind_arm = math.sin(t[2] + psi3) < 0.0
    cfx = 4 * behind_axis1 + 2 * behind_arm + (q[4] < 0.0)
    return _quadrant(q[0]), _quadrant(q[3]), _quadrant(q[5]), int(cfx)


def pose_text(T: np.ndarray) -> str:
    """A 4x4 pose [m] as RAPID's pose `[[x,y,z] mm,[q1,q2,q3,q4]]`."""
    p = T[:3, 3] * 1000.0
    w, x, y, z = matrix_to_quat(T[:3, :3])
    return f"[[{p[0]:.3f},{p[1]:.3f},{p[2]:.3f}],[{w:.9f},{x:.9f},{y:.9f},{z:.9f}]]"


def robtarget_module(
    name: str,
    targets: Sequence[np.ndarray],
    confs: Sequence[tuple[int, int, int, int]],
    tool_name: str,
    T_base_tool: np.ndarray | None,
    wobj_name: str,
    T_flange_wobj: np.ndarray,
    speed_mm_s: float = 100.0,
    zone_mm: float = 1.0,
    comment: str = "",
    tool_load: Load | None = None,
    grip_load: Load | None = None,
    speeds_mm_s: Sequence[float] | None = None,
    approach: Approach | None = None,
) -> str:
    """A module for a stationary tool and a robot-held work object.

    `targets` are the TCP (the tool's frame, T_base_tool) in the work object's frame,
    4x4 [m]; `T_base_tool` None: the tooldata `tool_name` is not declared here but is the task's
    (the cell's system module, `twin.cell_tools`), so an update of it moves this path too.
    `T_flange_wobj` the work object in the flange frame (uframe; oframe is the
    identity). The first point is approached with MoveJ at v200, the rest run with MoveL
    at `speed_mm_s` (speeddata vPath), zone `zone_mm` between points, fine at both ends.
    `tool_load` is the stationary tool's tload: by ABB's rule the load of the gripper that
    holds the work object (None: a 1 kg placeholder); `grip_load`, the work object the robot
    carries, is declared and set by GripLoad before the first move. `speeds_mm_s` (one a
    target; the first is not used) give each MoveL its own TCP speed (`\\V`). `approach`: the
    path starts with a MoveJ to `pIn` (the first target backed off along the tool's axis), a
    MoveL onto the first target (pressed to its depth) at the approach's speed, and ends with a
    MoveL back out to `pOut`; path targets stay `p0` ... (`PATH_TARGET`).
    """
    for ident in (name, tool_name, wobj_name):
        if not _IDENT.fullmatch(ident):
            raise RapidError(f"{ident!r} is not a RAPID identifier (letter first, [A-Za-z0-9_], at most 32)")
    if len(targets) != len(confs) or not len(targets):
        raise RapidError("one confdata for every robtarget, and at least one robtarget")
    lines = [f"MODULE {name}"]
    for c in comment.splitlines():
        lines.append(f"  ! {c}")
    tload = tool_load.text() if tool_load is not None else _PLACEHOLDER_TLOAD
    if T_base_tool is not None:
        lines.append(f"  LOCAL PERS tooldata {tool_name} := [FALSE,{pose_text(T_base_tool)},{tload}];")
    if grip_load is not None:
        lines.append(f"  LOCAL PERS loaddata {_load_name(wobj_name)} := {grip_load.text()};")
    lines.append(f"  LOCAL PERS wobjdata {wobj_name} := [TRUE,TRUE,\"\",{pose_text(T_flange_wobj)},"
                 "[[0,0,0],[1,0,0,0]]];")
    lines.append(f"  LOCAL CONST speeddata vPath := [{speed_mm_s:.1f},500,5000,1000];")
    if approach is not None:
        lines.append(f"  LOCAL CONST speeddata vApproach := [{approach.speed_mm_s:.1f},500,5000,1000];")
        for label, (T, cf) in (("pIn", approach.start), ("pOut", approach.end)):
            lines.append(f"  LOCAL CONST robtarget {label} := [{pose_text(np.asarray(T))[1:-1]},"
                         f"[{cf[0]},{cf[1]},{cf[2]},{cf[3]}],[9E9,9E9,9E9,9E9,9E9,9E9]];")
    for i, (T, cf) in enumerate(zip(targets, confs, strict=True)):
        lines.append(f"  LOCAL CONST robtarget p{i} := [{pose_text(np.asarray(T))[1:-1]},"
                     f"[{cf[0]},{cf[1]},{cf[2]},{cf[3]}],[9E9,9E9,9E9,9E9,9E9,9E9]];")
    lines.append(f"  PROC {name}()")
    n = len(targets)
    zone = zone_name(zone_mm)
    # modal settings a previous program may have left: the configuration of every robtarget is kept on linear
    # moves (the twin checked those joints), and the wrist is not let off its orientation near a singularity
    lines += ["    ConfL \\On;", "    SingArea \\Off;"]
    if grip_load is not None:
        lines.append(f"    GripLoad {_load_name(wobj_name)};")
    on = f"{tool_name}\\WObj:={wobj_name}"
    if approach is not None:  # onto the path along the tool's axis, pressing to the depth on the way
        lines += [f"    MoveJ pIn, v200, fine, {on};", f"    MoveL p0, vApproach, fine, {on};"]
    else:
        lines.append(f"    MoveJ p0, v200, fine, {on};")
    if speeds_mm_s is not None and len(speeds_mm_s) != n:
        raise RapidError("one speed for every robtarget")
    for i in range(1, n):
        v = "" if speeds_mm_s is None else f"\\V:={max(float(speeds_mm_s[i]), MIN_TCP_SPEED_MM_S):.1f}"
        lines.append(f"    MoveL p{i}, vPath{v}, {'fine' if i == n - 1 else zone}, {on};")
    if approach is not None:
        lines.append(f"    MoveL pOut, vApproach, fine, {on};")
    lines += ["  ENDPROC", "ENDMODULE", ""]
    return "\n".join(lines)


def segment_speeds(targets: Sequence[np.ndarray], times_s: Sequence[float]) -> np.ndarray:
    """(N,) [mm/s] the TCP speed of each MoveL so that segment i takes times_s[i] - times_s[i-1] (the first: 0).

    The controller moves a segment in the longer of its TCP distance / speed and its reorientation
    angle / `V_ORI_DEG_S`: where the reorientation would bind, the segment is given that time, and
    the TCP speed follows from it.
    """
    T = np.asarray(targets, dtype=float)
    t = np.asarray(times_s, dtype=float)
    out = np.zeros(len(T))
    for i in range(1, len(T)):
        dist = float(np.linalg.norm(T[i, :3, 3] - T[i - 1, :3, 3])) * 1000.0
        R = T[i - 1, :3, :3].T @ T[i, :3, :3]
        angle = math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))))
        dt = max(float(t[i] - t[i - 1]), angle / V_ORI_DEG_S, 1e-6)
        out[i] = dist / dt
    return out


def _load_name(wobj_name: str) -> str:
    """The loaddata of what the work object `wobj_name` is (a RAPID name of at most 32 characters)."""
    return f"l_{wobj_name}"[:32]


def _pose(v: list) -> np.ndarray:
    """A RAPID pose [[x,y,z] mm, [q1,q2,q3,q4]] as a 4x4 [m]."""
    return transform(quat_to_matrix(np.asarray(v[1], dtype=float)), np.asarray(v[0], dtype=float) / 1000.0)


@functools.lru_cache(maxsize=1)
def _default_robot() -> Robot:
    from twin.cell import load_cell
    from twin.robot import load_robot

    return load_robot(load_cell())


_CONF_SLACK_RAD = math.radians(1.0)  # a joint this near a quadrant's edge may round into its neighbour


def conf_matches(robot: Robot, q: np.ndarray, conf: tuple[int, ...]) -> bool:
    """Whether joints q have confdata `conf`: cfx equal, each quadrant equal or, within 1 degree of their common
    edge, its neighbour (the rounding of a joint written at 90 degrees)."""
    mine = confdata(robot, q)
    if mine[3] != conf[3]:
        return False
    for a, have, want in zip((q[0], q[3], q[5]), mine[:3], conf[:3], strict=True):
        if have != want:
            edge = max(have, want) * (math.pi / 2)
            if abs(have - want) != 1 or abs(a - edge) > _CONF_SLACK_RAD:
                return False
    return True


def _read_cartesian(program: RapidProgram, moves: list[Call], robot: Robot | None, q_seed: Sequence[float] | None,
                    speed: float) -> RapidModule:
    robot = robot or _default_robot()
    prev = np.asarray(q_seed, dtype=float) if q_seed is not None else np.zeros(6)
    q, zones = [], []
    tool_name = wobj_name = None
    for mv in moves:
        target, _speed, zone, tool = mv.args
        wobj = next((v for k, v in mv.optional.items() if k.lower() == "wobj"), None)
        where = f"line {mv.line}: {mv.name} {target.name if isinstance(target, Ref) else 'to an inline target'}"
        if instruction(mv) == "MoveAbsJ":
            prev = np.radians(program.value(target)[0])
            q.append(prev)
            zones.append(zone.name if isinstance(zone, Ref) else "")
            continue
        t = program.value(target)
        T_target, conf = _pose(t[:2]), tuple(int(x) for x in t[2])
        tl = program.value(tool)
        tool_held, T_tool = bool(tl[0]), _pose(tl[1])
        if wobj is not None:
            w = program.value(wobj)
            wobj_held, T_wobj = bool(w[0]), _pose(w[3]) @ _pose(w[4])
        else:
            wobj_held, T_wobj = False, np.eye(4)
        if tool_held and not wobj_held:  # the usual case: the robot holds the tool
            T_flange = T_wobj @ T_target @ invert(T_tool)
        elif not tool_held and wobj_held:  # a stationary tool and a robot-held work object
            T_flange = T_tool @ invert(T_target) @ invert(T_wobj)
        else:
            raise RapidError(f"{where}: exactly one of the tool and the work object must be robot-held")
        sols = robot.ik(T_flange, prev)
        if not sols:
            raise RapidError(f"{where}: the target is out of the robot's reach")
        fits = [s_ for s_ in sols if conf_matches(robot, s_, conf)]  # nearest the previous point first
        if not fits:
            have = sorted({confdata(robot, s_) for s_ in sols})
            raise RapidError(f"{where}: no configuration reaches it with confdata {list(conf)} (the robot reaches "
                             f"it with {', '.join(str(list(c)) for c in have)})")
        prev = fits[0]
        q.append(prev)
        zones.append(zone.name if isinstance(zone, Ref) else "")
        tool_name = tool.name if isinstance(tool, Ref) else None
        wobj_name = wobj.name if isinstance(wobj, Ref) else None
    return RapidModule(program.name, np.asarray(q), speed, "cartesian", tuple(zones), tool_name, wobj_name)


def rename_module(text: str, name: str) -> str:
    """The same module under another name (MODULE and its procedure of that name)."""
    if not _IDENT.fullmatch(name):
        raise RapidError(f"{name!r} is not a RAPID identifier (letter first, [A-Za-z0-9_], at most 32)")
    m = _MODULE.search(text)
    if m is None:
        raise RapidError("not a RAPID module: MODULE ... ENDMODULE expected")
    old = m.group(1)
    text = re.sub(rf"^(\s*MODULE\s+){re.escape(old)}\b", rf"\g<1>{name}", text, count=1, flags=re.M)
    return re.sub(rf"^(\s*PROC\s+){re.escape(old)}\b", rf"\g<1>{name}", text, flags=re.M)
