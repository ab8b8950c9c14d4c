"""Compiling a plan for one shoe: typed steps for its model, then the cell's work.

`plan_for_model` expands `paths=all` and checks every path against that shoe model's
templates. `compile_work` turns the plan into the ordered actions of `work.py`:

    take from transfer
    cream:   cream_dose (stroke = amount / dose_ml_per_mm), sponge on, run each path, sponge off
    brush,
    polish:  roller_speed, wax_feed (when a wax is named), suction on, run each path, suction off
    spray:   spray on, run each path, spray off
    dry:     put into a storage, dry (max wait = duration x drying_max_wait_factor), take it out
    put on transfer

A run's pressing depth is force / compliance of its tool (rollers: about 2.1 N/mm); a
cream step without a force presses the sponge's configured `depth_mm`; spraying does
not touch the shoe (depth 0). Rollers keep the speed they were given: the next
brushing step sets its own.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import replace
from typing import Any

from plant_bridge.plans.checker import check_plan
from plant_bridge.plans.context import PlanContext
from plant_bridge.plans.errors import Diagnostic, PlanCheckError, PlanCompileError
from plant_bridge.plans.model import Plan, Step
from plant_bridge.plans.work import (
    Action,
    CreamDose,
    Dry,
    Put,
    RollerSpeed,
    Run,
    ShoeWork,
    Sponge,
    Spray,
    Suction,
    Take,
    WaxFeed,
)
from twin.cell import Cell
from twin.optimiser.tasks import default_tilt_deg

__all__ = ["SIDES", "RAPID_NAME_MAX", "module_name", "plan_for_model", "compile_work", "step_tilt_deg"]

SIDES = ("left", "right")
RAPID_NAME_MAX = 32  # RAPID identifiers: letters, digits, underscore, a letter first, at most 32


def module_name(shoe_id: str, step_index: int, path: str) -> str:
    """A RAPID module name for one path of one step of one shoe, unique by a short hash.

    `<shoe_id>_<step_index>_<path>` with every other character made `_`, a leading `M`
    if it does not start with a letter, cut to leave room for `_` and 6 hex digits of
    the sha256 of the unsanitised triple (so `A-1` and `A_1` do not collide).
    """
    raw = f"{shoe_id}_{step_index}_{path}"
    base = re.sub(r"[^A-Za-z0-9_]", "_", raw)
    if not base[:1].isascii() or not base[:1].isalpha():
        base = "M" + base
    digest = hashlib.sha256(f"{shoe_id}\0{step_index}\0{path}".encode()).hexdigest()[:6]
    return f"{base[: RAPID_NAME_MAX - 7]}_{digest}"


def step_tilt_deg(cell: Cell, step: Step) -> float:
    """[deg] how far the tool may turn off the template's axis on a contact step: `tilt=`, else the tool default."""
    if step.tilt_deg is not None:
        return float(step.tilt_deg)
    return default_tilt_deg(cell, str(step.tool))


def _where(plan: Plan, step: Step, what: str) -> tuple[str, int, int, int]:
    return step.where(what) if step.line or step.origin else (plan.file, plan.line, plan.col, 1)


def plan_for_model(plan: Plan, ctx: PlanContext, model: str) -> Plan:
    """The plan with `all` expanded to the model's templates; every path must be one of them."""
    if model not in ctx.shoe_models:
        known = ", ".join(sorted(ctx.shoe_models)) or "(none)"
        raise PlanCompileError(
            [
                Diagnostic(
                    plan.file,
                    plan.line or 1,
                    plan.col or 1,
                    f"unknown shoe model {model!r}; the cell knows {known}",
                )
            ]
        )
    templates = ctx.shoe_models[model]
    diags: list[Diagnostic] = []
    steps: list[Step] = []
    for step in plan.steps:
        if not step.contact:
            steps.append(step)
            continue
        if step.all_paths:
            if not templates:
                f, ln, c, n = _where(plan, step, "paths")
                diags.append(Diagnostic(f, ln, c, f"shoe model {model!r} has no templates for paths=all", length=n))
            steps.append(replace(step, paths=tuple(templates)))
            continue
        for name in step.paths:
            if name not in templates:
                f, ln, c, n = _where(plan, step, f"path:{name}")
                diags.append(
                    Diagnostic(
                        f,
                        ln,
                        c,
                        f"shoe model {model!r} has no path {name!r}; its templates are "
                        f"{', '.join(templates) or '(none)'}",
                        length=n,
                    )
                )
        steps.append(step)
    if diags:
        raise PlanCompileError(diags)
    return replace(plan, steps=tuple(steps))


