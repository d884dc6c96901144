"""Rigid transforms: elementary 4x4 matrices, inverses, quaternions, roll-pitch-yaw, pose errors.

Conventions (README, "Conventions"): ``T_a_b`` is the pose of frame b in frame a, a (..., 4, 4) float64
array; quaternions are (w, x, y, z); pose errors are ``[d; delta]``, translation first. Every function
broadcasts over leading batch axes, numpy style.

scipy's Rotation is used for quaternion and matrix-log work; its (x, y, z, w) default is never exposed.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

Array = npt.NDArray[np.float64]


def _elementary(angle_or_offset: npt.ArrayLike, kind: str) -> Array:
    v = np.asarray(angle_or_offset, dtype=np.float64)
    T = np.zeros((*v.shape, 4, 4))
    T[..., 0, 0] = T[..., 1, 1] = T[..., 2, 2] = T[..., 3, 3] = 1.0
    if kind in "xyz":
        c, s = np.cos(v), np.sin(v)
        i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[kind]
        T[..., i, i] = c
        T[..., j, j] = c
        T[..., i, j] = -s
        T[..., j, i] = s
    else:
        T[..., "XYZ".index(kind), 3] = v
    return T


def rot_x(angle: npt.ArrayLike) -> Array:
    """Rx(angle): (*batch, 4, 4) rotation about x by `angle` rad."""
    return _elementary(angle, "x")


def rot_y(angle: npt.ArrayLike) -> Array:
    """Ry(angle): (*batch, 4, 4) rotation about y by `angle` rad."""
    return _elementary(angle, "y")


def rot_z(angle: npt.ArrayLike) -> Array:
    """Rz(angle): (*batch, 4, 4) rotation about z by `angle` rad."""
    return _elementary(angle, "z")


def trans_x(offset: npt.ArrayLike) -> Array:
    """Tr(offset, 0, 0): (*batch, 4, 4)."""
    return _elementary(offset, "X")


def trans_y(offset: npt.ArrayLike) -> Array:
    """Tr(0, offset, 0): (*batch, 4, 4)."""
    return _elementary(offset, "Y")


def trans_z(offset: npt.ArrayLike) -> Array:
    """Tr(0, 0, offset): (*batch, 4, 4)."""
    return _elementary(offset, "Z")


def translation(p: npt.ArrayLike) -> Array:
    """Tr(p): (*batch, 4, 4) pure translation by p (*batch, 3) in metres."""
    p = np.asarray(p, dtype=np.float64)
    T = np.broadcast_to(np.eye(4), (*p.shape[:-1], 4, 4)).copy()
    T[..., :3, 3] = p
    return T


def make_transform(R: npt.ArrayLike, p: npt.ArrayLike) -> Array:
    """Homogeneous transform from a rotation R (*batch, 3, 3) and a translation p (*batch, 3)."""
    R = np.asarray(R, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    shape = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def inverse(T: npt.ArrayLike) -> Array:
    """Inverse of rigid transforms (*batch, 4, 4), using R^T rather than a general inverse."""
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def axis_angle_rotation(axis: npt.ArrayLike, angle: npt.ArrayLike) -> Array:
    """Rodrigues rotation (book eq. 3.2.3) about a unit `axis` (3,) by `angle` (*batch) rad: (*batch, 4, 4)."""
    k = np.asarray(axis, dtype=np.float64)
    a = np.asarray(angle, dtype=np.float64)[..., None, None]
    K = skew(k)
    R = np.eye(3) + np.sin(a) * K + (1.0 - np.cos(a)) * (K @ K)
    return make_transform(R, np.zeros(3))


def skew(v: npt.ArrayLike) -> Array:
    """Cross-product matrix [v]x of v (*batch, 3): (*batch, 3, 3) with [v]x @ u = v x u."""
    v = np.asarray(v, dtype=np.float64)
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def quat_from_matrix(R: npt.ArrayLike) -> Array:
    """Unit quaternions (w, x, y, z), w >= 0, of rotation matrices (*batch, 3, 3) or transforms (*batch, 4, 4)."""
    R = np.asarray(R, dtype=np.float64)[..., :3, :3]
    flat = R.reshape(-1, 3, 3)
    q = Rotation.from_matrix(flat).as_quat(scalar_first=True)
    q = np.where(q[:, :1] < 0.0, -q, q)
    return q.reshape(*R.shape[:-2], 4)


def matrix_from_quat(q: npt.ArrayLike) -> Array:
    """Rotation matrices (*batch, 3, 3) of quaternions (w, x, y, z) (*batch, 4); q is normalised first."""
    q = np.asarray(q, dtype=np.float64)
    flat = q.reshape(-1, 4)
    R = Rotation.from_quat(flat, scalar_first=True).as_matrix()
    return R.reshape(*q.shape[:-1], 3, 3)


def transform_from_pq(p: npt.ArrayLike, q_wxyz: npt.ArrayLike) -> Array:
    """Transforms (*batch, 4, 4) from positions (*batch, 3) and quaternions (w, x, y, z) (*batch, 4)."""
    return make_transform(matrix_from_quat(q_wxyz), p)


def rpy_from_matrix(R: npt.ArrayLike) -> Array:
    """URDF roll-pitch-yaw (*batch, 3) with R = Rz(yaw) Ry(pitch) Rx(roll); gimbal lock at pitch = +-pi/2."""
    R = np.asarray(R, dtype=np.float64)[..., :3, :3]
    pitch = np.arctan2(-R[..., 2, 0], np.hypot(R[..., 0, 0], R[..., 1, 0]))
    # Away from gimbal lock this is the exact inverse; at it, roll is set to 0 and yaw takes the rest.
    locked = np.hypot(R[..., 0, 0], R[..., 1, 0]) < 1e-12
    roll = np.where(locked, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    yaw = np.where(locked, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    return np.stack([roll, pitch, yaw], axis=-1)


def matrix_from_rpy(rpy: npt.ArrayLike) -> Array:
    """Transforms (*batch, 4, 4) of URDF roll-pitch-yaw angles (*batch, 3): Rz(yaw) Ry(pitch) Rx(roll)."""
    rpy = np.asarray(rpy, dtype=np.float64)
    return rot_z(rpy[..., 2]) @ rot_y(rpy[..., 1]) @ rot_x(rpy[..., 0])


def transform_from_xyz_rpy(xyz: npt.ArrayLike, rpy: npt.ArrayLike) -> Array:
    """A URDF origin: translation xyz (*batch, 3) then rotation rpy (*batch, 3)."""
    T = matrix_from_rpy(rpy)
    T[..., :3, 3] = np.asarray(xyz, dtype=np.float64)
    return T


def zyx_euler_from_matrix(R: npt.ArrayLike) -> Array:
    """ZYX Euler angles (alpha about z, beta about y, gamma about x), as the book's Tables 13.4.4/13.4.5 use."""
    return rpy_from_matrix(R)[..., ::-1]


