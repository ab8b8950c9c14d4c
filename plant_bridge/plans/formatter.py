"""The canonical form of plan sources (`finishing-cell plan fmt`).

Canonical form: `plan NAME`, then each statement on its own line indented by two
spaces, the step word padded to 8 columns, the tool word to 8, then the duration and
the keys in the order speed, amount, cream, wax, solvent, force, paths, two spaces
apart; numbers in their shortest exact decimal form, durations in the largest of h,
min, s that keeps them whole; `end`; one blank line between plans.

`format_plan` prints a `Plan` with its includes inlined: that text is what the content
hash is taken of, so it lives with the plan (`plant_bridge.plans.model`, re-exported
here with the number, duration and step forms). `format_source` re-prints a file as
written, includes and comments kept, and is what `plan fmt` writes. Parsing either
gives back the same plans.
"""

from __future__ import annotations

from plant_bridge.plans.builder import build_sources
from plant_bridge.plans.errors import PlanSyntaxError
from plant_bridge.plans.model import (
    GAP,
    INDENT,
    format_duration,
    format_number,
    format_plan,
    format_plans,
    format_step,
)
from plant_bridge.plans.steps import build_step
from plant_bridge.plans.syntax import (
    EndStmt,
    IncludeStmt,
    ParseLimits,
    PlanHead,
    StepStmt,
    UpperStmt,
    read_lines,
)

__all__ = ["format_number", "format_duration", "format_step", "format_plan", "format_plans", "format_source"]


def format_source(text: str, filename: str = "<plan>", limits: ParseLimits | None = None) -> str:
    """`text` in canonical form with its comments and includes kept (statement order unchanged).

    Raises `PlanSyntaxError` when the text does not parse (`fmt` never guesses). Includes
    are not resolved: formatting does not depend on the library.
    """
    read = read_lines(text, filename, limits)
    _, errors = build_sources(read.lines, filename, read.truncated)
    if read.diagnostics or errors:
        raise PlanSyntaxError([*read.diagnostics, *errors])
    out: list[str] = []
    blank = False
    after_end = False
    inside = False

    def emit(s: str) -> None:
        nonlocal blank, after_end
        if out and (blank or after_end) and out[-1] != "":
            out.append("")
        blank = after_end = False
        out.append(s.rstrip())

    for sl in read.lines:
        st = sl.statement
        comment = sl.comment.rstrip() if sl.comment else None
        indent = INDENT if inside else ""
        if st is None:
            if comment is None:
                blank = True
            else:
                emit(indent + comment)
            continue
        if isinstance(st, PlanHead):
            body, inside = f"plan {st.name.text}", True
        elif isinstance(st, EndStmt):
            body, inside = "end", False
        elif isinstance(st, UpperStmt):
            body = f"{INDENT}upper {st.word.text}"
        elif isinstance(st, IncludeStmt):
            body = f"{INDENT}include {st.name.text}"
        else:
            assert isinstance(st, StepStmt)
            step, _ = build_step(st, sl.number, filename)
            assert step is not None  # parse_partial found no error on this line
            body = INDENT + format_step(step)
        emit(body + (GAP + comment if comment else ""))
        if isinstance(st, EndStmt):
            after_end = True
    return "\n".join(out) + "\n" if out else ""
