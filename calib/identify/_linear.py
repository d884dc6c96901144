"""Linear kinematic identification on the CPC model (book chapter 6), no nominal geometry needed.

With every joint moved alone between some pairs of measured full poses, all CPC parameters follow from
linear problems (notes ch. 5-6, part B); the result starts the error-model solver where the nominal
robot is too far off for it (the book: beyond about 15 degrees of axis misalignment).

The chain is written as T_world_measured(q) = S_0 M_1(q_1) S_1 ... M_n(q_n) S_n with M_i = Rz(q_i) or
Tz(q_i) (the joint readings as they are) and S_i fixed; S_i's z axis is joint i+1's axis (S_n: the
measured frame). Two methods:

- `hybrid` (sections 6.III and 6.V): orientation recursively from joint 1 to joint n, then every
  translation in one batch. Revolute joint i: two rows that differ in joints 1..i only give
  C = Y_a^T R_a R_b^T Y_b = R_{i-1} Rz(q_a - q_b) R_{i-1}^T with Y the known rotation before link i-1,
  and (C - I) b_{i-1} = 0 (eq. 6.3.4), stacked over the pairs. Prismatic joint i (section 6.V, with
  section 6.IV's direction estimate 6.4.14): two rows that differ in joint i alone move the measured
  frame by Delta q_i along the axis, b_{i-1} = Y^T sum Delta q (p_a - p_b) / |.|. The measured frame's
  rotation R_n is the fused mean of (Y R)^T R_measured over all rows, and the translations solve
  eq. 6.5.1 (6.3.6 for an all-revolute robot) by least squares over all rows.
- `recursive` (section 6.IV, Shih, Hung and Lin): joint by joint from the last, each link from pairs of
  rows that differ in joints i..n only, Delta Q V = V Delta T with Delta T = S_a T_a^-1 T_b S_b^-1
  (eq. 6.4.6, re-derived: the print is garbled); then BASE by rotation fusion (eqs. 6.4.21-6.4.22).

Corrections applied (notes part C): the sign of each axis comes from the sense of the relative
rotation, b . vee(C - C^T) sin(Delta q) > 0, not from b_z >= 0 (Table 6.6.2 has b_3z, b_4z < 0); the
revolute translation of section 6.IV fixes the component of p_V along joint i's axis (the book fixes
l_z, singular when axes i and i+1 are perpendicular: det E_i = b_z (2 - 2 cos Delta theta), erratum 18);
BASE is R = proj(sum R_measured R_chain^T), the transpose of the printed U V^T (erratum 19). Rotations
are built with any rotation taking e_z to the axis, never R(b) itself, so no step meets the CPC
singularity b_z = -1; the exact conversion `calib.models.cpc_from_model` then writes the result as
canonical CPC parameters, choosing the joint senses s_i of eq. 6.4.1 (and convertible to every other
convention with `calib.models.convert`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import CalibrationError
from calib.identify._initial import _project_rotation
from calib.models import CPCModel, Joint, URDFModel, cpc_from_model
from calib.models._urdf import pose_vector

Array = npt.NDArray[np.float64]
LinearMethod = Literal["hybrid", "recursive"]
LINEAR_METHODS: tuple[str, ...] = ("hybrid", "recursive")

#: Joint readings within this of each other (rad or m) count as the same joint position.
SAME_READING = 1e-6
#: A pair of rows must move the released joint by at least this (rad for revolute, m for prismatic).
MIN_MOTION_RAD = 0.05
MIN_MOTION_M = 0.005
#: Each row is paired with at most this many others of its group (the pairs grow linearly with the rows).
MAX_PARTNERS = 30
#: Below this ratio of the smallest to the second-smallest singular value of a stacked (C - I), the axis
#: is well defined; above it the pairs do not fix it (motions near 0 or 2 pi, or noise larger than them).
AXIS_AMBIGUITY = 0.3


class LinearIdentificationError(CalibrationError):
    """The rows do not support the linear method (position-only data, no pairs releasing a joint, ...)."""


@dataclass(frozen=True, eq=False)
class LinearSolution:
    """The linear methods' result.

    Attributes:
        model: the identified robot as a canonical CPC model (its nominal parameters are the solution) from
            the measurement (world) frame to the measured frame; joint readings as given.
        method: "hybrid" or "recursive".
        pairs: for each joint name, the number of row pairs that released it.
        position_rms_m: in-sample position RMS of the solution over all rows, m.
        orientation_rms_rad: in-sample orientation RMS, rad.
    """

    model: CPCModel
    method: str
    pairs: dict[str, int]
    position_rms_m: float
    orientation_rms_rad: float

    def as_dict(self) -> dict[str, object]:
        return {"method": self.method, "pairs": dict(self.pairs), "position_rms_m": self.position_rms_m,
                "orientation_rms_rad": self.orientation_rms_rad}


def _align_z(axis: Array) -> Array:
    """A rotation (3, 3) whose third column is the unit `axis`, regular for every direction."""
    a = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, a)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(a, x), a])


def _motions(joints: Sequence[Joint], qs: Array, i: int) -> Array:
    """(N, 4, 4) M_i for every row: Rz(q) or Tz(q)."""
    return se3.rot_z(qs[:, i]) if joints[i].kind == "revolute" else se3.trans_z(qs[:, i])


def _pairs(qs: Array, same: Sequence[int], moved: int, min_motion: float, tol: float) -> npt.NDArray[np.intp]:
    """(P, 2) row pairs (a, b) equal in the joints `same` and apart by `min_motion` in joint `moved`.

    Within a group of rows equal in `same`, each row is paired with the next MAX_PARTNERS rows (all pairs
    in groups up to that size), so that the pairs grow linearly with the rows.
    """
    if same:
        key = np.round(qs[:, list(same)] / tol).astype(np.int64)
        group = np.unique(key, axis=0, return_inverse=True)[1].reshape(-1)
    else:
        group = np.zeros(len(qs), dtype=np.int64)
    out = []
    for g in np.unique(group):
        rows = np.flatnonzero(group == g)
        for offset in range(1, min(rows.size, MAX_PARTNERS + 1)):
            a, b = rows[:-offset], rows[offset:]
            keep = np.abs(qs[a, moved] - qs[b, moved]) >= min_motion
            out.append(np.stack([a[keep], b[keep]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2), dtype=np.intp)


def _no_pairs(joint: Joint, index: int, method: str, n: int) -> LinearIdentificationError:
    if method == "hybrid" and joint.kind == "revolute":
        unmoved = f"joints {index + 2} to {n}" if index + 2 < n else (f"joint {n}" if index + 1 < n else "")
    elif method == "hybrid":
        unmoved = "every other joint"
    else:
        unmoved = f"joints 1 to {index}" if index > 1 else ("joint 1" if index == 1 else "")
    motion = f"{MIN_MOTION_RAD} rad" if joint.kind == "revolute" else f"{MIN_MOTION_M * 1e3:g} mm"
    return LinearIdentificationError(
        f"the {method} linear method needs two measured rows that move joint {index + 1} ({joint.name}, "
        f"{joint.kind}) by at least {motion}{f' while {unmoved} stay at the same reading' if unmoved else ''}; "
        f"none do. Measure {n + 1} or more rows releasing the joints one at a time in order (row k moves joints "
        "1..k away from row 0; `release_configurations` plans them), or use the error-model method "
        "(--method error-model)")


def release_configurations(joints: Sequence[Joint], moves_per_joint: int, rng: np.random.Generator, *,
                           swing_rad: float = np.radians(240.0), swing_m: float | None = None) -> Array:
    """The book's pose design for the linear methods (line 3568): from a start, each joint in turn, first
    to last, moved alone to `moves_per_joint` new readings, the joints before it left where they ended.

    Revolute joints spread their readings over `swing_rad` (at most) within their limits, prismatic ones
    over `swing_m` (default: their whole range), stratified so that consecutive readings differ by at
    least a fifth of the swing divided by the moves.

    Returns:
        (1 + n * moves_per_joint, n) joint readings; `moves_per_joint` = 1 gives the n + 1 rows the methods need.
    """
    if moves_per_joint < 1:
        raise CalibrationError(f"moves_per_joint must be at least 1, got {moves_per_joint}")
    k = moves_per_joint + 1
    values = []
    for joint in joints:
        span = min(joint.upper - joint.lower,
                   swing_rad if joint.kind == "revolute" else (swing_m or joint.upper - joint.lower))
        lo = joint.lower + rng.uniform(0.0, joint.upper - joint.lower - span)
        v = lo + span * (np.arange(k) + rng.uniform(0.1, 0.9, k)) / k
        values.append(v[rng.permutation(k)])
    rows = [np.array([v[0] for v in values])]
    for i in range(len(joints)):
        for j in range(1, k):
            q = rows[-1].copy()
            q[i] = values[i][j]
            rows.append(q)
    return np.array(rows)


def _vee(W: Array) -> Array:
    """(..., 3) the vector of each (..., 3, 3) skew-symmetric part's axis: vee(W) for W = hat(w)."""
    return np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)


