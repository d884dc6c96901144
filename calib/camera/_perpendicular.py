"""Extrinsics with the optical axis (nearly) perpendicular to the board (Zhuang & Roth 1996, ch. 2 §V).

When the board is (nearly) parallel to the image plane, as for a SCARA's hand camera looking down, Tsai's
stage 2 cannot separate fx from tz (book L859). With the intrinsics fx, fy and the image centre calibrated
beforehand, §V writes ``R = Rot(z, alpha) Rot(y, beta) Rot(x, gamma)`` to first order in beta and gamma
(eq. 2.5.2: r1 = r5 = c_alpha, r2 = -r4 = -s_alpha, r7 = -beta, r8 = gamma) and solves two linear systems:

    stage 1 (RAC, eq. 2.5.6):  [xw Y - mu yw X, -(yw Y + mu xw X), Y] v = mu X,  v = (c_a, s_a, tx) / ty,
                               alpha = atan2(v2, v1) (erratum E7), with Tsai's sign test for alpha + pi;
    stage 2 (eq. 2.5.7-2.5.8, erratum E8):
        [-X xw, X yw, X, fx rho^2 p] [beta, gamma, tz, k]^T = fx p,
        [-Y xw, Y yw, Y, fy rho^2 q] [beta, gamma, tz, k]^T = fy q,
    with ``p = c_a xw - s_a yw + tx`` and ``q = s_a xw + c_a yw + ty``; R is rebuilt from the full eq. 2.5.1.

The small-angle model is exact at beta = gamma = 0 and biased by the neglected second-order terms otherwise
(about 5 % in beta at the book's 2.6 deg tilts, notes §6); the default Levenberg-Marquardt refinement of the
pose and k on the reprojection error removes that bias (exact on noise-free data).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from calib.camera._tsai import (
    Array,
    BookCalibration,
    BookCamera,
    DegenerateViewError,
    check_view,
    default_centre,
    far_point_index,
    finish,
    make_pose,
    point_layout,
    scaled_lstsq,
    tilt_of,
)

#: Beyond this |beta| or |gamma| (rad) the first-order model of eq. 2.5.2 is not a usable start (notes §6).
MAX_SMALL_ANGLE_RAD = 0.1


def rotation_zyx(alpha: float, beta: float, gamma: float) -> Array:
    """``Rot(z, alpha) Rot(y, beta) Rot(x, gamma)`` (3, 3), eq. 2.5.1."""
    ca, sa, cb, sb, cg, sg = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta), np.cos(gamma), np.sin(gamma)
    return np.array([[ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg],
                     [sa * cb, sa * sb * sg + ca * cg, sa * sb * cg - ca * sg],
                     [-sb, cb * sg, cb * cg]])


def calibrate_perpendicular(object_points: npt.ArrayLike, image_points: npt.ArrayLike,
                            image_size_px: tuple[int, int], *, fx_px: float, fy_px: float,
                            centre_px: tuple[float, float] | None = None, refine: bool = True,
                            name: str | None = None) -> BookCalibration:
    """The pose and k of one view of a planar board seen (nearly) straight on, by book §V.

    Args:
        object_points: (M, 3) board points, z = 0, metres (at least 5, not collinear).
        image_points: (M, 2) measured pixels, same order.
        image_size_px: (width, height).
        fx_px: known focal length in x-pixels (calibrate it once with Tsai at about 30 deg tilt, book §X.D).
        fy_px: known focal length in y-pixels.
        centre_px: known image centre; default the nominal one.
        refine: refine the pose and k by Levenberg-Marquardt on the reprojection error (removes the small-angle
            bias); without it the result is the book's closed form.
        name: the view's name.

    Raises:
        CameraInputError: malformed input or too few points.
        DegenerateViewError: collinear points, or a board tilted too far for the small-angle model (use
            --method tsai).
    """
    P, uv = check_view(object_points, image_points, min_points=5, method="perpendicular")
    if point_layout(P, method="perpendicular") != "coplanar":
        raise DegenerateViewError("the perpendicular method needs a planar board (z = 0); for 3-D points use "
                                  "--method tsai")
    cx, cy = default_centre(image_size_px) if centre_px is None else centre_px
    mu = fy_px / fx_px
    X = uv[:, 0] - cx
    Y = uv[:, 1] - cy
    i0 = far_point_index(X, Y, mu)  # tx = ty = 0 is singular here as for Tsai; shift the origin off the centre
    Q = P - P[i0]
    xw, yw = Q[:, 0], Q[:, 1]
    A = np.stack([xw * Y - mu * yw * X, -(yw * Y + mu * xw * X), Y], axis=1)
    v, condition = scaled_lstsq(A, mu * X)
    if not np.isfinite(condition) or condition > 1e10:
        raise DegenerateViewError("perpendicular method: the radial alignment system is singular (the image "
                                  "points lie on a line through the image centre)")
    alpha = float(np.arctan2(v[1], v[0]))
    ty = np.sin(alpha) / v[1] if abs(v[1]) > abs(v[0]) else np.cos(alpha) / v[0]
    tx = v[2] * ty
    ca, sa = np.cos(alpha), np.sin(alpha)
    p = ca * xw - sa * yw + tx
    q = sa * xw + ca * yw + ty
    if np.sum(p * X + q * Y) < 0:  # (alpha, tx, ty) and (alpha + pi, -tx, -ty) give the same v (notes §6)
        alpha, tx, ty, p, q = alpha + np.pi, -tx, -ty, -p, -q
        ca, sa = -ca, -sa
    rho2 = (mu * X) ** 2 + Y**2
    A2 = np.concatenate([np.stack([-X * xw, X * yw, X, fx_px * rho2 * p], axis=1),
                         np.stack([-Y * xw, Y * yw, Y, fy_px * rho2 * q], axis=1)])
    (beta, gamma, tz, k), condition2 = scaled_lstsq(A2, np.concatenate([fx_px * p, fy_px * q]))
    if max(abs(beta), abs(gamma)) > MAX_SMALL_ANGLE_RAD or not tz > 0:
        raise DegenerateViewError(
            f"perpendicular method: the board is tilted by beta = {np.degrees(beta):.1f} deg, gamma = "
            f"{np.degrees(gamma):.1f} deg, beyond the small-angle model's "
            f"{np.degrees(MAX_SMALL_ANGLE_RAD):.1f} deg; use --method tsai")
    R = rotation_zyx(alpha, float(beta), float(gamma))
    camera = BookCamera(fx_px, fy_px, cx, cy, float(k))
    t = np.array([tx, ty, tz]) - R @ P[i0]
    return finish(camera, make_pose(R, t), P, uv, image_size_px, method="perpendicular", free=("k",),
                  do_refine=refine, tilt_rad=tilt_of(R), condition=condition2, name=name)
