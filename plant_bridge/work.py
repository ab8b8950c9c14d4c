"""A shoe's work in the cell as the controller runs it: robot visits separated by drying.

The macro-language compiles a plan into a flat list of actions (`plant_bridge.plans`);
here that list is cut into *visits*: everything between the robot taking the shoe and
putting it down (the robot holds one shoe at a time), with the drying that follows.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["Action", "Visit", "ShoeRun", "split_visits"]


@dataclass(frozen=True)
class Action:
    device: str  # "robot" | "plc"
    command: str
    args: dict[str, Any]
    step_index: int = -1
    step: str = ""
    line: int = 0
    needs_storage: bool = False  # a put/take whose storage the dispatcher chooses


@dataclass
class Visit:
    actions: list[Action]
    source: str  # "transfer" | "storage"
    target: str  # "transfer" | "storage"
    dry_s: float = 0.0  # drying after the visit (target == "storage")
    max_wait_s: float = 0.0
    steps: tuple[str, ...] = ()  # the plan steps done in this visit

    @property
    def first_step(self) -> str:
        return self.steps[0] if self.steps else "transfer"


@dataclass
class ShoeRun:
    shoe_id: str
    order_id: str
    side: str
    model: str
    size_eu: float
    visits: list[Visit]
    modules: dict[str, str] = field(default_factory=dict)  # module name -> RAPID text
    steps: list[dict[str, Any]] = field(default_factory=list)  # the plan's steps (`plan show --json`)
    priority: int = 0
    due: float | None = None  # the order's promised finish [unix s]
    mesh: str | None = None  # the customer's mesh file the programs were made for (None: the type's last)
    seq: int = 0
    next_visit: int = 0
    action_index: int = 0  # the first action of the current visit not yet done
    target_storage: int | None = None  # where the current visit will put the shoe
    state: str = "waiting"  # waiting, requested, active, drying, resume, finished, failed, cancelled
    storage: int | None = None
    ready_at: float | None = None  # simulation unix time the drying ends
    latest_at: float | None = None  # past this the finish suffers
    location: str = "line"
    step: str = "waiting"

    @property
    def finished(self) -> bool:
        return self.next_visit >= len(self.visits)


def split_visits(actions: list[Action]) -> list[Visit]:
    """Cut a compiled action list at its drying actions into robot visits.

    A `dry` action (device "cell", command "dry", args duration_s and max_wait_s) ends the
    visit before it, which must end with a put into a storage.
    """
    visits: list[Visit] = []
    current: list[Action] = []
    steps: list[str] = []
    source = "transfer"
    for a in actions:
        if a.device == "cell" and a.command == "dry":
            target = _put_target(current)
            visits.append(Visit(current, source, target, float(a.args.get("duration_s", 0.0)),
                                float(a.args.get("max_wait_s", 0.0)), tuple(dict.fromkeys(steps))))
            current, steps, source = [], [], "storage"
            continue
        current.append(a)
        if a.step and a.step not in ("take", "put"):
            steps.append(a.step)
    if current:
        visits.append(Visit(current, source, _put_target(current), 0.0, 0.0, tuple(dict.fromkeys(steps))))
    return visits


def _put_target(actions: list[Action]) -> str:
    for a in reversed(actions):
        if a.device == "robot" and a.command == "put":
            return str(a.args.get("target", "transfer"))
    return "transfer"
