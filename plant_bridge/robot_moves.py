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
what a visit will need is planned when the visit starts (`prepare`, behind what the robot waits for).
After a restart the robot may stand anywhere: a command the crash cut short is resumed where the
robot is (on a path's motion, or between a place's approach and the place itself: no transit),
and a transit from a path the controller no longer knows leaves by the nearest tool.
"""

from __future__ import annotations

import asyncio
import hashlib
import itertools
import logging
import os
import queue
import threading
from collections.abc import Awaitable, Callable
from concurrent.futures import Future
from typing import Any

import numpy as np

from plant_bridge.errors import DeviceError
from twin.cell import Cell
from twin.cell_tools import tools_module
from twin.cell_transits import SAME_Q_RAD, CellTransits, PathEnds, ShoeHeld, path_ends
from twin.errors import TwinError
from twin.optimiser.program import calibration_digest
from twin.rapid import rename_module
from twin.rapid_syntax import check_module
from twin.robot import Robot, load_robot
from twin.taught import TaughtPositions
from twin.transits import Transit, TransitError, transit_module

__all__ = ["RobotMoves"]

log = logging.getLogger(__name__)
_ENDS_KEPT = 256  # path modules whose ends are kept


class _Worker:
    """One planning thread; a job the robot waits for (`NOW`) goes before the look-ahead's (`AHEAD`)."""

    NOW, AHEAD = 0, 1

    def __init__(self) -> None:
        self._jobs: queue.PriorityQueue[tuple[int, int, Any]] = queue.PriorityQueue()
        self._seq = itertools.count()
        self._thread = threading.Thread(target=self._run, name="transits", daemon=True)
        self._thread.start()

    def submit(self, priority: int, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        fut: Future[Any] = Future()
        self._jobs.put((priority, next(self._seq), (fut, fn, args)))
        return fut

    def stop(self, timeout_s: float = 10.0) -> None:
        self._jobs.put((-1, -1, None))
        self._thread.join(timeout_s)

    def _run(self) -> None:
        try:  # background work: the plant (a simulated one is a process beside it) and the service's loop first
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 10)
        except (AttributeError, OSError):
            pass  # not Linux: the thread keeps the process's priority
        while True:
            _, _, job = self._jobs.get()
            if job is None:
                return
            fut, fn, args = job
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn(*args))
            except BaseException as e:  # noqa: BLE001 - handed to whoever waits for it
                fut.set_exception(e)


