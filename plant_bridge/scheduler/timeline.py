"""The exact timetable of a sequence of robot tasks, built one task at a time.

`Timeline` starts from a `CellSnapshot` and appends tasks in the robot's order. Each task
starts as early as the robot, the shoe (arrival or drying) and the machines allow; moves
take `CellDurations.transfer_s` between the actual locations, machine set-ups run while
the robot travels. Every second the robot works is an `Operation` of some shoe: a take
(the empty move to the shoe and the grip), transfers (moves holding it), contact steps,
a put (the release). Storage stays are `dry` operations (or `wait` for a parked shoe).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from plant_bridge.scheduler.durations import TRANSFER, CellDurations, storage_location, tool_location
from plant_bridge.scheduler.jobs import ShoeJob
from plant_bridge.scheduler.state import CellSnapshot, Task

__all__ = ["Operation", "Timeline", "ROBOT", "StoragePicker"]

ROBOT = "robot"
ROBOT_STEPS = frozenset({"take", "transfer", "put", "park", "cream", "brush", "spray", "polish"})

# picks the storage for a put: (timeline, task, free storages) -> storage
StoragePicker = Callable[["Timeline", Task, list[int]], int]


@dataclass(frozen=True)
class Operation:
    """One entry of a schedule (CONTRACT section 6), times absolute [s]."""

    shoe_id: str
    step: str  # take | transfer | cream | brush | spray | polish | put | park | dry | wait | setup
    resource: str  # "robot", a machine name, or "storage:<n>"
    start_s: float
    end_s: float
    storage: int | None = None
    tool: str | None = None
    op_index: int | None = None
    visit: int | None = None

    @property
    def uses_robot(self) -> bool:
        return self.step in ROBOT_STEPS


class _Shoe:
    __slots__ = ("job", "tasks", "next", "ready", "storage", "since", "done", "dry_op", "arrival")

    def __init__(self, job: ShoeJob, tasks: list[Task], ready: float, storage: int | None, since: float | None):
        self.job, self.tasks, self.next = job, tasks, 0
        self.ready, self.storage, self.since = ready, storage, since
        self.done: float | None = None
        self.dry_op: int | None = tasks[0].dry_op if tasks else None
        self.arrival = job.arrival_s


def nearest_storage(tl: Timeline, task: Task, free: list[int]) -> int:
    """The free storage closest to the shoe's last tool and to its next visit's first tool."""
    return min(free, key=lambda n: (tl.put_cost(task, n), n))


def lowest_storage(tl: Timeline, task: Task, free: list[int]) -> int:
    return min(free)


class _Static:
    """What a task's timing needs that does not change while a timeline grows: its contacts (tool,
    settings, location, duration), its dry's limit, and the storages by the travel a put causes."""

    __slots__ = ("contacts", "dry_max", "nearest")

    def __init__(self, tl: Timeline, task: Task) -> None:
        ops = tl.shoes[task.shoe].job.ops
        self.contacts = tuple((str(ops[i].tool), ops[i].settings(), tool_location(str(ops[i].tool)), ops[i].duration_s)
                              for i in task.contacts)
        dry = ops[task.dry_op] if task.dry_op is not None else None
        self.dry_max = dry.max_s if dry is not None else None
        self.nearest: tuple[int, ...] = ()  # empty: the put's travel depends on where the shoe was taken
        if task.drop == "storage" and task.contacts:
            self.nearest = tuple(sorted(tl.snap.storages_available, key=lambda n: (tl.put_cost(task, n), n)))


