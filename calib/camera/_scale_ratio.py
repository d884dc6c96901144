"""The ratio of scale factors mu = fy / fx from a flat board on a rail (Zhuang & Roth 1996, ch. 2 §VII).

mu belongs to the camera and frame-grabber pair and is calibrated once. Each *pair* of images shows the board
at two positions a known travel s apart along one fixed but unknown direction n (the board frame's
coordinates), seen from one camera placement. Per image, the RAC with mu set to 1 (eq. 2.3.1) gives
``v = (r1 / (mu ty), r2 / (mu ty), tx / (mu ty), r4 / ty, r5 / ty)``; the shifted board gives v' with the same R,
so ``v = tau v'`` with ``tau = ty' / ty``. Eliminating ``r3 n_z`` and ``r6 n_z`` (notes §8.1, errata E12-E14):

    (7.5)  [1 - (v1^2 + v2^2)(mu ty)^2] (1 - nx^2 - ny^2) = ((v3' tau - v3) / s - v1 nx - v2 ny)^2 (mu ty)^2
    (7.6)  [1 - (v4^2 + v5^2) ty^2] (1 - nx^2 - ny^2)     = ((tau - 1) / s - v4 nx - v5 ny)^2 ty^2

Single camera (§VII.A): 3 placements, 6 equations in (mu, nx, ny, ty_1..3). Stereo (§VII.B): 2 cameras at 2
placements each, 8 equations in (nx, ny, and per camera mu, ty_1, ty_2). Both are solved by damped
Levenberg-Marquardt from the closed form for n = (0, 0, 1) (eq. 7.7 and 7.6'); undamped Gauss-Newton can
run to a spurious root of the squared equations (notes §8.1).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from calib.camera._tsai import (
    Array,
    CameraInputError,
    DegenerateViewError,
    check_view,
    far_point_index,
    point_layout,
    scaled_lstsq,
)


@dataclass(frozen=True)
class ScaleRatioResult:
    """mu per camera and the rail's direction, from rail image pairs.

    Attributes:
        mu: mu = fy / fx of each camera, indexed by camera id.
        mu_initial: the closed-form start (eq. 7.6', n = (0, 0, 1)), per camera.
        rail_direction: (3,) unit direction n of the rail in the board frame; the squared equations fix n_z only
            up to sign, reported >= 0.
        ty_m: |ty| of each pair's first view (metres, world origin moved to that pair's reference dot).
        residual: largest |residual| of (7.5)-(7.6) at the solution (0 on noise-free data).
    """

    mu: tuple[float, ...]
    mu_initial: tuple[float, ...]
    rail_direction: Array
    ty_m: tuple[float, ...]
    residual: float


def _rac_unit_mu(Q: Array, X: Array, Y: Array) -> Array:
    """Eq. 2.3.1 with mu = 1: v = (r1 / (mu ty), r2 / (mu ty), tx / (mu ty), r4 / ty, r5 / ty)."""
    xw, yw = Q[:, 0], Q[:, 1]
    v, condition = scaled_lstsq(np.stack([xw * Y, yw * Y, Y, -xw * X, -yw * X], axis=1), X)
    if not np.isfinite(condition) or condition > 1e10:
        raise DegenerateViewError("mu estimation: a view's radial alignment system is singular (its points lie on "
                                  "a line through the image centre); use views with the board well inside the image")
    return v


def estimate_mu(pairs: Sequence[tuple[npt.ArrayLike, npt.ArrayLike, npt.ArrayLike]], rail_step_m: float, *,
                centres_px: Sequence[tuple[float, float]], camera_ids: Sequence[int] | None = None,
                mu_range: tuple[float, float] = (0.5, 2.0)) -> ScaleRatioResult:
    """Estimate mu of one camera (book §VII.A) or of a stereo pair (§VII.B) from rail moves of a flat board.

    Args:
        pairs: per camera placement, (object points (M, 3) with z = 0, pixels (M, 2) before the move, pixels
            (M, 2) after it); the same board points in both images.
        rail_step_m: the travel s between the two board positions, metres (known).
        centres_px: the image centre of each camera, indexed by camera id.
        camera_ids: which camera took each pair; default all camera 0 (single-camera method).
        mu_range: plausible mu; a root outside it is refused as spurious.

    Returns:
        mu per camera, the rail direction and the per-pair |ty|.

    Raises:
        CameraInputError: malformed pairs, or fewer pairs than unknowns (3 for one camera, 4 for two).
        DegenerateViewError: a singular view, a board that did not move, or no plausible root.
    """
    ids = [0] * len(pairs) if camera_ids is None else [int(i) for i in camera_ids]
    if len(ids) != len(pairs):
        raise CameraInputError(f"mu estimation: {len(pairs)} image pairs but {len(ids)} camera ids")
    n_cameras = max(ids, default=-1) + 1
    if sorted(set(ids)) != list(range(n_cameras)) or len(centres_px) < n_cameras:
        raise CameraInputError("mu estimation: camera ids must be 0, 1, ... with an image centre for each camera")
    if len(pairs) < 2 + n_cameras:
        raise CameraInputError(
            f"mu estimation with {n_cameras} camera(s) needs at least {2 + n_cameras} camera placements (2 "
            f"equations each for the rail direction, each camera's mu and each placement's ty), got {len(pairs)}")
    if not rail_step_m > 0:
        raise CameraInputError(f"mu estimation: the rail travel must be positive metres, got {rail_step_m}")
    s = float(rail_step_m)
    data = []
    for j, (obj, uv0, uv1) in enumerate(pairs):
        P, a = check_view(obj, uv0, min_points=5, method=f"mu estimation, pair {j}")
        _, b = check_view(obj, uv1, min_points=5, method=f"mu estimation, pair {j}")
        if point_layout(P, method="mu estimation") != "coplanar":
            raise CameraInputError("mu estimation needs planar board coordinates (z = 0) for both rail positions")
        if np.abs(b - a).max() < 1e-6:
            raise DegenerateViewError(f"mu estimation, pair {j}: the board did not move between the two images")
        cx, cy = centres_px[ids[j]]
        X0, Y0, X1, Y1 = a[:, 0] - cx, a[:, 1] - cy, b[:, 0] - cx, b[:, 1] - cy
        Q = P - P[far_point_index(X0, Y0, 1.0)]  # keep ty away from 0 (book L1056), same origin in both images
        v, w = _rac_unit_mu(Q, X0, Y0), _rac_unit_mu(Q, X1, Y1)
        block, block_w = v[[0, 1, 3, 4]], w[[0, 1, 3, 4]]
        tau = float(block @ block_w / (block_w @ block_w))  # v = tau v' in the four rotation entries
        data.append((v, w[2], tau))

    def residuals(x: Array) -> Array:
        nx, ny = x[0], x[1]
        nz2 = 1.0 - nx * nx - ny * ny
        out = []
        for j, (v, v3b, tau) in enumerate(data):
            mu, ty = x[2 + ids[j]], x[2 + n_cameras + j]
            m = mu * ty
            out.append((1 - (v[0] ** 2 + v[1] ** 2) * m * m) * nz2 - ((v3b * tau - v[2]) / s - v[0] * nx - v[1] * ny)
                       ** 2 * m * m)
            out.append((1 - (v[3] ** 2 + v[4] ** 2) * ty * ty) * nz2 - ((tau - 1) / s - v[3] * nx - v[4] * ny) ** 2
                       * ty * ty)
        return np.array(out)

    ty0 = [1.0 / np.sqrt(((tau - 1) / s) ** 2 + v[3] ** 2 + v[4] ** 2) for v, _, tau in data]   # eq. 7.7
    mu_each = [np.sqrt((((tau - 1) / s) ** 2 + v[3] ** 2 + v[4] ** 2)
                       / (((v3b * tau - v[2]) / s) ** 2 + v[0] ** 2 + v[1] ** 2)) for v, v3b, tau in data]  # 7.6'
    mu0 = [float(np.mean([m for m, i in zip(mu_each, ids, strict=True) if i == c])) for c in range(n_cameras)]
    x0 = np.concatenate([[0.0, 0.0], mu0, ty0])
    sol = least_squares(residuals, x0, method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    nx, ny = sol.x[:2]
    mus = sol.x[2:2 + n_cameras]
    if nx * nx + ny * ny > 1.0 or np.any(mus < mu_range[0]) or np.any(mus > mu_range[1]):
        raise DegenerateViewError(f"mu estimation converged to an implausible root (mu = {np.round(mus, 4)}, "
                                  f"|n_xy| = {np.hypot(nx, ny):.3f}); check the rail travel, the image centre and "
                                  "that the board moved along one straight direction")
    n = np.array([nx, ny, np.sqrt(1.0 - nx * nx - ny * ny)])
    return ScaleRatioResult(mu=tuple(float(m) for m in mus), mu_initial=tuple(mu0), rail_direction=n,
                            ty_m=tuple(float(abs(t)) for t in sol.x[2 + n_cameras:]),
                            residual=float(np.abs(sol.fun).max()))
