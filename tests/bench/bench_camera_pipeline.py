"""Detection plus calibration of 30 rendered 1280x1024 images: robocal's pipeline against OpenCV's own, same run.

The views are bench_detect's (a 9x6 chessboard through a distorted camera, tilted up to ~45 deg, turned about the
optical axis, with blur 0.7 px and noise 1 grey level). Three pipelines on the same images:
- robocal: calib.camera._detect.detect on each image, then calibrate (the nonlinear bundle);
- robocal, full `camera calibrate` work: the same plus the outlier search and the cross-validation with held-out
  scores (calib.camera._pipeline.calibrate_detections), which OpenCV does not do;
- OpenCV: findChessboardCorners + cornerSubPix (11 x 11 window, as OpenCV's calibration sample) + calibrateCamera.
For each: the time, the reprojection RMS and the true projection error (a grid of pixels back-projected by the
estimate and re-projected by the true camera; RMS and max over the area the boards covered).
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
#: robocal's detection plus calibration may take at most this many times OpenCV's (bench_detect's limit).
TIME_RATIO_LIMIT = 4.0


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
    P, q, names = calibration_views(detections)
    ours = calibrate(P, q, SIZE, names=names)
    ours_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    full = calibrate_detections(detections, BOARD)
    full_s = ours_s + time.perf_counter() - t0

    t0 = time.perf_counter()
    corners = [c for c in (_opencv(image) for image in images) if c is not None]
    obj = [BOARD.object_points().astype(np.float32)] * len(corners)
    rms_cv, K_cv, dist_cv, _, _ = cv2.calibrateCamera(obj, [c.astype(np.float32) for c in corners], SIZE, None, None)
    cv_s = time.perf_counter() - t0
    opencv = Camera(K_cv, np.asarray(dist_cv).ravel()[:5], SIZE)

    rows = [("robocal: detect + calibrate", len(P), ours_s, ours.rms_px, *_errors(ours.camera, seen)),
            ("robocal: camera calibrate (+ outliers, held out)", len(P), full_s, full.calibration.rms_px,
             *_errors(full.calibration.camera, seen)),
            ("OpenCV: findChessboardCorners + cornerSubPix + calibrateCamera", len(corners), cv_s, float(rms_cv),
             *_errors(opencv, seen))]
    print(f"{N_VIEWS} views {SIZE[0]}x{SIZE[1]} rendered in {render_s:.1f} s; projection errors over the "
          f"{seen.mean():.0%} of a {GRID_COLS}-column grid the boards covered")
    print("| pipeline | views used | time s | ms / image | RMS px | true proj. err RMS px | max px |")
    print("|---|---|---|---|---|---|---|")
    for label, n, seconds, rms, err, err_max in rows:
        print(f"| {label} | {n} | {seconds:.2f} | {seconds / N_VIEWS * 1e3:.0f} | {rms:.4f} | {err:.4f} | "
              f"{err_max:.4f} |")
    ratio = ours_s / cv_s
    ok = len(P) >= len(corners) and rows[0][4] <= rows[2][4] * 1.01 and ratio <= TIME_RATIO_LIMIT
    print(f"time ratio robocal/OpenCV {ratio:.2f} (limit {TIME_RATIO_LIMIT:g}); true projection error ours/OpenCV "
          f"{rows[0][4] / rows[2][4]:.2f} (must be <= 1.01): {'ok' if ok else 'NOT MET'}")
    return ok


if __name__ == "__main__":
    sys.exit(0 if run() else 1)
