"""Book chapter 8: hand/eye calibration A X = X B from relative motions.

- `book_linear`: section III, the rotation from the Gibbs vector z = tan(omega/2) k_X of
  Omega(k_A + k_B) z = k_B - k_A (8.3.12, the corrected form of 8.3.4/8.3.10, notes E8-1), then the translation
  from (R_A - I) p_X = R_X p_B - p_A (8.3.21).
- `book_nonlinear`: section IV, the one-stage Gauss-Newton on f_i = Omega(k_A + k_B) z - k_B + k_A and
  g_i = Omega(u + p_B) z - p_B + u, u = (R_A - I) p_X + p_A (8.4.6-8.4.8), with the book's Jacobian
  (8.4.9-8.4.14); `position_only` drops the f_i (the tool-calibration variant, Theorem 8.4.2).

Both re-centre on the current estimate (A' = X0^-1 A X0, so X = X0 X'): the Gibbs vector is singular at
omega = pi, a property of the parameterisation, not of the data (notes 2.3, 2.5).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.handeye._motions import Motions, axis_angle

Array = npt.NDArray[np.float64]

#: Motions rotating less than this carry no usable axis (notes 2.10: drop below 2 deg); the book's unit-axis
#: rows would weight them as much as a large rotation.
MIN_AXIS_ANGLE_RAD = np.deg2rad(1.0)
#: Motions within this of 180 deg have an axis of ambiguous sign (Theorem 8.3.1's remark): left out of the
#: rotation rows.
NEAR_PI_RAD = np.deg2rad(2.0)
#: Re-centre when the rotation of X exceeds this (the Gibbs vector grows as tan(omega/2)).
RECENTRE_ANGLE_RAD = np.deg2rad(90.0)
_MAX_ITERATIONS = 30


def lstsq(M: npt.ArrayLike, b: npt.ArrayLike) -> Array:
    """The least-squares solution x of M x = b (minimum norm when M is rank deficient)."""
    return np.asarray(np.linalg.lstsq(np.asarray(M), np.asarray(b), rcond=None)[0], dtype=np.float64)


def project_rotation(M: npt.ArrayLike) -> Array:
    """The rotation nearest to M (3, 3) in the Frobenius norm (SVD, det +1)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def rotation_from_gibbs(z: Array) -> Array:
    """R (3, 3) of the Gibbs vector z = tan(omega/2) k (8.3.19-8.3.20)."""
    n = float(np.linalg.norm(z))
    if n < 1e-300:
        return np.eye(3)
    return se3.axis_angle_rotation(z / n, 2.0 * np.arctan(n))[:3, :3]


def informative(m: Motions) -> npt.NDArray[np.bool_]:
    """(M,) the motions whose rotation axis is usable: turned by at least MIN_AXIS_ANGLE_RAD and not within
    NEAR_PI_RAD of 180 deg."""
    return (m.angle_a >= MIN_AXIS_ANGLE_RAD) & (np.pi - m.angle_a >= NEAR_PI_RAD)


def _gibbs_rotation(ka: Array, kb: Array) -> Array:
    """Least-squares Gibbs vector of Omega(k_A + k_B) z = k_B - k_A over the motions (8.3.14)."""
    G = se3.skew(ka + kb).reshape(-1, 3)
    h = (kb - ka).reshape(-1)
    return lstsq(G, h)


def _translation(RA: Array, pA: Array, pB: Array, R_X: Array) -> Array:
    """p_X from (R_A - I) p_X = R_X p_B - p_A stacked over the motions (8.3.21-8.3.22)."""
    M = (RA - np.eye(3)).reshape(-1, 3)
    rhs = (pB @ R_X.T - pA).reshape(-1)
    return lstsq(M, rhs)


def book_linear(m: Motions) -> Array:
    """X (4, 4) by the book's two-stage linear solution (rotation, then translation) of A X = X B.

    Args:
        m: the motions (at least two with non-parallel axes; the caller checks degeneracy).
    """
    use = informative(m)
    ka, kb = m.axis_a[use], m.axis_b[use]
    R_X = rotation_from_gibbs(_gibbs_rotation(ka, kb))
    if np.arccos(np.clip((np.trace(R_X) - 1.0) / 2.0, -1.0, 1.0)) > RECENTRE_ANGLE_RAD:
        # X = X' R0 with A X' = X' (R0 B R0^T): k_B' = R0 k_B, and X' is far from pi.
        R0 = R_X
        R_X = rotation_from_gibbs(_gibbs_rotation(ka, kb @ R0.T)) @ R0
    p_X = _translation(m.A[:, :3, :3], m.A[:, :3, 3], m.B[:, :3, 3], R_X)
    return se3.make_transform(R_X, p_X)


def book_nonlinear(m: Motions, X0: Array, *, position_only: bool = False,
                   weight: float | None = None) -> Array:
    """X (4, 4) by the book's one-stage iterative solution of A X = X B, started at X0.

    Args:
        m: the motions.
        X0: (4, 4) the start (the linear solution: the book's choice, line 4764).
        position_only: use only the position equations g_i (the sensor's orientation unused).
        weight: w of E = sum f^T f + w sum g^T g (8.4.8); None balances the two parts by their residuals at X0
            (the book notes that units change the answer, remark 7: w must come from the data, not be fixed).
    """
    X = np.array(X0, dtype=np.float64)
    use = informative(m)
    w = 1.0 if position_only else weight
    for _ in range(_MAX_ITERATIONS):
        # Re-centre: A' = X^-1 A X, so the correction X' is near the identity (z = 0, p' = 0).
        Ap = se3.inverse(X) @ m.A @ X
        RA, pA, pB = Ap[:, :3, :3], Ap[:, :3, 3], m.B[:, :3, 3]
        g = pA - pB  # at z = 0, p' = 0: u = p_A, g = u - p_B
        Jg = np.concatenate([se3.skew(pB + pA), RA - np.eye(3)], axis=2).reshape(-1, 6)
        rows_r, rows_J = [g.reshape(-1)], [Jg]
        if not position_only:
            ka, _ = axis_angle(Ap[use][:, :3, :3])
            kb = m.axis_b[use]
            f = (ka - kb).reshape(-1)
            Jf = np.concatenate([se3.skew(ka + kb), np.zeros((len(ka), 3, 3))], axis=2).reshape(-1, 6)
            if w is None:
                w = float(np.mean(f ** 2) / max(np.mean(g ** 2), 1e-300)) if np.any(g) else 1.0
            rows_r.insert(0, f)
            rows_J.insert(0, Jf)
            rows_r[1] = rows_r[1] * np.sqrt(w)
            rows_J[1] = rows_J[1] * np.sqrt(w)
        r, J = np.concatenate(rows_r), np.concatenate(rows_J)
        step = lstsq(J, -r)
        X = X @ se3.make_transform(rotation_from_gibbs(step[:3]), step[3:])
        if np.max(np.abs(step)) < 1e-13:
            break
    return X


def mean_transform(Ts: Array) -> Array:
    """The mean of transforms (N, 4, 4): mean translation, mean rotation matrix projected onto SO(3)."""
    return se3.make_transform(project_rotation(Ts[:, :3, :3].sum(axis=0)), Ts[:, :3, 3].mean(axis=0))


def y_from_x(A: Array, B: Array, X: Array) -> Array:
    """Y (4, 4) of A_i X = Y B_i given X: the mean of A_i X B_i^-1."""
    return mean_transform(A @ X @ se3.inverse(B))
