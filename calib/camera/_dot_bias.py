"""Perspective bias of circular dot centroids and its correction (Zhuang & Roth 1996, ch. 2 §IX).

A tilted board images a circular dot as an ellipse whose centroid (what a blob detector measures, e.g.
cv2.findCirclesGrid) is not the image of the dot's centre. The book's analysis:

- one-dimensional case (§IX.A, tilt theta about the camera y axis): the chord AB through the centre along
  x_w images to ``X_a < X_c < X_b`` with eccentricity ``gamma = (X_c - X_a) / (X_b - X_c)``, in closed form the
  depth ratio (eq. 2.9.5) ``gamma = (1 - sin(theta) x_wb / tz) / (1 - sin(theta) x_wa / tz)``; the centre is
  ``X_c = X_a + gamma / (1 + gamma) (X_b - X_a)`` (eq. 2.9.6), and the bias is ``E_I = (X_b - X_a) / 2 |(gamma - 1) /
  (gamma + 1)|`` in the image, ``E_w = r |(gamma - 1) / (gamma + 1)|`` on the board (eq. 2.9.7);
- general case (§IX.B, erratum E18): a second chord DE along y_w gives gamma_y, and
  ``E_w = r sqrt(((1 - gamma_x) / (1 + gamma_x))^2 + ((1 - gamma_y) / (1 + gamma_y))^2)`` (eq. 2.9.13); the
  correction (erratum E19) fits a circle through the predicted images of A, B, D, E and shifts the measured
  centre by the predicted centre minus that circle's centre (eq. 2.9.14-2.9.15).

The exact form (notes §10.2): the image of the circle under the board homography ``H = K [r1 r2 t]`` is the conic
``C = H^-T C_board H^-1``, whose centre ``C^-1 (0, 0, 1)`` is the centroid of the imaged disc (an ellipse's area
centroid is its centre), so the offset of each dot's centroid from its projected centre is computed exactly.
All pixels here are ideal (undistorted) pixels: for a distorting lens, undistort the centroids first.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from calib.camera._tsai import Array, CameraInputError

# ----------------------------------------------------------------------------------------------------------------
# The book's closed forms.


def eccentricity_1d(theta_rad: float, tz_m: float, x_a_m: float, x_b_m: float) -> float:
    """gamma of eq. 2.9.5 for a chord from x_wa to x_wb on a board tilted by theta about the camera y axis."""
    s = np.sin(theta_rad)
    return float((1.0 - s * x_b_m / tz_m) / (1.0 - s * x_a_m / tz_m))


def corrected_centre_1d(X_a: npt.ArrayLike, X_b: npt.ArrayLike, gamma: npt.ArrayLike) -> Array:
    """The image of the dot centre from the chord's end images, eq. 2.9.6: ``X_a + gamma / (1 + gamma) (X_b - X_a)``."""
    Xa, Xb, g = (np.asarray(a, dtype=np.float64) for a in (X_a, X_b, gamma))
    return Xa + g / (1.0 + g) * (Xb - Xa)


def eccentricities(theta_rad: float, phi_rad: float, tz_m: float, centre_m: tuple[float, float],
                   radius_m: float) -> tuple[float, float]:
    """(gamma_x, gamma_y) of eq. 2.9.11-2.9.12 (erratum E18) for ``R = Rot(y, theta) Rot(x, phi)``.

    Each gamma is the depth ratio of the chord's ends, depth proportional to
    ``tz - sin(theta) x_w + cos(theta) sin(phi) y_w``.
    """
    xc, yc = centre_m

    def depth(x: float, y: float) -> float:
        return 1.0 - (np.sin(theta_rad) * x - np.cos(theta_rad) * np.sin(phi_rad) * y) / tz_m

    gamma_x = depth(xc + radius_m, yc) / depth(xc - radius_m, yc)
    gamma_y = depth(xc, yc + radius_m) / depth(xc, yc - radius_m)
    return float(gamma_x), float(gamma_y)


def world_bias(radius_m: float, gamma_x: float, gamma_y: float = 1.0) -> float:
    """E_w of eq. 2.9.13 (eq. 2.9.7 when gamma_y = 1), metres on the board."""
    return float(radius_m * np.hypot((1.0 - gamma_x) / (1.0 + gamma_x), (1.0 - gamma_y) / (1.0 + gamma_y)))


def eccentricity_bound_1d(theta_rad: float, tz_m: float, x_a_m: float, x_b_m: float, dtheta_rad: float,
                          dtz_m: float) -> float:
    """Bound on |d gamma| for rough theta and tz (eq. 2.9.8; the sign slip of erratum E16 does not affect it)."""
    s, c = np.sin(theta_rad), np.cos(theta_rad)
    return float(abs(x_a_m - x_b_m) / (tz_m * (1.0 - s * x_a_m / tz_m) ** 2)
                 * (abs(c * dtheta_rad) + abs(s * dtz_m / tz_m)))


def world_bias_bound(radius_m: float, gamma: float, dgamma: float) -> float:
    """Bound on |dE_w| from |d gamma| (eq. 2.9.9): ``2 r |d gamma| / (gamma + 1)^2``."""
    return float(2.0 * radius_m * abs(dgamma) / (gamma + 1.0) ** 2)


# ----------------------------------------------------------------------------------------------------------------
# Exact offsets and the corrections.


