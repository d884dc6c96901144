"""method="opencv": cv2.calibrateCamera on the same observations, returned as a CameraCalibration.

OpenCV is the reference the nonlinear bundle is compared with (DESIGN.md 5). Its own figures are kept
(RMS, per-view errors, K, distortion, poses); the residuals, covariance and correlations are evaluated at
OpenCV's optimum with the bundle's analytic Jacobian (`_bundle.solve_bundle(..., optimize=False)`), so both
methods report uncertainty the same way. `opencv_std` returns OpenCV's own stdDeviationsIntrinsics.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

import cv2
import numpy as np
import numpy.typing as npt

from calib.camera._bundle import (
    FIX_GROUPS,
    Block,
    CameraCalibration,
    calibration_from_solution,
    parameterize,
    solve_bundle,
)
from calib.camera._model import Camera, CameraError

Array = npt.NDArray[np.float64]

_FIX_FLAGS = {"k1": cv2.CALIB_FIX_K1, "k2": cv2.CALIB_FIX_K2, "k3": cv2.CALIB_FIX_K3, "k4": cv2.CALIB_FIX_K4,
              "k5": cv2.CALIB_FIX_K5, "k6": cv2.CALIB_FIX_K6, "aspect": cv2.CALIB_FIX_ASPECT_RATIO}
# OpenCV fixes these only in pairs.
_PAIR_FLAGS = {("p1", "p2"): cv2.CALIB_ZERO_TANGENT_DIST, ("cx", "cy"): cv2.CALIB_FIX_PRINCIPAL_POINT,
               ("fx", "fy"): cv2.CALIB_FIX_FOCAL_LENGTH}


def opencv_flags(model: str, fix: Collection[str]) -> int:
    """cv2.calibrateCamera flags for `model` with the parameters `fix` (names or groups) held.

    Raises:
        CameraError: the book's model, a free skew, or a parameter OpenCV can fix only with its partner.
    """
    if model == "book":
        raise CameraError("OpenCV has no book (Tsai radial) model; use method 'nonlinear' for model 'book'")
    names: set[str] = set()
    for f in fix:
        names |= set(FIX_GROUPS.get(f, (f,)))
    if "skew" not in names:
        raise CameraError("OpenCV's calibrateCamera has no skew; keep 'skew' in fix for method 'opencv'")
    flags = cv2.CALIB_RATIONAL_MODEL if model == "opencv8" else 0
    for n in names - {"skew", "k4", "k5", "k6"} if model == "opencv5" else names - {"skew"}:
        if n in _FIX_FLAGS:
            flags |= _FIX_FLAGS[n]
            continue
        pair = next((p for p in _PAIR_FLAGS if n in p), None)
        if pair is None or not set(pair) <= names:
            raise CameraError(f"OpenCV cannot fix {n!r} alone; fix {' and '.join(pair) if pair else 'known names'}")
        flags |= _PAIR_FLAGS[pair]
    return flags


def calibrate_opencv(object_points: Sequence[Array], image_points: Sequence[Array], image_size_px: tuple[int, int],
                     *, model: str, names: tuple[str, ...], fix: Collection[str], initial: Camera,
                     planar: bool, use_guess: bool = False) -> CameraCalibration:
    """cv2.calibrateCamera on the observations (called by `calibrate(..., method="opencv")`).

    Args:
        object_points, image_points: per view (M_i, 3) board points and (M_i, 2) pixels.
        image_size_px: (width, height).
        model: "opencv5" or "opencv8".
        names: view names.
        fix: parameters to hold (see `calibrate`).
        initial: start camera; used as OpenCV's intrinsic guess for non-planar points, when `use_guess`, or when
            a parameter of K is fixed (so that it is held at the same value as by the nonlinear method).
        planar: whether the points are coplanar.
        use_guess: pass CALIB_USE_INTRINSIC_GUESS.
    """
    flags = opencv_flags(model, fix)
    if not planar or use_guess or flags & (cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_FIX_PRINCIPAL_POINT
                                           | cv2.CALIB_FIX_FOCAL_LENGTH):
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    n_dist = 8 if model == "opencv8" else 5
    K0 = np.array(initial.K)
    d0 = np.zeros(n_dist)
    d0[: len(initial.dist)] = initial.dist[:n_dist]
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    out = cv2.calibrateCameraExtended([np.asarray(P, np.float32) for P in object_points],
                                      [np.asarray(q, np.float32) for q in image_points], image_size_px, K0, d0,
                                      flags=flags, criteria=criteria)
    _, K, dist, rvecs, tvecs = out[:5]
    cam = Camera(np.asarray(K, dtype=np.float64), np.asarray(dist, dtype=np.float64).ravel()[:n_dist], image_size_px,
                 model)
    Ts = np.array([_pose(r, t) for r, t in zip(rvecs, tvecs, strict=True)])
    param = parameterize(cam, fix)
    blocks = [Block(0, v, np.asarray(P, float), np.asarray(q, float))
              for v, (P, q) in enumerate(zip(object_points, image_points, strict=True))]
    sol = solve_bundle(blocks, [param], np.eye(4)[None], Ts, optimize=False)
    return calibration_from_solution(sol, names, method="opencv")


def opencv_std(object_points: Sequence[Array], image_points: Sequence[Array], image_size_px: tuple[int, int],
               *, model: str = "opencv5", fix: Collection[str] = ("skew",)) -> dict[str, float]:
    """OpenCV's own stdDeviationsIntrinsics by name (fx, fy, cx, cy, k1, k2, p1, p2, k3[, k4, k5, k6])."""
    out = cv2.calibrateCameraExtended([np.asarray(P, np.float32) for P in object_points],
                                      [np.asarray(q, np.float32) for q in image_points], image_size_px, np.eye(3),
                                      np.zeros(8 if model == "opencv8" else 5),
                                      flags=opencv_flags(model, fix))
    std = np.asarray(out[5]).ravel()
    names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
    return dict(zip(names[: 4 + (8 if model == "opencv8" else 5)], map(float, std), strict=False))


def _pose(rvec: npt.ArrayLike, tvec: npt.ArrayLike) -> Array:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, float))[0]
    T[:3, 3] = np.asarray(tvec, float).ravel()
    return T
