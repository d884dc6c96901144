"""Book chapter 10: base and tool together, A_i X = Y B_i, and its weighted nonlinear refinement.

`book_linear_axyb` is the chapter's linear solution (Lemma 10.3.2 with the notes' corrections): with unit
quaternions a, b, x, y of R_A, R_B, R_X, R_Y, a (x) x = y (x) b; the scalar part gives
x0 = (a.x + b0 y0 - b.y) / a0 (corrected 10.3.9, E8), and the vector part divided by y0 is G_i w = c_i in
w = [x/y0; y/y0] with G_i = [a0 I + [a]x + a a^T/a0, -b0 I + [b]x - a b^T/a0], c_i = b - (b0/a0) a (10.3.5-6).
The rows are multiplied by a0 (notes P2: no 1/a0 blow-up near theta_A = pi); y0 = (1 + |w_y|^2)^-1/2
(corrected 10.3.16, E9); x0 is the least-squares value over all poses (notes P8), not one pose's. The quaternion
signs are made consistent first (notes P1, not in the book): a (x) x = s_i y (x) b_i holds for a common s only
when every b_i has the sign that gives b_i.b_j the sign of a_i.a_j. When Y turns by nearly pi (y0 -> 0, P3)
every A_i is pre-rotated by R0 = R_Y^T of a first solve, and Y = R0^T Y'. Positions: [R_Ai, -I][p_X; p_Y] =
R_Y p_Bi - p_Ai (10.3.23-25).

`refine_axyb` minimises the whitened pose residuals e_i = [p(A_i X) - p(Y B_i); log(R(A_i X) R(Y B_i)^T)]
over X and Y by Gauss-Newton, each residual weighted by its covariance from the robot's and the camera's pose
covariances; without them, by two variance components (position, orientation) estimated from the residuals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.handeye._axxb import lstsq
from calib.handeye._data import inverse_perturbation_jacobian

Array = npt.NDArray[np.float64]

#: Pre-rotate when |y0| is below this (Y turned by more than ~157 deg).
MIN_Y0 = 0.2
_MAX_ITERATIONS = 50
_MAX_COMPONENT_PASSES = 30


def _consistent_signs(a: Array, b: Array) -> Array:
    """b (N, 4) with signs flipped so that sign(b_i.b_j) = sign(a_i.a_j) along a spanning tree that links each
    pose to the already signed pose of largest |a_i.a_j| (a small |a_i.a_j| leaves the sign undecided)."""
    n = len(a)
    b = b.copy()
    dots = np.abs(a @ a.T)
    done = np.zeros(n, dtype=bool)
    done[0] = True
    for _ in range(n - 1):
        sub = np.where(done[None, :] & ~done[:, None], dots, -1.0)
        i, j = np.unravel_index(int(np.argmax(sub)), sub.shape)
        if np.sign(b[i] @ b[j]) != np.sign(a[i] @ a[j]):
            b[i] = -b[i]
        done[i] = True
    return b


def _rotations(RA: Array, RB: Array) -> tuple[Array, Array, float]:
    a = se3.quat_from_matrix(RA)
    b = _consistent_signs(a, se3.quat_from_matrix(RB))
    a0, av, b0, bv = a[:, 0], a[:, 1:], b[:, 0], b[:, 1:]
    eye = np.eye(3)
    Gx = a0[:, None, None] ** 2 * eye + a0[:, None, None] * se3.skew(av) + np.einsum("ni,nj->nij", av, av)
    Gy = (-(a0 * b0)[:, None, None] * eye + a0[:, None, None] * se3.skew(bv) - np.einsum("ni,nj->nij", av, bv))
    G = np.concatenate([Gx, Gy], axis=2).reshape(-1, 6)
    c = (a0[:, None] * bv - b0[:, None] * av).reshape(-1)
    w = lstsq(G, c)
    y0 = 1.0 / np.sqrt(1.0 + w[3:] @ w[3:])
    xv, yv = y0 * w[:3], y0 * w[3:]
    # a0 x0 = a.x + b0 y0 - b.y for every pose: the least-squares x0.
    x0 = float(a0 @ (av @ xv + b0 * y0 - bv @ yv) / (a0 @ a0))
    x = np.array([x0, *xv])
    return se3.matrix_from_quat(x / np.linalg.norm(x)), se3.matrix_from_quat(np.array([y0, *yv])), float(y0)


def book_linear_axyb(A: Array, B: Array) -> tuple[Array, Array]:
    """(X, Y) (4, 4) each of A_i X = Y B_i by the book's linear solution (module docstring).

    Args:
        A, B: (N, 4, 4), N >= 3 with relative rotations about non-parallel axes (the caller checks).
    """
    RA, RB = A[:, :3, :3], B[:, :3, :3]
    R_X, R_Y, y0 = _rotations(RA, RB)
    if y0 < MIN_Y0:
        R0 = R_Y.T  # (R0 R_A) R_X = (R0 R_Y) R_B with R0 R_Y near the identity
        R_X, R_Yp, _ = _rotations(R0 @ RA, RB)
        R_Y = R0.T @ R_Yp
    F = np.concatenate([RA, np.broadcast_to(-np.eye(3), RA.shape)], axis=2).reshape(-1, 6)
    rhs = (B[:, :3, 3] @ R_Y.T - A[:, :3, 3]).reshape(-1)
    p = lstsq(F, rhs)
    return se3.make_transform(R_X, p[:3]), se3.make_transform(R_Y, p[3:])


def _left_jacobian_inverse(phi: Array) -> Array:
    """(N, 3, 3) J_l^-1(phi): log(exp(d) exp(phi)) = phi + J_l^-1(phi) d + O(d^2)."""
    theta = np.linalg.norm(phi, axis=-1)[:, None, None]
    K = se3.skew(phi)
    small = theta < 1e-6
    t = np.where(small, 1.0, theta)
    coef = np.where(small, 1.0 / 12.0, 1.0 / t ** 2 - (1.0 + np.cos(t)) / (2.0 * t * np.sin(t)))
    return np.eye(3) - 0.5 * K + coef * (K @ K)


def _rotation_log(R: Array) -> Array:
    """(N, 3) rotation vectors of (N, 3, 3) rotations: the closed form away from pi (residual rotations are
    small; scipy's general conversion is ten times slower and stays for the rest)."""
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    if np.all(theta < 3.0):
        s = np.sin(theta)
        factor = np.where(theta < 1e-8, 0.5, theta / (2.0 * np.where(theta < 1e-8, 1.0, s)))
        return factor[:, None] * v
    return se3.rotation_log(R)


def pose_residuals(A: Array, B: Array, X: Array, Y: Array) -> Array:
    """(N, 6) e_i = [p(A_i X) - p(Y B_i); log(R(A_i X) R(Y B_i)^T)], in the base frame (m, rad)."""
    AX, YB = A @ X, Y @ B
    return np.concatenate([AX[:, :3, 3] - YB[:, :3, 3],
                           _rotation_log(AX[:, :3, :3] @ np.swapaxes(YB[:, :3, :3], 1, 2))], axis=1)


def residual_jacobian(A: Array, B: Array, X: Array, Y: Array) -> tuple[Array, Array]:
    """(e (N, 6), J (N, 6, 12)): the residuals and their derivatives with respect to [dp_X, dtheta_X, dp_Y,
    dtheta_Y], each pose perturbed as p' = p + dp, R' = exp(dtheta) R (calib.camera.PoseEstimate's convention)."""
    e = pose_residuals(A, B, X, Y)
    RA, RY, pB = A[:, :3, :3], Y[:3, :3], B[:, :3, 3]
    M = (A @ X)[:, :3, :3] @ np.swapaxes((Y @ B)[:, :3, :3], 1, 2)
    Jinv = _left_jacobian_inverse(e[:, 3:])
    n = len(A)
    J = np.zeros((n, 6, 12))
    J[:, :3, 0:3] = RA
    J[:, :3, 6:9] = -np.eye(3)
    J[:, :3, 9:12] = se3.skew(pB @ RY.T)
    J[:, 3:, 3:6] = Jinv @ RA
    J[:, 3:, 9:12] = -Jinv @ M
    return e, J


def residual_covariances(A: Array, X: Array, Y: Array, cov_A: Array | None, cov_B: Array | None) -> Array:
    """(N, 6, 6) covariance of e_i from the covariances of A_i and B_i (each [dp; dtheta] in its left frame)."""
    n = len(A)
    C = np.zeros((n, 6, 6))
    if cov_A is not None:
        JA = np.tile(np.eye(6), (n, 1, 1))
        JA[:, :3, 3:] = -se3.skew(A[:, :3, :3] @ X[:3, 3])
        C += JA @ cov_A @ np.swapaxes(JA, 1, 2)
    if cov_B is not None:
        JB = np.zeros((6, 6))
        JB[:3, :3] = JB[3:, 3:] = -Y[:3, :3]
        C += JB @ cov_B @ JB.T
    return C


@dataclass(frozen=True)
class RefinedSolution:
    """The weighted least-squares X and Y of A_i X = Y B_i.

    Attributes:
        X, Y: (4, 4).
        covariance: (12, 12) of [dp_X, dtheta_X, dp_Y, dtheta_Y] (m, rad; X's in its left frame, Y's in base).
        residuals: (N, 6) e_i at the solution (m, rad).
        sigma0: a-posteriori standard deviation of unit weight (1 when the data fit their stated noise).
        noise_source: "covariances" (the poses' covariances, scaled by sigma0^2 unless known) or "estimated"
            (variance components from the residuals).
        noise_components: the estimated components' standard deviations by name (NOISE_COMPONENTS; empty with
            covariances).
        iterations: Gauss-Newton iterations, all passes together.
        mean_residual_covariance: (6, 6) the mean covariance of e_i the weights assumed.
    """

    X: Array
    Y: Array
    covariance: Array
    residuals: Array
    sigma0: float
    noise_source: str
    noise_components: tuple[tuple[str, float], ...]
    iterations: int
    mean_residual_covariance: Array


#: The variance components estimated when the poses come without covariances: position noise (isotropic, from
#: robot and camera alike, m), the robot's orientation noise (base frame) and the camera's (camera frame), rad.
#: Rotation noise reaches the position residual through lever arms, which is why the two are kept apart.
NOISE_COMPONENTS = ("position_m", "robot_orientation_rad", "camera_orientation_rad")
#: With the camera poses' covariances (from PnP): their scale factor and the robot's two components.
NOISE_COMPONENTS_WITH_CAMERA = ("camera_covariance_scale", "robot_position_m", "robot_orientation_rad")


def unit_covariances(A: Array, B: Array, X: Array, Y: Array, b_inverts_camera: bool,
                     cov_B: Array | None = None) -> Array:
    """(3, N, 6, 6): the residual covariance of each noise component at unit variance (m^2 or rad^2 per axis):
    NOISE_COMPONENTS, or NOISE_COMPONENTS_WITH_CAMERA when cov_B (N, 6, 6), B's covariances, are given.

    Args:
        b_inverts_camera: B_i is T_target_camera_i (eye-in-hand), the inverse of the camera's view.
    """
    n = len(A)
    rot = np.tile(np.diag([0.0, 0.0, 0.0, 1.0, 1.0, 1.0]), (n, 1, 1))
    pos = np.tile(np.diag([1.0, 1.0, 1.0, 0.0, 0.0, 0.0]), (n, 1, 1))
    robot_rot = residual_covariances(A, X, Y, rot, None)
    if cov_B is not None:
        return np.stack([residual_covariances(A, X, Y, None, cov_B), pos, robot_rot])
    cam = rot
    if b_inverts_camera:
        J = np.array([inverse_perturbation_jacobian(T) for T in se3.inverse(B)])
        cam = J @ cam @ np.swapaxes(J, 1, 2)
    return np.stack([pos, robot_rot, residual_covariances(A, X, Y, None, cam)])


def _gauss_newton(A: Array, B: Array, X: Array, Y: Array, W_half: Array) -> tuple[Array, Array, int]:
    """Minimise sum |W_half_i e_i|^2 (W_half (N, 6, 6)) from (X, Y); step halving keeps the cost falling."""
    def cost(X: Array, Y: Array) -> float:
        return float(np.sum(np.einsum("nij,nj->ni", W_half, pose_residuals(A, B, X, Y)) ** 2))

    current = cost(X, Y)
    for it in range(1, _MAX_ITERATIONS + 1):
        e, J = residual_jacobian(A, B, X, Y)
        r = np.einsum("nij,nj->ni", W_half, e).reshape(-1)
        step = lstsq((W_half @ J).reshape(-1, 12), -r)
        Xn, Yn, new = X, Y, current
        for _ in range(20):
            Xn, Yn = _apply(X, step[:6]), _apply(Y, step[6:])
            new = cost(Xn, Yn)
            if new <= current * (1.0 + 1e-12):
                break
            step = step / 2.0
        else:
            return X, Y, it  # no step lowers the cost: at the minimum to rounding
        done = current - new <= 1e-14 * max(current, 1e-300) or np.max(np.abs(step)) < 1e-14
        X, Y, current = Xn, Yn, new
        if done:
            return X, Y, it
    return X, Y, _MAX_ITERATIONS


def _apply(T: Array, xi: Array) -> Array:
    R = se3.axis_angle_rotation(xi[3:] / max(np.linalg.norm(xi[3:]), 1e-300), np.linalg.norm(xi[3:]))[:3, :3]
    return se3.make_transform(R @ T[:3, :3], T[:3, 3] + xi[:3])


def _inverse(N: Array) -> Array:
    """The (pseudo-)inverse of a normal matrix: the covariance of the unknowns."""
    return np.asarray(np.linalg.pinv(N), dtype=np.float64)


def _whitening(C: Array) -> Array:
    """(N, 6, 6) L_i^-1 with C_i = L_i L_i^T."""
    return np.asarray(np.linalg.inv(np.linalg.cholesky(C)), dtype=np.float64)


def _information(A: Array, B: Array, X: Array, Y: Array, C: Array) -> tuple[Array, Array, Array]:
    """(whitened residuals (6N,), whitened Jacobian (6N, 12), W_half (N, 6, 6)) for residual covariances C."""
    W_half = _whitening(C)
    e, J = residual_jacobian(A, B, X, Y)
    return np.einsum("nij,nj->ni", W_half, e).reshape(-1), (W_half @ J).reshape(-1, 12), W_half


def cramer_rao_bound(A: Array, B: Array, X: Array, Y: Array, cov_A: Array | None, cov_B: Array | None) -> Array:
    """(12, 12) the first-order Cramer-Rao bound on [dp_X, dtheta_X, dp_Y, dtheta_Y] for Gaussian pose noise of
    covariances cov_A, cov_B (N, 6, 6, or None for noise-free), at the true A_i, B_i, X, Y.

    With the residual e_i's covariance C_i = G_i blockdiag(cov_A_i, cov_B_i) G_i^T (residual_covariances), the
    Fisher information of the errors-in-variables model A_i X = Y B_i is sum J_i^T C_i^-1 J_i to first order
    (the nuisance true poses eliminated), which is the normal matrix of the weighted refinement: with the true
    noise, its covariance is this bound.
    """
    _, Jw, _ = _information(A, B, X, Y, residual_covariances(A, X, Y, cov_A, cov_B) + 1e-30 * np.eye(6))
    return _inverse(Jw.T @ Jw)


def refine_axyb(A: Array, B: Array, X0: Array, Y0: Array, *, cov_A: Array | None = None,
                cov_B: Array | None = None, known: bool = False, b_inverts_camera: bool = False) -> RefinedSolution:
    """Weighted nonlinear least squares of A_i X = Y B_i over all poses, from (X0, Y0).

    Args:
        A, B: (N, 4, 4) the poses of A_i X = Y B_i.
        X0, Y0: (4, 4) the start.
        cov_A, cov_B: (N, 6, 6) covariances of A_i and B_i ([dp; dtheta] in their left frames), or None. With
            cov_A (or `known`) the covariances are the weights, scaled by sigma0^2 unless known; otherwise
            three variance components are estimated from the residuals (Foerstner's iteration, alternating with
            the fit): NOISE_COMPONENTS, or with cov_B NOISE_COMPONENTS_WITH_CAMERA (B's covariances scaled,
            plus the robot's noise).
        known: the covariances are the true noise: the result's covariance is not scaled by sigma0^2.
        b_inverts_camera: B_i is the inverse of the camera's view (eye-in-hand), for the camera's component.
    """
    n = len(A)
    X, Y = X0, Y0
    iterations = 0
    dof = max(6 * n - 12, 1)
    if cov_A is not None or known:
        for _ in range(3):  # the weights depend on X and Y (lever arms); they settle in two passes
            C = residual_covariances(A, X, Y, cov_A, cov_B)
            X, Y, it = _gauss_newton(A, B, X, Y, _whitening(C + 1e-30 * np.eye(6)))
            iterations += it
        r = _information(A, B, X, Y, residual_covariances(A, X, Y, cov_A, cov_B) + 1e-30 * np.eye(6))[0]
        sigma0 = float(np.sqrt(r @ r / dof))
        cov = cramer_rao_bound(A, B, X, Y, cov_A, cov_B) * (1.0 if known else sigma0 ** 2)
        C = residual_covariances(A, X, Y, cov_A, cov_B).mean(axis=0) * (1.0 if known else sigma0 ** 2)
        return RefinedSolution(X, Y, cov, pose_residuals(A, B, X, Y), sigma0, "covariances", (), iterations, C)
    names = NOISE_COMPONENTS if cov_B is None else NOISE_COMPONENTS_WITH_CAMERA
    theta = np.array([1e-6, 1e-6, 1e-6]) if cov_B is None else np.array([1.0, 1e-8, 1e-8])
    for _ in range(_MAX_COMPONENT_PASSES):
        U = unit_covariances(A, B, X, Y, b_inverts_camera, cov_B)
        floor = 1e-12 * np.max(theta * np.abs(U).max(axis=(1, 2, 3))) * np.eye(6)  # C stays invertible
        C = np.einsum("k,knij->nij", theta, U) + floor
        X, Y, it = _gauss_newton(A, B, X, Y, _whitening(C))
        iterations += it
        r, Jw, W_half = _information(A, B, X, Y, C)
        # Foerstner: theta_k <- theta_k * (v^T W (theta_k C_k) W v) / tr(theta_k C_k (W - W J N^-1 J^T W)),
        # here in whitened terms, pose by pose (the covariances are block diagonal).
        N_inv = _inverse(Jw.T @ Jw)
        rb, Jb = r.reshape(n, 6), Jw.reshape(n, 6, 12)
        new = theta.copy()
        for k in range(3):
            Ck = W_half @ (theta[k] * U[k]) @ np.swapaxes(W_half, 1, 2)
            redundancy = float(np.trace(Ck, axis1=1, axis2=2).sum()
                               - np.trace(N_inv @ np.einsum("nai,nab,nbj->ij", Jb, Ck, Jb)))
            if redundancy > 1e-9 * dof:
                new[k] = theta[k] * max(float(np.einsum("ni,nij,nj->", rb, Ck, rb)) / redundancy, 1e-12)
        change = np.abs(np.einsum("k,kij->ij", new - theta, U.mean(axis=1))).max()
        theta = np.maximum(new, 1e-30)
        if change < 1e-3 * np.abs(np.einsum("k,kij->ij", theta, U.mean(axis=1))).max():
            break
    U = unit_covariances(A, B, X, Y, b_inverts_camera, cov_B)
    C = np.einsum("k,knij->nij", theta, U) + 1e-12 * np.max(theta * np.abs(U).max(axis=(1, 2, 3))) * np.eye(6)
    r, Jw, _ = _information(A, B, X, Y, C)
    sigma0 = float(np.sqrt(r @ r / dof))
    cov = _inverse(Jw.T @ Jw)
    components = tuple((name, float(np.sqrt(t))) for name, t in zip(names, theta, strict=True))
    return RefinedSolution(X, Y, cov, pose_residuals(A, B, X, Y), sigma0, "estimated", components, iterations,
                           C.mean(axis=0))
