"""The running cell's transits: every move of the robot between the commands of a shoe's work, planned.

A shoe's work takes it from the line's transfer to the machines, into a storage to dry and out
again, and back to the transfer (`plant_bridge.controller`). Before each take, put and path the
cell asks `CellTransits.route` for the way from where the robot stands to where that command
starts, and the robot runs it as a RAPID module (`twin.transits.transit_module`):

- a take or a put starts at its place's approach (`twin.taught`: `transfer`, `storage:<n>`);
- a path module starts at its stand-off before the tool (its first MoveJ's target, `path_ends`).

The way has up to three parts, each collision-free:

1. a leg off the last path: from its retract's stand-off to its tool's place (`tool:<name>` of
   `twin.transits.transit_places`); to a next path on the same tool, straight to its stand-off
   when that leg is clear;
2. a transit between two places (`TransitPlanner.plan`: the straight joint line if it is free,
   else OMPL's RRTConnect, shortcut), planned once for each shoe held (model, size, side, mesh)
   or the empty gripper, and each pair of places, and kept (`KEPT_SHOES` shoes);
3. a leg onto the next path: from its tool's place to the path's stand-off.

A leg runs next to its tool, where the planner's model of the shoe (its convex hull) overlaps a
tool that the real shoe stands `motion.standoff` off. So a leg is checked against every pair of
the planner's model but the shoe against that tool, and the shoe's real mesh against the tool's
real surface (`twin.contact_depth`: nowhere in the felt or the foam). A leg or a transit that is
not clear is no way: `TransitError` says which.

`twin` stays offline: the service calls this in a thread and uploads what it returns.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from twin.cell import Cell
from twin.contact_depth import ContactGauge
from twin.rapid_syntax import RapidProgram, check_module
from twin.robot import Robot
from twin.shoes import shoe_mesh
from twin.taught import TaughtPositions
from twin.transits import CLEARANCE_M, Transit, TransitError, TransitPlanner, transit_places
from twin.virtual_controller import run_program

__all__ = ["CellTransits", "PathEnds", "ShoeHeld", "path_ends", "SAME_Q_RAD"]

ShoeHeld = tuple[str, float, str, str | None]  # (model, size EU, side, mesh file or None: the type's last)

KEPT_SHOES = 8  # shoes (and the empty gripper) whose planner, places and transits are kept
SAME_Q_RAD = 1e-3  # joints this close (every joint) are one position: no move between them
_TOUCH_MM = 1e-3  # a leg's shoe no deeper than this in its tool's real surface touches nothing
RETREAT_STEP_M = 0.01  # the straight way out of a tool after a path: joints every this much
RETREAT_MAX_M = 0.25  # and at most this far
RETREAT_JUMP_RAD = 0.2  # a joint turning more than this between two of its steps: the wrist flips, no straight way


@dataclass(frozen=True)
class PathEnds:
    """A path module's motion as the controller runs it: where it starts (the first move's target, the stand-off
    before the tool), where it ends (after the retract) and every sample between."""

    entry: np.ndarray  # (6,) [rad]
    exit: np.ndarray  # (6,) [rad]
    q: np.ndarray  # (K, 6) [rad]
    away_in: np.ndarray | None = None  # (3,) base frame: the approach's line, from the path's first point out
    away_out: np.ndarray | None = None  # (3,) the retract's line, from the path's last point out

    def stands_on(self, q: np.ndarray, tol_rad: float = 0.02) -> bool:
        """Whether joints q lie on the module's motion (a run that began, cut short: the robot resumes it)."""
        return bool(np.min(np.max(np.abs(self.q - np.asarray(q, dtype=float)[None, :]), axis=1)) <= tol_rad)


