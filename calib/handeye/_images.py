"""Camera poses of a target from images, for hand/eye: chessboard and single-marker detection in DESIGN.md 4a's
board frame, then calib.camera.board_pose (PnP with its covariance).

The chessboard's point 0 is fixed by the print (DESIGN.md 4a): the inner corner at a black outer corner square,
with x along a row, y along a column and z = x cross y into the board. findChessboardCorners may return the
corners from either end: of the orderings that reverse rows, columns or both, the one whose point 0 sits at a
black outer square with z pointing away from the camera is kept.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from calib.handeye._data import HandEyeError

Array = npt.NDArray[np.float64]


def chessboard_points(cols: int, rows: int, square_m: float) -> Array:
    """(cols*rows, 3) inner corners in the board frame: point k = j*cols + i at (i*square, j*square, 0)."""
    j, i = np.divmod(np.arange(cols * rows), cols)
    return np.stack([i * square_m, j * square_m, np.zeros(cols * rows)], axis=1)


def marker_points(size_m: float) -> Array:
    """(4, 3) a marker's corners in OpenCV's detection order (DESIGN.md 4a), centred, z into the target."""
    s = size_m / 2.0
    return np.array([[-s, -s, 0.0], [s, -s, 0.0], [s, s, 0.0], [-s, s, 0.0]])


def _intensity(gray: npt.NDArray[np.uint8], uv: Array) -> float:
    u, v = int(round(uv[0])), int(round(uv[1]))
    h, w = gray.shape
    patch = gray[max(v - 1, 0):min(v + 2, h), max(u - 1, 0):min(u + 2, w)]
    return float(patch.mean()) if patch.size else np.nan


def detect_chessboard(gray: npt.NDArray[np.uint8], cols: int, rows: int) -> Array | None:
    """(cols*rows, 2) sub-pixel inner corners in the board's point order (module docstring), or None."""
    found, corners = cv2.findChessboardCorners(gray, (cols, rows))
    if not found:
        return None
    corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4))
    grid = corners.reshape(rows, cols, 2).astype(np.float64)
    for flip_rows in (False, True):
        for flip_cols in (False, True):
            g = grid[::-1] if flip_rows else grid
            g = g[:, ::-1] if flip_cols else g
            p0, px, py = g[0, 0], g[0, 1], g[1, 0]
            x, y = px - p0, py - p0
            if x[0] * y[1] - x[1] * y[0] <= 0:  # z = x cross y must point away from the camera (image y down)
                continue
            outer = _intensity(gray, p0 - 0.5 * x - 0.5 * y)
            beside = _intensity(gray, p0 + 0.5 * x - 0.5 * y)
            if outer < beside:
                return g.reshape(-1, 2)
    return None


def detect_marker(gray: npt.NDArray[np.uint8], dictionary: str, marker_id: int) -> Array | None:
    """(4, 2) the corners of marker `marker_id` of an OpenCV dictionary (such as "DICT_APRILTAG_36h11") in
    OpenCV's order, refined to sub-pixel, or None when it is not found."""
    if not hasattr(cv2.aruco, dictionary):
        raise HandEyeError(f"unknown marker dictionary {dictionary!r}; use an OpenCV name such as DICT_APRILTAG_36h11")
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), params)
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is None:
        return None
    for c, i in zip(corners, ids.ravel(), strict=True):
        if int(i) == marker_id:
            return c.reshape(4, 2).astype(np.float64)
    return None
