"""The fast RAC-based calibration (Zhuang & Roth 1996, ch. 2 §IV): three 2x2 solves instead of Tsai's 5 and 3.

Stage 1 uses only the dots on the board's two axes through an origin dot (the middle row and column of the
grid in the book, Fig. 2.4.1): with the origin's centred image ``(X0, Y0)``, ``v3 = mu X0 / Y0`` and

    x-axis dots (yw = 0):  [xw Y, -mu xw X] [v1, v4]^T = mu (X - Y X0 / Y0)
    y-axis dots (xw = 0):  [yw Y, -mu yw X] [v2, v5]^T = mu (X - Y X0 / Y0)

then R, tx, ty as in Tsai's steps 3-5. Stage 2 uses every dot (erratum E6: from eq. 2.2.21):

    [X w, x rho^2 - X tx rho0^2 / X0] [1 / fx, k]^T = x - X tx / X0,   tz = fx tx (1 - k rho0^2) / X0.

Exact on noise-free data (the same v as Tsai's); with noise less accurate than Tsai, since stage 1 sees only
the axis dots (book Tables 2.10.4-2.10.5). It needs X0 and Y0 both away from 0: the origin dot must not image
onto the row or column through the image centre.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from calib.camera._tsai import (
    MIN_TILT_DEG,
    Array,
    BookCalibration,
    BookCamera,
    DegenerateViewError,
    check_depth_conditioning,
    check_tilt,
    check_view,
    default_centre,
    depth_stage,
    finish,
    make_pose,
    point_layout,
    rotation_from_rac,
    tilt_of,
    ty_from_rac,
)

#: The origin dot's image must be at least this far (px) from the image centre's row and column.
MIN_ORIGIN_OFFSET_PX = 5.0


def _grid_keys(P: Array) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Integer labels of each point's board row (same yw) and column (same xw), to 1e-9 of the board's size."""
    tol = 1e-9 * float(np.ptp(P[:, :2], axis=0).max())
    _, row = np.unique(np.round(P[:, 1] / tol), return_inverse=True)
    _, col = np.unique(np.round(P[:, 0] / tol), return_inverse=True)
    return row, col


def axis_dots(P: Array, origin_index: int, keys: tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]] | None = None,
              ) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Indices of the other dots on the board's x axis (same yw) and y axis (same xw) through the origin dot."""
    row, col = _grid_keys(P) if keys is None else keys
    others = np.arange(len(P)) != origin_index
    return (np.flatnonzero(others & (row == row[origin_index])),
            np.flatnonzero(others & (col == col[origin_index])))


def choose_origin(P: Array, X: Array, Y: Array, mu: float,
                  keys: tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]] | None = None) -> int:
    """The origin dot: most dots on its two axes (the middle row and column), then farthest from the image axes."""
    row, col = _grid_keys(P) if keys is None else keys
    counts = np.minimum(np.bincount(row)[row], np.bincount(col)[col]) - 1
    away = np.minimum(mu * np.abs(X), np.abs(Y))
    candidates = np.flatnonzero((counts >= max(2, counts.max() - 1)) & (away >= MIN_ORIGIN_OFFSET_PX))
    if len(candidates) == 0:
        candidates = np.flatnonzero(counts == counts.max())
    return int(candidates[np.argmax(away[candidates])])


