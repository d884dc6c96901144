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


_KIND_CODE = {k: i for i, k in enumerate(("rx", "ry", "rz", "tx", "ty", "tz", "raxis", "taxis", "rb"))}
_LOCAL_AXIS = {"rx": 0, "ry": 1, "rz": 2, "tx": 0, "ty": 1, "tz": 2}


def cpc_rotation(b: npt.ArrayLike) -> Array:
    """R(b) of book eq. 3.4.5: the rotation taking e_z to the unit vector b about e_z x b, (*batch, 3, 3).

    Defined for b_z > -1; R(e_z) = I. `b` is normalised first.
    """
    v = np.asarray(b, dtype=np.float64)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    bx, by, bz = v[..., 0], v[..., 1], v[..., 2]
    k = 1.0 / (1.0 + bz)
    R = np.empty((*v.shape[:-1], 3, 3))
    R[..., 0, 0] = 1.0 - bx * bx * k
    R[..., 0, 1] = -bx * by * k
    R[..., 0, 2] = bx
    R[..., 1, 0] = -bx * by * k
    R[..., 1, 1] = 1.0 - by * by * k
    R[..., 1, 2] = by
    R[..., 2, 0] = -bx
    R[..., 2, 1] = -by
    R[..., 2, 2] = bz
    return R


def _rb_dR(b_raw: Array) -> tuple[Array, Array]:
    """R(b^) and its derivatives with respect to the raw components, (m, 3, 3) and (m, 3, 3, 3).

    FK uses b^ = b / |b|, so dR/db_c = sum_k dR/db^_k (I - b^ b^^T)_kc / |b|.
    """
    norm = np.linalg.norm(b_raw, axis=-1)
    b = b_raw / norm[:, None]
    x, y, z = b[:, 0], b[:, 1], b[:, 2]
    w = 1.0 / (1.0 + z)
    d = np.zeros((b.shape[0], 3, 3, 3))  # d[m, k] = dR / db^_k of eq. 3.4.5, components independent
    d[:, 0, 0, 0], d[:, 0, 0, 1], d[:, 0, 0, 2] = -2 * x * w, -y * w, 1.0
    d[:, 0, 1, 0], d[:, 0, 2, 0] = -y * w, -1.0
    d[:, 1, 0, 1], d[:, 1, 1, 0], d[:, 1, 1, 1], d[:, 1, 1, 2], d[:, 1, 2, 1] = -x * w, -x * w, -2 * y * w, 1.0, -1.0
    w2 = w * w
    d[:, 2, 0, 0], d[:, 2, 0, 1], d[:, 2, 1, 0], d[:, 2, 1, 1], d[:, 2, 2, 2] = x * x * w2, x * y * w2, x * y * w2, \
        y * y * w2, 1.0
    proj = (np.eye(3) - b[:, :, None] * b[:, None, :]) / norm[:, None, None]
    dR = (proj.transpose(0, 2, 1) @ d.reshape(-1, 3, 9)).reshape(-1, 3, 3, 3)  # sum_k proj[k, c] d[k]
    return cpc_rotation(b), dR


