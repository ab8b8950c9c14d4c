"""The virtual controller: the motion an IRB 2400's controller makes of a RAPID module.

`execute(text, robot, q_start, loaded)` checks the module as the controller does when it is
loaded (`twin.rapid_syntax.check_module`, with the task's other modules `loaded`: the cell's
system module of brush tooldata), then runs its main procedure (the procedure named as the
module, else `main`, else the first) instruction by instruction and samples what the robot does:

- **MoveL**: the TCP goes in a straight line in the work object's frame, its orientation by
  quaternion slerp, at the move's speed (`\\V`, else the speeddata's v_tcp; `\\T` a time), or
  slower where the reorientation (the speeddata's v_ori) needs longer; each sample's joints are
  the inverse kinematics' solution nearest the previous sample. With `ConfL \\On` (the default)
  the joints a move ends with must have the robtarget's confdata, else the move fails as a
  controller's does. A joint that would go faster than its limit slows the whole move (the
  controller keeps the path and lowers the speed); a joint that jumps between two samples (an
  inverse-kinematics branch changed: a wrist singularity on the way) fails.
- **MoveJ**, **MoveAbsJ**: every joint along a straight line in joint space, in the longer of
  the slowest joint's time at its limit and the TCP's distance at the speed; a MoveJ ends in the
  configuration its robtarget's confdata names (nearest the start among those).
- Stationary tool (tooldata robhold FALSE) with a robot-held work object (wobjdata robhold TRUE):
  the flange is tool · target⁻¹ · wobj⁻¹ (ABB's semantics); the usual robot-held tool too.
- `GripLoad` sets the payload, `VelSet` the override and the TCP speed's ceiling, `WaitTime`
  dwells; `ConfL`, `ConfJ`, `SingArea` and `AccSet` are modal switches.

Approximations, said plainly: moves run at their speed from their first sample (no acceleration
ramps), and a zone point is passed exactly (a real zone cuts the corner by up to its radius,
1 mm for `z1`), so a fine point and a zone point differ only in name here. Every error names the
line of its instruction.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from twin.geometry import invert, matrix_to_quat, quat_to_matrix, transform
from twin.rapid import PATH_TARGET, conf_matches, confdata
from twin.rapid_syntax import Call, RapidError, RapidProgram, Ref, check_module, instruction

if TYPE_CHECKING:
    from twin.robot import Robot

__all__ = ["Motion", "execute", "run_program", "main_procedure", "DT_S", "MAX_STEP_DEG"]

DT_S = 0.02  # [s] the sample step of a long move
MAX_STEP_DEG = 2.0  # no joint turns more than this between two samples of a move (the step is made finer)
_JUMP_DEG = 10.0  # a joint turning more than this between two fine samples of a MoveL: the IK branch changed
_MOVES = ("MoveJ", "MoveL", "MoveAbsJ")


@dataclass(frozen=True)
class Motion:
    """What the robot did: sampled joints on the controller's clock.

    Sample 0 is the start; `move[k]` is the move (index into `lines`, in execution order) that
    sample k ends, `ends[m]` the sample where move m arrives at its target."""

    name: str
    times: np.ndarray  # (K,) [s] from 0
    q: np.ndarray  # (K, 6) [rad]
    move: np.ndarray  # (K,) int, -1 for the start
    ends: np.ndarray  # (M,) int
    lines: tuple[int, ...]  # each move's line in the module
    kinds: tuple[str, ...]  # each move's instruction
    targets: tuple[str, ...]  # each move's target's name ("" for an inline one)
    slowed: tuple[int, ...]  # the lines of moves that a joint's speed limit made slower than programmed
    grip_load_kg: float | None  # the payload's mass after the last GripLoad (None: none ran)

    @property
    def duration_s(self) -> float:
        return float(self.times[-1])

    @property
    def targets_q(self) -> np.ndarray:
        """(M, 6) the joints at each move's target."""
        return self.q[self.ends]

    def move_times(self) -> np.ndarray:
        """(M,) [s] when each move arrives at its target."""
        return self.times[self.ends]

    @property
    def path_q(self) -> np.ndarray:
        """(P, 6) the joints at the path's points (`path_moves`)."""
        return self.targets_q[self.path_moves()]

    def path_times(self) -> np.ndarray:
        """(P,) [s] when the path's points are reached."""
        return self.move_times()[self.path_moves()]

    def path_moves(self) -> np.ndarray:
        """The moves onto the path's points (robtargets `p0`, `p1`, ...: `twin.rapid.PATH_TARGET`), not the
        approach and the retract."""
        return np.array([i for i, t in enumerate(self.targets) if PATH_TARGET.fullmatch(t)], dtype=int)