def _axis_from_rotations(C: Array, dq: Array, what: str) -> Array:
    """The unit axis b of relative rotations C_k = Rot(b, dq_k) (eq. 6.3.4 stacked; sign from the sense)."""
    A = (C - np.eye(3)).reshape(-1, 3)
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    if s[2] > AXIS_AMBIGUITY * s[1]:
        raise LinearIdentificationError(
            f"the relative rotations of {what} do not fix its axis (singular values {s[1]:.2g}, {s[2]:.2g}): move "
            "the joint by larger angles between the rows (but not near 360 deg), or check the joint readings")
    b = Vt[2]
    sense = np.sum(np.sin(dq) * (_vee(C - np.swapaxes(C, 1, 2)) @ b))
    if abs(sense) < 1e-12:
        raise LinearIdentificationError(
            f"the sense of {what}'s axis is undetermined: its pairs all move it by 180 deg; use other angles")
    return b if sense > 0 else -b


def _direction(u: Array, dq: Array, what: str) -> Array:
    """The unit direction of translations u_k = dq_k b (eq. 6.4.14: their weighted mean)."""
    v = np.sum(dq[:, None] * u, axis=0)
    norm = np.linalg.norm(v)
    if norm < 1e-12:
        raise LinearIdentificationError(f"the rows releasing {what} do not move the measured frame; check them")
    return v / norm


