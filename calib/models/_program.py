"""Shapes as products of elementary factors, and their exact derivatives (book section 5.II).

Every shape S_i of every convention is a product E_1 E_2 ... E_k of elementary transforms (Rx, Ry, Rz,
Tx, Ty, Tz, a rotation about or shift along a fixed axis, or CPC's R(b)), each depending on at most one
parameter (R(b) on three). This one description gives both the shape and its differential
transformation:

    S^-1 dS/dp_j = Ad(G_j^-1) xi_j,    G_j = E_{j+1} ... E_k,

where xi_j is the twist of the elementary factor (e_z for Rz, ...). With U = [R p],
U^-1 hat6(v, w) U = hat6(R^T (v + w x p), R^T w) (notes ch. 5, A2). These per-factor twists are the
book's K_i matrices (eqs. 5.5.1-5.5.5 for D-H, 5.6.15-5.6.24 for CPC, 5.7.1-5.7.4 for MCPC), computed
instead of transcribed, so that the printed typos cannot enter; tests compare them with the corrected
closed forms and with finite differences.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from calib import se3

Array = npt.NDArray[np.float64]
OpKind = Literal["rx", "ry", "rz", "tx", "ty", "tz", "raxis", "taxis", "rb"]

_UNIT_TWISTS: dict[str, Array] = {
    "tx": np.array([1.0, 0, 0, 0, 0, 0]), "ty": np.array([0, 1.0, 0, 0, 0, 0]), "tz": np.array([0, 0, 1.0, 0, 0, 0]),
    "rx": np.array([0, 0, 0, 1.0, 0, 0]), "ry": np.array([0, 0, 0, 0, 1.0, 0]), "rz": np.array([0, 0, 0, 0, 0, 1.0]),
}


@dataclass(frozen=True)
class Op:
    """One elementary factor of a shape.

    Attributes:
        kind: the factor type; "raxis"/"taxis" rotate about / shift along `axis`, "rb" is CPC's R(b).
        index: the parameter it depends on, or -1 for a constant `value`.
        value: the constant angle (rad) or offset (m) when `index` is -1.
        axis: (3,) unit axis for "raxis"/"taxis".
        indices: the three parameter indices (b_x, b_y, b_z) of an "rb" factor.
    """

    kind: OpKind
    index: int = -1
    value: float = 0.0
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    indices: tuple[int, int, int] = (-1, -1, -1)


def op_matrix(op: Op, p: Array) -> Array:
    """The 4x4 matrix of one factor at parameters p."""
    if op.kind == "rb":
        from calib.models._cpc import cpc_rotation

        return se3.make_transform(cpc_rotation(p[list(op.indices)]), np.zeros(3))
    v = p[op.index] if op.index >= 0 else op.value
    if op.kind == "raxis":
        return se3.axis_angle_rotation(np.asarray(op.axis), v)
    if op.kind == "taxis":
        return se3.translation(v * np.asarray(op.axis))
    return {"rx": se3.rot_x, "ry": se3.rot_y, "rz": se3.rot_z,
            "tx": se3.trans_x, "ty": se3.trans_y, "tz": se3.trans_z}[op.kind](v)


def program_matrix(program: tuple[Op, ...], p: Array) -> Array:
    """The shape E_1 ... E_k of a program."""
    T = np.eye(4)
    for op in program:
        T = T @ op_matrix(op, p)
    return T


def _rb_local_twists(b_raw: Array) -> Array:
    """vee(R(b^)^T dR(b^)/db_c) for each raw component c, with b^ = b / |b| (FK normalises b): (3, 3)."""
    norm = np.linalg.norm(b_raw)
    b = b_raw / norm
    x, y, z = b
    w = 1.0 / (1.0 + z)
    dR_db = np.array([
        [[-2 * x * w, -y * w, 1.0], [-y * w, 0.0, 0.0], [-1.0, 0.0, 0.0]],
        [[0.0, -x * w, 0.0], [-x * w, -2 * y * w, 1.0], [0.0, -1.0, 0.0]],
        [[x * x * w * w, x * y * w * w, 0.0], [x * y * w * w, y * y * w * w, 0.0], [0.0, 0.0, 1.0]],
    ])
    from calib.models._cpc import cpc_rotation

    R = cpc_rotation(b)
    dbhat_db = (np.eye(3) - np.outer(b, b)) / norm
    out = np.empty((3, 3))
    for c in range(3):
        dR = np.einsum("kij,k->ij", dR_db, dbhat_db[:, c])
        W = R.T @ dR
        out[c] = [W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]
        out[c] *= 0.5
    return out


def _adjoint_inverse(G: Array, twist: Array) -> Array:
    """Ad(G^-1) applied to a twist (v, w): (R^T (v + w x p), R^T w)."""
    R, p = G[:3, :3], G[:3, 3]
    v, w = twist[:3], twist[3:]
    return np.concatenate([R.T @ (v + np.cross(w, p)), R.T @ w])


def program_twists(program: tuple[Op, ...], p: Array, n_params: int) -> Array:
    """Local twists of the shape's derivatives: (6, n_params), column j = vee6(S^-1 dS/dp_j)."""
    mats = [op_matrix(op, p) for op in program]
    out = np.zeros((6, n_params))
    G = np.eye(4)  # product of the factors after the current one
    for op, E in zip(reversed(program), reversed(mats), strict=True):
        if op.kind == "rb":
            local = _rb_local_twists(p[list(op.indices)])
            for c, k in enumerate(op.indices):
                out[:, k] += _adjoint_inverse(G, np.concatenate([np.zeros(3), local[c]]))
        elif op.index >= 0:
            unit = np.concatenate([np.asarray(op.axis), np.zeros(3)]) if op.kind == "taxis" else \
                np.concatenate([np.zeros(3), np.asarray(op.axis)]) if op.kind == "raxis" else _UNIT_TWISTS[op.kind]
            out[:, op.index] += _adjoint_inverse(G, unit)
        G = E @ G
    return out
