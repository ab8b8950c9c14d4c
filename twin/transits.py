"""Transits: the robot's collision-free moves between the cell's places, planned with OMPL.

The places (`transit_places`): the line's transfer and the 18 storages at their taught approach
poses (`twin.taught`), and one place in front of each tool (`tool:<name>`, as the scheduler names
them): the shoe held as at the taught home, `TOOL_CLEARANCE_M` out from the tool's contact point
along its contact direction. A transit from one place to another (`plan_transit`):

1. the straight line in joint space, if it is free;
2. else OMPL's RRTConnect within the joint limits, a state valid when every moving body (the
   robot's links, the gripper and, when a shoe is held, the shoe's convex hull) keeps
   `CLEARANCE_M` from every standing one (machines, tools, storages: python-fcl through
   `twin.optimiser.collision.CollisionModel`, the optimiser's own obstacle model), motions
   checked every `CHECK_STEP_RAD` of joint travel; then OMPL's shortcutting
   (`PathSimplifier.shortenPath`) and the waypoints it leaves;
3. each segment timed at `motion.transfer_speed_fraction` of the joint speed limits (the slowest
   joint sets it).

`transit_module` writes a transit as RAPID: MoveAbsJ to each waypoint with its time (`\\T`), as
the controller runs it (`twin.virtual_controller`); `twin.optimiser.verify.verify_transits`
replays that in PyBullet with the real shoe mesh.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import trimesh

from twin.cell import Cell
from twin.errors import TwinError
from twin.geometry import invert, rot_z
from twin.optimiser.collision import CollisionModel
from twin.optimiser.kinematics import BatchKinematics
from twin.rapid import RapidError, rapid_identifier
from twin.robot import Robot
from twin.taught import TaughtPositions

__all__ = ["CLEARANCE_M", "TOOL_CLEARANCE_M", "Transit", "TransitError", "TransitPlanner", "transit_places",
           "transit_module"]

CLEARANCE_M = 0.01  # every moving body this far from every standing one, all along a transit
_TOUCH_M = 0.0  # a place where a moving body is this near a standing one is no place to start or end
TOOL_CLEARANCE_M = 0.25  # a tool's place: the shoe this far out from the tool's contact point
CHECK_STEP_RAD = math.radians(1.0)  # a motion is checked at least every degree of its largest joint's travel
PLAN_CHECKS = 200_000  # OMPL's budget for one try at a transit: joint vectors checked (not seconds: a loaded
PLAN_WALL_S = 60.0  # machine would find fewer paths in the same time), and a wall-clock cap on it
PLAN_TRIES = 3  # RRTConnect samples at random: a transit it does not find is tried again (the generator goes on)


Validity = Callable[[np.ndarray], np.ndarray]  # (N, 6) joints -> (N,) bool: valid beyond the clearance


class TransitError(TwinError):
    """No collision-free transit between two places."""


@dataclass(frozen=True)
class Transit:
    source: str
    target: str
    q: np.ndarray  # (K, 6) waypoints [rad], from the source's joints to the target's
    times: np.ndarray  # (K,) [s] when each waypoint is reached
    planned: bool  # True: OMPL planned it (the straight line was blocked); False: the straight line
    holding: bool  # planned with a shoe in the gripper

    @property
    def duration_s(self) -> float:
        return float(self.times[-1])


_OUT_M = (TOOL_CLEARANCE_M, 0.30, 0.20, 0.35, 0.15, 0.40)  # how far out a tool's place is tried, in order
_PLACE_HORIZON_M = 0.15  # a tool's place is chosen by its clearance up to this
_YAW_DEG = (0.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 120.0, -120.0, 180.0)  # the shoe turned about the vertical


def transit_places(cell: Cell, robot: Robot, checkers: Sequence[TransitPlanner] = (),
                   taught: TaughtPositions | None = None) -> dict[str, np.ndarray]:
    """The joints of every place a transit starts or ends at, by name: `transfer`, `storage:<n>`, `tool:<name>`.

    A tool's place: the shoe as at the taught home, out from the tool's contact point along its contact
    direction (`_OUT_M`, from `TOOL_CLEARANCE_M`) and turned about the vertical (`_YAW_DEG`): of the poses the
    robot reaches, the one every planner of `checkers` (a shoe held, none) finds clearest (at least
    `CLEARANCE_M`; a pose tried later must be 2 cm clearer to be taken).
    """
    taught = taught or TaughtPositions(cell, robot)
    out = {name: p.q_approach for name, p in taught.places.items()}
    T_home_shoe = robot.fk(taught.q_home) @ cell.T_flange_shoe()
    T_sf = invert(cell.T_flange_shoe())
    for name in sorted(cell.tools):
        T = cell.T_base_contact(name)
        found, best = None, -np.inf
        for out_m in _OUT_M:
            for yaw in _YAW_DEG:
                T_shoe = T_home_shoe.copy()
                T_shoe[:3, :3] = rot_z(math.radians(yaw)) @ T_home_shoe[:3, :3]
                T_shoe[:3, 3] = T[:3, 3] + out_m * T[:3, 2]  # out of the tool along its contact direction
                q = robot.ik_nearest(T_shoe @ T_sf, taught.q_home)
                if q is None:
                    continue
                clear = min((float(c.clearances(q, _PLACE_HORIZON_M)[0]) for c in checkers), default=CLEARANCE_M)
                if clear >= CLEARANCE_M and (found is None or clear > best + 0.02):
                    found, best = q, clear  # the clearest pose (by 2 cm at least: else the earlier, nearer one)
        if found is None:
            raise TransitError(f"tool:{name}: no clear place in front of it (tried {len(_OUT_M) * len(_YAW_DEG)} poses "
                               f"{min(_OUT_M):g} to {max(_OUT_M):g} m out)")
        out[f"tool:{name}"] = found
    return out


class TransitPlanner:
    """Plans transits in one cell, with or without a shoe held (its mesh, shoe frame)."""

    def __init__(self, cell: Cell, robot: Robot, shoe: trimesh.Trimesh | None = None, seed: int = 0) -> None:
        self.cell, self.robot = cell, robot
        self.model = CollisionModel(cell, robot, shoe)
        self.kin = BatchKinematics(robot)
        self.holding = shoe is not None
        self.seed = seed
        self.checks = 0
        self.cancelled = False  # set from another thread: a plan under way stops (TransitError) at its next check

    # ------------------------------------------------------------------ validity
    def clearances(self, Q: np.ndarray, horizon: float = CLEARANCE_M, pairs: np.ndarray | None = None) -> np.ndarray:
        """(N,) [m] the least distance of any moving body to any standing one (or of the shoe and gripper to the
        robot's arm) at each joint vector, or `horizon` where every body is further than that.

        `pairs` (indices into the model's pairs) leaves the others out: a leg onto a contact path leaves out the
        shoe against its working tool (`CollisionModel.pairs_for`), which `CellTransits` gauges on the real mesh."""
        Q = np.atleast_2d(Q)
        self.checks += len(Q)
        poses = self.model.body_poses(self.kin.frames(Q))
        idx = np.arange(len(self.model.pairs)) if pairs is None else np.asarray(pairs, dtype=int)
        lb = self.model.lower_bounds(poses, idx)  # (N, len(idx))
        out = np.full(len(Q), float(horizon))
        for i, k in zip(*np.nonzero(lb < horizon), strict=True):
            d = self.model.distance(poses, int(idx[k]), int(i)).distance
            out[i] = min(out[i], d)
        return out

    def free(self, Q: np.ndarray, margin: float = CLEARANCE_M, pairs: np.ndarray | None = None,
             also: Validity | None = None) -> np.ndarray:
        """(N,) whether each joint vector is inside the limits and `margin` clear (of `pairs`, and valid by `also`)."""
        Q = np.atleast_2d(Q)
        ok = np.all((Q >= self.robot.lower) & (Q <= self.robot.upper), axis=1)
        ok &= self.clearances(Q, pairs=pairs) >= margin
        if also is not None and ok.any():
            ok[ok] &= also(Q[ok])
        return ok

    def line_free(self, a: np.ndarray, b: np.ndarray, margin: float = CLEARANCE_M,
                  pairs: np.ndarray | None = None, also: Validity | None = None) -> bool:
        return bool(np.all(self.free(line_samples(a, b), margin, pairs, also)))

    # ------------------------------------------------------------------ planning
    def plan(self, source: str, target: str, q_from: np.ndarray, q_to: np.ndarray,
             pairs: np.ndarray | None = None, also: Validity | None = None) -> Transit:
        """The transit from q_from to q_to; `pairs` and `also` as in `free` (every pair, nothing else: None)."""
        q_from, q_to = np.asarray(q_from, dtype=float), np.asarray(q_to, dtype=float)
        # a taught place may lie closer to its rack than CLEARANCE_M: the transit keeps at least what its ends have
        ends = [float(self.clearances(q, CLEARANCE_M * 2, pairs)[0]) for q in (q_from, q_to)]
        for name, c in zip((source, target), ends, strict=True):
            if c <= _TOUCH_M:
                raise TransitError(f"{name}: the robot there touches an obstacle (clearance {c * 1000:.1f} mm)")
            if also is not None and not also(q_from[None, :] if name == source else q_to[None, :])[0]:
                raise TransitError(f"{name}: the shoe there touches its tool")
        margin = min(CLEARANCE_M, *ends)
        if self.line_free(q_from, q_to, margin, pairs, also):
            waypoints, planned = np.array([q_from, q_to]), False
        else:
            waypoints, planned = self._ompl(source, target, q_from, q_to, margin, pairs, also), True
        return Transit(source, target, waypoints, self.timing(waypoints), planned, self.holding)

    def timing(self, Q: np.ndarray) -> np.ndarray:
        """(K,) [s]: each segment with its slowest joint at the transfer fraction of its speed limit."""
        f = self.cell.motion.transfer_speed_fraction
        dt = np.max(np.abs(np.diff(Q, axis=0)) / (self.robot.max_speed * f), axis=1)
        return np.concatenate([[0.0], np.cumsum(dt)])

    def _ompl(self, source: str, target: str, q_from: np.ndarray, q_to: np.ndarray, margin: float,
              pairs: np.ndarray | None = None, also: Validity | None = None) -> np.ndarray:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        _seed_once(ou, self.seed)
        space = ob.RealVectorStateSpace(6)
        bounds = ob.RealVectorBounds(6)
        for j in range(6):
            bounds.setLow(j, float(self.robot.lower[j]))
            bounds.setHigh(j, float(self.robot.upper[j]))
        space.setBounds(bounds)
        setup = og.SimpleSetup(space)
        setup.setStateValidityChecker(
            lambda s: bool(self.free(np.array([s[j] for j in range(6)]), margin, pairs, also)[0]))
        si = setup.getSpaceInformation()
        si.setStateValidityCheckingResolution(CHECK_STEP_RAD / space.getMaximumExtent())
        planner = self

        class Segments(ob.MotionValidator):  # a whole segment in one batched check (the states every degree)
            def checkMotion(self, s1: object, s2: object) -> bool:  # noqa: N802 - OMPL's name
                a = np.array([s1[j] for j in range(6)])  # type: ignore[index]
                b = np.array([s2[j] for j in range(6)])  # type: ignore[index]
                return planner.line_free(a, b, margin, pairs, also)

        validator = Segments(si)
        si.setMotionValidator(validator)
        start, goal = space.allocState(), space.allocState()
        for j in range(6):
            start[j], goal[j] = float(q_from[j]), float(q_to[j])
        setup.setStartAndGoalStates(start, goal)
        setup.setPlanner(og.RRTConnect(si))
        try:
            for _ in range(PLAN_TRIES):
                budget, wall = self.checks + PLAN_CHECKS, time.monotonic() + PLAN_WALL_S
                setup.clear()
                solved = setup.solve(ob.PlannerTerminationCondition(
                    lambda b=budget, w=wall: self.cancelled or self.checks > b or time.monotonic() > w))
                if self.cancelled:
                    raise TransitError(f"{source} to {target}: planning cancelled")
                if solved and setup.haveExactSolutionPath():
                    break
            else:
                raise TransitError(f"{source} to {target}: no collision-free transit found (OMPL RRTConnect, "
                                   f"{PLAN_TRIES} tries of {PLAN_CHECKS} checks, {margin * 1000:.0f} mm clearance)")
            path = setup.getSolutionPath()
            simplifier = og.PathSimplifier(si)  # shortcut: OMPL's own, every new segment checked as the plan's
            simplifier.reduceVertices(path, 200, 0, 0.33)
            simplifier.partialShortcutPath(path, 200, 0, 0.33)
            simplifier.collapseCloseVertices(path, 100, 0)
            simplifier.reduceVertices(path, 200, 0, 0.33)
            out = np.array([[path.getState(k)[j] for j in range(6)] for k in range(path.getStateCount())])
        finally:
            del setup, si, space, bounds, start, goal, validator
            gc.collect()  # release OMPL's objects here, not at the interpreter's exit
        out[0], out[-1] = q_from, q_to
        return out


def line_samples(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, 6) the straight joint line from a to b, a sample at least every `CHECK_STEP_RAD` of any joint."""
    n = max(2, math.ceil(float(np.max(np.abs(b - a))) / CHECK_STEP_RAD) + 1)
    s = np.linspace(0.0, 1.0, n)[:, None]
    return a[None, :] + s * (b - a)[None, :]


_seeded: list[int] = []


def _seed_once(ou: object, seed: int) -> None:
    """OMPL's random numbers from one seed, set once a process (it may not be changed after sampling began)."""
    ou.setLogLevel(ou.LogLevel.LOG_ERROR)  # type: ignore[attr-defined]
    if not _seeded:
        ou.RNG.setSeed(seed + 1)  # type: ignore[attr-defined]
        _seeded.append(seed)


def transit_module(transit: Transit, name: str | None = None) -> str:
    """The transit as RAPID: a MoveAbsJ to every waypoint with its time (`\\T`), fine at both ends."""
    name = name or rapid_identifier(f"tr_{transit.source}_{transit.target}")
    q, t = transit.q, transit.times
    if len(q) < 2:
        raise RapidError("a transit needs two waypoints")
    lines = [f"MODULE {name}",
             f"  ! transit {transit.source} -> {transit.target}: {len(q)} waypoints, {transit.duration_s:.2f} s"
             f"{' (planned: OMPL RRTConnect, shortcut)' if transit.planned else ' (the straight joint line)'}"]
    for i, qi in enumerate(q):
        deg = ",".join(f"{v:.5f}" for v in np.degrees(qi))
        lines.append(f"  LOCAL CONST jointtarget j{i} := [[{deg}],[9E9,9E9,9E9,9E9,9E9,9E9]];")
    lines.append(f"  PROC {name}()")
    lines.append("    MoveAbsJ j0, v1000, fine, tool0;")
    for i in range(1, len(q)):
        zone = "fine" if i == len(q) - 1 else "z10"
        lines.append(f"    MoveAbsJ j{i}, v1000\\T:={max(float(t[i] - t[i - 1]), 1e-3):.4f}, {zone}, tool0;")
    lines += ["  ENDPROC", "ENDMODULE", ""]
    return "\n".join(lines)


def plan_all(planner: TransitPlanner, places: dict[str, np.ndarray],
             pairs: Sequence[tuple[str, str]] | None = None) -> dict[tuple[str, str], Transit]:
    """Transits between pairs of places (default: every ordered pair); TransitError names the first that fails."""
    names = sorted(places)
    todo = pairs if pairs is not None else [(a, b) for a in names for b in names if a != b]
    return {(a, b): planner.plan(a, b, places[a], places[b]) for a, b in todo}
