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
from calib.models import KinematicModel, pose_jacobian_fd

Array = npt.NDArray[np.float64]


def pose_jacobian(model: KinematicModel, params: npt.ArrayLike, qs: npt.ArrayLike) -> Array:
    """See `pose_jacobian_and_poses`; the Jacobian only."""
    return pose_jacobian_and_poses(model, params, qs)[0]


def pose_jacobian_and_poses(model: KinematicModel, params: npt.ArrayLike, qs: npt.ArrayLike, *,
                            frames: Array | None = None,
                            columns: npt.NDArray[np.intp] | None = None) -> tuple[Array, Array]:
    """d[p; phi]/d(params) of the tool pose in the world frame, analytic: (N, 6, n_params).

    Summed over the shapes b, with R_b, p_b the world pose of the frame after S_b and (v_b, w_b) the
    local twists: J_w = sum R_b w_b and J_p = sum R_b v_b + sum [p_b - p_tool]x R_b w_b, each sum a single
    matrix product over all shapes at once (the lever arm is formed first, so that a rotation about the
    tool point gives an exact zero).

    Args:
        model: the kinematic model.
        params: (n_params,) parameter vector.
        qs: (N, n_joints) joint readings.
        frames: `model.link_frames(params, qs)` when the caller has it already.
        columns: only these parameters' columns (the solver's free set), in this order; default all.
    Returns:
        (N, 6, n_params): rows 0-2 the position derivative (m per unit), rows 3-5 the rotation-vector
        derivative, both in the world frame; and the tool poses (N, 4, 4).
    """
    p = np.asarray(params, dtype=np.float64)
    qs = np.atleast_2d(np.asarray(qs, dtype=np.float64))
    F = model.link_frames(p, qs) if frames is None else frames  # (N, B, 4, 4): after S_b
    tw = model.shape_twists(p)  # (B, 6, P)
    if columns is not None:
        tw = tw[:, :, columns]
    n, b = F.shape[0], F.shape[1]
    R = F[:, :, :3, :3]
    R_flat = np.swapaxes(R, 1, 2).reshape(n, 3, 3 * b)  # [R_0 R_1 ... R_B]
    V = tw[:, :3, :].reshape(3 * b, -1)
    W = tw[:, 3:, :].reshape(3 * b, -1)
    arm = F[:, :, :3, 3] - F[:, -1:, :3, 3]
    PR = np.swapaxes(se3.skew(arm) @ R, 1, 2).reshape(n, 3, 3 * b)
    J = np.empty((n, 6, tw.shape[2]))
    np.matmul(R_flat, W, out=J[:, 3:])
    J[:, :3] = R_flat @ V + PR @ W
    return J, F[:, -1]


def pose_jacobian_central(model: KinematicModel, params: npt.ArrayLike, qs: npt.ArrayLike, *,
                          step: float = 1e-6) -> Array:
    """The same Jacobian by central differences of `se3.pose_error` (the finite-difference error model of
    book section 5.III, with central rather than forward steps): (N, 6, n_params)."""
    qs = np.atleast_2d(np.asarray(qs, dtype=np.float64))
    return pose_jacobian_fd(model, params, qs, step=step).reshape(len(qs), 6, -1)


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
