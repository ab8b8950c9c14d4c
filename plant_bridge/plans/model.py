"""Plans and their steps as immutable, typed descriptions, and their canonical text.

A `Plan` compares equal to another when its name, upper and steps (every value) are
the same; where the text stood (file, line, column) is carried along for diagnostics
and tracing but takes no part in equality or in the content hash. The content hash is
the sha256 of the plan's canonical text (`format_plan`, includes inlined), which is
therefore part of what a plan is: it lives here, beside the classes; the formatter of
sources (`plant_bridge.plans.formatter`) prints each step line with it.

Canonical form: `plan NAME`, then each statement on its own line indented by two
spaces, the step word padded to 8 columns, the tool word to 8, then the duration and
the keys in the order speed, amount, cream, wax, solvent, force, paths, two spaces
apart; numbers in their shortest exact decimal form, durations in the largest of h,
min, s that keeps them whole; `end`; one blank line between plans.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from decimal import Decimal
from functools import cached_property
from typing import Any

from plant_bridge.plans.vocabulary import ALL_PATHS, KEY_ORDER, KEYS, STEPS, tool_word

__all__ = [
    "Span",
    "Origin",
    "Step",
    "Plan",
    "json_number",
    "format_number",
    "format_duration",
    "format_step",
    "format_plan",
    "format_plans",
]


@dataclass(frozen=True)
class Span:
    """Where one part of a step line stands: `what` is a key (`speed`), `tool`, `duration` or `path:NAME`."""

    what: str
    line: int
    col: int
    length: int = 1


@dataclass(frozen=True)
class Origin:
    """The `include` line that pulled a step into a plan."""

    plan: str  # the included plan
    file: str
    line: int
    col: int
    length: int = 1


def json_number(x: float | None) -> float | int | None:
    """Integral values as JSON integers (500 rather than 500.0)."""
    if x is None:
        return None
    if float(x).is_integer() and abs(x) < 2**53:
        return int(x)
    return float(x)


@dataclass(frozen=True)
class Step:
    """One step line of a plan, values in the units the field names say."""

    step: str  # cream | dry | brush | polish | spray
    tool: str | None = None  # the cell's tool name: hard-brush, soft-brush, sponge, spray-gun
    speed_rpm: float | None = None
    force_n: float | None = None
    amount_ml: float | None = None
    wax: str | None = None
    solvent: str | None = None
    cream: str | None = None
    duration_s: float | None = None
    tilt_deg: float | None = None  # `tilt=`: how far the tool may turn off the template's axis (None: tool default)
    paths: tuple[str, ...] = ()  # template names as written; ("all",) means every template
    line: int = field(default=0, compare=False)
    col: int = field(default=0, compare=False)
    file: str = field(default="<plan>", compare=False)
    spans: tuple[Span, ...] = field(default=(), compare=False, repr=False)
    origin: Origin | None = field(default=None, compare=False, repr=False)

    @property
    def contact(self) -> bool:
        """Whether the robot runs paths on a tool for this step (everything but `dry`)."""
        spec = STEPS.get(self.step)
        return bool(spec and spec.contact)

    @property
    def all_paths(self) -> bool:
        return self.paths == (ALL_PATHS,)

    def where(self, what: str | None = None) -> tuple[str, int, int, int]:
        """(file, line, col, length) of a part of this step, for a diagnostic.

        A step pulled in by `include` is reported at the include line of the plan
        being checked, since that is the line its author can change.
        """
        if self.origin is not None:
            o = self.origin
            return o.file, o.line, o.col, o.length
        if what is not None:
            for s in self.spans:
                if s.what == what:
                    return self.file, s.line, s.col, s.length
        return self.file, self.line, self.col, len(self.step)

    def to_json(self) -> dict[str, Any]:
        """The contract's step object (CONTRACT.md section 4), plus `solvent` and `cream`."""
        return {
            "step": self.step,
            "tool": self.tool,
            "speed_rpm": json_number(self.speed_rpm),
            "force_n": json_number(self.force_n),
            "amount_ml": json_number(self.amount_ml),
            "wax": self.wax,
            "duration_s": json_number(self.duration_s),
            "paths": list(self.paths),
            "solvent": self.solvent,
            "cream": self.cream,
            "tilt_deg": json_number(self.tilt_deg),
        }


