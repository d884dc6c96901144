"""The real UR10 data set (23 camera-measured poses, ../shared/datasets/ur10-figaroh), when present.

Figures to compare with (data set README): base and tool fitted to the nominal URDF leave about
3.5 mm and 0.6 degrees RMS in-sample; a peer tool's leave-one-out figures are 4.18 mm / 0.64 degrees
(nominal with base and tool) and 4.14 mm / 0.52 degrees (complete), most of the in-sample gain of the
complete model being over-fitting.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calib.cell import load_cell
from calib.cli import main
from calib.identify import calibrate_cell

DATA = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "ur10-figaroh"
pytestmark = [pytest.mark.realdata,
              pytest.mark.skipif(not (DATA / "calibration.csv").exists(), reason="shared UR10 data set not present")]


@pytest.fixture(scope="module")
def ur10_cell(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ur10") / "cell"
    rc = main(["import", "figaroh", str(DATA / "calibration.csv"), "--urdf", str(DATA / "urdf" / "ur10_robot.urdf"),
               "--base-link", "base_link", "--tool-link", "wrist_3_link", "--verify-fraction", "0", "--out", str(out)])
    assert rc == 0
    return out


def test_leave_one_out_on_the_real_ur10(ur10_cell: Path) -> None:
    run = calibrate_cell(load_cell(ur10_cell), cross_validation="always")
    by_subset = {cv.subset: cv for cv in run.cross_validation}
    bt = by_subset["base-tool"]
    assert bt.folds == 23 and bt.n_parameters == 12
    # In-sample base + tool: the data set's own figure (about 3.5 mm, 0.6 deg).
    assert bt.in_sample_position_rms_m == pytest.approx(3.5e-3, abs=0.3e-3)
    assert np.rad2deg(bt.in_sample_orientation_rms_rad) == pytest.approx(0.6, abs=0.1)
    # Held out: within a fifth of the peer tool's leave-one-out figures.
    held = bt.held_out.summary()
    assert held["position_rms_m"] == pytest.approx(4.18e-3, rel=0.2)
    assert np.rad2deg(held["orientation_rms_rad"]) == pytest.approx(0.64, rel=0.2)
    complete = by_subset["complete"]
    assert complete.n_parameters == 30
    assert complete.in_sample_position_rms_m < bt.in_sample_position_rms_m
    # 23 rows and 30 parameters: the complete model fits better in-sample and is flagged as over-fitting.
    assert run.recommendation is not None and run.recommendation["recommended"] == "base-tool"
    assert any(flag.startswith("complete") for flag in run.recommendation["overfitting"])