def _hybrid(joints: Sequence[Joint], qs: Array, Ts: Array, tol: float) -> tuple[Array, dict[str, int]]:
    n = len(joints)
    m = len(qs)
    S = np.tile(np.eye(4), (n + 1, 1, 1))
    Y = np.tile(np.eye(3), (m, 1, 1))  # world rotation of the frame before S_i's rotation, per row
    W = np.empty((n + 1, m, 3, 3))  # world rotation of frame i (after S_i's rotation)
    counts: dict[str, int] = {}
    for i, joint in enumerate(joints):
        if joint.kind == "revolute":
            pairs = _pairs(qs, range(i + 1, n), i, MIN_MOTION_RAD, tol)
        else:
            pairs = _pairs(qs, [j for j in range(n) if j != i], i, MIN_MOTION_M, tol)
        if not len(pairs):
            raise _no_pairs(joint, i, "hybrid", n)
        counts[joint.name] = len(pairs)
        a, b = pairs.T
        dq = qs[a, i] - qs[b, i]
        if joint.kind == "revolute":
            C = np.swapaxes(Y[a], 1, 2) @ Ts[a, :3, :3] @ np.swapaxes(Ts[b, :3, :3], 1, 2) @ Y[b]
            axis = _axis_from_rotations(C, dq, f"joint {i + 1} ({joint.name})")
        else:
            u = np.einsum("nji,nj->ni", Y[a], Ts[a, :3, 3] - Ts[b, :3, 3])
            axis = _direction(u, dq, f"joint {i + 1} ({joint.name})")
        S[i, :3, :3] = _align_z(axis)
        W[i] = Y @ S[i, :3, :3]
        Y = W[i] @ _motions(joints, qs, i)[:, :3, :3]
    S[n, :3, :3] = _project_rotation(np.sum(np.swapaxes(Y, 1, 2) @ Ts[:, :3, :3], axis=0))
    W[n] = Y @ S[n, :3, :3]
    # Eq. 6.5.1: p = sum_i W_i (l_ix, l_iy, 0) + sum_prismatic q_i W_i e_z + W_n l_n, links before a
    # prismatic joint without (l_x, l_y) (its axis may pass anywhere).
    columns, slots = [], []
    y = Ts[:, :3, 3].copy()
    for i, joint in enumerate(joints):
        if joint.kind == "revolute":
            columns += [W[i][:, :, 0], W[i][:, :, 1]]
            slots += [(i, 0), (i, 1)]
        else:
            y -= qs[:, i, None] * W[i][:, :, 2]
    columns += [W[n][:, :, 0], W[n][:, :, 1], W[n][:, :, 2]]
    slots += [(n, 0), (n, 1), (n, 2)]
    G = np.stack(columns, axis=-1).reshape(-1, len(columns))
    x = _solve_translations(G, y.reshape(-1))
    for (i, k), value in zip(slots, x, strict=True):
        S[i, :3, 3] += S[i, :3, k] * value
    return S, counts