class CompiledPrograms:
    """All shapes' factors, evaluated together: one vectorised pass per factor kind, then the products.

    Args:
        programs: the model's programs, one per shape S_0..S_n.
        n_params: length of the parameter vector.
    """

    def __init__(self, programs: tuple[tuple[Op, ...], ...], n_params: int) -> None:
        self.programs = programs
        self.n_params = n_params
        ops = [op for prog in programs for op in prog]
        self.n_ops = len(ops)
        self.kind = np.array([_KIND_CODE[op.kind] for op in ops], dtype=int)
        self.index = np.array([op.index for op in ops], dtype=int)
        self.value = np.array([op.value for op in ops])
        self.axis = np.array([op.axis for op in ops], dtype=np.float64)
        self.rb = np.flatnonzero(self.kind == _KIND_CODE["rb"])
        self.rb_indices = np.array([ops[i].indices for i in self.rb], dtype=int).reshape(-1, 3)
        self.program_of = np.concatenate([np.full(len(prog), i, dtype=int) for i, prog in enumerate(programs)])
        bounds = np.cumsum([0] + [len(prog) for prog in programs])
        self.spans = [(int(bounds[i]), int(bounds[i + 1])) for i in range(len(programs))]
        # Unit twists (v, w) of the single-parameter factors, in the factor's own frame.
        self.unit = np.zeros((self.n_ops, 6))
        for i, op in enumerate(ops):
            if op.kind in ("tx", "ty", "tz"):
                self.unit[i, _LOCAL_AXIS[op.kind]] = 1.0
            elif op.kind in ("rx", "ry", "rz"):
                self.unit[i, 3 + _LOCAL_AXIS[op.kind]] = 1.0
            elif op.kind == "taxis":
                self.unit[i, :3] = op.axis
            elif op.kind == "raxis":
                self.unit[i, 3:] = op.axis
        self.scalar = np.flatnonzero((self.kind != _KIND_CODE["rb"]) & (self.index >= 0))
        self._last: tuple[bytes, tuple[Array, Array, Array]] | None = None
        self._rb_ops = np.repeat(self.rb, 3)
        used = np.concatenate([self.index[self.scalar], self.rb_indices.reshape(-1)])
        if np.unique(used).size != used.size:
            raise ValueError("a parameter enters more than one factor; the twist assembly assumes one")

    def _evaluated(self, p: Array) -> tuple[Array, Array, Array]:
        """(factors, prefix products E_1..E_j per factor, shapes) at p; the last result is kept, since
        the solver asks for the shapes and then the twists at the same parameters."""
        key = p.tobytes()
        last = self._last  # one tuple, read and written whole, so threads never see a torn result
        if last is not None and last[0] == key:
            return last[1]
        M = self._factors(p)
        prefix = np.empty_like(M)
        shapes = np.empty((len(self.spans), 4, 4))
        for k, (a, b) in enumerate(self.spans):
            T = M[a]
            prefix[a] = T
            for i in range(a + 1, b):
                T = T @ M[i]
                prefix[i] = T
            shapes[k] = T
        out = (M, prefix, shapes)
        self._last = (key, out)
        return out

    def _factors(self, p: Array) -> Array:
        v = np.where(self.index >= 0, p[np.maximum(self.index, 0)], self.value)
        M = np.broadcast_to(np.eye(4), (self.n_ops, 4, 4)).copy()
        c, s = np.cos(v), np.sin(v)
        for code, (i, j) in ((0, (1, 2)), (1, (2, 0)), (2, (0, 1))):  # rx, ry, rz
            sel = self.kind == code
            M[sel, i, i] = c[sel]
            M[sel, j, j] = c[sel]
            M[sel, i, j] = -s[sel]
            M[sel, j, i] = s[sel]
        for code in (3, 4, 5):  # tx, ty, tz
            sel = self.kind == code
            M[sel, code - 3, 3] = v[sel]
        sel = self.kind == _KIND_CODE["raxis"]
        if sel.any():
            K = se3.skew(self.axis[sel])
            a = v[sel][:, None, None]
            M[sel, :3, :3] = np.eye(3) + np.sin(a) * K + (1.0 - np.cos(a)) * (K @ K)
        sel = self.kind == _KIND_CODE["taxis"]
        if sel.any():
            M[sel, :3, 3] = v[sel][:, None] * self.axis[sel]
        if self.rb.size:
            M[self.rb, :3, :3] = cpc_rotation(p[self.rb_indices])
        return M

    def shapes(self, p: Array) -> Array:
        """The products S_0..S_n, (n_shapes, 4, 4)."""
        return self._evaluated(p)[2].copy()

    def twists(self, p: Array) -> Array:
        """(n_shapes, 6, n_params): column j of entry i is vee6(S_i^-1 dS_i/dp_j), translation first.

        S^-1 dS/dp_j = Ad(G_j^-1) xi_j with G_j the product of the factors after factor j, and
        U^-1 hat6(v, w) U = hat6(R^T (v + w x p), R^T w) for U = [R p].
        """
        _, prefix, shapes = self._evaluated(p)
        # G_j = (E_1 ... E_j)^-1 S, all factors at once.
        Pr_t = np.swapaxes(prefix[:, :3, :3], 1, 2)
        S = shapes[self.program_of]
        G = np.empty_like(prefix)
        G[:, :3, :3] = Pr_t @ S[:, :3, :3]
        G[:, :3, 3] = np.einsum("nij,nj->ni", Pr_t, S[:, :3, 3] - prefix[:, :3, 3])
        Rt = np.swapaxes(G[:, :3, :3], 1, 2)
        pos = G[:, :3, 3]
        out = np.zeros((len(self.spans), 6, self.n_params))
        ops, unit, cols = self.scalar, self.unit[self.scalar], self.index[self.scalar]
        if self.rb.size:
            R, dR = _rb_dR(p[self.rb_indices])
            W = np.einsum("mji,mcjk->mcik", R, dR)  # R^T dR/db_c, skew for the normalised b
            w_rb = 0.5 * np.stack([W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0],
                                   W[..., 1, 0] - W[..., 0, 1]], axis=-1).reshape(-1, 3)
            ops = np.concatenate([ops, self._rb_ops])
            unit = np.concatenate([unit, np.concatenate([np.zeros_like(w_rb), w_rb], axis=1)])
            cols = np.concatenate([cols, self.rb_indices.reshape(-1)])
        v, w, q = unit[:, :3], unit[:, 3:], pos[ops]
        wxp = np.stack([w[:, 1] * q[:, 2] - w[:, 2] * q[:, 1], w[:, 2] * q[:, 0] - w[:, 0] * q[:, 2],
                        w[:, 0] * q[:, 1] - w[:, 1] * q[:, 0]], axis=1)
        Rt_ops = Rt[ops]
        tw = np.empty((ops.size, 6))
        tw[:, :3] = (Rt_ops @ (v + wxp)[:, :, None])[:, :, 0]
        tw[:, 3:] = (Rt_ops @ w[:, :, None])[:, :, 0]
        out[self.program_of[ops], :, cols] = tw  # each parameter enters exactly one factor
        return out
