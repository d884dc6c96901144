"""Chessboard detection on 30 rendered 1280x1024 views: calib.camera._detect.detect against OpenCV's own
pipeline (findChessboardCorners + cornerSubPix with the 11 x 11 window of OpenCV's calibration sample),
timed in the same run, with each one's corner error against the true projections.

The views are rendered (calib.camera._render) with lens distortion, a little blur and noise, from poses
tilted up to ~45 deg and turned about the optical axis. Run: `python -m tests.bench.bench_detect`.
"""

from __future__ import annotations

import sys
import time

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from calib.camera._board import Board
from calib.camera._detect import detect
from calib.camera._render import render

N_VIEWS = 30
SIZE = (1280, 1024)
K = np.array([[1500.0, 0.0, 639.5], [0.0, 1500.0, 511.5], [0.0, 0.0, 1.0]])
DIST = np.array([-0.12, 0.08, 0.0005, -0.0005, 0.0])
BOARD = Board("chessboard", 9, 6, 0.03)
#: detect() may take at most this many times OpenCV's bare pipeline: it adds the sharpness measure (two
#: Sobel passes over the board), the tilt, the point-0 check and a refinement on the smoothed image.
TIME_RATIO_LIMIT = 4.0


def _views(rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    lo, hi = BOARD.extent()
    centre = np.array([*(0.5 * (lo + hi)), 0.0])
    out = []
    for _ in range(N_VIEWS):
        T = np.eye(4)
        tilt = rng.uniform(-40.0, 40.0, 2)
        T[:3, :3] = Rotation.from_euler("xyz", [*tilt, rng.uniform(-180.0, 180.0)], degrees=True).as_matrix()
        T[:3, 3] = np.array([*rng.uniform(-0.05, 0.05, 2), rng.uniform(0.55, 0.8)]) - T[:3, :3] @ centre
        image = render(BOARD, K, DIST, T, SIZE, blur_px=0.7, noise_std=1.0, rng=rng)
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        truth, _ = cv2.projectPoints(BOARD.object_points(), rvec, T[:3, 3], K, DIST)
        out.append((image, truth.reshape(-1, 2)))
    return out


def _opencv(image: np.ndarray) -> np.ndarray | None:
    ok, corners = cv2.findChessboardCorners(image, (BOARD.cols, BOARD.rows),
                                            flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 1e-4)
    return cv2.cornerSubPix(image, corners, (11, 11), (-1, -1), criteria).reshape(-1, 2)


def _error_px(points: np.ndarray, truth: np.ndarray) -> float:
    # OpenCV's order may start at either end of the grid: score it against the nearer labelling.
    return float(min(np.sqrt(np.mean(np.sum((p - truth) ** 2, axis=1))) for p in (points, points[::-1])))


def run() -> bool:
    t0 = time.perf_counter()
    views = _views(np.random.default_rng(11))
    render_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ours = [detect(image, BOARD) for image, _ in views]
    ours_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    theirs = [_opencv(image) for image, _ in views]
    theirs_s = time.perf_counter() - t0
    found = sum(d.status == "found" for d in ours)
    found_cv = sum(c is not None for c in theirs)
    err = [np.sqrt(np.mean(np.sum((d.image_points - t) ** 2, axis=1))) for d, (_, t) in zip(ours, views, strict=True)
           if d.status == "found"]
    err_cv = [_error_px(c, t) for c, (_, t) in zip(theirs, views, strict=True) if c is not None]
    ratio = ours_s / theirs_s
    print(f"{N_VIEWS} views {SIZE[0]}x{SIZE[1]} rendered in {render_s:.1f} s")
    print(f"detect():          {found}/{N_VIEWS} found, {ours_s / N_VIEWS * 1e3:6.1f} ms/image, corner RMS "
          f"{np.mean(err):.4f} px (worst view {np.max(err):.4f})")
    print(f"OpenCV pipeline:   {found_cv}/{N_VIEWS} found, {theirs_s / N_VIEWS * 1e3:6.1f} ms/image, corner RMS "
          f"{np.mean(err_cv):.4f} px (worst view {np.max(err_cv):.4f})")
    ok = found >= found_cv and ratio <= TIME_RATIO_LIMIT
    print(f"time ratio detect()/OpenCV {ratio:.2f} (limit {TIME_RATIO_LIMIT}); corner RMS ratio "
          f"{np.mean(err) / np.mean(err_cv):.2f}: {'ok' if ok else 'EXCEEDED'}")
    return ok


if __name__ == "__main__":
    sys.exit(0 if run() else 1)