def _solve_translations(G: Array, y: Array) -> Array:
    s = np.linalg.svd(G, compute_uv=False)
    rank = int(np.sum(s > 1e-9 * s[0]))
    if rank < G.shape[1]:
        raise LinearIdentificationError(
            f"the translation parameters are not determined by these rows (eq. 6.5.1 has rank {rank} of "
            f"{G.shape[1]}): measure more configurations, with every joint moved")
    return np.asarray(np.linalg.lstsq(G, y, rcond=None)[0], dtype=np.float64)


def _recursive(joints: Sequence[Joint], qs: Array, Ts: Array, tol: float) -> tuple[Array, dict[str, int]]:
    n = len(joints)
    m = len(qs)
    S = np.tile(np.eye(4), (n + 1, 1, 1))
    after = np.tile(np.eye(4), (m, 1, 1))  # S_rest = M_{i+1} S_{i+1} ... S_n per row, known
    counts: dict[str, int] = {}
    for i in range(n - 1, -1, -1):
        joint = joints[i]
        pairs = _pairs(qs, range(i), i, MIN_MOTION_RAD if joint.kind == "revolute" else MIN_MOTION_M, tol)
        if not len(pairs):
            raise _no_pairs(joint, i, "recursive", n)
        counts[joint.name] = len(pairs)
        a, b = pairs.T
        dq = qs[b, i] - qs[a, i]
        D = after[a] @ se3.inverse(Ts[a]) @ Ts[b] @ se3.inverse(after[b])  # Delta T, eq. 6.4.6
        what = f"joint {i + 1} ({joint.name})"
        V = np.eye(4)
        if joint.kind == "revolute":
            b_prime = _axis_from_rotations(D[:, :3, :3], dq, what)  # R_V^T e_z, eq. 6.4.19
            R_V = _align_z(b_prime).T
            # (Rz(dq) - I) p_V = R_V p_DeltaT (eq. 6.4.18): the in-plane part of p_V, the part along the axis 0.
            A = (se3.rot_z(dq)[:, :2, :2] - np.eye(2)).reshape(-1, 2)
            rhs = (D[:, :3, 3] @ R_V.T)[:, :2].reshape(-1)
            V[:2, 3] = np.linalg.lstsq(A, rhs, rcond=None)[0]
        else:
            b_prime = _direction(D[:, :3, 3], dq, what)  # p_DeltaT = dq R_V^T e_z, eq. 6.4.12
            R_V = _align_z(b_prime).T
        V[:3, :3] = R_V
        S[i + 1] = V
        after = _motions(joints, qs, i) @ V @ after
    # BASE (eqs. 6.4.21-6.4.22, corrected): R_0 = proj(sum R_measured R_chain^T), then the mean translation.
    R0 = _project_rotation(np.sum(Ts[:, :3, :3] @ np.swapaxes(after[:, :3, :3], 1, 2), axis=0))
    S[0, :3, :3] = R0
    S[0, :3, 3] = np.mean(Ts[:, :3, 3] - after[:, :3, 3] @ R0.T, axis=0)
    return S, counts


