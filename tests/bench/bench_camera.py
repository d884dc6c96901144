"""Camera calibration against OpenCV over noise levels, with a Monte Carlo check of the predicted uncertainty.

For noise 0.05, 0.1, 0.2, 0.5 and 1 px (per image coordinate) and `trials` noisy copies of the same 15 simulated
views (tests/test_camera_calibrate.py), both methods calibrate the same detections:
- RMS: the reprojection RMS of the nonlinear bundle and of cv2.calibrateCamera (mean over trials), and their
  largest ratio (must be within 1 %);
- true projection error: a grid of pixels back-projected by the estimate and re-projected by the true camera,
  RMS over the trials and the part of the image the boards covered (outside it the distortion extrapolates),
  ours and OpenCV's (ours must be no worse than OpenCV's, 1 % slack);
- predicted vs observed: the RMS of the predicted 1-sigma projection-uncertainty map (the calibration's own
  covariance) beside the observed RMS projection error over the trials (must agree within 30 %);
- time per calibration, ours / OpenCV's, measured in the same run.
The projection errors and the prediction are taken after the compensating rotation of the camera frame fitted
over the covered part of the grid (calib.camera._uncertainty); --fixed-frame holds the frame fixed instead.
Run: python -m tests.bench.bench_camera [trials] [--fixed-frame]
"""

from __future__ import annotations

import sys
import time

import numpy as np

from calib.camera import calibrate, covered, pixel_grid, projection_difference, projection_uncertainty
from tests.test_camera_calibrate import SIZE, TRUTH, simulated_views

NOISE_PX = (0.05, 0.1, 0.2, 0.5, 1.0)
VIEWS = 15
GRID_COLS = 24


def run(trials: int = 30, align: bool = True) -> bool:
    rng = np.random.default_rng(2024)
    P, q, _ = simulated_views(TRUTH, VIEWS, rng)
    seen = covered(q, pixel_grid(SIZE, cols=GRID_COLS))
    ok = True
    print(f"{VIEWS} views of a 9x6 board, 640x480, opencv5 model; {trials} trials per noise level; projection errors "
          f"over the {seen.mean():.0%} of a {GRID_COLS}-column pixel grid inside the hull of the observed points, "
          + ("after the compensating rotation fitted there" if align else "in the camera frame held fixed"))
    print("| noise px | RMS ours | RMS OpenCV | max RMS ratio | true proj. err ours | true proj. err OpenCV "
          "| predicted 1-sigma | observed / predicted | time ours / OpenCV |")
    print("|---|---|---|---|---|---|---|---|---|")
    for noise in NOISE_PX:
        rms, rms_cv, ratio, err, err_cv, pred = [], [], [], [], [], []
        t_ours = t_cv = 0.0
        for _ in range(trials):
            qn = [x + rng.normal(0.0, noise, x.shape) for x in q]
            t0 = time.perf_counter()
            ours = calibrate(P, qn, SIZE)
            t1 = time.perf_counter()
            ocv = calibrate(P, qn, SIZE, method="opencv")
            t2 = time.perf_counter()
            t_ours += t1 - t0
            t_cv += t2 - t1
            rms.append(ours.rms_px)
            rms_cv.append(ocv.rms_px)
            ratio.append(ours.rms_px / ocv.rms_px)
            e = projection_difference(ours.camera, TRUTH, grid_cols=GRID_COLS, align=align, region=seen).values_px
            e_cv = projection_difference(ocv.camera, TRUTH, grid_cols=GRID_COLS, align=align, region=seen).values_px
            p = projection_uncertainty(ours, grid_cols=GRID_COLS, align=align, region=seen).values_px
            inside = seen & np.isfinite(e) & np.isfinite(e_cv) & np.isfinite(p)
            err.append(np.mean(e[inside] ** 2))
            err_cv.append(np.mean(e_cv[inside] ** 2))
            pred.append(np.mean(p[inside] ** 2))
        observed, observed_cv, predicted = (float(np.sqrt(np.mean(x))) for x in (err, err_cv, pred))
        worst_ratio = float(max(abs(r - 1) for r in ratio))
        row_ok = worst_ratio < 0.01 and observed <= observed_cv * 1.01 and abs(observed / predicted - 1) < 0.3
        ok &= row_ok
        print(f"| {noise:g} | {np.mean(rms):.4f} | {np.mean(rms_cv):.4f} | {1 + worst_ratio:.5f} | {observed:.4f} "
              f"| {observed_cv:.4f} | {predicted:.4f} | {observed / predicted:.3f} | {t_ours / t_cv:.2f} |"
              + ("" if row_ok else " FAIL"))
    print(f"RMS within 1 % of OpenCV, true projection error no worse than OpenCV's (1 % slack), observed / predicted "
          f"within 30 %: {'ok' if ok else 'NOT MET'}")
    return ok


if __name__ == "__main__":
    numbers = [a for a in sys.argv[1:] if a != "--fixed-frame"]
    sys.exit(0 if run(int(numbers[0]) if numbers else 30, align="--fixed-frame" not in sys.argv) else 1)
