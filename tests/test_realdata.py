"""The real UR10 data set (23 camera-measured poses, ../shared/datasets/ur10-figaroh), when present.

Figures to compare with (data set README): base and tool fitted to the nominal URDF leave about
3.5 mm and 0.6 degrees RMS in-sample; a peer tool's (FIGAROH) leave-one-out figures are 4.18 mm / 0.64
degrees (nominal with base and tool) and 4.14 mm / 0.515 degrees (complete), most of the in-sample gain
of the complete model being over-fitting. Issue 9's floor: the recommended fit beats FIGAROH's complete
calibration on both leave-one-out figures by at least 5 %: at most 3.93 mm and 0.489 degrees.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calib.cell import load_cell
from calib.cli import main
from calib.identify import CalibrationRun, calibrate_cell, run_to_json

DATA = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "ur10-figaroh"
pytestmark = [pytest.mark.realdata,
              pytest.mark.skipif(not (DATA / "calibration.csv").exists(), reason="shared UR10 data set not present")]

FIGAROH_LOO_M, FIGAROH_LOO_DEG = 4.14e-3, 0.515


@pytest.fixture(scope="module")
def ur10_cell(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ur10") / "cell"
    rc = main(["import", "figaroh", str(DATA / "calibration.csv"), "--urdf", str(DATA / "urdf" / "ur10_robot.urdf"),
               "--base-link", "base_link", "--tool-link", "wrist_3_link", "--verify-fraction", "0", "--out", str(out)])
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def ur10_run(ur10_cell: Path) -> CalibrationRun:
    # Every row is a calibration row and the cell declares no noise: leave-one-out over all 23 rows,
    # the noise estimated from the residuals (in each fold from its 22 training rows).
    return calibrate_cell(load_cell(ur10_cell), subset="auto", cross_validation="always")


def test_leave_one_out_on_the_real_ur10(ur10_run: CalibrationRun) -> None:
    run = ur10_run
    by_label = {cv.label: cv for cv in run.cross_validation}
    bt = by_label["base-tool"]
    assert bt.folds == 23 and bt.n_parameters == 12
    # In-sample base + tool: the data set's own figure (about 3.5 mm, 0.6 deg).
    assert bt.in_sample_position_rms_m == pytest.approx(3.5e-3, abs=0.3e-3)
    assert np.rad2deg(bt.in_sample_orientation_rms_rad) == pytest.approx(0.6, abs=0.1)
    # Held out: within a fifth of the peer tool's leave-one-out figures.
    held = bt.held_out.summary()
    assert held["position_rms_m"] == pytest.approx(4.18e-3, rel=0.2)
    assert np.rad2deg(held["orientation_rms_rad"]) == pytest.approx(0.64, rel=0.2)
    complete = by_label["complete"]
    assert complete.n_parameters == 30
    assert complete.in_sample_position_rms_m < bt.in_sample_position_rms_m
    # 23 rows and 30 parameters: without a prior the complete model fits better in-sample but worse held out.
    assert run.recommendation is not None
    assert any(flag.startswith("complete") for flag in run.recommendation["overfitting"])


def test_the_recommended_fit_beats_figaroh_by_five_percent(ur10_run: CalibrationRun) -> None:
    rec = ur10_run.recommendation
    assert rec is not None
    best = next(cv for cv in ur10_run.cross_validation if cv.label == rec["recommended_label"])
    s = best.held_out.summary()
    assert s["n"] == 23 and best.folds == 23
    assert s["position_rms_m"] <= 0.95 * FIGAROH_LOO_M, rec["note"]
    assert np.rad2deg(s["orientation_rms_rad"]) <= 0.95 * FIGAROH_LOO_DEG, rec["note"]
    # The winner is named with its prior, and subset "auto" fitted exactly that candidate.
    assert rec["recommended_prior_strength"] is None or "prior" in rec["reason"]
    assert ur10_run.after.selection.subset == rec["recommended"]
    assert (ur10_run.after.prior and ur10_run.after.prior.strength) == rec["recommended_prior_strength"]
    assert all(cv.label in rec["note"] for cv in ur10_run.cross_validation)


def test_the_noise_is_estimated_per_measurement_type(ur10_run: CalibrationRun) -> None:
    result = run_to_json(ur10_run)
    noise = result["noise"]
    assert noise["source"] == "estimated" and noise["given"] is False and noise["converged"]
    pos, ori = noise["components"]
    assert (pos["name"], ori["name"]) == ("position", "orientation")
    for c in (pos, ori):
        # Estimated: the residuals' variance factor of each component is 1, and the estimate has its std.
        assert c["variance_factor"] == pytest.approx(1.0, abs=1e-4)
        assert 0 < c["sigma_std"] < 0.2 * c["sigma"]
        assert c["variance_std"] == pytest.approx(c["variance"] * np.sqrt(2 / c["redundancy"]), rel=1e-9)
    assert pos["redundancy"] + ori["redundancy"] == pytest.approx(result["degrees_of_freedom"]
                                                                  ["measurement_redundancy"], rel=1e-9)
    # The data's orientation-to-position ratio is far from the default guess (1 mrad per 0.1 mm).
    assert ori["sigma"] / pos["sigma"] < 0.5 * (1e-3 / 1e-4)
    assert result["prior"] is not None and result["prior"]["strength"] == ur10_run.after.prior.strength  # type: ignore[union-attr]