def rotation_log(R: npt.ArrayLike) -> Array:
    """Rotation vectors (*batch, 3) (axis times angle, rad) of rotation matrices (*batch, 3, 3)."""
    R = np.asarray(R, dtype=np.float64)[..., :3, :3]
    flat = R.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(*R.shape[:-2], 3)


def pose_error(T_measured: npt.ArrayLike, T_predicted: npt.ArrayLike) -> Array:
    """Pose error ``[d; delta]`` (*batch, 6) of `T_measured` relative to `T_predicted`, both in the same frame.

    d is the position difference p_measured - p_predicted and delta the rotation vector of
    R_measured R_predicted^T, both in the common (world) frame: the differential transformation of book
    section 5.II taken exactly rather than to first order.
    """
    Tm = np.asarray(T_measured, dtype=np.float64)
    Tp = np.asarray(T_predicted, dtype=np.float64)
    d = Tm[..., :3, 3] - Tp[..., :3, 3]
    delta = rotation_log(Tm[..., :3, :3] @ np.swapaxes(Tp[..., :3, :3], -1, -2))
    return np.concatenate([d, delta], axis=-1)


def check_transform(T: npt.ArrayLike, *, name: str = "transform", tol: float = 1e-6) -> Array:
    """Validate (*batch, 4, 4) rigid transforms: finite, orthonormal rotation with det +1, last row 0 0 0 1.

    Raises:
        ValueError: "expected ..., got ..." naming `name`.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected shape (..., 4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name}: expected finite values, got NaN or infinity")
    R = T[..., :3, :3]
    err = np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max(initial=0.0)
    if err > tol or np.any(np.linalg.det(R) < 0):
        raise ValueError(f"{name}: expected an orthonormal rotation with det +1, got error {err:.2e}")
    if np.abs(T[..., 3, :] - [0, 0, 0, 1]).max(initial=0.0) > tol:
        raise ValueError(f"{name}: expected last row (0, 0, 0, 1), got {T[..., 3, :].reshape(-1, 4)[0]}")
    return T
