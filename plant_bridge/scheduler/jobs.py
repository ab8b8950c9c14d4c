"""Shoe jobs: what the robot must do for each shoe, in its own terms.

A plan's steps (CONTRACT section 4, the JSON step dicts of `plan show --json`) become a
shoe's ops: take it from the transfer, the contact steps at their tools, put it in a
storage, dry, take it out, ... put it back on the transfer. The robot holds the shoe
from a take to the next put, so each take ... put is one robot *visit*.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

from plant_bridge.scheduler.durations import CellDurations
from plant_bridge.scheduler.errors import BadOrder, UnknownPlan
from twin.cell import Cell

__all__ = [
    "Op",
    "Visit",
    "ShoeJob",
    "PlansResolver",
    "jobs_from_orders",
    "job_from_steps",
    "dict_resolver",
    "library_resolver",
]

ORDER_ID = re.compile(r"[A-Za-z0-9._-]{1,64}")
CONTACT_STEPS = ("cream", "brush", "spray", "polish")
_DEFAULT_TOOL = {"cream": "sponge", "brush": "hard-brush", "spray": "spray-gun", "polish": "soft-brush"}

PlansResolver = Callable[[Mapping[str, Any]], Sequence[Mapping[str, Any]]]


@dataclass(frozen=True)
class Op:
    """One op of a shoe. `kind` is take | contact | put | dry; `step` names it in a schedule
    (take, put, dry, or the plan's cream | brush | spray | polish)."""

    kind: str
    step: str
    tool: str | None = None
    duration_s: float = 0.0  # contact: time at the tool; dry: the minimum
    max_s: float | None = None  # dry: the longest wait before the finish suffers
    place: str | None = None  # take/put: "transfer" | "storage"
    speed_rpm: float | None = None
    wax: str | None = None

    def settings(self) -> dict[str, Any]:
        """The step dict `CellDurations.setup_s` compares."""
        return {"step": self.step, "tool": self.tool, "speed_rpm": self.speed_rpm, "wax": self.wax}


@dataclass(frozen=True)
class Visit:
    """A robot visit of one shoe: ops `take` .. `put`, the robot holding the shoe throughout."""

    index: int  # visit number within the shoe, from 0
    take: int  # op index of the take
    put: int  # op index of the put
    pickup: str  # "transfer" | "storage"
    drop: str  # "transfer" | "storage"
    contacts: tuple[int, ...]  # op indices of the contact steps, in order
    dry_before: int | None  # op index of the dry between the previous put and this take


@dataclass(frozen=True)
class ShoeJob:
    """One shoe to finish. `priority`: higher is more urgent (0 normal, 1 and more rush); `due_s`: the
    order's promised finish (both shoes of a pair back on the line)."""

    shoe_id: str
    order_id: str
    arrival_s: float
    priority: int
    ops: tuple[Op, ...]
    model: str = "oxford"
    size_eu: float = 42.0
    plan: str = ""
    due_s: float | None = None  # when the order is promised (same clock as `arrival_s`); None: no promise

    @cached_property
    def visits(self) -> tuple[Visit, ...]:
        out: list[Visit] = []
        take: int | None = None
        dry: int | None = None
        contacts: list[int] = []
        for i, op in enumerate(self.ops):
            if op.kind == "take":
                take, contacts = i, []
            elif op.kind == "contact":
                contacts.append(i)
            elif op.kind == "put":
                assert take is not None, f"{self.shoe_id}: put without take"
                out.append(Visit(len(out), take, i, str(self.ops[take].place), str(op.place), tuple(contacts), dry))
                take, dry = None, None
            elif op.kind == "dry":
                dry = i
        return tuple(out)

    def visit_of_op(self, op_index: int) -> Visit | None:
        for v in self.visits:
            if v.take <= op_index <= v.put:
                return v
        return None

    def robot_work_s(self) -> float:
        """The contact time of every step (no transfers) [s]."""
        return sum(op.duration_s for op in self.ops if op.kind == "contact")

    def drying_s(self) -> float:
        return sum(op.duration_s for op in self.ops if op.kind == "dry")


def _tool_for(step: Mapping[str, Any], cell: Cell) -> str:
    kind = str(step.get("step", ""))
    tool = step.get("tool")
    if tool:
        tool = str(tool)
        for name in (tool, f"{tool}-brush", f"{tool}-gun"):
            if name in cell.tools:
                return name
    default = _DEFAULT_TOOL.get(kind)
    if default and default in cell.tools:
        return default
    raise ValueError(f"step {kind!r} names no tool of the cell ({', '.join(sorted(cell.tools))})")


def _num(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{what} must be a number, not {value!r}")
    return float(value)


def job_from_steps(
    shoe_id: str,
    order_id: str,
    steps: Sequence[Mapping[str, Any]],
    cell: Cell,
    durations: CellDurations,
    *,
    arrival_s: float = 0.0,
    priority: int = 0,
    model: str = "oxford",
    size_eu: float = 42.0,
    plan: str = "",
    due_s: float | None = None,
) -> ShoeJob:
    """A shoe job from a plan's JSON step dicts. Raises `BadOrder` on a step it cannot do."""
    ops: list[Op] = [Op("take", "take", place="transfer")]
    try:
        if not steps:
            raise ValueError("the plan has no steps")
        for n, st in enumerate(steps):
            kind = str(st.get("step", ""))
            if kind == "dry":
                dry_s = _num(st.get("duration_s"), f"step {n + 1} (dry) duration_s")
                if dry_s <= 0:
                    raise ValueError(f"step {n + 1} (dry) needs a positive duration, not {dry_s}")
                factor = float(st.get("max_wait_factor") or cell.drying_max_wait_factor)
                max_s = float(st["max_wait_s"]) if st.get("max_wait_s") else dry_s * max(factor, 1.0)
                if len(ops) >= 2 and ops[-1].kind == "take" and ops[-2].kind == "dry":
                    prev = ops[-2]
                    ops[-2] = Op("dry", "dry", duration_s=prev.duration_s + dry_s, max_s=(prev.max_s or 0) + max_s)
                    continue
                ops += [Op("put", "put", place="storage"), Op("dry", "dry", duration_s=dry_s, max_s=max_s),
                        Op("take", "take", place="storage")]
            elif kind in CONTACT_STEPS or st.get("tool"):
                tool = _tool_for(st, cell)
                t = durations.contact_step_s({**st, "tool": tool}, model, size_eu)
                speed = st.get("speed_rpm")
                ops.append(Op("contact", kind, tool=tool, duration_s=t,
                              speed_rpm=float(speed) if speed is not None else None,
                              wax=str(st["wax"]) if st.get("wax") else None))
            else:
                raise ValueError(f"step {n + 1}: unknown step {kind!r} (known: {', '.join(CONTACT_STEPS)}, dry)")
    except (ValueError, TypeError, KeyError) as e:
        raise BadOrder(order_id, str(e)) from None
    ops.append(Op("put", "put", place="transfer"))
    return ShoeJob(shoe_id, order_id, float(arrival_s), int(priority), tuple(ops), model, float(size_eu), plan,
                   None if due_s is None else float(due_s))


def _check_order(order: Mapping[str, Any], cell: Cell) -> tuple[str, str, float, float, int, bool, float | None]:
    oid = order.get("order_id")
    if not isinstance(oid, str) or not ORDER_ID.fullmatch(oid):
        raise BadOrder(str(oid), "order_id must match [A-Za-z0-9._-]{1,64}")
    shoe = order.get("shoe")
    if not isinstance(shoe, Mapping):
        raise BadOrder(oid, "needs a `shoe` object with model and size_eu")
    model = shoe.get("model")
    if not isinstance(model, str) or (cell.shoe_models and model not in cell.shoe_models):
        known = ", ".join(sorted(cell.shoe_models)) or "(any)"
        raise BadOrder(oid, f"unknown shoe model {model!r}; known: {known}")
    try:
        size = _num(shoe.get("size_eu"), "shoe.size_eu")
        arrival = _num(order.get("arrival", 0.0), "arrival")
        prio_raw = order.get("priority", 0) or 0
        priority = int(_num(prio_raw, "priority"))
        due = None if order.get("due") is None else _num(order.get("due"), "due")
    except ValueError as e:
        raise BadOrder(oid, str(e)) from None
    if due is not None and due < arrival:
        raise BadOrder(oid, f"due ({due:g} s) is before the order arrives ({arrival:g} s)")
    if not 35 <= size <= 48 or size * 2 != int(size * 2):
        raise BadOrder(oid, f"shoe.size_eu must be 35 to 48 in half sizes, not {size}")
    if arrival < 0:
        raise BadOrder(oid, f"arrival must be at least 0 s, not {arrival}")
    if priority < 0:
        raise BadOrder(oid, f"priority must be 0 or more, not {priority}")
    pair = order.get("pair", True)
    if not isinstance(pair, bool):
        raise BadOrder(oid, f"pair must be true or false, not {pair!r}")
    return oid, model, size, arrival, priority, pair, due


def jobs_from_orders(
    orders: Sequence[Mapping[str, Any]],
    cell: Cell,
    plans_resolver: PlansResolver,
    durations: CellDurations | None = None,
) -> list[ShoeJob]:
    """The shoe jobs of orders (CONTRACT section 2, each with an optional `"arrival": s`).

    A pair gives two shoes `<order_id>-R` and `<order_id>-L`; a single shoe is `<order_id>-R`.
    `plans_resolver(order)` returns the plan's JSON step dicts. Raises `BadOrder`.
    """
    durations = durations or CellDurations(cell)
    jobs: list[ShoeJob] = []
    seen: set[str] = set()
    for order in orders:
        if not isinstance(order, Mapping):
            raise BadOrder("?", f"an order must be a JSON object, not {type(order).__name__}")
        oid, model, size, arrival, priority, pair, due = _check_order(order, cell)
        if oid in seen:
            raise BadOrder(oid, "appears twice")
        seen.add(oid)
        steps = plans_resolver(order)
        plan = str(order.get("plan") or "(plan_text)")
        for side in ("R", "L") if pair else ("R",):
            jobs.append(job_from_steps(f"{oid}-{side}", oid, steps, cell, durations, arrival_s=arrival,
                                       priority=priority, model=model, size_eu=size, plan=plan, due_s=due))
    return jobs


def dict_resolver(plans: Mapping[str, Sequence[Mapping[str, Any]]]) -> PlansResolver:
    """Resolve `order["plan"]` from a table of plan name -> JSON step dicts."""

    def resolve(order: Mapping[str, Any]) -> Sequence[Mapping[str, Any]]:
        oid = str(order.get("order_id"))
        if order.get("plan_text"):
            raise BadOrder(oid, "plan_text needs the plans package (plant_bridge.plans)")
        name = order.get("plan")
        if not isinstance(name, str) or name not in plans:
            raise UnknownPlan(oid, str(name), list(plans))
        return plans[name]

    return resolve


def library_resolver(cell: Cell) -> PlansResolver:
    """Resolve plans through `plant_bridge.plans`: `plan` from the cell's library, `plan_text` compiled.

    Raises ImportError when the plans package is not installed."""
    from plant_bridge import plans as plans_pkg  # type: ignore[attr-defined]

    ctx = plans_pkg.PlanContext.from_cell(cell)
    library = plans_pkg.PlanLibrary.load(cell, ctx)
    cache: dict[str, Sequence[Mapping[str, Any]]] = {}

    def resolve(order: Mapping[str, Any]) -> Sequence[Mapping[str, Any]]:
        oid = str(order.get("order_id"))
        name, text = order.get("plan"), order.get("plan_text")
        if bool(name) == bool(text):
            raise BadOrder(oid, "give exactly one of `plan` and `plan_text`")
        try:
            if text:
                return plans_pkg.load_plan_text(str(text), ctx, f"<order {oid}>").to_json()["steps"]
            if name not in cache:
                cache[str(name)] = library.get(str(name)).to_json()["steps"]
            return cache[str(name)]
        except BadOrder:
            raise
        except Exception as e:  # the plans package's own errors: report them as the order's reason
            raise BadOrder(oid, str(e)) from None

    return resolve