def calibrate_fast_rac(object_points: npt.ArrayLike, image_points: npt.ArrayLike, image_size_px: tuple[int, int],
                       *, mu: float = 1.0, centre_px: tuple[float, float] | None = None,
                       origin_index: int | None = None, refine: bool = False, min_tilt_deg: float = MIN_TILT_DEG,
                       name: str | None = None) -> BookCalibration:
    """Calibrate one view of a planar dot grid by the fast RAC method (book §IV).

    Args:
        object_points: (M, 3) board points, z = 0, on a grid aligned with the board's x and y axes, metres.
        image_points: (M, 2) measured pixels, same order.
        image_size_px: (width, height).
        mu: ratio of scale factors fy / fx (known, as for Tsai).
        centre_px: image centre; default the nominal one.
        origin_index: the origin dot; default the dot with the most dots on its row and column, among those
            imaged away from the image centre's row and column.
        refine: refine by Levenberg-Marquardt (pose, fx, k) after the closed form; off by default, since the
            method's point is speed.
        min_tilt_deg: a board closer than this to parallel with the image plane is refused.
        name: the view's name.

    Raises:
        CameraInputError: malformed input or too few points.
        DegenerateViewError: too few axis dots, the origin dot imaged on the image centre's row or column, or a
            board (nearly) parallel to the image plane.
    """
    P, uv = check_view(object_points, image_points, min_points=5, method="fast RAC")
    if point_layout(P, method="fast RAC") != "coplanar":
        raise DegenerateViewError("fast RAC needs a planar board (z = 0); for 3-D points use --method tsai")
    cx, cy = default_centre(image_size_px) if centre_px is None else centre_px
    X = uv[:, 0] - cx
    Y = uv[:, 1] - cy
    keys = _grid_keys(P)
    i0 = choose_origin(P, X, Y, mu, keys) if origin_index is None else int(origin_index)
    on_x, on_y = axis_dots(P, i0, keys)
    if len(on_x) < 2 or len(on_y) < 2:
        raise DegenerateViewError(f"fast RAC needs at least 2 more dots on each board axis through the origin dot, "
                                  f"got {len(on_x)} on x and {len(on_y)} on y; use a grid view or --method tsai")
    X0, Y0 = X[i0], Y[i0]
    if min(mu * abs(X0), abs(Y0)) < MIN_ORIGIN_OFFSET_PX:
        raise DegenerateViewError(f"fast RAC: the origin dot images {abs(X0):.1f} px from the image centre's "
                                  f"column and {abs(Y0):.1f} px from its row (the method divides by both); choose "
                                  "another origin dot or use --method tsai")
    Q = P - P[i0]
    ratio = X0 / Y0
    v3 = mu * ratio
    rhs_x = mu * (X[on_x] - Y[on_x] * ratio)
    rhs_y = mu * (X[on_y] - Y[on_y] * ratio)
    v1, v4 = _solve_2x2(Q[on_x, 0] * Y[on_x], -mu * Q[on_x, 0] * X[on_x], rhs_x)
    v2, v5 = _solve_2x2(Q[on_y, 1] * Y[on_y], -mu * Q[on_y, 1] * X[on_y], rhs_y)
    ty = ty_from_rac(v1, v2, v4, v5)
    r1, r2, tx, r4, r5 = np.array([v1, v2, v3, v4, v5]) * ty
    axes = np.concatenate([[i0], on_x, on_y])
    if np.sum((Q[axes] @ [r1, r2, 0] + tx) * X[axes] + (Q[axes] @ [r4, r5, 0] + ty) * Y[axes]) < 0:
        r1, r2, tx, r4, r5, ty = -r1, -r2, -tx, -r4, -r5, -ty
    R = rotation_from_rac(r1, r2, r4, r5, flip=False)
    check_tilt(R, min_tilt_deg, "fast RAC")
    rho2 = (mu * X) ** 2 + Y**2
    fx, k, tz, condition = _depth_stage(R, tx, Q, X, rho2, i0)
    if fx < 0:
        R = rotation_from_rac(r1, r2, r4, r5, flip=True)
        fx, k, tz, condition = _depth_stage(R, tx, Q, X, rho2, i0)
    if not (fx > 0 and tz > 0):
        raise DegenerateViewError("fast RAC: stage 2 gave a negative focal length or depth; check the "
                                  "correspondences and the image centre, or use --method tsai")
    # fast RAC's own depth stage uses a few dots; Tsai's over every dot measures how well the view fixes depth
    check_depth_conditioning(depth_stage(R, np.array([tx, ty]), Q, X, Y, mu)[3], tilt_of(R), "fast RAC")
    camera = BookCamera(fx, mu * fx, cx, cy, k)
    t = np.array([tx, ty, tz]) - R @ P[i0]
    return finish(camera, make_pose(R, t), P, uv, image_size_px, method="fast-rac", free=("fx", "k"),
                  do_refine=refine, tilt_rad=tilt_of(R), condition=condition, name=name)


def _depth_stage(R: Array, tx: float, Q: Array, X: Array, rho2: Array, i0: int) -> tuple[float, float, float, float]:
    """Stage 2 of §IV (erratum E6): 1/fx and k from every dot, then tz from the origin's eq. 2.4.1."""
    x = Q @ R[0] + tx
    w = Q @ R[2]
    X0 = X[i0]
    a, b = X * w, x * rho2 - X * tx * rho2[i0] / X0
    inv_fx, k = _solve_2x2(a, b, x - X * tx / X0)
    c = abs(a @ b) / np.sqrt((a @ a) * (b @ b))  # condition of the column-scaled system, from its 2x2 Gram matrix
    condition = float(np.sqrt((1 + c) / (1 - c))) if c < 1 else float("inf")
    fx = 1.0 / inv_fx
    tz = fx * tx * (1.0 - k * rho2[i0]) / X0
    return float(fx), float(k), float(tz), condition


def _solve_2x2(a: Array, b: Array, rhs: Array) -> tuple[float, float]:
    """Least squares of ``[a b] x = rhs`` by the 2x2 normal equations and Cramer's rule (the book's closed form)."""
    aa, ab, bb, ar, br = a @ a, a @ b, b @ b, a @ rhs, b @ rhs
    det = aa * bb - ab * ab
    if not abs(det) > 1e-12 * aa * bb:
        raise DegenerateViewError("fast RAC: a 2x2 system is singular (the axis dots are not spread along their "
                                  "axis, or the board is parallel to the image plane); use --method tsai")
    return float((ar * bb - br * ab) / det), float((aa * br - ab * ar) / det)
