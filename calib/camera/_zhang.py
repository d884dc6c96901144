"""Closed-form starting values: Zhang's method for planar boards, a 3-D DLT for non-planar point sets.

Zhang, "A flexible new technique for camera calibration", IEEE PAMI 22(11), 2000: one homography per view of a
plane, the image of the absolute conic B = K^-T K^-1 from the constraints h1' B h2 = 0 and
h1' B h1 = h2' B h2, K from B, and each view's pose from K^-1 H. Distortion starts at zero; the bundle
(`_bundle.py`) refines everything. For non-planar points each view's 3x4 projection matrix comes from the DLT
(the book's PTM, eq. 2.2.12, solved homogeneously with Hartley's normalization as the notes advise, section 7.1)
and is split into K [R | t] by an RQ decomposition.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.linalg

from calib.camera._model import DegenerateViewsError

Array = npt.NDArray[np.float64]

# Relative singular values below this mean a rank-deficient system (collinear points, coplanar DLT input).
_RANK_TOL = 1e-9
# Views whose board normals all lie within this angle of each other leave Zhang's constraints degenerate.
MIN_NORMAL_SPREAD_DEG = 3.0


@dataclass(frozen=True, eq=False)
class InitialEstimate:
    """Closed-form starting values of a calibration.

    Attributes:
        K: (3, 3) camera matrix, zero skew unless estimated.
        Ts_camera_board: (V, 4, 4) pose of the board in the camera frame per view.
        planar: whether the object points lie in one plane.
    """

    K: Array
    Ts_camera_board: Array
    planar: bool


def plane_frame(points: Array) -> tuple[Array, Array] | None:
    """(R, c) such that (points - c) @ R has a zero third column, if `points` (N, 3) are coplanar; else None.

    R's columns are the plane's in-plane axes and normal; for points with z = 0 (a board) R = I and c = 0.
    """
    if np.abs(points[:, 2]).max() <= 1e-12 * max(1.0, np.abs(points).max()):
        return np.eye(3), np.zeros(3)
    c = points.mean(axis=0)
    _, s, Vt = np.linalg.svd(points - c)
    if s[2] > _RANK_TOL * s[0]:
        return None
    R = Vt.T
    if np.linalg.det(R) < 0:
        R[:, 2] = -R[:, 2]
    return R, c


def check_view_points(object_points: Array, image_points: Array, name: str, planar: bool) -> None:
    """Refuse a view with too few or collinear points (for a non-planar DLT: fewer than 6 or coplanar).

    Raises:
        DegenerateViewsError: naming the view.
    """
    n = len(object_points)
    need = 4 if planar else 6
    if n < need:
        raise DegenerateViewsError(f"view {name!r} has {n} point(s); a {'planar' if planar else 'non-planar'} view "
                                   f"needs at least {need}: drop it or detect more of the board")
    s = np.linalg.svd(object_points - object_points.mean(axis=0), compute_uv=False)
    if s[1] <= _RANK_TOL * s[0]:
        raise DegenerateViewsError(f"view {name!r}: its points are collinear and do not fix a pose; drop the view "
                                   "or detect points off that line")
    s = np.linalg.svd(image_points - image_points.mean(axis=0), compute_uv=False)
    if s[1] <= _RANK_TOL * max(s[0], 1e-300):
        raise DegenerateViewsError(f"view {name!r}: its image points are collinear (the board is seen edge-on); "
                                   "drop the view")


def hartley_normalizer(p: Array) -> Array:
    """Hartley's similarity: centroid to 0, mean distance sqrt(d)."""
    d = p.shape[1]
    c = p.mean(axis=0)
    scale = np.sqrt(d) / max(np.mean(np.linalg.norm(p - c, axis=1)), 1e-300)
    T = np.eye(d + 1)
    T[:d, :d] *= scale
    T[:d, d] = -scale * c
    return T


def normalized_dlt(points: Array, pixels: Array) -> tuple[Array, Array]:
    """(3, d + 1) matrix M with pixels ~ M (p, 1) for points (N, d), by the homogeneous DLT with Hartley's
    normalization, and the singular values of its system (descending: a second-smallest near 0 means the
    points do not determine M)."""
    Tp, Tq = hartley_normalizer(points), hartley_normalizer(pixels)
    a = np.column_stack([points, np.ones(len(points))]) @ Tp.T
    b = np.column_stack([pixels, np.ones(len(pixels))]) @ Tq.T
    n, m = a.shape
    A = np.zeros((2 * n, 3 * m))
    A[0::2, 0:m] = a
    A[0::2, 2 * m:] = -b[:, 0:1] * a
    A[1::2, m:2 * m] = a
    A[1::2, 2 * m:] = -b[:, 1:2] * a
    _, s, Vt = np.linalg.svd(A)  # full V: with 4 points the null vector is V's last row, beyond A's 8 rows
    return np.linalg.solve(Tq, Vt[-1].reshape(3, m) @ Tp), s


def homography(plane_xy: Array, pixels: Array) -> Array:
    """(3, 3) homography H with pixels ~ H (x, y, 1), from >= 4 points by the normalized DLT."""
    H = normalized_dlt(plane_xy, pixels)[0]
    return H / H[2, 2] if abs(H[2, 2]) > 1e-300 else H


def _v(H: Array, i: int, j: int) -> Array:
    hi, hj = H[:, i], H[:, j]
    return np.array([hi[0] * hj[0], hi[0] * hj[1] + hi[1] * hj[0], hi[1] * hj[1],
                     hi[2] * hj[0] + hi[0] * hj[2], hi[2] * hj[1] + hi[1] * hj[2], hi[2] * hj[2]])


