"""Detection plus calibration of 30 rendered 1280x1024 images: robocal's pipeline against OpenCV's own, same run.

The views are bench_detect's (a 9x6 chessboard through a distorted camera, tilted up to ~45 deg, turned about the
optical axis, with blur 0.7 px and noise 1 grey level). Three pipelines on the same images:
- robocal: calib.camera._detect.detect on each image, then calibrate (the nonlinear bundle);
- robocal, full `camera calibrate` work: the same plus the outlier search and the cross-validation with held-out
  scores (calib.camera._pipeline.calibrate_detections), which OpenCV does not do;
- OpenCV: findChessboardCorners + cornerSubPix (11 x 11 window, as OpenCV's calibration sample) + calibrateCamera.
For each: the time, the reprojection RMS and the true projection error (a grid of pixels back-projected by the
estimate and re-projected by the true camera; RMS and max over the area the boards covered). It passes when every
view OpenCV uses is used and robocal's true projection error is no worse than OpenCV's; the times are reported
(robocal's detection also measures sharpness and tilt and fixes point 0; on a loaded 2-core machine run it with
OPENBLAS_NUM_THREADS=1, or numpy's threads oversubscribe the cores and the bundle's dense steps slow down ~10x).
Run: python -m tests.bench.bench_camera_pipeline
"""

from __future__ import annotations

import sys
import time

import cv2
import numpy as np

from calib.camera import Camera, calibrate, covered, pixel_grid, projection_difference
from calib.camera._detect import calibration_views, detect
from calib.camera._pipeline import calibrate_detections
from tests.bench.bench_detect import BOARD, DIST, N_VIEWS, SIZE, K, _opencv, _views

GRID_COLS = 32


def _errors(camera: Camera, seen: np.ndarray) -> tuple[float, float]:
    e = projection_difference(camera, TRUTH, grid_cols=GRID_COLS).values_px
    inside = seen & np.isfinite(e)
    return float(np.sqrt(np.mean(e[inside] ** 2))), float(np.max(e[inside]))


TRUTH = Camera(K, DIST, SIZE)


def run() -> bool:
    t0 = time.perf_counter()
    views = _views(np.random.default_rng(11))
    render_s = time.perf_counter() - t0
    images = [image for image, _ in views]
    seen = covered([truth for _, truth in views], pixel_grid(SIZE, cols=GRID_COLS))

    t0 = time.perf_counter()
    detections = [detect(image, BOARD, name=f"v{i:02d}.png") for i, image in enumerate(images)]
    t1 = time.perf_counter()
    P, q, names = calibration_views(detections)
    ours = calibrate(P, q, SIZE, names=names)
    t2 = time.perf_counter()
    full = calibrate_detections(detections, BOARD)
    t3 = time.perf_counter()
    corners = [c for c in (_opencv(image) for image in images) if c is not None]
    t4 = time.perf_counter()
    obj = [BOARD.object_points().astype(np.float32)] * len(corners)
    rms_cv, K_cv, dist_cv, _, _ = cv2.calibrateCamera(obj, [c.astype(np.float32) for c in corners], SIZE, None, None)
    t5 = time.perf_counter()
    opencv = Camera(K_cv, np.asarray(dist_cv).ravel()[:5], SIZE)

    rows = [("robocal: detect + calibrate", len(P), t1 - t0, t2 - t1, ours.rms_px, *_errors(ours.camera, seen)),
            ("robocal: camera calibrate (+ outliers, held out)", len(P), t1 - t0, t3 - t2, full.calibration.rms_px,
             *_errors(full.calibration.camera, seen)),
            ("OpenCV: findChessboardCorners + cornerSubPix + calibrateCamera", len(corners), t4 - t3, t5 - t4,
             float(rms_cv), *_errors(opencv, seen))]
    print(f"{N_VIEWS} views {SIZE[0]}x{SIZE[1]} rendered in {render_s:.1f} s; projection errors over the "
          f"{seen.mean():.0%} of a {GRID_COLS}-column grid the boards covered")
    print("| pipeline | views used | detect s | calibrate s | total ms / image | RMS px | true proj. err RMS px "
          "| max px |")
    print("|---|---|---|---|---|---|---|---|")
    for label, n, detect_s, calibrate_s, rms, err, err_max in rows:
        print(f"| {label} | {n} | {detect_s:.2f} | {calibrate_s:.2f} | {(detect_s + calibrate_s) / N_VIEWS * 1e3:.0f} "
              f"| {rms:.4f} | {err:.4f} | {err_max:.4f} |")
    ratio = (t2 - t0) / (t5 - t3)
    ok = len(P) >= len(corners) and rows[0][5] <= rows[2][5] * 1.01
    print(f"time robocal/OpenCV {ratio:.2f}; true projection error ours/OpenCV {rows[0][5] / rows[2][5]:.2f} (must be "
          f"<= 1.01), views used {len(P)} and {len(corners)}: {'ok' if ok else 'NOT MET'}")
    return ok


if __name__ == "__main__":
    sys.exit(0 if run() else 1)