class RobotMoves:
    """Plans and runs the transits of one cell's robot.

    `call(command, args, cmd_id)` sends a robot command (the controller's device client) and returns what the
    robot applied; `upload(name, text)` puts a module on the robot once."""

    def __init__(self, cell: Cell, call: Callable[[str, dict[str, Any], str], Awaitable[dict[str, Any]]],
                 upload: Callable[[str, str], Awaitable[None]], joints: Callable[[], list[float] | None],
                 busy: Callable[[], bool]) -> None:
        self.mode = str(cell.motion.transits)
        self._call, self._upload, self._joints, self._busy = call, upload, joints, busy
        self._worker = _Worker()
        self._cell: Cell | None = None
        self._robot: Robot | None = None
        self._transits: CellTransits | None = None
        self._taught: TaughtPositions | None = None
        self._ends: dict[str, PathEnds] = {}
        self.q: np.ndarray | None = None  # where the robot stood after the last command (None: ask its joints)
        # ((module, text, tool), joints) of the last path, where it ended
        self.after: tuple[tuple[str, str, str], np.ndarray] | None = None
        self.set_cell(cell)

    def set_cell(self, cell: Cell) -> None:
        """The cell as calibrated now. Its tools' TCPs are the robot's now (the path modules' ends are found again);
        the transits planned are kept where only felts wore (smaller: what was clear stays clear), else planned
        again when asked for."""
        if cell is self._cell:
            return
        worn = self._cell is not None and _only_worn(self._cell, cell)
        self._cell = cell
        self._robot = self._robot or load_robot(cell)
        self._worker.submit(_Worker.NOW, self._rebuild, cell, worn)

    def _rebuild(self, cell: Cell, worn: bool) -> None:  # on the planning thread
        assert self._robot is not None
        self._system = [check_module(tools_module(cell))]
        self._ends.clear()
        if worn and self._transits is not None:
            return
        self._taught = TaughtPositions(cell, self._robot)
        self._transits = CellTransits(cell, self._robot, self._taught)

    def close(self) -> None:
        """Stop planning (a plan under way is cancelled) and the planning thread."""
        if self._transits is not None:
            self._transits.cancel()
        self._worker.stop()

    async def _in_thread(self, fn: Callable[..., Any], *args: Any) -> Any:
        return await asyncio.wrap_future(self._worker.submit(_Worker.NOW, fn, *args))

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
               after: tuple[tuple[str, str, str], np.ndarray] | None,
               resuming: bool) -> Transit | None:  # on the planning thread
        """The transit before one command, or None (the robot is there, or resumes the command where it stands)."""
        assert self._transits is not None and self._taught is not None
        kind, what = goal
        entering, enter_away = None, None
        if kind == "run":
            module, text, tool = what
            ends = self._path_ends(module, text)
            if resuming and ends.stands_on(q_from):
                return None  # the path began before the crash: the robot resumes it from its point
            q_to, entering, enter_away, target = ends.entry, tool, ends.away_in, module
        else:
            place = self._taught.place(what)
            if resuming and _on_segment(q_from, place.q_approach, place.q_at):
                return None  # at the place already (a take or put cut short): its macro goes on from there
            q_to, target = place.q_approach, what
        leaving, leave_away = None, None
        if after is not None and np.max(np.abs(after[1] - q_from)) <= SAME_Q_RAD:
            leaving, leave_away = after[0][2], self._path_ends(after[0][0], after[0][1]).away_out
        try:
            return self._transits.route(q_from, q_to, shoe, leaving=leaving, entering=entering, target=target,
                                        leave_away=leave_away, enter_away=enter_away)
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
                return self._transits.route(q_from, q_to, shoe, leaving=tool, entering=entering, target=target,
                                            enter_away=enter_away)
            except TransitError as e:
                last = e
        raise last or TransitError(f"no way from the robot's joints to {target}")

    # ------------------------------------------------------------------ the controller's calls
    def prepare(self, steps: list[tuple[tuple[str, Any], ShoeHeld | None]]) -> None:
        """Plan ahead what a visit will need (its commands' goals in order, each with the shoe held then): one
        look-ahead job a goal, each from where the goal before it leaves the robot; the robot's own waits first."""
        if self.mode != "planned" or self.q is None:
            return
        start: list[Any] = [self.q, self.after]  # where the next goal starts, as the jobs before it leave it

        def ahead(goal: tuple[str, Any], shoe: ShoeHeld | None) -> None:  # on the planning thread
            q, after = start
            if q is None:
                return
            try:
                self._route(q, goal, shoe, after, False)
                if goal[0] == "run":
                    ends = self._path_ends(goal[1][0], goal[1][1])
                    start[:] = [ends.exit, (goal[1], ends.exit)]
                else:
                    start[:] = [self._place_q(goal[1]), None]
            except (TwinError, ValueError) as e:
                log.info("planning ahead stopped at %s: %s", _goal_name(goal), e)
                start[:] = [None, None]

        for goal, shoe in steps:
            self._worker.submit(_Worker.AHEAD, ahead, goal, shoe)

    def prepare_paths(self, shoe: ShoeHeld | None, paths: list[tuple[str, str, str]]) -> None:
        """Plan ahead the ways onto and off a shoe's paths ((module, text, tool) each): what depends on the paths
        alone, as soon as they are known (long before the robot gets there)."""
        if self.mode != "planned":
            return

        def legs(path: tuple[str, str, str]) -> None:  # on the planning thread
            module, text, tool = path
            try:
                ends = self._path_ends(module, text)
                assert self._transits is not None
                self._transits.legs(shoe, tool, ends)
            except (TwinError, ValueError) as e:
                log.info("planning ahead of %s stopped: %s", module, e)

        for path in paths:
            self._worker.submit(_Worker.AHEAD, legs, path)

    async def before(self, goal: tuple[str, Any], shoe: ShoeHeld | None, cmd_id: str, resuming: bool) -> None:
        """Move the robot to where the command `goal` starts: ("take"|"put", place) or ("run", (module, text,
        tool)); `shoe` is what the gripper holds on the way. Raises DeviceError (a transit that cannot be made
        or was refused) with the reason."""
        if self.mode != "planned":
            return
        q = await self._where()
        try:
            transit = await self._in_thread(self._route, q, goal, shoe, self.after, resuming)
        except (TwinError, ValueError) as e:
            raise DeviceError("robot", "transit", f"no collision-free way to {_goal_name(goal)}: {e}") from None
        if transit is None:
            return
        text = transit_module(transit, "tr_")
        name = f"tr_{hashlib.sha256(text.encode()).hexdigest()[:12]}"
        text = rename_module(text, name)
        await self._upload(name, text)
        applied = await self._call("run", {"module": name}, f"{cmd_id}.tr.{name[3:]}")
        stood = _joints(applied)
        self.q = stood if stood is not None else transit.q[-1].copy()
        self.after = None

    def done(self, goal: tuple[str, Any], applied: dict[str, Any]) -> None:
        """The command `goal` ran: where the robot stands now (its reply's joints, else its io)."""
        self.q = _joints(applied)
        if goal[0] == "run" and self.q is not None:
            self.after = (goal[1], self.q.copy())
        else:
            self.after = None

    def forget(self) -> None:
        """The robot moves by itself now (a probe): where it stands is asked of it next time."""
        self.q, self.after = None, None

    async def _where(self) -> np.ndarray:
        """The robot's joints once it stands still (the last reply's, else its io)."""
        if self.q is not None:
            return self.q
        for _ in range(2000):  # at most 10 s: a robot still moving (a command the service's restart left running),
            if not self._busy() and self._joints() is not None:  # or whose joints have not been heard yet
                break
            await asyncio.sleep(0.005)
        q = self._joints()
        if q is None:
            raise DeviceError("robot", "transit", "the robot's joints are unknown (no joints signal in 10 s)")
        return np.asarray(q, dtype=float)


def _only_worn(old: Cell, new: Cell) -> bool:
    """Whether `new` is `old` with some felts' radii smaller and nothing else changed (a photocell probe)."""
    if set(old.tools) != set(new.tools):
        return False
    rolled = old
    for name, tool in new.tools.items():
        r_old, r_new = old.tool(name).radius_mm, tool.radius_mm
        if tool.kind == "roller" and r_new != r_old:
            if r_new > r_old:
                return False
            rolled = rolled.with_tool_radius(name, r_new)
    return calibration_digest(rolled) == calibration_digest(new) and _layout(old) == _layout(new)


def _layout(cell: Cell) -> str:
    """The storages, the transfer and the gripper as text (what the transits run among besides the machines)."""
    return repr((cell.storages, cell.transfer, cell.gripper))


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
