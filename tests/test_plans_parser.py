"""The macro-language's grammar and builder: every syntax error class at its exact line and column."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plant_bridge.plans import (
    Diagnostic,
    ParseLimits,
    PlanError,
    PlanSyntaxError,
    parse_bytes,
    parse_file,
    parse_partial,
    parse_text,
)
from tests.contract_texts import CLASSIC_GLOSS as CONTRACT_TEXT


def col_of(text: str, line: int, needle: str, occurrence: int = 1) -> int:
    """1-based column of the `occurrence`-th `needle` on 1-based `line` of `text`."""
    s = text.split("\n")[line - 1]
    i = -1
    for _ in range(occurrence):
        i = s.index(needle, i + 1)
    return i + 1


def wrap(*body: str, name: str = "p", upper: str = "leather") -> str:
    return "\n".join([f"plan {name}", f"  upper {upper}", *body, "end", ""])


def only_error(text: str) -> Diagnostic:
    diags = [d for d in parse_partial(text, "t.plan").diagnostics if d.is_error]
    assert len(diags) == 1, [d.format() for d in diags]
    return diags[0]


# ------------------------------------------------------------------ the contract's example
def test_contract_example_parses_to_its_steps_in_seconds() -> None:
    (plan,) = parse_text(CONTRACT_TEXT, "c.plan")
    assert plan.name == "classic-gloss" and plan.upper == "leather"
    assert [s.step for s in plan.steps] == ["cream", "dry", "brush", "spray", "dry", "polish"]
    cream, dry, brush, spray, _, polish = plan.steps
    assert cream.tool == "sponge" and cream.amount_ml == 1.5 and cream.paths == ("toe", "vamp", "quarter")
    assert dry.duration_s == 600.0
    assert (brush.tool, brush.speed_rpm, brush.wax, brush.force_n) == ("hard-brush", 500.0, "filling", 40.0)
    assert spray.tool == "spray-gun" and spray.solvent == "protective" and spray.paths == ("all",)
    assert (polish.tool, polish.speed_rpm, polish.wax, polish.force_n) == (
        "soft-brush",
        750.0,
        "high-gloss",
        25.0,
    )
    assert [s.line for s in plan.steps] == [3, 4, 5, 6, 7, 8]
    assert all(s.col == 3 for s in plan.steps)


def test_comments_blank_lines_units_and_several_plans() -> None:
    text = (
        "# a library file\n\n"
        "plan a   # first\n  upper leather\n\n  dry 1h  # one hour\n  dry 90s\nend\n"
        "\n\n# second\nplan b\n  upper suede\n  dry 2.5min\nend"  # no final newline
    )
    a, b = parse_text(text)
    assert [s.duration_s for s in a.steps] == [3600.0, 90.0]
    assert b.upper == "suede" and b.steps[0].duration_s == 150.0 and b.steps[0].line == 14


def test_crlf_line_endings_and_bom_are_accepted() -> None:
    text = "\ufeff" + CONTRACT_TEXT.replace("\n", "\r\n")
    assert parse_text(text) == parse_text(CONTRACT_TEXT)


def test_full_roller_name_and_default_tools() -> None:
    text = wrap(
        "  cream amount=1ml paths=toe",
        "  dry 1min",
        "  brush hard-brush speed=500rpm force=1N paths=toe",
        "  spray solvent=gloss paths=all",
        "  dry 1min",
    )
    cream, _, brush, spray, _ = parse_text(text)[0].steps
    assert (cream.tool, brush.tool, spray.tool) == ("sponge", "hard-brush", "spray-gun")


# ------------------------------------------------------------------ grammar errors
@pytest.mark.parametrize(
    ("line", "needle", "fragment"),
    [
        ("  brush hard speed=500rpm @ force=4N paths=toe", "@", "unexpected character '@'"),
        ('  spray solvent="protective" paths=all', '"', "without quotes"),
        ("  brush hard speed=500rpm force=4N paths=toe,vamp,", None, "ends too early"),
        ("  brush upper speed=500rpm", "upper", "keyword 'upper'"),
        ("  = 5", "=", "a line holds plan, upper, include, end or a step"),
        ("  dry 10min = 3", "=", "unexpected '='"),
        ("  dry\x0010min", "\x00", "U+0000"),
    ],
)
def test_grammar_errors_name_line_and_column(line: str, needle: str | None, fragment: str) -> None:
    text = wrap(line)
    d = only_error(text)
    expected_col = col_of(text, 3, needle) if needle else len(line) + 1
    assert (d.file, d.line, d.col) == ("t.plan", 3, expected_col)
    assert fragment in d.message


def test_line_that_ends_early_after_equals() -> None:
    text = wrap("  brush hard speed=")
    d = only_error(text)
    assert (d.line, d.col) == (3, len("  brush hard speed=") + 1)
    assert "a name or a number" in d.message


# ------------------------------------------------------------------ words, numbers and units
@pytest.mark.parametrize(
    ("line", "needle", "fragment"),
    [
        (
            "  bruhs hard speed=500rpm force=4N paths=toe",
            "bruhs",
            "unknown step 'bruhs'; the steps are brush, cream, dry, polish, spray; did you mean brush?",
        ),
        ("  brush hard speed=500rpm force=40 paths=toe", "40", "a number without its unit: force 40 needs N"),
        ("  cream sponge amount=1.5 paths=toe", "1.5", "needs ml (write 1.5ml)"),
        ("  dry 10", "10", "needs s/min/h"),
        ("  dry 10mins", "mins", "unknown unit 'mins' in 10mins"),
        ("  brush hard speed=500N force=4N paths=toe", "N ", "speed takes rpm, not N"),
        ("  dry 10 min", "10", "write the unit right after the number: 10min"),
        ("  brush hard speed=500 rpm force=4N paths=toe", "500", "right after the number: 500rpm"),
        (
            "  brush hard sped=500rpm force=4N paths=toe",
            "sped",
            "unknown key 'sped'; brush takes force, paths, speed, tilt, wax; did you mean speed?",
        ),
        ("  dry 10min wax=filling", "wax", "dry takes no wax="),
        ("  brush hard speed=500rpm speed=550rpm force=4N paths=toe", "speed", "speed= is given twice"),
        ("  brush hard soft speed=500rpm force=4N paths=toe", "soft", "brush takes one tool"),
        ("  dry hard 10min", "hard", "dry takes no tool"),
        ("  dry 10min 5min", "5min", "dry takes one duration"),
        ("  brush hard 10min speed=500rpm force=4N paths=toe", "10min", "takes no bare number"),
        ("  brush hard speed=fast force=4N paths=toe", "fast", "speed takes a number with its unit"),
        ("  brush hard speed=500rpm wax=3ml force=4N paths=toe", "3ml", "wax takes a name, not a number"),
        ("  brush hard speed=500rpm wax=a,b force=4N paths=toe", ",b", "wax takes one name"),
        ("  dry 0min", "0min", "dry must be positive"),
        ("  brush hard speed=500rpm force=-5N paths=toe", "-5N", "force must be positive"),
        ("  cream sponge amount=1ml paths=toe,vamp,toe", "toe", "path 'toe' is listed twice"),
        ("  spray solvent=gloss paths=toe,all", "all", "paths=all already means every template"),
        ("  brush hard speed=500rpm force=99999999999999999999N paths=toe", "9", "too large"),
    ],
)
def test_step_errors_name_line_and_column(line: str, needle: str, fragment: str) -> None:
    text = wrap(line)
    d = only_error(text)
    occurrence = 2 if needle in ("speed", "toe") and line.count(needle) > 1 else 1
    assert (d.line, d.col) == (3, col_of(text, 3, needle, occurrence)), d.format()
    assert fragment in d.message, d.message


@pytest.mark.parametrize(
    ("line", "fragment"),
    [
        ("  brush speed=500rpm force=4N paths=toe", "brush needs a tool after it"),
        ("  brush hard speed=500rpm paths=toe", "brush needs force=..."),
        ("  polish soft force=4N paths=toe", "polish needs speed=..."),
        ("  cream sponge paths=toe", "cream needs amount=..."),
        ("  spray paths=all", "spray needs solvent=..."),
        ("  spray solvent=gloss", "spray needs paths=..."),
        ("  dry", "dry needs a duration"),
    ],
)
def test_missing_parts_are_reported_at_the_end_of_the_line(line: str, fragment: str) -> None:
    d = only_error(wrap(line))
    assert (d.line, d.col) == (3, len(line) + 1)
    assert fragment in d.message


# ------------------------------------------------------------------ block structure
def test_missing_end_at_end_of_file_points_at_the_plan() -> None:
    d = only_error("# x\nplan lonely\n  upper leather\n  dry 1min\n")
    assert (d.line, d.col) == (2, 1) and "plan 'lonely' has no end" in d.message


def test_missing_end_before_next_plan() -> None:
    text = "plan a\n  upper leather\n  dry 1min\nplan b\n  upper leather\n  dry 1min\nend\n"
    result = parse_partial(text, "t.plan")
    (d,) = result.errors
    assert (d.line, d.col) == (1, 1) and "plan 'b' starts on line 4" in d.message
    assert [p.name for p in result.plans] == ["b"]  # the sound plan is still returned


@pytest.mark.parametrize(
    ("text", "line", "col", "fragment"),
    [
        ("end\n", 1, 1, "end without a plan"),
        ("  dry 1min\n", 1, 3, "a step outside a plan"),
        ("upper leather\n", 1, 1, "upper outside a plan"),
        ("plan a\n  upper leather\n  upper suede\n  dry 1min\nend\n", 3, 3, "second upper line"),
        ("plan a\n  dry 1min\nend\n", 1, 1, "has no upper line"),
        ("plan a\n  upper leather\nend\n", 1, 1, "has no steps"),
        (
            "plan a\n upper leather\n dry 1min\nend\nplan a\n upper leather\n dry 2min\nend\n",
            5,
            6,
            "defined twice (first on line 1)",
        ),
        ("plan a extra\n  upper leather\n  dry 1min\nend\n", 1, 8, "unexpected 'extra'"),
    ],
)
def test_structure_errors(text: str, line: int, col: int, fragment: str) -> None:
    d = only_error(text)
    assert (d.line, d.col) == (line, col), d.format()
    assert fragment in d.message


def test_a_broken_line_inside_a_plan_is_reported_once() -> None:
    text = wrap("  dry 1min", "  brush hard speed=500rpm @", "  dry 2min")
    result = parse_partial(text, "t.plan")
    assert [(d.line, d.col) for d in result.errors] == [(4, col_of(text, 4, "@"))]
    assert result.plans == ()  # the plan is not checked on top of its syntax error


def test_several_errors_are_reported_at_once_in_order() -> None:
    text = wrap("  dry 10", "  bruhs", "  brush hard speed=500rpm force=4N paths=toe @", "  dry 5mins")
    with pytest.raises(PlanSyntaxError) as e:
        parse_text(text, "many.plan")
    got = [(d.line, d.col) for d in e.value.diagnostics]
    assert got == [
        (3, col_of(text, 3, "10")),
        (4, 3),
        (5, col_of(text, 5, "@")),
        (6, col_of(text, 6, "mins")),
    ]
    assert str(e.value).startswith("many.plan:3:") and "(and 3 more)" in str(e.value)


# ------------------------------------------------------------------ includes
def test_include_inlines_steps_and_remembers_where() -> None:
    text = "plan base\n  upper leather\n  dry 1min\nend\nplan top\n  upper leather\n  include base\n  dry 2min\nend\n"
    base, top = parse_text(text, "i.plan")
    assert [s.duration_s for s in top.steps] == [60.0, 120.0]
    first = top.steps[0]
    assert first.origin is not None and (first.origin.plan, first.origin.line, first.origin.col) == (
        "base",
        7,
        3,
    )
    assert first.where()[1:3] == (7, 3)  # reported at the include line
    assert top.steps[0] == base.steps[0]  # an included step is the same step


def test_include_of_a_library_plan() -> None:
    (lib,) = parse_text(CONTRACT_TEXT, "c.plan")
    (p,) = parse_text("plan mine\n  upper leather\n  include classic-gloss\nend\n", "m.plan", {"classic-gloss": lib})
    assert p.steps == lib.steps


@pytest.mark.parametrize(
    ("text", "line", "fragment"),
    [
        ("plan a\n  upper leather\n  include nowhere\nend\n", 3, "include of unknown plan 'nowhere'"),
        ("plan a\n  upper leather\n  include a\nend\n", 3, "include cycle: a -> a"),
        (
            "plan a\n upper leather\n include b\nend\nplan b\n upper leather\n include a\nend\n",
            7,
            "include cycle",
        ),
    ],
)
def test_include_errors(text: str, line: int, fragment: str) -> None:
    result = parse_partial(text, "t.plan")
    assert any(d.line == line and fragment in d.message for d in result.errors), [d.format() for d in result.errors]
    assert result.plans == ()


def test_deep_include_nesting_is_an_error_not_a_recursion_error() -> None:
    n = 300
    parts = [f"plan p{i}\n  upper leather\n  include p{i + 1}\nend\n" for i in range(n)]
    parts.append(f"plan p{n}\n  upper leather\n  dry 1min\nend\n")
    result = parse_partial("".join(parts), "deep.plan", limits=ParseLimits(max_diagnostics=1000))
    deep = [d for d in result.errors if "nest deeper than 16" in d.message]
    assert deep and deep[0].line == 3
    names = {p.name for p in result.plans}
    assert f"p{n}" in names and f"p{n - 14}" in names and "p0" not in names


def test_include_explosion_is_bounded() -> None:
    parts = ["plan q0\n  upper leather\n  dry 1s\nend\n"]
    parts += [f"plan q{i}\n  upper leather\n  include q{i - 1}\n  include q{i - 1}\nend\n" for i in range(1, 14)]
    result = parse_partial("".join(parts), "boom.plan")
    assert any("grows past 1000 steps" in d.message for d in result.errors)
    assert all(len(p.steps) <= 1000 for p in result.plans)


# ------------------------------------------------------------------ bytes, size and limits
def test_bytes_that_are_not_utf8_are_an_error_at_their_place() -> None:
    data = b"plan a\n  upper leather\n  dry 1m\xffin\nend\n"
    with pytest.raises(PlanSyntaxError) as e:
        parse_bytes(data, "b.plan")
    (d,) = e.value.diagnostics
    assert (d.line, d.col) == (3, 9) and "0xff" in d.message


def test_size_limits_give_one_error(tmp_path) -> None:
    lim = ParseLimits(max_chars=1000, max_lines=20, max_line_chars=50)
    with pytest.raises(PlanSyntaxError, match="at most 1000"):
        parse_text("#" * 2000, "big.plan", limits=lim)
    with pytest.raises(PlanSyntaxError, match="at most 20"):
        parse_text("\n" * 30, "long.plan", limits=lim)
    text = wrap("  dry 1min" + " " * 60 + "1s")
    d = only_error_with(text, lim)
    assert (d.line, d.col) == (3, 51) and "at most 50" in d.message
    big = tmp_path / "big.plan"
    big.write_bytes(b"#" * 2000)
    with pytest.raises(PlanSyntaxError, match="2000 bytes"):
        parse_file(big, limits=lim)


def only_error_with(text: str, lim: ParseLimits) -> Diagnostic:
    (d,) = parse_partial(text, "t.plan", limits=lim).errors
    return d


def test_too_many_errors_stops_early() -> None:
    result = parse_partial("@\n" * 5000, "junk.plan")
    assert len(result.diagnostics) == 101 and "too many errors" in result.diagnostics[-1].message


def test_unreadable_file_is_a_diagnostic(tmp_path) -> None:
    with pytest.raises(PlanSyntaxError, match="cannot read the file"):
        parse_file(tmp_path / "missing.plan")


# ------------------------------------------------------------------ diagnostics
def test_format_and_caret_line() -> None:
    text = wrap("\tbrush hard speed=500rpm @")
    d = only_error(text)
    shown = d.format_with_caret(text).split("\n")
    assert shown[0] == f"t.plan:3:{d.col}: {d.message}"
    assert shown[1] == "  \tbrush hard speed=500rpm @"
    assert shown[2] == "  \t" + " " * (d.col - 2) + "^"  # the tab stays a tab so the caret lines up
    assert shown[2].index("^") == shown[1].index("@")
    assert Diagnostic("f", 1, 2, "m", "warning").format() == "f:1:2: warning: m"


# ------------------------------------------------------------------ never a traceback
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(st.text(max_size=400))
def test_arbitrary_text_gives_diagnostics_never_a_traceback(text: str) -> None:
    result = parse_partial(text, "fuzz.plan")
    n_lines = text.count("\n") + 1
    for d in result.diagnostics:
        assert 1 <= d.line <= n_lines and d.col >= 1 and d.message
        assert d.format_with_caret(text).startswith(d.format())


@SETTINGS
@given(st.binary(max_size=400))
def test_arbitrary_bytes_give_an_error_never_a_traceback(data: bytes) -> None:
    try:
        parse_bytes(data, "fuzz.plan")
    except PlanError as e:
        assert e.diagnostics  # type: ignore[attr-defined]


WORDS = [
    "plan",
    "upper",
    "end",
    "include",
    "leather",
    "suede",
    "cream",
    "dry",
    "brush",
    "polish",
    "spray",
    "hard",
    "soft",
    "sponge",
    "speed",
    "force",
    "amount",
    "wax",
    "paths",
    "all",
    "toe",
    "=",
    ",",
    "#",
    "x",
    "10min",
    "500rpm",
    "40N",
    "1.5ml",
    "3",
    "-1s",
    "\n",
    "\n",
    "\n",
    "  ",
    "\t",
]


@SETTINGS
@given(st.lists(st.sampled_from(WORDS), max_size=120))
def test_grammar_shaped_noise_never_a_traceback(words: list[str]) -> None:
    text = " ".join(words)
    result = parse_partial(text, "noise.plan")
    for p in result.plans:  # whatever built is a well-formed plan
        assert p.name and p.upper and p.steps


def test_deep_nesting_of_plan_headers_is_an_error() -> None:
    text = "plan a\n" * 20000
    with pytest.raises(PlanSyntaxError) as e:
        parse_text(text, "nest.plan")
    assert all(d.line >= 1 for d in e.value.diagnostics) and len(e.value.diagnostics) <= 101