def _contact(step: Step, index: int, shoe_id: str, ctx: PlanContext, colour: str | None) -> list[Action]:
    tool = step.tool or ""
    trace: dict[str, Any] = {"step_index": index, "step": step.step, "line": step.where()[1] or None}
    before: list[Action] = []
    after: list[Action] = []
    if step.step == "cream":
        s = ctx.sponges[tool]
        amount = float(step.amount_ml or 0.0)
        stroke = amount / s.dose_ml_per_mm
        if stroke > s.max_stroke_mm:
            f, ln, c, n = step.where("amount")
            raise PlanCompileError(
                [
                    Diagnostic(
                        f,
                        ln,
                        c,
                        f"amount {amount} ml needs a {stroke:.4g} mm stroke; the "
                        f"dosage cylinder's stroke is at most {s.max_stroke_mm} mm",
                        length=n,
                    )
                ]
            )
        cream = step.cream or (colour if colour in s.creams else None)
        cream = cream or ("neutral" if "neutral" in s.creams else (s.creams[0] if s.creams else "neutral"))
        depth = step.force_n / s.compliance_n_per_mm if step.force_n is not None else s.depth_mm
        before = [
            CreamDose(cream=cream, amount_ml=amount, stroke_mm=stroke, **trace),
            Sponge(on=True, **trace),
        ]
        after = [Sponge(on=False, **trace)]
    elif step.step in ("brush", "polish"):
        r = ctx.rollers[tool]
        depth = float(step.force_n or 0.0) / r.compliance_n_per_mm
        before = [RollerSpeed(tool=tool, speed_rpm=float(step.speed_rpm or 0.0), **trace)]
        if step.wax is not None:
            before.append(WaxFeed(tool=tool, wax=step.wax, feed_mm=r.wax_feed_mm, **trace))
        before.append(Suction(on=True, **trace))
        after = [Suction(on=False, **trace)]
    else:  # spray
        depth = 0.0
        before = [Spray(solvent=step.solvent or "", on=True, **trace)]
        after = [Spray(solvent=step.solvent or "", on=False, **trace)]
    runs: list[Action] = [
        Run(module=module_name(shoe_id, index, p), tool=tool, path=p, depth_mm=depth, **trace) for p in step.paths
    ]
    return [*before, *runs, *after]


def compile_work(
    plan: Plan, ctx: PlanContext, model: str, side: str, shoe_id: str, colour: str | None = None
) -> ShoeWork:
    """The cell's work for one shoe of `model` on `side`, in order.

    The plan is checked against `ctx` first (`PlanCheckError`), then its paths against
    the model (`PlanCompileError`). A cream step without `cream=` uses the shoe's
    `colour` when the sponge holds that cream, else `neutral`.
    """
    errors = [d for d in check_plan(plan, ctx) if d.is_error]
    if errors:
        raise PlanCheckError(errors)
    if side not in SIDES:
        raise PlanCompileError(
            [Diagnostic(plan.file, plan.line or 1, plan.col or 1, f"side must be left or right, not {side!r}")]
        )
    if not shoe_id:
        raise PlanCompileError([Diagnostic(plan.file, plan.line or 1, plan.col or 1, "empty shoe id")])
    typed = plan_for_model(plan, ctx, model)
    actions: list[Action] = [Take(source="transfer", line=plan.line or None)]
    slot = 0
    for i, step in enumerate(typed.steps):
        line = step.where()[1] or None
        if step.step == "dry":
            duration = float(step.duration_s or 0.0)
            actions += [
                Put(target="storage", slot=slot, step_index=i, step="dry", line=line),
                Dry(
                    duration_s=duration,
                    max_wait_s=duration * ctx.drying_max_wait_factor,
                    slot=slot,
                    step_index=i,
                    step="dry",
                    line=line,
                ),
                Take(source="storage", slot=slot, step_index=i, step="dry", line=line),
            ]
            slot += 1
        else:
            actions += _contact(step, i, shoe_id, ctx, colour)
    actions.append(Put(target="transfer", line=plan.line or None))
    return ShoeWork(shoe_id, model, side, plan.name, plan.content_hash, plan.upper, tuple(actions))