def main_procedure(program: RapidProgram) -> Any:
    """The procedure a `run` starts: the module's namesake, else `main`, else the first."""
    procs = program.procedures
    if not procs:
        raise RapidError(f"module {program.name} has no procedure to run")
    return procs.get(program.name.lower()) or procs.get("main") or next(iter(procs.values()))


def execute(text: str, robot: Robot, q_start: Sequence[float], loaded: Sequence[RapidProgram] = (),
            start_move: int = 0, dt_s: float = DT_S) -> Motion:
    """The motion of module `text` from joints `q_start` [rad]; RapidError (with the line) if it cannot run."""
    return run_program(check_module(text, loaded), robot, q_start, start_move, dt_s)


def _pose(v: list) -> np.ndarray:
    return transform(quat_to_matrix(np.asarray(v[1], dtype=float)), np.asarray(v[0], dtype=float) / 1000.0)


def _slerp(qa: np.ndarray, qb: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(n, 4) unit quaternions (w, x, y, z) from qa to qb at fractions s, the short way."""
    if float(np.dot(qa, qb)) < 0.0:
        qb = -qb
    c = min(1.0, float(np.dot(qa, qb)))
    theta = math.acos(c)
    if theta < 1e-9:
        return np.repeat(qa[None, :], len(s), axis=0)
    sa, sb = np.sin((1.0 - s) * theta), np.sin(s * theta)
    return (sa[:, None] * qa + sb[:, None] * qb) / math.sin(theta)


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """[rad] the rotation between two orientations."""
    return math.acos(max(-1.0, min(1.0, (float(np.trace(Ra.T @ Rb)) - 1.0) / 2.0)))


@dataclass(frozen=True)
class _Frames:
    """A move's tool and work object: how the TCP in the work object's frame and the flange map."""

    tool_held: bool
    T_tool: np.ndarray  # held: in the flange; stationary: in the base
    T_wobj: np.ndarray  # held: in the flange; fixed: in the base (uframe · oframe)

    def flange(self, X: np.ndarray) -> np.ndarray:
        """The flange in the base for the TCP at X (in the work object's frame)."""
        if self.tool_held:
            return self.T_wobj @ X @ invert(self.T_tool)
        return self.T_tool @ invert(X) @ invert(self.T_wobj)

    def tcp(self, T_flange: np.ndarray) -> np.ndarray:
        """The TCP in the work object's frame for the flange at T_flange."""
        if self.tool_held:
            return invert(self.T_wobj) @ T_flange @ self.T_tool
        return invert(T_flange @ self.T_wobj) @ self.T_tool


class _Run:
    def __init__(self, program: RapidProgram, robot: Robot, q_start: Sequence[float], dt_s: float) -> None:
        self.p, self.robot, self.dt = program, robot, float(dt_s)
        self.q = np.asarray(q_start, dtype=float).reshape(6).copy()
        self.times, self.Q, self.move = [0.0], [self.q.copy()], [-1]
        self.ends: list[int] = []
        self.lines: list[int] = []
        self.kinds: list[str] = []
        self.targets: list[str] = []
        self.target = ""
        self.slowed: list[int] = []
        self.conf_l = self.conf_j = True
        self.override, self.v_max = 1.0, math.inf
        self.grip: float | None = None
        self.step = np.radians(MAX_STEP_DEG)

    # --------------------------------------------------------------- data of a move
    def _where(self, mv: Call) -> str:
        target = mv.args[0]
        return f"line {mv.line}: {mv.name} {target.name if isinstance(target, Ref) else 'to an inline target'}"

    def _frames(self, mv: Call) -> _Frames:
        tl = self.p.value(mv.args[3])
        wobj = next((v for k, v in mv.optional.items() if k.lower() == "wobj"), None)
        tool_held, T_tool = bool(tl[0]), _pose(tl[1])
        if wobj is None:
            wobj_held, T_wobj = False, np.eye(4)
        else:
            w = self.p.value(wobj)
            wobj_held, T_wobj = bool(w[0]), _pose(w[3]) @ _pose(w[4])
        if tool_held == wobj_held:
            raise RapidError(f"{self._where(mv)}: exactly one of the tool and the work object must be robot-held")
        return _Frames(tool_held, T_tool, T_wobj)

    def _speed(self, mv: Call) -> tuple[float, float, float | None]:
        """[mm/s] TCP speed, [deg/s] reorientation speed, [s] the move's time if \\T gives it."""
        sd = self.p.value(mv.args[1])
        opt = {k.lower(): v for k, v in mv.optional.items()}
        v_tcp = float(self.p.value(opt["v"])) if "v" in opt else float(sd[0])
        v_tcp = min(v_tcp * self.override, self.v_max)
        t = float(self.p.value(opt["t"])) / self.override if "t" in opt else None
        if not v_tcp > 0.0 and t is None:
            raise RapidError(f"{self._where(mv)}: the speed must be above 0 mm/s")
        return v_tcp, float(sd[1]) * self.override, t

    # --------------------------------------------------------------- sampling
    def _emit(self, qs: np.ndarray, dts: np.ndarray, line: int, kind: str) -> None:
        m = len(self.ends)
        for qk, dk in zip(qs, dts, strict=True):
            if not self.robot.within_limits(qk):
                j = int(np.argmax(np.maximum(self.robot.lower - qk, qk - self.robot.upper))) + 1
                raise RapidError(f"line {line}: {kind}: joint {j} would leave its limits "
                                 f"({math.degrees(float(qk[j - 1])):.1f} deg)")
            self.times.append(self.times[-1] + float(dk))
            self.Q.append(qk.copy())
            self.move.append(m)
        self.q = qs[-1].copy()
        self.ends.append(len(self.times) - 1)
        self.lines.append(line)
        self.kinds.append(kind)
        self.targets.append(self.target)

    def _timed(self, qs: np.ndarray, t_prog: float, line: int) -> np.ndarray:
        """Sample times (n,) for joint samples qs after self.q: the programmed time spread evenly, each sample
        stretched so that no joint goes faster than its limit."""
        n = len(qs)
        base = np.full(n, max(t_prog, 0.0) / n)
        dq = np.abs(np.diff(np.vstack([self.q[None, :], qs]), axis=0))
        need = np.max(dq / self.robot.max_speed, axis=1)
        if np.any(need > base * (1.0 + 1e-9)):
            factor = float(np.max(need / np.maximum(base, 1e-12)))
            base = base * factor  # the controller slows the whole move, keeping its path
            self.slowed.append(line)
        return np.maximum(base, 1e-6)

    def joint_move(self, q_goal: np.ndarray, tcp_mm: float, angle_deg: float, v_tcp: float, v_ori: float,
                   t_given: float | None, line: int, kind: str) -> None:
        dq = np.abs(q_goal - self.q)
        t_joint = float(np.max(dq / self.robot.max_speed))
        t_prog = t_given if t_given is not None else max(tcp_mm / v_tcp if v_tcp > 0 else 0.0,
                                                         angle_deg / v_ori if v_ori > 0 else 0.0)
        t = max(t_prog, t_joint)
        n = max(1, math.ceil(t / self.dt - 1e-9), math.ceil(float(np.max(dq)) / self.step - 1e-9))
        s = np.arange(1, n + 1) / n
        qs = self.q[None, :] + s[:, None] * (q_goal - self.q)[None, :]
        self._emit(qs, np.full(n, t / n), line, kind)

    def linear(self, mv: Call, fr: _Frames, X1: np.ndarray, conf: tuple[int, ...]) -> None:
        X0 = fr.tcp(self.robot.fk(self.q))
        dist = float(np.linalg.norm(X1[:3, 3] - X0[:3, 3])) * 1000.0
        angle = math.degrees(_angle(X0[:3, :3], X1[:3, :3]))
        v_tcp, v_ori, t_given = self._speed(mv)
        t_prog = t_given if t_given is not None else max(dist / v_tcp, angle / v_ori)
        where = self._where(mv)
        # the joints at the end, nearest the start: how finely to sample so that no joint turns > MAX_STEP_DEG
        end = self.robot.ik(fr.flange(X1), self.q)
        if not end:
            raise RapidError(f"{where}: the target is out of the robot's reach")
        n = max(1, math.ceil(t_prog / self.dt - 1e-9), math.ceil(float(np.max(np.abs(end[0] - self.q))) / self.step))
        s = np.arange(1, n + 1) / n
        qa, qb = matrix_to_quat(X0[:3, :3]), matrix_to_quat(X1[:3, :3])
        quats = _slerp(qa, qb, s)
        flanges = np.stack([fr.flange(transform(quat_to_matrix(quats[k]), X0[:3, 3] + s[k] * (X1[:3, 3] - X0[:3, 3])))
                            for k in range(n)])
        qs, reached = self.robot.ik_track(flanges, self.q)
        if reached < n:
            raise RapidError(f"{where}: the linear path leaves the robot's reach {100 * s[reached]:.0f} % of the way")
        steps = np.abs(np.diff(np.vstack([self.q[None, :], qs]), axis=0))
        k, j = np.unravel_index(int(np.argmax(steps)), steps.shape)
        if steps[k, j] > math.radians(_JUMP_DEG):
            raise RapidError(f"{where}: joint {j + 1} turns {math.degrees(float(steps[k, j])):.0f} deg at once "
                             f"{100 * s[k]:.0f} % of the way (a wrist singularity on the linear path)")
        if self.conf_l and not conf_matches(self.robot, qs[-1], conf):
            raise RapidError(f"{where}: the linear path ends in confdata {list(confdata(self.robot, qs[-1]))}, "
                             f"the robtarget has {list(conf)} (ConfL \\On)")
        self._emit(qs, self._timed(qs, t_prog, mv.line), mv.line, "MoveL")

    def move_j(self, mv: Call, fr: _Frames, X1: np.ndarray, conf: tuple[int, ...]) -> None:
        sols = self.robot.ik(fr.flange(X1), self.q)
        if not sols:
            raise RapidError(f"{self._where(mv)}: the target is out of the robot's reach")
        fits = [s for s in sols if conf_matches(self.robot, s, conf)] if self.conf_j else sols
        if not fits:
            have = sorted({confdata(self.robot, s) for s in sols})
            raise RapidError(f"{self._where(mv)}: no configuration reaches it with confdata {list(conf)} (the robot "
                             f"reaches it with {', '.join(str(list(c)) for c in have)})")
        X0 = fr.tcp(self.robot.fk(self.q))
        v_tcp, v_ori, t_given = self._speed(mv)
        self.joint_move(fits[0], float(np.linalg.norm(X1[:3, 3] - X0[:3, 3])) * 1000.0,
                        math.degrees(_angle(X0[:3, :3], X1[:3, :3])), v_tcp, v_ori, t_given, mv.line, "MoveJ")

    def move_abs_j(self, mv: Call) -> None:
        q_goal = np.radians(np.asarray(self.p.value(mv.args[0])[0], dtype=float))
        if not self.robot.within_limits(q_goal):
            raise RapidError(f"{self._where(mv)}: the jointtarget is outside the joint limits")
        F0, F1 = self.robot.fk(self.q), self.robot.fk(q_goal)
        v_tcp, v_ori, t_given = self._speed(mv)
        self.joint_move(q_goal, float(np.linalg.norm(F1[:3, 3] - F0[:3, 3])) * 1000.0,
                        math.degrees(_angle(F0[:3, :3], F1[:3, :3])), v_tcp, v_ori, t_given, mv.line, "MoveAbsJ")

    # --------------------------------------------------------------- instructions
    def call(self, c: Call, as_joint: bool = False) -> None:
        name = instruction(c)
        opt = {k.lower() for k in c.optional}
        if name in _MOVES:
            self.target = c.args[0].name if isinstance(c.args[0], Ref) else ""
        if name == "MoveAbsJ":
            self.move_abs_j(c)
        elif name in ("MoveL", "MoveJ"):
            t = self.p.value(c.args[0])
            X1, conf = _pose(t[:2]), tuple(int(x) for x in t[2])
            fr = self._frames(c)
            if name == "MoveL" and not as_joint:
                self.linear(c, fr, X1, conf)
            else:
                self.move_j(c, fr, X1, conf)
        elif name == "GripLoad":
            self.grip = float(self.p.value(c.args[0])[0])
        elif name == "ConfL":
            self.conf_l = "on" in opt
        elif name == "ConfJ":
            self.conf_j = "on" in opt
        elif name == "VelSet":
            override, v_max = (float(self.p.value(a)) for a in c.args)
            if not 0.0 < override <= 100.0 or not v_max > 0.0:
                raise RapidError(f"line {c.line}: VelSet needs an override in (0, 100] % and a maximum above 0 mm/s")
            self.override, self.v_max = override / 100.0, v_max
        elif name == "WaitTime":
            wait = float(self.p.value(c.args[0]))
            if wait < 0.0:
                raise RapidError(f"line {c.line}: WaitTime needs a time of 0 s or more")
            self.times[-1] += wait
        # SingArea, AccSet: modal settings with no effect on the sampled path here


def run_program(program: RapidProgram, robot: Robot, q_start: Sequence[float], start_move: int = 0,
                dt_s: float = DT_S) -> Motion:
    """The motion of a checked program (`check_module`) from joints `q_start`.

    `start_move` > 0 resumes a run: the moves before it are left out (the modal instructions
    before it still take effect) and that move is made as a joint move to its target, as a
    controller restarting a path goes back onto it."""
    run = _Run(program, robot, q_start, dt_s)
    calls = main_procedure(program).calls
    if not any(instruction(c) in _MOVES for c in calls):
        raise RapidError(f"module {program.name} has no MoveAbsJ, MoveL or MoveJ")
    m = 0
    for c in calls:
        if instruction(c) in _MOVES:
            if m < start_move:
                m += 1
                continue
            run.call(c, as_joint=m == start_move and start_move > 0)
            m += 1
        else:
            run.call(c)
    return Motion(program.name, np.asarray(run.times), np.asarray(run.Q), np.asarray(run.move, dtype=int),
                  np.asarray(run.ends, dtype=int), tuple(run.lines), tuple(run.kinds), tuple(run.targets),
                  tuple(run.slowed), run.grip)