def _check(K: npt.ArrayLike, T_camera_board: npt.ArrayLike, centres_board: npt.ArrayLike,
           radius_m: float) -> tuple[Array, Array, Array]:
    K_ = np.asarray(K, dtype=np.float64)
    T = np.asarray(T_camera_board, dtype=np.float64)
    C = np.atleast_2d(np.asarray(centres_board, dtype=np.float64))
    if K_.shape != (3, 3) or T.shape != (4, 4):
        raise CameraInputError(f"dot bias: K must be (3, 3) and T_camera_board (4, 4), got {K_.shape} and {T.shape}")
    if C.ndim != 2 or C.shape[1] not in (2, 3) or (C.shape[1] == 3 and np.abs(C[:, 2]).max() > 1e-12):
        raise CameraInputError(f"dot bias: dot centres must be (N, 2) or (N, 3) board points with z = 0, got {C.shape}")
    if not radius_m > 0:
        raise CameraInputError(f"dot bias: the dot radius must be positive metres, got {radius_m}")
    return K_, T, C[:, :2]


def _homography(K: Array, T: Array) -> Array:
    return K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])


def _to_px(h: npt.NDArray[np.floating]) -> Array:
    return h[..., :2] / h[..., 2:3]


def dot_centroid_offsets_px(K: npt.ArrayLike, T_camera_board: npt.ArrayLike, centres_board: npt.ArrayLike,
                            radius_m: float) -> Array:
    """Exact offset (N, 2) of each imaged dot's centroid from the projection of its centre, ideal pixels.

    Args:
        K: (3, 3) camera matrix.
        T_camera_board: (4, 4) board pose in the camera frame, metres.
        centres_board: (N, 2) or (N, 3) dot centres in the board frame (z = 0), metres.
        radius_m: the dots' radius, metres.

    Returns:
        centroid minus projected centre, pixels; subtract it from measured centroids to correct them.
    """
    K_, T, C = _check(K, T_camera_board, centres_board, radius_m)
    H = _homography(K_, T)
    Hinv = np.linalg.inv(H)
    offsets = np.empty((len(C), 2))
    for i, (xc, yc) in enumerate(C):
        circle = np.array([[1.0, 0.0, -xc], [0.0, 1.0, -yc], [-xc, -yc, xc * xc + yc * yc - radius_m**2]])
        conic = Hinv.T @ circle @ Hinv
        # The centre of a conic is the pole of the line at infinity.
        offsets[i] = _to_px(np.linalg.solve(conic, [0.0, 0.0, 1.0])) - _to_px(H @ [xc, yc, 1.0])
    return offsets


def _circle_centre(points: Array) -> Array:
    """Centre of the least-squares (algebraic) circle through points (n, 2), n >= 3."""
    A = np.c_[2 * points, np.ones(len(points))]
    return np.linalg.lstsq(A, np.sum(points**2, axis=1), rcond=None)[0][:2]


def book_centroid_offsets_px(K: npt.ArrayLike, T_camera_board: npt.ArrayLike, centres_board: npt.ArrayLike,
                             radius_m: float) -> Array:
    """The book's predicted offsets (N, 2) (§IX.B, erratum E19): circle A's centre minus the projected centre.

    Circle A is fitted through the predicted images of the chord ends A, B (along x_w) and D, E (along y_w); the
    measured blob's centre is taken to be biased like circle A's. An approximation of the exact conic offset.
    """
    K_, T, C = _check(K, T_camera_board, centres_board, radius_m)
    H = _homography(K_, T)
    offsets = np.empty((len(C), 2))
    for i, (xc, yc) in enumerate(C):
        ends = np.array([[xc - radius_m, yc, 1], [xc + radius_m, yc, 1], [xc, yc - radius_m, 1],
                         [xc, yc + radius_m, 1]])
        offsets[i] = _circle_centre(_to_px(ends @ H.T)) - _to_px(H @ [xc, yc, 1.0])
    return offsets


def correct_dot_centroids(centroids_px: npt.ArrayLike, K: npt.ArrayLike, T_camera_board: npt.ArrayLike,
                          centres_board: npt.ArrayLike, radius_m: float, *,
                          method: Literal["conic", "book"] = "conic") -> Array:
    """Measured dot centroids (N, 2) corrected for perspective bias: the estimated images of the dot centres.

    Use with a first calibration or pose from the raw centroids, then recalibrate from the corrected ones and
    repeat if needed (book L1363): the correction depends on the pose only weakly (eq. 2.9.8-2.9.9).

    Args:
        centroids_px: (N, 2) measured centroids, ideal (undistorted) pixels, in the order of `centres_board`.
        K: (3, 3) camera matrix.
        T_camera_board: (4, 4) the board pose from the first calibration.
        centres_board: (N, 2) or (N, 3) dot centres in the board frame (z = 0), metres.
        radius_m: the dots' radius (board.json `dot_radius`), metres.
        method: "conic" (exact) or "book" (the four-point circle of §IX.B).
    """
    uv = np.asarray(centroids_px, dtype=np.float64)
    C = np.atleast_2d(np.asarray(centres_board, dtype=np.float64))
    if uv.shape != (len(C), 2):
        raise CameraInputError(f"dot bias: expected one (u, v) centroid per dot centre, ({len(C)}, 2), got {uv.shape}")
    offsets = (dot_centroid_offsets_px if method == "conic" else book_centroid_offsets_px)(
        K, T_camera_board, C, radius_m)
    return uv - offsets
