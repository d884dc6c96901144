"""Weng's two-phase calibration: linear estimation, then nonlinear least squares (Zhuang & Roth 1996, ch. 2 §VI).

Linear phase (§VI.A, errata E9-E11): with k = 0 each point gives two rows of ``A eta = 0`` (eq. 2.6.3) in
``eta = (fx R1 + cx R3, fy R2 + cy R3, R3, fx tx + cx tz, fy ty + cy tz, tz)``, the zero-skew projection matrix
K [R | t] row by row. It is solved homogeneously (SVD, Hartley normalisation, rather than the book's
``eta6 = 1``, which fails when tz is near 0) and decomposed by the corrected eq. L1014:

    s = eta / |eta3| (sign: points in front),  cx = s1.s3,  cy = s2.s3,  fx = |s1 - cx s3|,  fy = |s2 - cy s3|,
    R1 = (s1 - cx s3) / fx,  R2 = (s2 - cy s3) / fy,  R3 = s3,  tz = s6,  tx = (s4 - cx s6) / fx, ...

after which R is orthonormalised and the rest re-solved linearly with R fixed. This needs at least 6 points not
in one plane (a full 3-D DLT; a single planar board cannot be used, erratum E11).

Nonlinear phase (§VI.B): Levenberg-Marquardt over the pose, fx, fy, cx, cy and k on the book's residual (eq.
2.6.4: undistorted measured pixels minus the pinhole projection) or on the reprojection error. Weng's
alternation between the distortion and the rest was a device for the slow machines of 1992; a joint LM from
the linear start reaches the same minimum (the notes: "if the image centre is known ... LM is fine").
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from calib.camera._tsai import (
    Array,
    BookCalibration,
    BookCamera,
    DegenerateViewError,
    check_view,
    finish,
    make_pose,
    orthonormalise,
    point_layout,
)
from calib.camera._zhang import normalized_dlt


def linear_projection(P: Array, uv: Array) -> Array:
    """The 3x4 projection matrix K [R | t] (up to scale) of 3-D points by the normalised homogeneous DLT."""
    M, s = normalized_dlt(P, uv)
    if s[-2] < 1e-10 * s[0]:
        raise DegenerateViewError("Weng's linear phase: the projection matrix is not determined by these points "
                                  "(they are coplanar, or lie on a twisted cubic with the camera centre)")
    return M


def decompose(M: Array, P: Array, uv: Array) -> tuple[BookCamera, Array]:
    """Intrinsics (k = 0) and pose from a zero-skew projection matrix by the corrected eq. L1014 (erratum E10).

    The rotation is orthonormalised and then the other parameters re-solved from the measured pixels `uv`.
    """
    s = M / np.linalg.norm(M[2, :3])
    if np.mean(P @ s[2, :3] + s[2, 3]) < 0:
        s = -s
    s1, s2, s3 = s[0, :3], s[1, :3], s[2, :3]
    cx, cy = float(s1 @ s3), float(s2 @ s3)
    fx, fy = float(np.linalg.norm(s1 - cx * s3)), float(np.linalg.norm(s2 - cy * s3))
    R = np.stack([(s1 - cx * s3) / fx, (s2 - cy * s3) / fy, s3])
    if np.linalg.det(R) < 0:
        raise DegenerateViewError("Weng's linear phase: the points give a mirrored camera; check that the image "
                                  "axes point the camera's way (u right, v down) and the correspondences")
    R = orthonormalise(R)
    # With R fixed the projection is linear in (tz, fx, cx, eta4, fy, cy, eta5), eta4 = fx tx + cx tz, eta5 likewise.
    a, b, c = P @ R[0], P @ R[1], P @ R[2]
    u, v = uv[:, 0], uv[:, 1]
    one, zero = np.ones(len(P)), np.zeros(len(P))
    A = np.concatenate([np.stack([u, -a, -c, -one, zero, zero, zero], axis=1),
                        np.stack([v, zero, zero, zero, -b, -c, -one], axis=1)])
    tz, fx, cx, eta4, fy, cy, eta5 = np.linalg.lstsq(A, np.concatenate([-u * c, -v * c]), rcond=None)[0]
    t = np.array([(eta4 - cx * tz) / fx, (eta5 - cy * tz) / fy, tz])
    return BookCamera(float(fx), float(fy), float(cx), float(cy), 0.0), make_pose(R, t)


def calibrate_weng(object_points: npt.ArrayLike, image_points: npt.ArrayLike, image_size_px: tuple[int, int], *,
                   refine_nonlinear: bool = True, residual: Literal["book", "reprojection"] = "book",
                   name: str | None = None) -> BookCalibration:
    """Calibrate one view of a 3-D target by Weng's linear estimation and nonlinear refinement (book §VI).

    Args:
        object_points: (M, 3) target points, metres, at least 6 and not all in one plane (for example a board at
            two heights on a rail).
        image_points: (M, 2) measured pixels, same order.
        image_size_px: (width, height).
        refine_nonlinear: run the nonlinear phase (pose, fx, fy, cx, cy, k); without it the result is the linear
            phase's (k = 0, biased when the lens distorts).
        residual: the nonlinear phase's cost: "book" (eq. 2.6.4, undistorted pixel space, as the book) or
            "reprojection" (distorted pixels, the statistically right one). The result's residuals are always
            reprojection residuals.
        name: the view's name.

    Raises:
        CameraInputError: malformed input or fewer than 6 points.
        DegenerateViewError: coplanar or collinear points (use --method tsai for a planar board).
    """
    P, uv = check_view(object_points, image_points, min_points=6, method="Weng's method")
    if point_layout(P, method="Weng's method") == "coplanar":
        raise DegenerateViewError("Weng's linear phase is a 3-D DLT and cannot use points in one plane; give "
                                  "points at two or more heights, or use --method tsai for a planar board")
    camera, T = decompose(linear_projection(P, uv), P, uv)
    return finish(camera, T, P, uv, image_size_px, method="weng", free=("fx", "mu", "cx", "cy", "k"),
                  do_refine=refine_nonlinear, residual=residual, tilt_rad=float("nan"), condition=float("nan"),
                  name=name)
