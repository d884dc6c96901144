"""One verdict on a result: each rule decides where it should, and the CLI, the Verify light and the
report give the same one."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from calib.cell import load_cell
from calib.cli import main
from calib.identify import calibrate_cell, run_to_json, verdict
from calib.report import build_report

DATASETS = Path(__file__).resolve().parents[1] / "datasets"


@pytest.fixture(scope="module")
def good() -> dict[str, Any]:
    """The shipped PUMA cell (declared noise, 30 calibration and 10 verification rows), complete CPC."""
    cell = load_cell(DATASETS / "puma560-sim")
    return run_to_json(calibrate_cell(cell, cross_validation="always", prior_strengths=(None,)))


def _edit(result: dict[str, Any], **changes: Any) -> dict[str, Any]:
    out = copy.deepcopy(result)
    for path, value in changes.items():
        *keys, last = path.split("__")
        node = out
        for k in keys:
            node = node[k]
        node[last] = value
    return out


def test_a_fit_at_the_declared_noise_level_is_good(good: dict[str, Any]) -> None:
    v = verdict(good)
    assert (v.level, v.light, v.rule, v.evidence) == ("good", "green", "at the noise level", "verification")
    assert v.floor_position_m == pytest.approx(good["noise"]["position_m"] * 3**0.5)
    assert v.held_out_position_m == good["verification"]["after"]["position_rms_m"]
    assert "Good calibration" in v.headline and v.next_step == ""


@pytest.mark.parametrize(("changes", "level", "rule"), [
    ({"converged": False}, "poor", "the fit did not converge"),
    ({"verification__after__position_rms_m": 9e-3}, "poor", "calibration did not reduce the held-out error"),
    ({"verification__after__position_rms_m": 0.5e-3}, "poor", "far above the noise level"),
    ({"verification__after__position_rms_m": 0.2e-3}, "fair", "above the noise level"),
    ({"outliers": [{"id": "cal0003", "chi2": 40.0, "threshold": 22.5}]}, "fair", "outlier rows"),
])
def test_each_rule_decides(good: dict[str, Any], changes: dict[str, Any], level: str, rule: str) -> None:
    v = verdict(_edit(good, **changes))
    assert (v.level, v.rule) == (level, rule), v.text()
    assert v.next_step  # a verdict short of good says what to do


def test_most_rows_flagged_is_a_wrong_model(good: dict[str, Any]) -> None:
    flagged = [{"id": f"cal{k:04d}", "chi2": 50.0, "threshold": 22.5} for k in range(20)]
    v = verdict(_edit(good, flagged_rows=flagged, outliers=[]))
    assert (v.level, v.rule) == ("poor", "most rows disagree with the model")
    assert "20 of 30" in v.headline


def test_an_accuracy_target_decides_pass_or_fail(good: dict[str, Any]) -> None:
    after = good["verification"]["after"]["position_rms_m"]
    assert verdict(good, target_position_m=2 * after).rule == "the accuracy target is met"
    missed = verdict(good, target_position_m=after / 2)
    assert (missed.level, missed.rule) == ("poor", "the accuracy target is missed")


def test_few_held_out_rows_cannot_make_green_on_their_own(good: dict[str, Any]) -> None:
    few = _edit(good, verification__n=6)
    del few["cross_validation"]
    v = verdict(few)
    assert (v.level, v.rule) == ("fair", "too few held-out rows")
    backed = verdict(_edit(good, verification__n=6))  # cross-validation backs the 6 rows
    assert backed.level == "good" and "cross-validation over the calibration rows agrees" in backed.headline


def test_few_held_out_rows_with_cross_validation_above_the_noise_are_amber(good: dict[str, Any]) -> None:
    few = _edit(good, verification__n=6)
    floor = verdict(good).floor_position_m
    assert floor is not None
    used = next(r for r in few["cross_validation"]["results"] if (r.get("label") or r.get("subset")) == "complete")
    used["held_out"]["position_rms_m"] = 2.5 * floor
    v = verdict(few)
    assert (v.level, v.rule) == ("fair", "too few held-out rows"), v.text()
    assert "cross-validation over the calibration rows predicts" in v.headline and v.next_step


def test_no_held_out_rows_at_all_is_unverified(good: dict[str, Any]) -> None:
    bare = _edit(good, verification={"n": 0, "before": None, "after": None})
    del bare["cross_validation"]
    assert (verdict(bare).level, verdict(bare).light) == ("unverified", "amber")
    # Without verification rows, cross-validation is the held-out evidence.
    cv_only = _edit(good, verification={"n": 0, "before": None, "after": None})
    v = verdict(cv_only)
    assert v.evidence == "cross-validation" and v.level == "good"


def test_estimated_noise_alone_cannot_call_a_small_gain_good(good: dict[str, Any]) -> None:
    """With the noise estimated from the residuals, the floor includes the unexplained error: a fit
    'at the noise level' that removed little of the error is not known to be good."""
    after = good["verification"]["after"]["position_rms_m"]
    small_gain = _edit(good, noise__given=False, verification__before__position_rms_m=1.5 * after)
    v = verdict(small_gain)
    assert (v.level, v.rule) == ("fair", "noise estimated, small gain")
    assert "estimated from the residuals" in v.headline and "accuracy target" in v.next_step
    assert verdict(_edit(good, noise__given=False)).level == "good"  # 5.7 -> 0.1 mm: the gain is clear


def test_cross_validation_preferring_another_fit_is_amber(good: dict[str, Any]) -> None:
    rows = good["cross_validation"]["results"]
    complete = next(r for r in rows if r["label"] == "complete")
    worse = _edit(good, cross_validation__recommended="offsets-lengths",
                  cross_validation__recommended_label="offsets-lengths")
    for r in worse["cross_validation"]["results"]:
        if r["label"] == "offsets-lengths":
            r["held_out"]["position_rms_m"] = 0.5 * complete["held_out"]["position_rms_m"]
    v = verdict(worse)
    assert (v.level, v.light, v.rule) == ("fair", "amber", "cross-validation prefers another fit")
    assert "Use the offsets-lengths fit" in v.next_step


@pytest.mark.realdata
@pytest.mark.skipif(not (Path(__file__).resolve().parents[2] / "shared" / "datasets" / "ur10-figaroh" /
                         "calibration.csv").exists(), reason="shared UR10 data set not present")
def test_the_real_ur10_complete_fit_is_amber_with_the_recommendation(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """The issue's case: 4.9 -> 4.6 mm on 6 held-out rows while cross-validation says the complete
    model over-fits. The light was green; the verdict is amber and names the recommended fit."""
    data = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "ur10-figaroh"
    cell = tmp_path / "ur10"
    assert main(["import", "figaroh", str(data / "calibration.csv"), "--urdf", str(data / "urdf" / "ur10_robot.urdf"),
                 "--base-link", "base_link", "--tool-link", "wrist_3_link", "--out", str(cell)]) == 0
    assert main(["identify", str(cell), "--out", str(tmp_path / "r.json")]) == 0
    printed = capsys.readouterr().out
    result = json.loads((tmp_path / "r.json").read_text())
    v = verdict(result)
    assert v.level == "fair" and v.rule == "cross-validation prefers another fit"
    recommended = result["cross_validation"]["recommended_label"]
    assert recommended != "complete" and f"Use the {recommended} fit" in v.next_step
    assert f"verdict: fair (cross-validation prefers another fit): {v.text()}" in printed


def test_cli_light_and_report_give_the_same_verdict(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from app.state import Session
    from app.status import step_statuses
    from app.steps import step_number

    cell = tmp_path / "cell"
    assert main(["simulate", "--robot", "puma560", "--poses", "14", "--verify", "6", "--candidates", "0",
                 "--seed", "2", "--out", str(cell)]) == 0
    assert main(["identify", str(cell), "--params", "offsets-lengths", "--out", str(tmp_path / "r.json")]) == 0
    printed = capsys.readouterr().out
    result = json.loads((tmp_path / "r.json").read_text())
    v = verdict(result)
    assert f"verdict: {v.level} ({v.rule}): {v.text()}" in printed

    session = Session(cell, workspace=tmp_path / "ws")
    status = step_statuses(session)[step_number("Verify")]
    assert status.level == v.light and status.text.startswith(f"{v.level.capitalize()} ({v.rule}).")

    html = build_report(cell)
    assert f"verdict-{v.level}" in html and v.headline.split(":")[0] in html