def path_ends(text: str, system: Sequence[RapidProgram], robot: Robot, q_start: Sequence[float]) -> PathEnds:
    """The ends of a path module run on the virtual controller (`twin.virtual_controller`) from q_start; raises
    `twin.rapid.RapidError` for a module the controller would refuse."""
    motion = run_program(check_module(text, list(system)), robot, q_start)
    ends = [int(k) for k in motion.ends]
    away: list[np.ndarray | None] = [None, None]
    if len(ends) >= 4:  # MoveJ pIn, MoveL p0 ... MoveL pOut: the approach's and the retract's lines
        for i, (a, b) in enumerate(((ends[1], ends[0]), (ends[-2], ends[-1]))):
            d = robot.fk(motion.q[b])[:3, 3] - robot.fk(motion.q[a])[:3, 3]
            away[i] = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-6 else None
    return PathEnds(motion.q[ends[0]].copy(), motion.q[-1].copy(), motion.q.copy(), away[0], away[1])


class _Shoe:
    """What is kept for one shoe held (or none): its planner, the gauge of its real mesh, its places."""

    def __init__(self, cell: Cell, robot: Robot, taught: TaughtPositions, shoe: ShoeHeld | None,
                 empty: TransitPlanner | None, seed: int) -> None:
        mesh = None if shoe is None else shoe_mesh(cell, *shoe)
        self.planner = TransitPlanner(cell, robot, mesh, seed)
        self.gauge = None if mesh is None else ContactGauge(cell, robot, np.asarray(mesh.vertices),
                                                            np.asarray(mesh.faces))
        checkers = [self.planner] if empty is None or empty is self.planner else [self.planner, empty]
        self.places = transit_places(cell, robot, checkers, taught)
        self.transits: dict[tuple[str, str], Transit] = {}  # between places, by their names
        self.legs: dict[tuple[str, bytes, bytes], Transit] = {}  # beside a tool, by the tool and the ends