class Timeline:
    """An exact, growing timetable. `append(task)` in the robot's order."""

    def __init__(self, snap: CellSnapshot, durations: CellDurations, *, record: bool = True,
                 statics: dict[Task, _Static] | None = None) -> None:
        self.snap = snap
        self.d = durations
        self.record = record
        self.t_robot = max(snap.robot_free_s, snap.now_s)
        self.loc = snap.robot_location
        self.tool_last = dict(snap.tool_settings)  # tool -> settings of its last step
        self.available = set(snap.storages_available)
        self.held: dict[int, str] = {}
        self.shoes: dict[str, _Shoe] = {}
        for st in snap.shoes:
            sh = _Shoe(st.job, st.tasks(), st.ready_s, st.storage, st.in_storage_since_s)
            self.shoes[st.shoe_id] = sh
            if st.storage is not None:
                self.held[st.storage] = st.shoe_id
        self.ops: list[Operation] = []
        self.sequence: list[tuple[str, int]] = []
        self.storage_of: dict[tuple[str, int], int] = {}
        self.overflow_s = 0.0  # total drying wait beyond the plans' limits
        self.over_limit = 0  # how many drying waits went beyond their limit
        self._statics: dict[Task, _Static] = statics if statics is not None else {}

    # ------------------------------------------------------------- queries
    def next_task(self, shoe_id: str) -> Task | None:
        sh = self.shoes[shoe_id]
        return sh.tasks[sh.next] if sh.next < len(sh.tasks) else None

    def free_storages(self, task: Task | None = None) -> list[int]:
        """Storages a put of `task` may use: available and empty (its own storage once taken)."""
        free = [n for n in self.available if n not in self.held]
        if task is not None and task.pickup == "storage":
            own = self.shoes[task.shoe].storage
            if own is not None and own in self.available and own not in free:
                free.append(own)
        return free

    def tools_ok(self, task: Task) -> bool:
        unavailable = self.snap.tools_unavailable
        if not unavailable:
            return True
        ops = self.shoes[task.shoe].job.ops
        return all(ops[i].tool not in unavailable for i in task.contacts)

    def startable(self, task: Task) -> bool:
        if not self.tools_ok(task):
            return False
        return task.drop != "storage" or bool(self.free_storages(task))

    def pickup_location(self, task: Task) -> str:
        if task.pickup == "robot":
            return self.loc
        if task.pickup == "storage":
            n = self.shoes[task.shoe].storage
            return storage_location(n) if n is not None else TRANSFER
        return TRANSFER

    def take_s(self, task: Task) -> tuple[float, float]:
        """(empty move, handling) of the task's take from where the robot is now [s]."""
        if task.pickup == "robot":
            return 0.0, 0.0
        pickup = self.pickup_location(task)
        return self.d.transfer_s(self.loc, pickup), self.d.handle_s(pickup)

    def start_s(self, task: Task) -> float:
        """When the task's take would start: the robot free, and the shoe on the transfer, or its
        drying over by the time the robot reaches it."""
        empty, _ = self.take_s(task)
        ready = self.shoes[task.shoe].ready
        return max(self.t_robot, ready if task.pickup == "transfer" else ready - empty)

    def first_tool(self, task: Task | None) -> str | None:
        if task is None or not task.contacts:
            return None
        return self.shoes[task.shoe].job.ops[task.contacts[0]].tool

    def put_cost(self, task: Task, n: int) -> float:
        """Travel a put of `task` into storage `n` causes: there from the last tool, and out of it
        to the shoe's next tool [s]."""
        ops = self.shoes[task.shoe].job.ops
        here = tool_location(ops[task.contacts[-1]].tool) if task.contacts else self.pickup_location(task)
        loc = storage_location(n)
        sh = self.shoes[task.shoe]
        nxt = sh.tasks[sh.next + 1] if sh.next + 1 < len(sh.tasks) else None
        tool = self.first_tool(nxt)
        after = self.d.transfer_s(loc, tool_location(tool)) if tool else self.d.transfer_s(loc, TRANSFER)
        return self.d.transfer_s(here, loc) + after

    # ------------------------------------------------------------- building
    def visit_ops(self, task: Task, storage: int | None = None,
                  picker: StoragePicker = nearest_storage) -> tuple[list[Operation], int | None]:
        """The timed operations the task would add now, and the storage of its put; changes nothing."""
        sh = self.shoes[task.shoe]
        job, d = sh.job, self.d
        sid = job.shoe_id
        ops: list[Operation] = []
        pickup = self.pickup_location(task)
        empty, handle = self.take_s(task)
        start = self.start_s(task)
        if task.pickup == "transfer":  # the line brings the shoe when asked
            empty += d.line_delay_s
        t = start + empty + handle
        if task.pickup != "robot":
            ops.append(Operation(sid, "take", ROBOT, start, t, sh.storage if task.pickup == "storage" else None,
                                 None, task.take_op, task.visit))
        if task.pickup == "storage" and sh.storage is not None:
            since = sh.since if sh.since is not None else start
            kind = "dry" if task.dry_op is not None else "wait"
            ops.append(Operation(sid, kind, storage_location(sh.storage), since, t, sh.storage, None, task.dry_op,
                                 task.visit))
        loc = pickup
        last = dict(self.tool_last)
        for i in task.contacts:
            op = job.ops[i]
            tool = str(op.tool)
            settings = op.settings()
            machine = d.machine_of(tool)
            setup = d.setup_s(last.get(tool), settings)
            if setup > 0:  # the machine's set point first (the robot waits, holding the shoe)
                ops.append(Operation(sid, "setup", machine, t, t + setup, None, tool, i, task.visit))
                t += setup
            there = tool_location(tool)
            carry = d.transfer_s(loc, there)
            if carry > 0:
                ops.append(Operation(sid, "transfer", ROBOT, t, t + carry, None, None, None, task.visit))
                t += carry
            ops.append(Operation(sid, op.step, machine, t, t + op.duration_s, None, tool, i, task.visit))
            t += op.duration_s
            last[tool] = settings
            loc = there
        storage, there = self._put_into(task, storage, picker)
        carry = d.transfer_s(loc, there)
        if carry > 0:
            ops.append(Operation(sid, "transfer", ROBOT, t, t + carry, None, None, None, task.visit))
            t += carry
        handle = d.handle_s(there)
        ops.append(Operation(sid, "put", ROBOT, t, t + handle, storage, None, task.put_op, task.visit))
        return ops, storage

    def _put_into(self, task: Task, storage: int | None, picker: StoragePicker,
                  nearest: tuple[int, ...] = ()) -> tuple[int | None, str]:
        """Where the task's put goes: the storage (None: the transfer) and its location. `storage` if given
        (it must be free), else the picker's choice (`nearest`: the storages by `nearest_storage`'s order)."""
        if task.drop != "storage":
            return None, TRANSFER
        free = self.free_storages(task)
        if storage is None:
            if not free:
                raise RuntimeError(f"{task.shoe}: no free storage for the put of visit {task.visit}")
            storage = next(n for n in nearest if n in free) if nearest and picker is nearest_storage \
                else picker(self, task, free)
        elif storage not in free:
            raise RuntimeError(f"{task.shoe}: storage {storage} is not free for the put of visit {task.visit}")
        return storage, storage_location(storage)

    def append(self, task: Task, storage: int | None = None, picker: StoragePicker = nearest_storage) -> float:
        """Add the task after everything already timed; returns when the robot is free again."""
        sh = self.shoes[task.shoe]
        assert sh.tasks[sh.next] == task, f"{task.shoe}: task {task.visit} is not its next"
        if not self.record:
            self._advance(task, storage, picker)
            return self.t_robot
        ops, storage = self.visit_ops(task, storage, picker)
        self.commit(task, ops, storage)
        return self.t_robot

    def _static(self, task: Task) -> _Static:
        st = self._statics.get(task)
        if st is None:
            st = self._statics[task] = _Static(self, task)
        return st

    def _advance(self, task: Task, storage: int | None, picker: StoragePicker) -> None:
        """`commit(task, *visit_ops(task, ...))` without the operations: the same times, the same state
        (a timeline that does not record, for searches that replay thousands of orders)."""
        sh = self.shoes[task.shoe]
        st = self._static(task)
        d = self.d
        if task.pickup == "robot":
            empty = handle = 0.0
            pickup = self.loc
        else:
            pickup = storage_location(sh.storage) if task.pickup == "storage" and sh.storage is not None \
                else TRANSFER
            empty, handle = d.transfer_s(self.loc, pickup), d.handle_s(pickup)
        start = max(self.t_robot, sh.ready if task.pickup == "transfer" else sh.ready - empty)
        if task.pickup == "transfer":
            empty += d.line_delay_s
        t = start + empty + handle
        if task.pickup == "storage" and sh.storage is not None and st.dry_max is not None:
            since = sh.since if sh.since is not None else start
            if t - since > st.dry_max + 1e-6:
                self.overflow_s += t - since - st.dry_max
                self.over_limit += 1
        loc = pickup
        last = self.tool_last
        for tool, settings, there, duration in st.contacts:
            t += d.setup_s(last.get(tool), settings)  # added one by one, as visit_ops does (the same floats)
            t += d.transfer_s(loc, there)
            t += duration
            last[tool] = settings
            loc = there
        storage, there = self._put_into(task, storage, picker, st.nearest)
        t += d.transfer_s(loc, there)
        t += d.handle_s(there)
        self._settle(task, storage, t)

    def commit(self, task: Task, ops: list[Operation], storage: int | None) -> None:
        """Take the task's operations (from `visit_ops`, possibly re-timed) into the timeline."""
        sh = self.shoes[task.shoe]
        job = sh.job
        if self.record:
            self.ops.extend(ops)
        for o in ops:
            if o.step in ("dry", "wait"):
                dry = job.ops[task.dry_op] if task.dry_op is not None else None
                if dry is not None and dry.max_s is not None and o.end_s - o.start_s > dry.max_s + 1e-6:
                    self.overflow_s += o.end_s - o.start_s - dry.max_s
                    self.over_limit += 1
            elif o.tool is not None and o.step != "setup":
                self.tool_last[o.tool] = job.ops[int(o.op_index)].settings()  # type: ignore[arg-type]
        self._settle(task, storage, ops[-1].end_s if ops else self.t_robot)

    def _settle(self, task: Task, storage: int | None, end: float) -> None:
        """The state after the task's visit ended at `end` with its put into `storage` (None: the transfer)."""
        sh = self.shoes[task.shoe]
        if sh.storage is not None:
            self.held.pop(sh.storage, None)
            sh.storage = None
        self.t_robot = end
        self.loc = storage_location(storage) if storage is not None else TRANSFER
        self.sequence.append(task.key)
        sh.next += 1
        nxt = sh.tasks[sh.next] if sh.next < len(sh.tasks) else None
        if storage is not None:
            self.storage_of[task.key] = storage
            self.held[storage] = task.shoe
            sh.storage, sh.since = storage, end
        if nxt is None:
            sh.done = end
        else:
            dry = sh.job.ops[nxt.dry_op] if nxt.dry_op is not None else None
            sh.ready = end + (dry.duration_s if dry is not None else 0.0)
            sh.dry_op = nxt.dry_op

    # ------------------------------------------------------------- results
    def pending(self) -> list[str]:
        return [sid for sid, sh in self.shoes.items() if sh.done is None]

    def end_s(self) -> float:
        return max([self.t_robot] + [o.end_s for o in self.ops]) if self.ops else self.t_robot
