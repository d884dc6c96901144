"""The identification Jacobian: analytic, from differential transformations (book chapter 5).

For a parameter p of shape S_i, with F_i the world pose of the frame after S_i and xi = (v, w) its
local twist (the book's K_i column, `KinematicModel.shape_twists`),

    d p_tool / dp = R_F v + (R_F w) x (p_tool - p_F),     d phi / dp = R_F w,

the adjoint stacking of Theorem 5.4.1 written directly in the world frame, where pose errors live
(`se3.pose_error`: [d; delta], translation first). A central-difference version checks it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.models import KinematicModel

Array = npt.NDArray[np.float64]


def pose_jacobian(model: KinematicModel, params: npt.ArrayLike, qs: npt.ArrayLike) -> Array:
    """d[p; phi]/d(params) of the tool pose in the world frame, analytic: (N, 6, n_params).

    Args:
        model: the kinematic model.
        params: (n_params,) parameter vector.
        qs: (N, n_joints) joint readings.
    Returns:
        Rows 0-2 the position derivative (m per unit), rows 3-5 the rotation-vector derivative, both in
        the world frame.
    """
    p = np.asarray(params, dtype=np.float64)
    qs = np.atleast_2d(np.asarray(qs, dtype=np.float64))
    frames = model.link_frames(p, qs)  # (N, n+1, 4, 4): frame i is the pose after S_i
    twists = model.shape_twists(p)  # (n+1, 6, P)
    p_tool = frames[:, -1, :3, 3]
    J = np.zeros((qs.shape[0], 6, p.size))
    for i in range(model.n_joints + 1):
        cols = np.flatnonzero(np.any(twists[i] != 0.0, axis=0))
        if cols.size == 0:
            continue
        R = frames[:, i, :3, :3]
        v = np.einsum("nij,jk->nik", R, twists[i, :3][:, cols])
        w = np.einsum("nij,jk->nik", R, twists[i, 3:][:, cols])
        arm = (p_tool - frames[:, i, :3, 3])[:, :, None]
        J[:, :3, cols] += v + np.cross(w, arm, axisa=1, axisb=1, axisc=1)
        J[:, 3:, cols] += w
    return J


def pose_jacobian_central(model: KinematicModel, params: npt.ArrayLike, qs: npt.ArrayLike, *,
                          step: float = 1e-6) -> Array:
    """The same Jacobian by central differences of `se3.pose_error` (the finite-difference error model of
    book section 5.III, with central rather than forward steps): (N, 6, n_params)."""
    p0 = np.asarray(params, dtype=np.float64)
    qs = np.atleast_2d(np.asarray(qs, dtype=np.float64))
    T0 = model.fk(p0, qs)
    J = np.empty((qs.shape[0], 6, p0.size))
    for k in range(p0.size):
        dp = np.zeros_like(p0)
        dp[k] = step
        J[:, :, k] = (se3.pose_error(model.fk(p0 + dp, qs), T0) - se3.pose_error(model.fk(p0 - dp, qs), T0)) \
            / (2 * step)
    return J


def so3_left_jacobian_inverse(phi: npt.ArrayLike) -> Array:
    """J_l^-1(phi) (*batch, 3, 3): d log(exp(e) R) / de at e = 0, for R = exp(phi).

    The residual log(R_pred R_meas^T) moves by J_l^-1 times the world-frame rotation of R_pred, so
    including it makes the residual Jacobian exact away from a zero residual (Taylor branch near 0).
    """
    phi = np.asarray(phi, dtype=np.float64)
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = se3.skew(phi)
    small = theta < 1e-6
    safe = np.where(small, 1.0, theta)
    coef = np.where(small, 1.0 / 12.0,
                    (1.0 / safe**2) - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(np.where(small, 1.0, safe))))
    return np.eye(3) - 0.5 * K + coef * (K @ K)
