"""The plan library in config/plans: every plan loads, checks, compiles; classic-gloss is the contract's."""

from __future__ import annotations

import hashlib

import pytest

from plant_bridge.plans import (
    PlanCheckError,
    PlanContext,
    PlanLibrary,
    PlanSyntaxError,
    UnknownPlan,
    compile_work,
    format_plan,
    parse_text,
)
from tests.contract_texts import CLASSIC_GLOSS as CONTRACT_TEXT
from twin.cell import load_cell

# CONTRACT.md section 4, verbatim.

CELL = load_cell()
CTX = PlanContext.from_cell(CELL).with_shoe_models({"oxford": ("toe", "vamp", "quarter", "heel")})
LIB = PlanLibrary.load(CELL, CTX)
JSON_KEYS = {"step", "tool", "speed_rpm", "force_n", "amount_ml", "wax", "duration_s", "paths"}


def test_the_library_holds_the_required_plans() -> None:
    assert {"classic-gloss", "suede-refresh", "fabric-care", "quick-shine"} <= set(LIB.names())
    assert LIB.names() == sorted(LIB.names()) and len(LIB) == len(LIB.names())
    assert not [d for d in LIB.diagnostics if d.is_error]


def test_classic_gloss_is_the_contracts_text_but_for_the_cream_on_the_vamp() -> None:
    """The library's classic-gloss is the contract's example with one change, said in its comment: the flat
    sponge face cannot follow the vamp's concave instep within the twin's 1 mm, so the cream skips the vamp."""
    text = (CELL.plans_dir / "classic-gloss.plan").read_text(encoding="utf-8")
    cream = "cream   sponge  amount=1.5ml            paths=toe,vamp,quarter"
    assert cream in CONTRACT_TEXT
    assert CONTRACT_TEXT.replace(cream, cream.replace("toe,vamp,quarter", "toe,quarter")) in text
    assert "concave instep" in text
    (contract,) = parse_text(CONTRACT_TEXT)
    mine = LIB.get("classic-gloss")
    assert mine.steps[1:] == contract.steps[1:] and mine.steps[0].paths == ("toe", "quarter")
    assert mine.content_hash != contract.content_hash  # a different plan: its programs are its own


@pytest.mark.parametrize("name", LIB.names())
def test_every_library_plan_checks_compiles_and_prints(name: str) -> None:
    plan = LIB.get(name)
    assert plan.upper in CTX.uppers
    rule = CTX.uppers[plan.upper]
    assert not {s.step for s in plan.steps} & rule.forbid  # e.g. no cream on suede or fabric
    js = plan.to_json()
    assert js["name"] == name and js["upper"] == plan.upper and js["hash"] == plan.content_hash
    assert len(js["steps"]) == len(plan.steps) and all(JSON_KEYS <= set(s) for s in js["steps"])
    assert plan.content_hash == hashlib.sha256(format_plan(plan).encode()).hexdigest()
    assert parse_text(format_plan(plan)) == [plan]
    for side in ("left", "right"):
        work = compile_work(plan, CTX, "oxford", side, f"T-{name}-{side[0].upper()}")
        assert work.plan_hash == plan.content_hash and work.runs


def test_uppers_of_the_extra_plans() -> None:
    assert LIB.get("suede-refresh").upper == "suede"
    assert LIB.get("fabric-care").upper == "fabric"
    quick = LIB.get("quick-shine")
    assert quick.upper == "leather" and [s.step for s in quick.steps] == ["cream", "dry", "polish"]


def test_full_gloss_includes_classic_gloss() -> None:
    full, classic = LIB.get("full-gloss"), LIB.get("classic-gloss")
    assert full.steps[: len(classic.steps)] == classic.steps
    assert all(s.origin is not None and s.origin.plan == "classic-gloss" for s in full.steps[:6])


def test_unknown_plan_lists_the_known_ones() -> None:
    with pytest.raises(UnknownPlan) as e:
        LIB.get("classic-glos")
    assert e.value.known == tuple(LIB.names()) and "classic-gloss" in str(e.value)


def test_plan_text_includes_resolve_to_the_library() -> None:
    p = LIB.load_text("plan mine\n  upper leather\n  include quick-shine\nend\n", CTX, "order-1")
    assert p.steps == LIB.get("quick-shine").steps and p.content_hash != LIB.get("quick-shine").content_hash


def _write(d, name: str, text: str) -> None:
    (d / name).write_text(text, encoding="utf-8")


def test_a_library_directory_with_cross_file_includes(tmp_path) -> None:
    _write(tmp_path, "a.plan", "plan a\n  upper leather\n  include b\nend\n")
    _write(tmp_path, "b.plan", "plan b\n  upper leather\n  dry 1min\nend\n")
    lib = PlanLibrary.load(tmp_path, CTX)
    assert lib.names() == ["a", "b"] and lib.get("a").steps == lib.get("b").steps
    assert lib.get("a").file == str(tmp_path / "a.plan")


def test_a_broken_library_raises_or_keeps_the_sound_plans(tmp_path) -> None:
    _write(tmp_path, "good.plan", "plan good\n  upper leather\n  dry 1min\nend\n")
    _write(tmp_path, "bad.plan", "plan bad\n  upper suede\n  cream sponge amount=1ml paths=toe\n  dry 1min\nend\n")
    with pytest.raises(PlanCheckError) as e:
        PlanLibrary.load(tmp_path, CTX)
    (d,) = e.value.diagnostics
    assert (d.file, d.line, d.col) == (str(tmp_path / "bad.plan"), 3, 3)
    lenient = PlanLibrary.load(tmp_path, CTX, strict=False)
    assert lenient.names() == ["good"] and any(x.is_error for x in lenient.diagnostics)


def test_a_plan_defined_in_two_files_is_an_error(tmp_path) -> None:
    for name in ("one.plan", "two.plan"):
        _write(tmp_path, name, "plan same\n  upper leather\n  dry 1min\nend\n")
    with pytest.raises(PlanSyntaxError, match="also defined in"):
        PlanLibrary.load(tmp_path, CTX)