@dataclass(frozen=True)
class Plan:
    """A named technology plan for one kind of upper."""

    name: str
    upper: str
    steps: tuple[Step, ...]
    file: str = field(default="<plan>", compare=False)
    line: int = field(default=0, compare=False)
    col: int = field(default=0, compare=False)
    upper_span: Span | None = field(default=None, compare=False, repr=False)

    @cached_property
    def canonical_text(self) -> str:
        """The plan in canonical form, every include inlined (`format_plan`)."""
        return format_plan(self)

    @cached_property
    def content_hash(self) -> str:
        """sha256 (hex) of the canonical text: the same steps and values give the same hash,
        however the source was spaced, commented or split into includes."""
        return hashlib.sha256(self.canonical_text.encode("utf-8")).hexdigest()

    def to_json(self, with_hash: bool = True) -> dict[str, Any]:
        """`plan show --json` (CONTRACT.md section 4), with `hash` beside."""
        out: dict[str, Any] = {
            "name": self.name,
            "upper": self.upper,
            "steps": [s.to_json() for s in self.steps],
        }
        if with_hash:
            out["hash"] = self.content_hash
        return out


# ------------------------------------------------------------------ the canonical form
INDENT = "  "
STEP_WIDTH = 8
TOOL_WIDTH = 8
GAP = "  "


def format_number(x: float) -> str:
    """The shortest decimal that parses back to exactly `x` (no exponent: the grammar has none)."""
    if not math.isfinite(x):
        raise ValueError(f"not a finite number: {x}")
    if float(x).is_integer() and abs(x) < 1e16:
        return str(int(x))
    r = repr(float(x))
    if "e" in r or "E" in r:
        r = format(Decimal(r), "f")
    return r


def format_duration(seconds: float) -> str:
    for unit, factor in (("h", 3600.0), ("min", 60.0)):
        n = seconds / factor
        if n.is_integer() and n >= 1 and n * factor == seconds:
            return f"{format_number(n)}{unit}"
    return f"{format_number(seconds)}s"


def _key_text(step: Step, key: str) -> str | None:
    spec = KEYS[key]
    value = getattr(step, spec.field)
    if value is None or value == ():
        return None
    if spec.kind == "quantity":
        unit = {"speed": "rpm", "volume": "ml", "force": "N", "angle": "deg"}[spec.unit_kind or ""]
        return f"{key}={format_number(value)}{unit}"
    if spec.kind == "names":
        return f"{key}={','.join(value)}"
    return f"{key}={value}"


def format_step(step: Step) -> str:
    """One step line in canonical form, without its indent."""
    args: list[str] = []
    if step.duration_s is not None:
        args.append(format_duration(step.duration_s))
    args.extend(t for t in (_key_text(step, k) for k in KEY_ORDER) if t is not None)
    word = tool_word(step.step, step.tool)
    head = step.step
    if word is None and not args:
        return head
    line = head.ljust(STEP_WIDTH) if len(head) < STEP_WIDTH else head + GAP
    if word is not None:
        if not args:
            return line + word
        line += word.ljust(TOOL_WIDTH) if len(word) < TOOL_WIDTH else word + GAP
    return line + GAP.join(args)


def format_plan(plan: Plan) -> str:
    """The plan in canonical form, includes inlined, ending with a newline."""
    lines = [f"plan {plan.name}", f"{INDENT}upper {plan.upper}"]
    lines.extend(INDENT + format_step(s) for s in plan.steps)
    lines.append("end")
    return "\n".join(lines) + "\n"


def format_plans(plans: Iterable[Plan]) -> str:
    return "\n".join(format_plan(p) for p in plans)
