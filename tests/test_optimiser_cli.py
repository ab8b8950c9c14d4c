"""`finishing-cell optimise`: report.json exactly as CONTRACT.md section 6, the .mod files, errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from plant_bridge.cli import main
from twin.cell import load_cell
from twin.optimiser import check_report
from twin.rapid import read_module
from twin.rapid_syntax import check_module
from twin.robot import load_robot

POINT_KEYS = {"target", "normal", "axis", "joints", "tcp", "contact_depth_mm"}  # CONTRACT.md section 6
PATH_KEYS = {"path", "tool", "feasible", "reason", "joint_travel", "min_clearance", "min_manipulability", "points",
             "tolerance_deg", "depth_mm"}


def test_tool_path_pairs_write_the_contract_report_and_modules(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    code = main(["optimise", "--model", "oxford", "--size", "41.5", "--side", "left", "--tool-paths",
                 "hard-brush:toe@40,spray-gun:heel", "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads(captured.out)
    assert summary["feasible"] is True and len(summary["modules"]) == 2
    report = json.loads((out / "report.json").read_text())
    assert report["robot"] == "irb2400-16"
    assert report["shoe_in_flange"] == {"position": [0.0, 0.0, 0.14], "quaternion": [0.0, 1.0, 0.0, 0.0]}
    assert [p["path"] for p in report["paths"]] == ["toe", "heel"]
    for p in report["paths"]:
        assert PATH_KEYS <= set(p) and p["feasible"] is True and p["reason"] is None
        assert all(set(pt) == POINT_KEYS and set(pt["tcp"]) == {"position", "quaternion"} for pt in p["points"])
        assert all(len(pt["joints"]) == 6 and len(pt["tcp"]["quaternion"]) == 4 for pt in p["points"])
        assert p["min_clearance"] > 0 and p["joint_travel"] > 0 and p["min_manipulability"] > 0
    robot = load_robot(load_cell())
    assert check_report(report, robot) == []
    mods = sorted(out.glob("*.mod"))
    assert [m.name for m in mods] == sorted(Path(m).name for m in summary["modules"])
    # the tools' PERS tooldata come as a system module beside them; the path modules need it loaded
    system = [check_module((out / "cell_tools.sys").read_text())]
    for m in mods:
        assert read_module(m.read_text(), robot, loaded=system).name == m.stem


def test_a_library_plan_runs_and_infeasible_paths_exit_3_with_reasons(tmp_path: Path, capsys) -> None:
    code = main(["optimise", "--model", "oxford", "--size", "42", "--plan", "classic-gloss", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    report = json.loads((tmp_path / "report.json").read_text())
    paths = [(p["tool"], p["path"]) for p in report["paths"]]
    assert paths[:2] == [("sponge", "toe"), ("sponge", "quarter")]
    assert len(paths) == 2 + 2 + 4 + 1  # cream, brush, spray all, polish
    bad = [p for p in report["paths"] if not p["feasible"]]
    assert code == (3 if bad else 0)
    if bad:
        assert captured.err.count("\n") == 1 and captured.err.startswith("finishing-cell: error: ")
        assert all(p["reason"] and "suggestion:" in p["reason"] for p in bad)
    assert "INFEASIBLE" in captured.out or not bad
    assert len(list(tmp_path.glob("*.mod"))) == len(paths) - len(bad)


@pytest.mark.parametrize("argv, message", [
    (["--size", "49", "--plan", "classic-gloss"], "shoe size '49' is not valid"),
    (["--size", "42", "--plan", "no-such-plan"], "no such file, nor a library plan"),
    (["--size", "42", "--tool-paths", "hard-brush:nose"], "no template 'nose'"),
    (["--size", "42", "--tool-paths", "hammer:toe"], "unknown tool 'hammer'"),
    (["--size", "42"], "--plan is required"),
])
def test_bad_input_is_one_line_on_stderr(tmp_path: Path, capsys, argv: list[str], message: str) -> None:
    code = main(["optimise", "--model", "oxford", "--out", str(tmp_path), *argv])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("finishing-cell: error: ") and err.count("\n") == 1 and message in err
    assert not (tmp_path / "report.json").exists()