def zhang_intrinsics(Hs: Sequence[Array], image_size_px: Sequence[int], *, skew: bool = False) -> Array:
    """K (3, 3) from per-view homographies by Zhang's closed form (zero skew unless `skew`).

    The homographies are first expressed in pixels scaled by the image size, which keeps V well conditioned.

    Raises:
        DegenerateViewsError: the constraints are rank-deficient or B is not positive definite (all boards
            parallel, pure translations, too few views).
    """
    w, h = image_size_px
    N = np.array([[2.0 / (w + h), 0, -w / (w + h)], [0, 2.0 / (w + h), -h / (w + h)], [0, 0, 1]])
    rows = []
    for H in Hs:
        Hn = N @ H
        Hn = Hn / np.linalg.norm(Hn[:, :2])
        rows += [_v(Hn, 0, 1), _v(Hn, 0, 0) - _v(Hn, 1, 1)]
    V = np.array(rows)
    if not skew:
        V = np.delete(V, 1, axis=1)
    s, Vt = np.linalg.svd(V)[1:]
    n_unknown = V.shape[1]
    if len(s) < n_unknown or s[n_unknown - 2] <= 1e-7 * s[0]:
        raise DegenerateViewsError(_parallel_message(len(Hs)))
    b = Vt[-1]
    if not skew:
        b = np.insert(b, 1, 0.0)
    B = np.array([[b[0], b[1], b[3]], [b[1], b[2], b[4]], [b[3], b[4], b[5]]])
    if B[0, 0] < 0:
        B = -B
    try:
        L = np.linalg.cholesky(B)  # B = L L^T = K^-T K^-1, so K^-1 = L^T up to scale
    except np.linalg.LinAlgError:
        raise DegenerateViewsError(_parallel_message(len(Hs))) from None
    K = np.linalg.inv(L.T)
    K = K / K[2, 2]
    K = np.linalg.solve(N, K)
    K = K / K[2, 2]
    if not skew:
        K[0, 1] = 0.0
    return K


def _parallel_message(n_views: int) -> str:
    return (f"the {n_views} views do not determine the camera: the boards are (nearly) parallel to each other, or "
            "only translated between views; tilt the board 20-45 degrees in different directions between images")


def pose_from_homography(K: Array, H: Array) -> Array:
    """T_camera_plane (4, 4) from K and a plane homography, R projected onto SO(3); board in front (z > 0)."""
    A = np.linalg.solve(K, H)
    scale = 2.0 / (np.linalg.norm(A[:, 0]) + np.linalg.norm(A[:, 1]))
    if A[2, 2] * scale < 0:  # the board origin must lie in front of the camera
        scale = -scale
    r1, r2, t = A[:, 0] * scale, A[:, 1] * scale, A[:, 2] * scale
    U, _, Vt = np.linalg.svd(np.column_stack([r1, r2, np.cross(r1, r2)]))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def projection_matrix(points: Array, pixels: Array) -> Array:
    """(3, 4) projection matrix P with pixels ~ P (p, 1) from >= 6 non-coplanar points, normalized DLT."""
    return normalized_dlt(points, pixels)[0]


def decompose_projection(P: Array) -> tuple[Array, Array]:
    """K (3, 3, positive diagonal) and T_camera_world (4, 4) with P ~ K [R | t], the world in front."""
    M = P[:, :3]
    if np.linalg.det(M) < 0:
        P = -P
        M = -M
    K, R = scipy.linalg.rq(M)
    D = np.diag(np.sign(np.diag(K)))
    K, R = K @ D, D @ R
    t = np.linalg.solve(K, P[:, 3])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return K / K[2, 2], T


def initial_estimate(object_points: Sequence[Array], image_points: Sequence[Array], image_size_px: Sequence[int],
                     names: Sequence[str], *, skew: bool = False) -> InitialEstimate:
    """Closed-form K and per-view poses: Zhang for a planar board, per-view DLT (K averaged) otherwise.

    Args:
        object_points: per view (M_i, 3) board points, metres, board frame; the same rigid object in every view.
        image_points: per view (M_i, 2) pixels.
        image_size_px: (width, height).
        names: per view, for messages.
        skew: estimate the skew (otherwise it is 0).

    Raises:
        DegenerateViewsError: too few points or views, collinear points, or (planar) parallel boards.
    """
    frame = plane_frame(np.concatenate(object_points))
    planar = frame is not None
    for P, q, name in zip(object_points, image_points, names, strict=True):
        check_view_points(P, q, name, planar)
    if frame is not None:
        R, c = frame
        if len(object_points) < 3:
            raise DegenerateViewsError(f"{len(object_points)} view(s) of a planar board cannot determine the camera; "
                                       "take at least 3 (better 10-20) with the board tilted differently in each")
        Hs = [homography(((P - c) @ R)[:, :2], q) for P, q in zip(object_points, image_points, strict=True)]
        K = zhang_intrinsics(Hs, image_size_px, skew=skew)
        T_board_plane = np.eye(4)
        T_board_plane[:3, :3] = R
        T_board_plane[:3, 3] = c
        Ts = np.array([pose_from_homography(K, H) @ np.linalg.inv(T_board_plane) for H in Hs])
        normals = Ts[:, :3, 2]
        cos = np.clip(normals @ normals.T, -1.0, 1.0)
        if np.degrees(np.arccos(cos.min())) < MIN_NORMAL_SPREAD_DEG:
            raise DegenerateViewsError(_parallel_message(len(Hs)))
        return InitialEstimate(K, Ts, True)
    Ks, Ts = [], []
    for P, q in zip(object_points, image_points, strict=True):
        Kv, Tv = decompose_projection(projection_matrix(P, q))
        Ks.append(Kv)
        Ts.append(Tv)
    K = np.mean(Ks, axis=0)
    if not skew:
        K[0, 1] = 0.0
    return InitialEstimate(K, np.array(Ts), False)