class CellTransits:
    """The transits of one cell (as calibrated when made), per shoe held; one instance per thread that plans."""

    def __init__(self, cell: Cell, robot: Robot, taught: TaughtPositions | None = None, seed: int = 0) -> None:
        self.cell, self.robot = cell, robot
        self.taught = taught or TaughtPositions(cell, robot)
        self.seed = seed
        self._shoes: OrderedDict[ShoeHeld | None, _Shoe] = OrderedDict()

    def _shoe(self, shoe: ShoeHeld | None) -> _Shoe:
        kept = self._shoes.pop(shoe, None)
        if kept is None:
            empty = None if shoe is None else self._shoe(None).planner
            kept = _Shoe(self.cell, self.robot, self.taught, shoe, empty, self.seed)
        self._shoes[shoe] = kept  # the latest last
        while len(self._shoes) > KEPT_SHOES:
            del self._shoes[next(iter(self._shoes))]
        return kept

    def cancel(self) -> None:
        """Stop a plan under way (from another thread): it raises TransitError."""
        for kept in list(self._shoes.values()):
            kept.planner.cancelled = True

    def places(self, shoe: ShoeHeld | None = None) -> dict[str, np.ndarray]:
        """The joints of every place (`transit_places`) with this shoe held."""
        return self._shoe(shoe).places

    def place_at(self, q: np.ndarray, shoe: ShoeHeld | None = None) -> str | None:
        """The place the robot stands at with joints q, or None."""
        for name, qp in self._shoe(shoe).places.items():
            if np.max(np.abs(qp - q)) <= SAME_Q_RAD:
                return name
        return None

    def legs(self, shoe: ShoeHeld | None, tool: str, ends: PathEnds) -> None:
        """Plan (and keep) the ways from the tool's place onto a path and off it again: all of a route that depends
        on the path (`route` finds them kept); raises TransitError."""
        kept = self._shoe(shoe)
        place = kept.places[f"tool:{tool}"]
        self._leg(kept, tool, ends.entry, ends.away_in, place, f"from {tool}'s place onto the path")
        self._leg(kept, tool, ends.exit, ends.away_out, place, f"off {tool}'s path to its place")

    def route(self, q_from: Sequence[float], q_to: Sequence[float], shoe: ShoeHeld | None = None, *,
              leaving: str | None = None, entering: str | None = None, target: str = "target",
              leave_away: np.ndarray | None = None, enter_away: np.ndarray | None = None) -> Transit | None:
        """The way from q_from to q_to with `shoe` in the gripper (None: empty), or None if the robot is there.

        `leaving`: the tool whose path ended at q_from (its retract's stand-off), `leave_away` the retract's line
        there (base frame, away from the tool: `PathEnds.away_out`); `entering`, `enter_away`: the same for the
        path that starts at q_to. `target` names q_to in the module's comment and in errors."""
        a, b = np.asarray(q_from, dtype=float), np.asarray(q_to, dtype=float)
        if np.max(np.abs(b - a)) <= SAME_Q_RAD:
            return None
        kept = self._shoe(shoe)
        parts: list[np.ndarray] = [a[None, :]]
        planned = False
        start = self.place_at(a, shoe) or "here"
        here = a
        if leaving is not None:
            if entering == leaving and self._straight_ok(kept, leaving, a, b):  # the next path on the same tool
                return self._transit(kept, f"tool:{leaving}", target, [a[None, :], b[None, :]], False)
            here = kept.places[f"tool:{leaving}"]
            leg = self._leg(kept, leaving, a, leave_away, here, f"off {leaving}'s path to its place")
            parts.append(leg.q[1:])
            planned |= leg.planned
            start = f"tool:{leaving}"
        goal_name = f"tool:{entering}" if entering is not None else (self.place_at(b, shoe) or target)
        goal = kept.places[goal_name] if entering is not None else b
        if np.max(np.abs(goal - here)) > SAME_Q_RAD:
            middle = self._between(kept, start, goal_name, here, goal)
            parts.append(middle.q[1:])
            planned |= middle.planned
        if entering is not None:
            leg = self._leg(kept, entering, b, enter_away, goal, f"from {entering}'s place onto the path")
            parts.append(leg.q[::-1][1:])  # the way out from the path's start, backwards
            planned |= leg.planned
        return self._transit(kept, start, target, parts, planned)

    def _transit(self, kept: _Shoe, source: str, target: str, parts: list[np.ndarray], planned: bool) -> Transit:
        q = np.concatenate(parts)
        keep = np.concatenate([[True], np.max(np.abs(np.diff(q, axis=0)), axis=1) > SAME_Q_RAD])
        keep[-1] = True
        q = q[keep]
        if len(q) < 2:
            q = np.vstack([q, q])
        return Transit(source, target, q, kept.planner.timing(q), planned, kept.planner.holding)

    def _between(self, kept: _Shoe, source: str, target: str, a: np.ndarray, b: np.ndarray) -> Transit:
        """A transit between two places, kept (one from or to no named place is planned each time)."""
        named = source != "here" and target in kept.places
        if named and (source, target) in kept.transits:
            return kept.transits[(source, target)]
        transit = kept.planner.plan(source, target, a, b)
        if named:
            kept.transits[(source, target)] = transit
        return transit

    def _leg_pairs(self, kept: _Shoe, tool: str) -> np.ndarray | None:
        if kept.gauge is None or self.cell.tool(tool).kind not in ("roller", "sponge"):
            return None  # no shoe, or a tool it does not touch (the spray gun): every pair
        return kept.planner.model.pairs_for(tool)

    def _untouched(self, kept: _Shoe, tool: str) -> Callable[[np.ndarray], np.ndarray] | None:
        """Joints -> whether the shoe's real mesh stays out of `tool`'s real surface (None: nothing to gauge)."""
        gauge = kept.gauge
        if gauge is None or self._leg_pairs(kept, tool) is None:
            return None

        def untouched(Q: np.ndarray) -> np.ndarray:
            depth = gauge.depths_mm(tool, Q)
            return np.ones(len(Q), dtype=bool) if depth is None else ~(np.nan_to_num(depth, nan=0.0) > _TOUCH_MM)

        return untouched

    def _margin(self, kept: _Shoe, tool: str, *qs: np.ndarray) -> float:
        """A leg's clearance (of every pair but the shoe against `tool`): CLEARANCE_M, or what its ends have."""
        pairs = self._leg_pairs(kept, tool)
        ends = [float(kept.planner.clearances(q, CLEARANCE_M * 2, pairs)[0]) for q in qs]
        if min(ends) <= 0.0:
            raise TransitError(f"an end touches something beside {tool} (clearance {min(ends) * 1000:.1f} mm)")
        return min(CLEARANCE_M, *ends)

    def _straight_ok(self, kept: _Shoe, tool: str, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether the straight joint line a-b beside `tool` is clear (hull but the tool; the mesh in the tool)."""
        try:
            margin = self._margin(kept, tool, a, b)
        except TransitError:
            return False
        return kept.planner.line_free(a, b, margin, self._leg_pairs(kept, tool), self._untouched(kept, tool))

    def _retreat(self, kept: _Shoe, tool: str, q_end: np.ndarray, away: np.ndarray) -> np.ndarray:
        """(K, 6) the shoe moved straight on out of `tool` along `away` from a path's end (joints every
        `RETREAT_STEP_M`), until every body of the planner's model keeps CLEARANCE_M from everything."""
        planner, pairs, untouched = kept.planner, self._leg_pairs(kept, tool), self._untouched(kept, tool)
        margin = self._margin(kept, tool, q_end)
        T0 = self.robot.fk(q_end)
        out, q = [q_end], q_end
        for k in range(1, round(RETREAT_MAX_M / RETREAT_STEP_M) + 1):
            if float(planner.clearances(q, CLEARANCE_M)[0]) >= CLEARANCE_M:
                return np.array(out)
            T = T0.copy()
            T[:3, 3] += k * RETREAT_STEP_M * np.asarray(away, dtype=float)
            nxt = self.robot.ik_nearest(T, q)
            if nxt is None or float(np.max(np.abs(nxt - q))) > RETREAT_JUMP_RAD:
                raise TransitError(f"out of {tool} along the path's line: out of reach {k * RETREAT_STEP_M * 1000:.0f}"
                                   " mm out")
            if not planner.line_free(q, nxt, margin, pairs, untouched):
                raise TransitError(f"out of {tool} along the path's line: something in the way "
                                   f"{k * RETREAT_STEP_M * 1000:.0f} mm out")
            out.append(nxt)
            q = nxt
        if float(planner.clearances(q, CLEARANCE_M)[0]) >= CLEARANCE_M:
            return np.array(out)
        raise TransitError(f"out of {tool} along the path's line: not clear {RETREAT_MAX_M * 1000:.0f} mm out")

    def _leg(self, kept: _Shoe, tool: str, q_end: np.ndarray, away: np.ndarray | None, place: np.ndarray,
             what: str) -> Transit:
        """The way from a path's end beside `tool` to the tool's place (see the module's text): straight out along
        the path's line (`away`) until clear, then a transit (straight or OMPL) to the place; without `away` one
        transit with the leg's checks. Kept. Raises TransitError."""
        key = (tool, np.round(q_end, 5).tobytes(), np.round(place, 5).tobytes())
        if key in kept.legs:
            return kept.legs[key]
        try:
            if away is not None:
                out = self._retreat(kept, tool, q_end, away)
                rest = kept.planner.plan(f"{tool} stand-off", f"tool:{tool}", out[-1], place)
                q = np.vstack([out, rest.q[1:]])
                leg = Transit(rest.source, rest.target, q, kept.planner.timing(q), rest.planned, rest.holding)
            else:
                leg = kept.planner.plan(f"{tool} stand-off", f"tool:{tool}", q_end, place,
                                        self._leg_pairs(kept, tool), self._untouched(kept, tool))
        except TransitError as e:
            raise TransitError(f"{what}: {e}") from None
        kept.legs[key] = leg
        return leg
