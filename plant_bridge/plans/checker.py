"""Whether the cell can do a plan: tools, waxes, creams, solvents, ranges, paths, upper, order.

`check` returns every diagnostic it finds (errors and warnings); it never raises on a
well-formed plan. The rules:

- each step's tool exists in the cell and is of the kind the step needs (brush and
  polish: a roller; cream: a sponge; spray: a spray gun);
- a roller's speed lies in its `speed_rpm` range and its force is at most `max_force_n`;
  its wax is one the roller carries; the upper allows that wax;
- a cream's amount fits the dosage cylinder's stroke, and its cream is in the sponge;
- a spray's solvent is one the gun holds and the upper allows;
- every path is a template of one of the cell's shoe models (a specific model is
  checked when the plan is compiled for a shoe);
- the upper is a known kind and allows every step (no cream on suede or fabric);
- after a cream or a spray, a dry comes before the next brush or polish.

Warnings (never fatal): a dry with nothing wet to dry; a plan that ends wet.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from plant_bridge.plans.context import PlanContext
from plant_bridge.plans.errors import Diagnostic, PlanCheckError, PlanSyntaxError, sorted_diagnostics
from plant_bridge.plans.formatter import format_number
from plant_bridge.plans.model import Plan, Step
from plant_bridge.plans.parser import Library, parse_partial
from plant_bridge.plans.steps import did_you_mean
from plant_bridge.plans.syntax import ParseLimits
from plant_bridge.plans.vocabulary import ALL_PATHS, MAX_TILT_DEG, STEPS

__all__ = ["check", "check_plan", "load_plan_text"]


def _diag(step: Step, what: str | None, message: str, severity: str = "error") -> Diagnostic:
    file, line, col, length = step.where(what)
    if step.origin is not None:
        message = f"{message} (in {step.origin.plan!r}, {step.file}:{step.line})"
    return Diagnostic(file, line, col, message, severity, length)


def _short(tool: str) -> str:
    return tool[: -len("-brush")] if tool.endswith("-brush") else tool


def _check_tool(step: Step, ctx: PlanContext) -> list[Diagnostic]:
    spec = STEPS[step.step]
    kind = spec.tool_kind
    if kind is None or step.tool is None:
        return []
    have = ctx.tool_kind(step.tool)
    if have == kind:
        return []
    choices = ctx.tools_of_kind(kind)
    words = [_short(t) for t in choices] if kind == "roller" else list(choices)
    written = _short(step.tool) if kind == "roller" else step.tool
    what = {"roller": "a roller", "sponge": "a sponge", "spray": "a spray gun"}[kind]
    if have is None:
        why = f"unknown tool {written!r}"
    else:
        why = f"{step.tool} is not {what}"
    return [
        _diag(
            step,
            "tool",
            f"{why}; {step.step} needs {what}: {', '.join(words) or '(none in this cell)'}"
            f"{did_you_mean(written, words)}",
        )
    ]


def _check_values(step: Step, ctx: PlanContext, upper: str) -> list[Diagnostic]:
    out: list[Diagnostic] = []
    if step.tilt_deg is not None and step.tilt_deg > MAX_TILT_DEG:
        out.append(_diag(step, "tilt", f"tilt {format_number(step.tilt_deg)} deg is more than "
                                       f"{format_number(MAX_TILT_DEG)} deg off the template's direction"))
    rule = ctx.uppers.get(upper)
    tool = step.tool or ""
    if step.step in ("brush", "polish") and tool in ctx.rollers:
        r = ctx.rollers[tool]
        lo, hi = r.speed_rpm
        if step.speed_rpm is not None and not lo <= step.speed_rpm <= hi:
            out.append(
                _diag(
                    step,
                    "speed",
                    f"speed {format_number(step.speed_rpm)} rpm is outside {tool}'s range "
                    f"{format_number(lo)}-{format_number(hi)} rpm",
                )
            )
        if step.force_n is not None and step.force_n > r.max_force_n:
            out.append(
                _diag(
                    step,
                    "force",
                    f"force {format_number(step.force_n)} N is over {tool}'s limit of {format_number(r.max_force_n)} N",
                )
            )
        if step.wax is not None and step.wax not in r.waxes:
            out.append(
                _diag(
                    step,
                    "wax",
                    f"wax {step.wax!r} is not fed on {tool}; it carries "
                    f"{', '.join(r.waxes) or 'no wax'}{did_you_mean(step.wax, r.waxes)}",
                )
            )
        elif step.wax is not None and rule is not None and rule.waxes is not None and step.wax not in rule.waxes:
            out.append(
                _diag(
                    step,
                    "wax",
                    f"wax {step.wax!r} is not for a {upper} upper; it takes "
                    f"{', '.join(sorted(rule.waxes)) or 'no wax'}",
                )
            )
    if step.step == "cream" and tool in ctx.sponges:
        s = ctx.sponges[tool]
        if step.amount_ml is not None:
            stroke = step.amount_ml / s.dose_ml_per_mm
            if stroke > s.max_stroke_mm:
                out.append(
                    _diag(
                        step,
                        "amount",
                        f"amount {format_number(step.amount_ml)} ml needs a "
                        f"{stroke:.4g} mm stroke of the dosage cylinder; its stroke is at most "
                        f"{format_number(s.max_stroke_mm)} mm ({s.max_amount_ml:.4g} ml)",
                    )
                )
        if step.cream is not None and step.cream not in s.creams:
            out.append(
                _diag(
                    step,
                    "cream",
                    f"cream {step.cream!r} is not in {tool}; it holds "
                    f"{', '.join(s.creams) or 'none'}{did_you_mean(step.cream, s.creams)}",
                )
            )
        if step.force_n is not None and step.force_n > s.max_force_n:
            out.append(
                _diag(
                    step,
                    "force",
                    f"force {format_number(step.force_n)} N is over {tool}'s limit of {format_number(s.max_force_n)} N",
                )
            )
    if step.step == "spray" and tool in ctx.spray_guns and step.solvent is not None:
        g = ctx.spray_guns[tool]
        if step.solvent not in g.solvents:
            out.append(
                _diag(
                    step,
                    "solvent",
                    f"solvent {step.solvent!r} is not in {tool}; it holds "
                    f"{', '.join(g.solvents) or 'none'}{did_you_mean(step.solvent, g.solvents)}",
                )
            )
        elif rule is not None and rule.solvents is not None and step.solvent not in rule.solvents:
            out.append(
                _diag(
                    step,
                    "solvent",
                    f"solvent {step.solvent!r} is not for a {upper} upper; it takes {', '.join(sorted(rule.solvents))}",
                )
            )
    return out


def _check_paths(step: Step, known: frozenset[str]) -> list[Diagnostic]:
    out: list[Diagnostic] = []
    for name in step.paths:
        if name == ALL_PATHS or name in known:
            continue
        if known:
            msg = (
                f"unknown path {name!r}; the cell's shoe models have the templates {', '.join(sorted(known))}"
                f"{did_you_mean(name, known)}"
            )
        else:
            msg = f"unknown path {name!r}: the cell has no shoe model with templates (config/shoes/*.toml)"
        out.append(_diag(step, f"path:{name}", msg))
    return out


def check_plan(plan: Plan, ctx: PlanContext) -> list[Diagnostic]:
    """Every diagnostic for one plan, in step order."""
    out: list[Diagnostic] = []
    rule = ctx.uppers.get(plan.upper)
    if rule is None:
        span = plan.upper_span
        line, col, length = (span.line, span.col, span.length) if span else (plan.line, plan.col, 1)
        out.append(
            Diagnostic(
                plan.file,
                line,
                col,
                f"unknown upper {plan.upper!r}; the uppers are "
                f"{', '.join(sorted(ctx.uppers))}{did_you_mean(plan.upper, ctx.uppers)}",
                length=length,
            )
        )
    known = ctx.all_templates
    wet: Step | None = None
    for step in plan.steps:
        spec = STEPS[step.step]
        if rule is not None and step.step in rule.forbid:
            why = f": {rule.reason}" if rule.reason else ""
            out.append(_diag(step, None, f"no {step.step} on a {plan.upper} upper{why}"))
        out.extend(_check_tool(step, ctx))
        out.extend(_check_values(step, ctx, plan.upper))
        out.extend(_check_paths(step, known))
        if spec.needs_dry_shoe and wet is not None:
            out.append(
                _diag(
                    step,
                    None,
                    f"{step.step} on a wet shoe: the {wet.step} on line {wet.line} needs a "
                    f"dry step before the next brush or polish",
                )
            )
        if spec.wets:
            wet = step
        elif step.step == "dry":
            if wet is None:
                out.append(_diag(step, None, "nothing is wet here: this dry only holds a storage", "warning"))
            wet = None
    if wet is not None:
        out.append(_diag(wet, None, f"the plan ends with the shoe wet from this {wet.step}; add a dry step", "warning"))
    return out


def check(plans: Iterable[Plan], ctx: PlanContext) -> list[Diagnostic]:
    """Every diagnostic for `plans` against the cell in `ctx`, sorted by place."""
    out: list[Diagnostic] = []
    for p in plans:
        out.extend(check_plan(p, ctx))
    return sorted_diagnostics(dict.fromkeys(out))


def load_plan_text(
    text: str,
    ctx: PlanContext,
    filename: str = "<plan>",
    library: Library = None,
    name: str | None = None,
    limits: ParseLimits | None = None,
) -> Plan:
    """Parse and check one plan (an order's `plan_text`); raise with every diagnostic.

    The text holds one plan, or several and `name` picks one (the others may serve as
    includes). Raises `PlanSyntaxError` or `PlanCheckError`; warnings do not raise.
    """
    result = parse_partial(text, filename, library, limits)
    diags = list(result.diagnostics)
    diags.extend(check(result.plans, ctx))
    errors = [d for d in diags if d.is_error]
    if result.errors:
        raise PlanSyntaxError(errors)
    if errors:
        raise PlanCheckError(errors)
    plans: Mapping[str, Plan] = {p.name: p for p in result.plans}
    if name is not None:
        if name not in plans:
            raise PlanCheckError(
                [
                    Diagnostic(
                        filename,
                        1,
                        1,
                        f"no plan {name!r} in this text; it holds {', '.join(plans) or 'no plan'}",
                    )
                ]
            )
        return plans[name]
    if len(plans) != 1:
        held = f"the plans {', '.join(plans)}" if plans else "no plan"
        raise PlanCheckError([Diagnostic(filename, 1, 1, f"expected exactly one plan; the text holds {held}")])
    return next(iter(plans.values()))
