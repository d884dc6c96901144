"""The cell's accuracy target (cell.json accuracy_target): validated and kept by the cell format, and
judged the same way by the CLI, the Verify light and the report, on pass and on fail."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from calib.cell import load_cell, save_cell
from calib.cli import main
from calib.errors import CellError
from calib.identify import accuracy_target, cell_verdict, verdict
from calib.report import build_report


def _set_target(cell: Path, target: dict[str, Any] | None) -> None:
    config = json.loads((cell / "cell.json").read_text())
    config.pop("accuracy_target", None)
    if target is not None:
        config["accuracy_target"] = target
    (cell / "cell.json").write_text(json.dumps(config))


@pytest.fixture(scope="module")
def identified(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("target")
    cell = tmp / "cell"
    assert main(["simulate", "--robot", "puma560", "--poses", "14", "--verify", "6", "--candidates", "0",
                 "--seed", "2", "--out", str(cell)]) == 0
    assert main(["identify", str(cell), "--out", str(tmp / "r.json")]) == 0
    return cell, json.loads((tmp / "r.json").read_text())


@pytest.mark.parametrize(("factor", "level", "rule", "word"), [
    (2.0, "good", "the accuracy target is met", "Pass"),
    (0.5, "poor", "the accuracy target is missed", "Fail"),
])
def test_cli_light_and_report_agree_on_the_target(identified: tuple[Path, dict[str, Any]], tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str], factor: float, level: str,
                                                  rule: str, word: str) -> None:
    from app.state import Session
    from app.status import step_statuses
    from app.steps import step_number

    cell, result = identified
    after = result["verification"]["after"]["position_rms_m"]
    target = factor * after
    _set_target(cell, {"position_m": target})
    capsys.readouterr()
    assert main(["identify", str(cell), "--out", str(tmp_path / "r.json")]) == 0
    printed = capsys.readouterr().out
    rerun = json.loads((tmp_path / "r.json").read_text())
    v = cell_verdict(rerun, load_cell(cell).config)
    assert (v.level, v.rule) == (level, rule)
    assert v.headline.startswith(f"{word}: ") and f"{target * 1e3:.3f} mm accuracy target" in v.headline
    assert f"verdict: {level} ({rule}): {v.text()}" in printed

    light = step_statuses(Session(cell, workspace=tmp_path / "ws"))[step_number("Verify")]
    assert light.level == v.light and light.text.startswith(f"{level.capitalize()} ({rule}). {word}: ")

    html = build_report(cell)
    assert f"verdict-{level}" in html and f"{word}: " in html and "accuracy target" in html

    # --target-mm replaces the cell's target: the other way round.
    other_mm = (after / factor) * 1e3
    assert main(["identify", str(cell), "--out", str(tmp_path / "r2.json"),
                 "--no-record", "--target-mm", repr(other_mm)]) == 0
    flipped = "missed" if level == "good" else "met"
    assert f"(the accuracy target is {flipped})" in capsys.readouterr().out
    _set_target(cell, None)


def test_the_orientation_target_is_judged_on_a_pose_cell(identified: tuple[Path, dict[str, Any]]) -> None:
    _, result = identified
    after = result["verification"]["after"]
    assert after["orientation_rms_rad"] is not None
    loose = {"accuracy_target": {"position_m": 2 * after["position_rms_m"]}}
    assert cell_verdict(result, loose).rule == "the accuracy target is met"
    tight = {"accuracy_target": {**loose["accuracy_target"], "orientation_rad": after["orientation_rms_rad"] / 2}}
    v = cell_verdict(result, tight)
    assert v.rule == "the accuracy target is missed" and "orientation RMS" in v.headline
    assert accuracy_target(tight) == (2 * after["position_rms_m"], after["orientation_rms_rad"] / 2)
    # no orientation figures (a position cell): only the position is judged
    no_rotation = json.loads(json.dumps(result))
    no_rotation["verification"]["after"]["orientation_rms_rad"] = None
    assert cell_verdict(no_rotation, tight).rule == "the accuracy target is met"
    assert cell_verdict(result, {}) == verdict(result)


@pytest.mark.parametrize(("target", "message"), [
    ("0.2 mm", "accuracy_target must be an object"),
    ({}, "accuracy_target.position_m is missing"),
    ({"position_m": "0.2mm"}, "accuracy_target.position_m is '0.2mm'"),
    ({"position_m": True}, "accuracy_target.position_m is True"),
    ({"position_m": -1e-4}, "accuracy_target.position_m is -0.0001"),
    ({"position_m": 2e-4, "orientation_rad": 10.0}, "accuracy_target.orientation_rad is 10.0"),
    ({"position_mm": 0.2}, "unknown key(s) 'position_mm'"),
])
def test_a_bad_target_names_the_file_and_key(identified: tuple[Path, dict[str, Any]], tmp_path: Path,
                                             target: Any, message: str) -> None:
    cell = save_cell(load_cell(identified[0]), tmp_path / "cell")
    assert cell.path is not None
    _set_target(cell.path, target)
    with pytest.raises(CellError, match="cell.json") as err:
        load_cell(cell.path)
    assert message in str(err.value)
    with pytest.raises(CellError, match="accuracy_target"):
        cell.replace(config={**cell.config, "accuracy_target": target})


def test_the_target_survives_a_save(identified: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    cell = load_cell(identified[0])
    target = {"position_m": 2e-4, "orientation_rad": 1e-3}
    saved = save_cell(cell.replace(config={**cell.config, "accuracy_target": target}), tmp_path / "cell")
    assert load_cell(tmp_path / "cell").config["accuracy_target"] == target == saved.config["accuracy_target"]


def test_the_workbench_sets_the_target_in_cell_json(identified: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    """Session.set_accuracy_target (the Verify step's input) rewrites only that key of cell.json, and the
    Verify light follows; a bad value changes nothing."""
    from app.state import Session
    from app.status import step_statuses
    from app.steps import step_number

    cell, result = identified
    session = Session(cell, workspace=tmp_path / "ws")
    before = json.loads((cell / "cell.json").read_text())
    assert "latest_identification" in before and "accuracy_target" not in before
    after = result["verification"]["after"]["position_rms_m"]
    session.set_accuracy_target(after / 2)
    saved = json.loads((cell / "cell.json").read_text())
    assert saved == {**before, "accuracy_target": {"position_m": after / 2}}
    assert session.cell.config == saved
    assert step_statuses(session)[step_number("Verify")].text.startswith("Poor (the accuracy target is missed). Fail: ")
    with pytest.raises(CellError, match="accuracy_target.position_m"):
        session.set_accuracy_target(-1.0)
    assert json.loads((cell / "cell.json").read_text()) == saved and session.cell.config == saved
    session.set_accuracy_target(None)
    assert json.loads((cell / "cell.json").read_text()) == before
    assert "accuracy target" not in step_statuses(session)[step_number("Verify")].text