def _cpc_from_shapes(joints: Sequence[Joint], S: Array) -> CPCModel:
    """The canonical CPC model of the chain S_0 M_1 S_1 ... M_n S_n (M_i about / along local z)."""
    blocks = [pose_vector(S[0]), np.zeros(7)]
    blocks += [np.concatenate([pose_vector(S[i]), [0.0]]) for i in range(1, len(joints))]
    blocks.append(pose_vector(S[-1]))
    chain = URDFModel(joints=tuple(joints), nominal=np.concatenate(blocks), axes=np.tile([0.0, 0.0, 1.0],
                                                                                          (len(joints), 1)))
    return cpc_from_model(chain)


def check_full_poses(Ts: npt.ArrayLike, n_joints: int) -> Array:
    """(N, 4, 4) finite rigid transforms, or a LinearIdentificationError saying what the linear methods need."""
    T = np.asarray(Ts, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise LinearIdentificationError(f"expected measured poses of shape (N, 4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise LinearIdentificationError(
            "the linear methods need the full pose (position and orientation) of every row; some rows have none. "
            "Position-only cells cannot be identified linearly (chapter 6 solves the orientation parameters from "
            "measured orientations): use the error-model method (--method error-model)")
    if len(T) < n_joints + 1:
        raise LinearIdentificationError(
            f"too few rows for the linear method: {len(T)}, and a robot with {n_joints} joints needs at least "
            f"{n_joints + 1} (n + 1: a start row and one more row per joint, each releasing the next joint)")
    R = T[:, :3, :3]
    if np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max() > 1e-6:
        raise LinearIdentificationError("the measured orientations are not rotation matrices (check the quaternions)")
    return T


def linear_identify(joints: Sequence[Joint], qs: npt.ArrayLike, Ts_world_measured: npt.ArrayLike, *,
                    method: LinearMethod = "hybrid", same_reading: float = SAME_READING) -> LinearSolution:
    """Identify a serial robot's CPC parameters linearly from full pose measurements (book chapter 6).

    No nominal geometry is used: only the joint types. Rows that move one joint alone (for `hybrid`:
    revolute joint i with joints i+1..n unmoved, prismatic joint i with every other joint unmoved; for
    `recursive`: joint i with joints 1..i-1 unmoved) fix the orientation; all rows enter the translation
    (`hybrid`) or BASE (`recursive`) stage. The book's design, n + 1 rows each releasing the next joint,
    suffices for both (7 rows for a 6-joint arm).

    Args:
        joints: the robot's joints, base to tool (their kinds matter, nothing else).
        qs: (N, n) joint readings, rad or m.
        Ts_world_measured: (N, 4, 4) measured poses of the measured frame in the world frame.
        method: "hybrid" (sections 6.III and 6.V) or "recursive" (section 6.IV).
        same_reading: readings within this of each other (rad or m) are the same joint position.

    Returns:
        The solution; its model's FK is T_world_measured.

    Raises:
        LinearIdentificationError: rows without orientation, fewer than n + 1 rows, no row pair releasing
            a joint, axes the pairs do not fix, translations the rows do not determine.
    """
    joints = tuple(joints)
    q = np.asarray(qs, dtype=np.float64)
    if method not in LINEAR_METHODS:
        raise LinearIdentificationError(f"the linear method is one of {', '.join(LINEAR_METHODS)}, got {method!r}")
    if q.ndim != 2 or q.shape[1] != len(joints):
        raise LinearIdentificationError(f"expected joint readings of shape (N, {len(joints)}), got {q.shape}")
    T = check_full_poses(Ts_world_measured, len(joints))
    if len(T) != len(q):
        raise LinearIdentificationError(f"{len(q)} rows of joint readings but {len(T)} measured poses")
    S, counts = (_hybrid if method == "hybrid" else _recursive)(joints, q, T, same_reading)
    model = _cpc_from_shapes(joints, S)
    e = se3.pose_error(T, model.fk(None, q))
    return LinearSolution(model, method, counts, float(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1)))),
                          float(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1)))))
