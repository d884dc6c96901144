"""The real UR10 set (issue 9): leave-one-out over all 23 rows for every candidate cross-validation
tries (subset and prior strength), the noise estimated from the data, and the ratios to FIGAROH's
leave-one-out figures (4.14 mm / 0.515 deg for its complete calibration; floor: 0.95 of each).

Also run with the URDF joint-origin convention, for comparison (the prior's tolerances act on that
convention's parameters, so the figures differ). Skips when ../shared/datasets/ur10-figaroh is absent.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[3] / "shared" / "datasets" / "ur10-figaroh"
FIGAROH_M, FIGAROH_DEG = 4.14e-3, 0.515


def run() -> bool:
    from calib.cell import load_cell
    from calib.identify import calibrate_cell, run_to_json
    from calib.importers import import_figaroh

    if not (DATA / "calibration.csv").exists():
        print(f"skipped: {DATA} not present")
        return True
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        import_figaroh(DATA / "calibration.csv", DATA / "urdf" / "ur10_robot.urdf", base_link="base_link",
                       tool_link="wrist_3_link", out_dir=Path(tmp) / "ur10", verify_fraction=0.0, rng=0)
        cell = load_cell(Path(tmp) / "ur10")
        for convention in ("auto", "urdf"):
            t = time.perf_counter()
            run = calibrate_cell(cell, convention=convention, subset="auto", cross_validation="always")
            seconds = time.perf_counter() - t
            rec = run.recommendation
            assert rec is not None
            print(f"UR10, {run.model.convention} model, leave-one-out over 23 rows ({seconds:.1f} s for "
                  f"{len(run.cross_validation)} candidates):")
            for cv in run.cross_validation:
                s = cv.held_out.summary()
                pos, deg = s["position_rms_m"], np.rad2deg(s["orientation_rms_rad"])
                mark = "  <- recommended" if cv.label == rec["recommended_label"] else ""
                print(f"  {cv.label:28s} {cv.n_parameters:2d} params  held-out {pos * 1e3:.3f} mm "
                      f"({pos / FIGAROH_M:.3f} of FIGAROH) {deg:.3f} deg ({deg / FIGAROH_DEG:.3f}); in-sample "
                      f"{cv.in_sample_position_rms_m * 1e3:.3f} mm{mark}")
                if convention == "auto" and mark:
                    ok &= pos <= 0.95 * FIGAROH_M and deg <= 0.95 * FIGAROH_DEG
            noise = run_to_json(run)["noise"]
            for c in noise["components"]:
                k, unit = (1e3, "mm") if c["unit"] == "m" else (np.rad2deg(1.0), "deg")
                print(f"  noise ({noise['source']}, recommended fit): {c['name']} sigma {c['sigma'] * k:.4f} +- "
                      f"{c['sigma_std'] * k:.4f} {unit} per component, redundancy {c['redundancy']:.1f} of "
                      f"{c['n_equations']} equations")
            print(f"  {rec['reason']}")
    print(f"floor (CPC, recommended fit <= 0.95 of FIGAROH on both figures): {'met' if ok else 'NOT met'}")
    return ok


if __name__ == "__main__":
    sys.exit(0 if run() else 1)
