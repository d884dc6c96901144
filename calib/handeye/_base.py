"""Book chapter 9: the robot's base from measured positions only, v_i = R u_i + t (u_i the tool point from the
robot's forward kinematics in its base frame, v_i the same point measured in the world frame), orientation
first, then position, each with weights.

- `gibbs`: quaternion algorithm 1, the linear least squares on the Gibbs vector g = tan(theta/2) k of
  [a_i + b_i]x g = a_i - b_i over consecutive differences a_i = u_i - u_{i+1}, b_i = v_i - v_{i+1}
  (9.3.12-9.3.15, with the skew of the sum, erratum E1); singular at theta = pi.
- `horn`: quaternion algorithm 2, the eigenvector of the largest eigenvalue of the 4x4 matrix L built from
  K = sum w_i b_i a_i^T (target times source: the printed order gives R^T, erratum E3), centred points.
- `svd`: K = U D V^T, R = U diag(1, 1, det(U V^T)) V^T (9.3.24).

The position is t = sum w_i (v_i - R u_i) / sum w_i (9.4.1 corrected: R, not R^T, and the weight sum, E4).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.handeye._axxb import lstsq, rotation_from_gibbs
from calib.handeye._data import HandEyeError

Array = npt.NDArray[np.float64]

BASE_METHODS = ("svd", "horn", "gibbs")
#: Points whose centred spread has sigma_2 / sigma_1 below this lie on one line: the rotation about it is free.
COLLINEAR_RATIO = 1e-3
#: Gibbs vectors longer than this mean theta > 177.7 deg (notes 1.7): refused for the Gibbs method.
MAX_GIBBS_NORM = 50.0


@dataclass(frozen=True)
class BaseFit:
    """The base transform fitted to point pairs.

    Attributes:
        method: svd, horn or gibbs.
        T: (4, 4) the fitted transform (R, t) of v = R u + t: T_world_base when u is in the base frame.
        residuals: (m, 3) v_i - (R u_i + t), m.
        covariance: (6, 6) of [dt; dtheta] (world frame), from the residuals' noise (isotropic, estimated).
    """

    method: str
    T: Array
    residuals: Array
    covariance: Array

    def summary(self) -> dict[str, Any]:
        e = np.linalg.norm(self.residuals, axis=1)
        return {"n": len(e), "mean_m": float(e.mean()), "max_m": float(e.max()), "std_m": float(e.std()),
                "rms_m": float(np.sqrt(np.mean(e ** 2)))}


def _rotation(method: str, u: Array, v: Array, w: Array) -> Array:
    if method == "gibbs":
        a, b = u[:-1] - u[1:], v[:-1] - v[1:]
        sw = np.sqrt(np.minimum(w[:-1], w[1:]))[:, None, None]  # a difference is as good as its worse point
        g = lstsq((sw * se3.skew(a + b)).reshape(-1, 3), (sw[:, :, 0] * (a - b)).reshape(-1))
        if np.linalg.norm(g) > MAX_GIBBS_NORM:
            raise HandEyeError(f"the base turns by {np.rad2deg(2 * np.arctan(np.linalg.norm(g))):.1f} deg, within "
                               "2.3 deg of 180 where the Gibbs vector of quaternion algorithm 1 is singular; use the "
                               "svd or horn method")
        return rotation_from_gibbs(g)
    cu, cv = u - np.average(u, axis=0, weights=w), v - np.average(v, axis=0, weights=w)
    K = (w[:, None] * cv).T @ cu  # target times source (erratum E3)
    if method == "svd":
        U, _, Vt = np.linalg.svd(K)
        return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    L = np.array([
        [K[0, 0] + K[1, 1] + K[2, 2], K[2, 1] - K[1, 2], K[0, 2] - K[2, 0], K[1, 0] - K[0, 1]],
        [K[2, 1] - K[1, 2], K[0, 0] - K[1, 1] - K[2, 2], K[0, 1] + K[1, 0], K[2, 0] + K[0, 2]],
        [K[0, 2] - K[2, 0], K[0, 1] + K[1, 0], -K[0, 0] + K[1, 1] - K[2, 2], K[1, 2] + K[2, 1]],
        [K[1, 0] - K[0, 1], K[2, 0] + K[0, 2], K[1, 2] + K[2, 1], -K[0, 0] - K[1, 1] + K[2, 2]]])
    q = np.linalg.eigh(L)[1][:, -1]
    return se3.matrix_from_quat(q)


def base_from_points(u: npt.ArrayLike, v: npt.ArrayLike, weights: npt.ArrayLike | None = None, *,
                     method: str = "svd") -> BaseFit:
    """Fit v_i = R u_i + t (chapter 9), orientation then position.

    Args:
        u: (m, 3) the points in the robot's base frame (forward kinematics), m.
        v: (m, 3) the same points measured in the world frame, m.
        weights: (m,) non-negative weights (default 1).
        method: one of BASE_METHODS.

    Raises:
        HandEyeError: an unknown method, fewer than 3 points, points on one line (the rotation about it is
            not observable, Lemma 9.3.1), a base near 180 deg for the Gibbs method.
    """
    if method not in BASE_METHODS:
        raise HandEyeError(f"unknown base method {method!r}; use one of {', '.join(BASE_METHODS)}")
    U, V = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
    w = np.ones(len(U)) if weights is None else np.asarray(weights, dtype=np.float64)
    if U.shape != V.shape or U.ndim != 2 or U.shape[1] != 3 or w.shape != (len(U),):
        raise HandEyeError(f"expected (m, 3) point pairs and (m,) weights, got {U.shape}, {V.shape}, {w.shape}")
    if len(U) < 3:
        raise HandEyeError(f"{len(U)} measured points are too few for the base: at least 3 not on one line are "
                           "needed (book Lemma 9.3.1), 6 or more for a usable answer (Table 9.5.1)")
    s = np.linalg.svd(U - U.mean(axis=0), compute_uv=False)
    if s[1] < COLLINEAR_RATIO * s[0]:
        raise HandEyeError("the measured points lie on one line: the base's rotation about it cannot be found "
                           "(book Lemma 9.3.1); measure points off that line")
    R = _rotation(method, U, V, w)
    t = (w[:, None] * (V - U @ R.T)).sum(axis=0) / w.sum()
    res = V - (U @ R.T + t)
    dof = max(3 * len(U) - 6, 1)
    sigma2 = float(np.sum(w[:, None] * res ** 2) / dof)
    J = np.concatenate([np.tile(np.eye(3), (len(U), 1, 1)), -se3.skew(U @ R.T)], axis=2)  # d v / d [dt; dtheta]
    N = np.einsum("n,nai,naj->ij", w, J, J)
    return BaseFit(method, se3.make_transform(R, t), res, sigma2 * np.linalg.pinv(N))
