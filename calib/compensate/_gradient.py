"""Gradient-based compensation steps (book section 11.IV.C-D): Newton-Raphson, damped least squares and
the LQR formulation, with the weight helpers of eqs. 11.4.26-11.4.27.

Every step solves y + J dq = 0 (eq. 11.4.1) for the joint correction dq, where y = [d; delta] is the
pose error predicted at the current joints (position first) and J the manipulator Jacobian in the same
frame (`manipulator_jacobian`). All functions broadcast over a leading batch axis (one row per target).

The printed weight matrix of eq. 11.4.26 lists the orientation block first although y puts position
first (erratum E22): `pose_weights` names the blocks instead of relying on an order.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def pose_weights(reach_m: npt.ArrayLike, *, k_p: float = 1.0, k_o: float = 1.0) -> Array:
    """The task-space weight Q = diag(k_p / |p|^2 I3, k_o I3) of eq. 11.4.26 (block order of E22).

    Position error then counts relative to the reach |p| (the tool's distance from the base), so that
    metres and radians weigh alike.

    Args:
        reach_m: (*batch,) |p|, m; must be positive.
        k_p: position priority (>= 0).
        k_o: orientation priority (>= 0).

    Returns:
        (*batch, 6) the diagonal of Q.
    """
    r = np.asarray(reach_m, dtype=np.float64)
    out = np.empty((*r.shape, 6))
    out[..., :3] = (k_p / r**2)[..., None]
    out[..., 3:] = k_o
    return out


def joint_damping(gamma: float, travel: npt.ArrayLike, penalty: npt.ArrayLike | None = None) -> Array:
    """The per-joint damping gamma_k = delta_k gamma / travel_k^2 of eq. 11.4.27.

    Dividing by the squared travel (the notes' q_range) puts revolute and prismatic corrections on one
    scale. delta_k = inf freezes joint k.

    Args:
        gamma: overall damping (>= 0; the book's simulations used 0.01 with penalties, 1e-4 without).
        travel: (n,) each joint's total travel (upper - lower limit), rad or m.
        penalty: (*batch, n) delta_k (>= 1 near a limit or a singular zone), or None for all 1.

    Returns:
        (*batch, n) gamma_k.
    """
    travel = np.asarray(travel, dtype=np.float64)
    delta = np.ones_like(travel) if penalty is None else np.asarray(penalty, dtype=np.float64)
    with np.errstate(invalid="ignore"):  # inf * 0 for a frozen joint with gamma = 0 stays a freeze
        g = delta * gamma / travel**2
    return np.where(np.isinf(delta), np.inf, g)


def newton_step(J: Array, y: Array) -> Array:
    """dq = -J^+ y (eq. 11.4.14; the pseudo-inverse gives the least-norm correction of a redundant arm).

    Args:
        J: (*batch, m, n) Jacobian (m = 6, or 3 for position-only rows).
        y: (*batch, m) pose error.

    Returns:
        (*batch, n) dq. Near a singular J this is huge: the caller checks `smallest_singular_value`.
    """
    return -np.einsum("...ij,...j->...i", np.linalg.pinv(J), y)


def dls_step(J: Array, y: Array, Q: Array, G: Array) -> Array:
    """dq = -(J^T Q J + G)^-1 J^T Q y, the minimiser of (y + J dq)^T Q (y + J dq) + dq^T G dq (eqs. 11.4.15-16).

    Args:
        J: (*batch, 6, n) Jacobian.
        y: (*batch, 6) pose error.
        Q: (*batch, 6) the diagonal of the task weight (`pose_weights`).
        G: (*batch, n) the diagonal of the joint damping (`joint_damping`); inf freezes a joint.

    Returns:
        (*batch, n) dq.
    """
    frozen = np.isinf(G)
    JQ = np.swapaxes(J, -1, -2) * Q[..., None, :]
    A = JQ @ J + np.eye(J.shape[-1]) * np.where(frozen, 0.0, G)[..., None, :]
    b = -np.einsum("...ij,...j->...i", JQ, y)
    # A frozen joint keeps dq = 0: its row and column become the identity's.
    A = np.where(frozen[..., :, None] | frozen[..., None, :], np.eye(J.shape[-1]), A)
    b = np.where(frozen, 0.0, b)
    return np.linalg.solve(A, b[..., None])[..., 0]


def lqr_step(J: Array, y: Array, Q: Array, G: Array) -> tuple[Array, Array]:
    """The book's LQR compensation (eqs. 11.4.17-11.4.24): the joints as the stages of y_{k+1} = y_k + J_k u_k.

    Minimises y_{n+1}^T Q y_{n+1} + sum_k gamma_k u_k^2 by the backward Riccati recursion

        P <- Q;  for k = n .. 1:  v_k = -(J_k^T P) / (J_k^T P J_k + gamma_k);  P <- P + (P J_k) v_k

    (erratum E21: v_k is a row vector) and the forward pass u_k = v_k y_k, y_{k+1} = y_k + J_k u_k. With
    G = diag(gamma) its u equals the DLS dq (notes T11.2); it needs no matrix inverse and streams the
    corrections joint by joint.

    Args:
        J: (*batch, 6, n); y: (*batch, 6); Q: (*batch, 6) diagonal; G: (*batch, n) gamma_k (inf freezes).

    Returns:
        u: (*batch, n) the joint corrections; cost: (*batch,) the minimum cost y^T P y (eq. 11.4.24).
    """
    n = J.shape[-1]
    P = np.zeros((*Q.shape, 6))
    P[...] = np.eye(6) * Q[..., None, :]
    V = np.zeros((*y.shape[:-1], n, 6))
    for k in range(n - 1, -1, -1):
        Jk = J[..., :, k]
        PJ = np.einsum("...ij,...j->...i", P, Jk)
        denom = np.einsum("...i,...i->...", Jk, PJ) + G[..., k]
        # gamma_k = 0 with J_k in P's null space (or a frozen joint): no correction from this stage.
        ok = np.isfinite(denom) & (denom > 1e-300)
        v = np.where(ok[..., None], -PJ / np.where(ok, denom, 1.0)[..., None], 0.0)
        V[..., k, :] = v
        P = P + PJ[..., :, None] * v[..., None, :]
    cost = np.einsum("...i,...ij,...j->...", y, P, y)
    u = np.zeros((*y.shape[:-1], n))
    yk = np.array(y)
    for k in range(n):
        u[..., k] = np.einsum("...i,...i->...", V[..., k, :], yk)
        yk = yk + J[..., :, k] * u[..., k, None]
    return u, cost


def smallest_singular_value(J: Array, Q: Array) -> Array:
    """sigma_min of Q^(1/2) J, the weighted Jacobian: (*batch,). Small means near a singular configuration
    (in the weighted units, a fraction of the reach per rad). The rank counted is that of the weighted rows
    (3 for a position-only target), bounded by the joints."""
    s = np.linalg.svd(np.sqrt(Q)[..., :, None] * J, compute_uv=False)
    rank = np.minimum((Q > 0).sum(axis=-1), J.shape[-1])  # 3 for a position-only target
    return np.asarray(np.take_along_axis(s, np.maximum(rank - 1, 0)[..., None], axis=-1)[..., 0], dtype=np.float64)


def flop_counts(n: int, m: int = 6) -> tuple[float, float]:
    """The book's operation counts with J, Q and gamma precomputed (section 11.IV.D): DLS by Gaussian
    elimination 0.33 n^3 + 0.5 m n^2, LQR 7 m^2 n."""
    return 0.33 * n**3 + 0.5 * m * n**2, 7.0 * m**2 * n
