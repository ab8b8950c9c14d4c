"""One step line to a typed `Step`: its signature, numbers and units, keys and paths.

What holds for any cell (the language itself) is checked here; what a particular cell
can do is `checker.py`'s business.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from plant_bridge.plans.errors import Diagnostic
from plant_bridge.plans.model import Span, Step
from plant_bridge.plans.syntax import KeyVal, Names, Quantity, StepStmt, Word
from plant_bridge.plans.vocabulary import ALL_PATHS, KEYS, STEPS, UNIT_KINDS, UNITS, tool_name

__all__ = ["build_step", "did_you_mean"]


def did_you_mean(word: str, known: Iterable[str]) -> str:
    """`"; did you mean X?"` when a known word is close to `word`, else ``."""
    known = list(known)
    exact = [k for k in known if k.lower() == word.lower()]
    close = exact or difflib.get_close_matches(word, known, n=1, cutoff=0.6)
    return f"; did you mean {close[0]}?" if close else ""


def _join(words: Iterable[str]) -> str:
    return ", ".join(sorted(words))


# ------------------------------------------------------------------ one step line
@dataclass
class _StepDraft:
    values: dict[str, Any] = field(default_factory=dict)
    spans: list[Span] = field(default_factory=list)
    seen: dict[str, int] = field(default_factory=dict)  # key -> col of its first use


def _quantity(q: Quantity, kind: str, what: str, line: int, file: str) -> tuple[float | None, Diagnostic | None]:
    """The value of `q` in the canonical unit of `kind`, or why it has none."""
    units = UNIT_KINDS[kind]
    shown = "/".join(units) if len(units) > 1 else units[0]
    if not q.unit:
        return None, Diagnostic(
            file,
            line,
            q.col,
            f"a number without its unit: {what} {q.number} needs {shown} (write {q.number}{units[0]})",
            length=len(q.text),
        )
    if q.unit not in UNITS:
        return None, Diagnostic(
            file,
            line,
            q.col + len(q.number),
            f"unknown unit {q.unit!r} in {q.text}; {what} takes {shown}{did_you_mean(q.unit, units)}",
            length=len(q.unit),
        )
    unit_kind, factor = UNITS[q.unit]
    if unit_kind != kind:
        return None, Diagnostic(
            file, line, q.col + len(q.number), f"{what} takes {shown}, not {q.unit}", length=len(q.unit)
        )
    value = float(q.number) * factor
    if not math.isfinite(value) or abs(value) > 1e12:
        return None, Diagnostic(file, line, q.col, f"{q.text} is too large a number", length=len(q.text))
    if value < 0 or (value == 0 and kind != "angle"):
        sign = "0 or more" if kind == "angle" else "positive"
        return None, Diagnostic(file, line, q.col, f"{what} must be {sign}, not {q.text}", length=len(q.text))
    return value, None


def build_step(stmt: StepStmt, line: int, file: str) -> tuple[Step | None, list[Diagnostic]]:
    """A `Step` from one parsed step line, or the reasons it is not one."""
    diags: list[Diagnostic] = []
    word = stmt.word
    spec = STEPS.get(word.text)
    if spec is None:
        return None, [
            Diagnostic(
                file,
                line,
                word.col,
                f"unknown step {word.text!r}; the steps are {_join(STEPS)}{did_you_mean(word.text, STEPS)}",
                length=len(word.text),
            )
        ]
    d = _StepDraft()
    tool: str | None = None
    args = stmt.args
    for i, arg in enumerate(args):
        if isinstance(arg, Word):
            prev = args[i - 1] if i > 0 else None
            if arg.text in UNITS and isinstance(prev, Quantity | KeyVal):
                q = prev if isinstance(prev, Quantity) else prev.value
                if isinstance(q, Quantity) and not q.unit:
                    continue  # reported with the number: "write 10min"
            if spec.tool_kind is None:
                diags.append(
                    Diagnostic(
                        file,
                        line,
                        arg.col,
                        f"{spec.name} takes no tool, not {arg.text!r}",
                        length=len(arg.text),
                    )
                )
            elif tool is not None:
                diags.append(
                    Diagnostic(
                        file,
                        line,
                        arg.col,
                        f"{spec.name} takes one tool; {tool!r} is already given",
                        length=len(arg.text),
                    )
                )
            else:
                tool = arg.text
                d.spans.append(Span("tool", line, arg.col, len(arg.text)))
        elif isinstance(arg, Quantity):
            nxt = args[i + 1] if i + 1 < len(args) else None
            if not arg.unit and isinstance(nxt, Word) and nxt.text in UNITS:
                diags.append(
                    Diagnostic(
                        file,
                        line,
                        arg.col,
                        f"write the unit right after the number: {arg.text}{nxt.text}",
                        length=nxt.end_col - arg.col,
                    )
                )
                d.seen.setdefault("duration", arg.col)
            elif not spec.duration:
                diags.append(
                    Diagnostic(
                        file,
                        line,
                        arg.col,
                        f"{spec.name} takes no bare number; write key=value (e.g. {spec.example})",
                        length=len(arg.text),
                    )
                )
            elif "duration_s" in d.values or "duration" in d.seen:
                diags.append(Diagnostic(file, line, arg.col, f"{spec.name} takes one duration", length=len(arg.text)))
            else:
                d.seen["duration"] = arg.col
                value, err = _quantity(arg, "time", "dry", line, file)
                if err:
                    diags.append(err)
                else:
                    d.values["duration_s"] = value
                    d.spans.append(Span("duration", line, arg.col, len(arg.text)))
        else:
            diags.extend(_keyval(arg, spec.name, spec.keys, d, args[i + 1] if i + 1 < len(args) else None, line, file))
    end = stmt.args[-1] if stmt.args else word
    end_col = end.col + end.length if isinstance(end, KeyVal) else end.end_col
    if spec.tool_required and tool is None:
        diags.append(Diagnostic(file, line, end_col, f"{spec.name} needs a tool after it (e.g. {spec.example})"))
    if spec.duration and "duration" not in d.seen:
        diags.append(Diagnostic(file, line, end_col, f"{spec.name} needs a duration (e.g. {spec.example})"))
    for key in sorted(spec.required - set(d.seen)):
        diags.append(
            Diagnostic(
                file,
                line,
                end_col,
                f"{spec.name} needs {KEYS[key].example.split('=')[0]}=... (e.g. {KEYS[key].example})",
            )
        )
    if diags:
        return None, diags
    return Step(
        step=spec.name,
        tool=tool_name(spec.name, tool),
        line=line,
        col=word.col,
        file=file,
        spans=tuple(d.spans),
        **d.values,
    ), []


def _keyval(
    kv: KeyVal, step: str, allowed: frozenset[str], d: _StepDraft, nxt: object, line: int, file: str
) -> list[Diagnostic]:
    key = kv.key.text
    spec = KEYS.get(key)
    if spec is None:
        close = difflib.get_close_matches(key, sorted(allowed), n=1, cutoff=0.6)
        if close:
            d.seen.setdefault(close[0], kv.col)  # "did you mean speed?" says it all; no "needs speed=" too
        return [
            Diagnostic(
                file,
                line,
                kv.col,
                f"unknown key {key!r}; {step} takes {_join(allowed) or 'no keys'}{did_you_mean(key, allowed or KEYS)}",
                length=len(key),
            )
        ]
    if key not in allowed:
        takes = f"takes {_join(allowed)}" if allowed else "takes no keys"
        return [Diagnostic(file, line, kv.col, f"{step} takes no {key}= ({step} {takes})", length=len(key))]
    if key in d.seen:
        return [
            Diagnostic(file, line, kv.col, f"{key}= is given twice (first at column {d.seen[key]})", length=kv.length)
        ]
    d.seen[key] = kv.col
    v = kv.value
    if spec.kind == "quantity":
        if not isinstance(v, Quantity):
            return [
                Diagnostic(
                    file,
                    line,
                    v.col,
                    f"{key} takes a number with its unit (e.g. {spec.example})",
                    length=v.end_col - v.col,
                )
            ]
        if not v.unit and isinstance(nxt, Word) and nxt.text in UNITS:
            return [
                Diagnostic(
                    file,
                    line,
                    v.col,
                    f"write the unit right after the number: {v.text}{nxt.text}",
                    length=nxt.end_col - v.col,
                )
            ]
        value, err = _quantity(v, spec.unit_kind or "", key, line, file)
        if err:
            return [err]
        d.values[spec.field] = value
        d.spans.append(Span(key, line, kv.col, kv.length))
        return []
    if not isinstance(v, Names):
        return [
            Diagnostic(
                file,
                line,
                v.col,
                f"{key} takes a name, not a number (e.g. {spec.example})",
                length=len(v.text),
            )
        ]
    if spec.kind == "name":
        if len(v.items) > 1:
            return [Diagnostic(file, line, v.items[1].col - 1, f"{key} takes one name", length=kv.length)]
        d.values[spec.field] = v.items[0].text
        d.spans.append(Span(key, line, kv.col, kv.length))
        return []
    diags: list[Diagnostic] = []
    names: list[str] = []
    for w in v.items:
        if w.text in names:
            diags.append(Diagnostic(file, line, w.col, f"path {w.text!r} is listed twice", length=len(w.text)))
            continue
        names.append(w.text)
        d.spans.append(Span(f"path:{w.text}", line, w.col, len(w.text)))
    if ALL_PATHS in names and len(names) > 1:
        w = next(w for w in v.items if w.text == ALL_PATHS)
        diags.append(
            Diagnostic(
                file,
                line,
                w.col,
                "paths=all already means every template; list names or write all alone",
                length=len(w.text),
            )
        )
    d.values["paths"] = tuple(names)
    d.spans.append(Span(key, line, kv.col, kv.length))
    return diags
