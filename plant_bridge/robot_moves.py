"""The robot's moves between commands: a planned transit before every take, put and path (issue 15).

Before the controller sends a `take`, a `put` or a path module's `run`, `RobotMoves.before` moves
the robot from where it stands to where that command starts, by a collision-free transit that
the twin plans (`twin.cell_transits`: legs beside the tools, OMPL between places, kept per shoe
held). The transit goes to the robot as a RAPID module of MoveAbsJ waypoints
(`twin.transits.transit_module`, named by a digest of its text), uploaded like a path module and
run with `run` and no tool: the robot's own moves of the take, put and path then start where
the transit ends.

`[motion] transits` in cell.toml: `"planned"` (the default) or `"direct"` (no transit: the robot
goes straight in joint space, as its macros and a path's first MoveJ do; for a cell whose robot
has its own taught transit programs).

Planning runs on one thread of its own (the twin's planners are not shared between threads);
what a visit will need is asked for when the visit starts (`prepare`), so the robot seldom waits.
After a restart the robot may stand anywhere: a command the crash cut short is resumed where the
robot is (on a path's motion, or between a place's approach and the place itself: no transit),
and a transit from a path the controller no longer knows leaves by the nearest tool.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from plant_bridge.errors import DeviceError
from twin.cell import Cell
from twin.cell_tools import tools_module
from twin.cell_transits import SAME_Q_RAD, CellTransits, PathEnds, ShoeHeld, path_ends
from twin.errors import TwinError
from twin.rapid import rename_module
from twin.rapid_syntax import check_module
from twin.robot import Robot, load_robot
from twin.taught import TaughtPositions
from twin.transits import Transit, TransitError, transit_module

__all__ = ["RobotMoves", "MODES"]

log = logging.getLogger(__name__)
MODES = ("planned", "direct")
_ENDS_KEPT = 256  # path modules whose ends are kept


class RobotMoves:
    """Plans and runs the transits of one cell's robot.

    `call(command, args, cmd_id)` sends a robot command (the controller's device client) and returns what the
    robot applied; `upload(name, text)` puts a module on the robot once."""

    def __init__(self, cell: Cell, call: Callable[[str, dict[str, Any], str], Awaitable[dict[str, Any]]],
                 upload: Callable[[str, str], Awaitable[None]], joints: Callable[[], list[float] | None],
                 busy: Callable[[], bool]) -> None:
        self.mode = str(cell.motion.transits)
        self._call, self._upload, self._joints, self._busy = call, upload, joints, busy
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="transits")
        self._cell: Cell | None = None
        self._robot: Robot | None = None
        self._transits: CellTransits | None = None
        self._taught: TaughtPositions | None = None
        self._ends: dict[str, PathEnds] = {}
        self.q: np.ndarray | None = None  # where the robot stood after the last command (None: ask its joints)
        self.after: tuple[str, np.ndarray] | None = None  # (tool, joints) where the last path ended
        self.set_cell(cell)
        self.runs = 0  # transits run
        self.planning_s = 0.0  # wall time spent waiting for plans

    def set_cell(self, cell: Cell) -> None:
        """The cell as calibrated now: what was planned in the one before is planned again when asked for."""
        if cell is self._cell:
            return
        self._cell = cell
        self._robot = self._robot or load_robot(cell)
        self._pool.submit(self._rebuild, cell)

    def _rebuild(self, cell: Cell) -> None:  # on the planning thread
        assert self._robot is not None
        self._taught = TaughtPositions(cell, self._robot)
        self._transits = CellTransits(cell, self._robot, self._taught)
        self._system = [check_module(tools_module(cell))]
        self._ends.clear()

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    async def _in_thread(self, fn: Callable[..., Any], *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(self._pool, fn, *args)

    # ------------------------------------------------------------------ where things are
    def _place_q(self, place: str) -> np.ndarray:
        assert self._taught is not None
        return self._taught.place(place).q_approach

    def _path_ends(self, module: str, text: str) -> PathEnds:  # on the planning thread
        ends = self._ends.get(module)
        if ends is None:
            assert self._taught is not None and self._robot is not None
            ends = path_ends(text, self._system, self._robot, self._taught.q_home)
            while len(self._ends) >= _ENDS_KEPT:
                del self._ends[next(iter(self._ends))]
            self._ends[module] = ends
        return ends

    def _route(self, q_from: np.ndarray, goal: tuple[str, Any], shoe: ShoeHeld | None,
               after: tuple[str, np.ndarray] | None, resuming: bool) -> Transit | None:  # on the planning thread
        """The transit before one command, or None (the robot is there, or resumes the command where it stands)."""
        assert self._transits is not None and self._taught is not None
        kind, what = goal
        entering = None
        if kind == "run":
            module, text, tool = what
            ends = self._path_ends(module, text)
            if resuming and ends.stands_on(q_from):
                return None  # the path began before the crash: the robot resumes it from its point
            q_to, entering, target = ends.entry, tool, module
        else:
            place = self._taught.place(what)
            if resuming and _on_segment(q_from, place.q_approach, place.q_at):
                return None  # at the place already (a take or put cut short): its macro goes on from there
            q_to, target = place.q_approach, what
        leaving = after[0] if after is not None and np.max(np.abs(after[1] - q_from)) <= SAME_Q_RAD else None
        try:
            return self._transits.route(q_from, q_to, shoe, leaving=leaving, entering=entering, target=target)
        except TransitError:
            if leaving is not None or self._transits.place_at(q_from, shoe) is not None:
                raise
        # from where no command the controller knows of left the robot (a restart): off the nearest tool's path
        places = self._transits.places(shoe)
        tools = sorted((n.split(":", 1)[1] for n in places if n.startswith("tool:")),
                       key=lambda t: float(np.max(np.abs(places[f"tool:{t}"] - q_from))))
        last: TransitError | None = None
        for tool in tools:
            try:
                return self._transits.route(q_from, q_to, shoe, leaving=tool, entering=entering, target=target)
            except TransitError as e:
                last = e
        raise last or TransitError(f"no way from the robot's joints to {target}")

    # ------------------------------------------------------------------ the controller's calls
    async def prepare(self, steps: list[tuple[tuple[str, Any], ShoeHeld | None]]) -> None:
        """Plan ahead what a visit will need (its commands' goals in order, each with the shoe held then)."""
        if self.mode != "planned":
            return
        q = self.q
        if q is None:
            return
        after = self.after

        def ahead() -> None:
            nonlocal q, after
            for goal, shoe in steps:
                try:
                    transit = self._route(q, goal, shoe, after, False)
                except (TwinError, ValueError) as e:
                    log.info("planning ahead stopped at %s: %s", goal[0], e)
                    return
                if transit is not None:
                    q = transit.q[-1]
                if goal[0] == "run":
                    ends = self._path_ends(goal[1][0], goal[1][1])
                    q, after = ends.exit, (goal[1][2], ends.exit)
                else:
                    after = None

        self._pool.submit(ahead)

    async def before(self, goal: tuple[str, Any], shoe: ShoeHeld | None, cmd_id: str, resuming: bool) -> None:
        """Move the robot to where the command `goal` starts: ("take"|"put", place) or ("run", (module, text,
        tool)); `shoe` is what the gripper holds on the way. Raises DeviceError (a transit that cannot be made
        or was refused) with the reason."""
        if self.mode != "planned":
            return
        q = await self._where()
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        try:
            transit = await self._in_thread(self._route, q, goal, shoe, self.after, resuming)
        except (TwinError, ValueError) as e:
            raise DeviceError("robot", "transit", f"no collision-free way to {_goal_name(goal)}: {e}") from None
        finally:
            self.planning_s += loop.time() - t0
        if transit is None:
            return
        text = transit_module(transit, "tr_")
        name = f"tr_{hashlib.sha256(text.encode()).hexdigest()[:12]}"
        text = rename_module(text, name)
        await self._upload(name, text)
        applied = await self._call("run", {"module": name}, f"{cmd_id}.tr.{name[3:]}")
        self.runs += 1
        self.q = _joints(applied) if _joints(applied) is not None else transit.q[-1].copy()
        self.after = None

    def done(self, goal: tuple[str, Any], applied: dict[str, Any]) -> None:
        """The command `goal` ran: where the robot stands now (its reply's joints, else its io)."""
        self.q = _joints(applied)
        if goal[0] == "run" and self.q is not None:
            self.after = (str(goal[1][2]), self.q.copy())
        else:
            self.after = None

    def forget(self) -> None:
        """The robot moves by itself now (a probe): where it stands is asked of it next time."""
        self.q, self.after = None, None

    async def _where(self) -> np.ndarray:
        """The robot's joints once it stands still (the last reply's, else its io)."""
        if self.q is not None:
            return self.q
        for _ in range(2000):  # at most 10 s: a robot still moving (a command the service's restart left running)
            if not self._busy():
                break
            await asyncio.sleep(0.005)
        q = self._joints()
        if q is None:
            raise DeviceError("robot", "transit", "the robot's joints are unknown (no joints signal yet)")
        return np.asarray(q, dtype=float)


def _joints(applied: dict[str, Any]) -> np.ndarray | None:
    q = applied.get("joints") if isinstance(applied, dict) else None
    if isinstance(q, list) and len(q) == 6:
        return np.asarray(q, dtype=float)
    return None


def _on_segment(q: np.ndarray, a: np.ndarray, b: np.ndarray, tol_rad: float = 0.02) -> bool:
    """Whether joints q lie on the straight joint line a-b."""
    d = b - a
    t = float(np.clip(np.dot(q - a, d) / max(float(np.dot(d, d)), 1e-12), 0.0, 1.0))
    return bool(np.max(np.abs(a + t * d - q)) <= tol_rad)


def _goal_name(goal: tuple[str, Any]) -> str:
    return f"module {goal[1][0]}" if goal[0] == "run" else str(goal[1])
