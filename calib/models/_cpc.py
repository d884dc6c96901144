"""The CPC (complete and parametrically continuous) and MCPC models (book sections 3.5 to 3.7, 3.9, 3.12).

Both write link i as B_i = Q_i V_i (eq. 3.4.6), Q_i = Rz(q_i) or Tz(q_i), with the shape

- CPC (eq. 3.4.10):  V_i = R(b_i) Rz(beta_i) Tr(l_ix, l_iy, l_iz), R(b) of eq. 3.4.5;
- MCPC (eq. 3.4.12): V_i = Rx(alpha_i) Ry(beta_i) Rz(gamma_i) Tr(l_ix, l_iy, l_iz).

i = 0 is the BASE (no motion) and i = n the TOOL. b_i is the direction of joint axis i+1 in frame
i-1; CPC has no joint-offset parameters: the encoder zero is the model zero and offsets live in the
shape (Example 3.4.4). The parameter vector keeps all three b components; FK uses b / |b|, and one
component per link is dependent (the largest, as chapter 5 eliminates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import ConversionError
from calib.models._base import Array, Block, KinematicModel, Singularity, euler_gimbal_check
from calib.models._program import Op, cpc_rotation

CPC_FIELDS: tuple[tuple[str, str], ...] = (
    ("bx", "1"), ("by", "1"), ("bz", "1"), ("beta", "rad"), ("lx", "m"), ("ly", "m"), ("lz", "m"))
MCPC_FIELDS: tuple[tuple[str, str], ...] = (
    ("alpha", "rad"), ("beta", "rad"), ("gamma", "rad"), ("lx", "m"), ("ly", "m"), ("lz", "m"))

#: 1 + b_z below this is treated as the CPC singularity b = -e_z.
CPC_ANTIPARALLEL_EPS = 1e-9


def cpc_shape(b: npt.ArrayLike, beta: float, l: npt.ArrayLike) -> Array:
    """V = R(b) Rz(beta) Tr(l), eq. 3.4.10, as a 4x4 transform."""
    T = se3.make_transform(cpc_rotation(b), np.zeros(3)) @ se3.rot_z(beta)
    T[:3, 3] = T[:3, :3] @ np.asarray(l, dtype=np.float64)
    return T


def cpc_from_matrix(B: npt.ArrayLike, q: float = 0.0, kind: str | None = "revolute",
                    *, what: str = "link") -> tuple[Array, float, Array]:
    """CPC parameters (b, beta, l) of a link matrix B = Q(q) V (book eqs. 3.5.1 to 3.5.3, corrected).

    The printed eq. 3.5.3 has Rz(-beta) where Rz(-theta) belongs (erratum, notes 3.9); this computes
    V = Q(q)^-1 B, then b = V e_z, Rz(beta) = R(b)^T R_V and l = Rz(-beta) R(b)^T p_V.

    Args:
        B: (4, 4) link matrix.
        q: the joint reading at which B was taken (rad or m).
        kind: "revolute", "prismatic", or None for the BASE (no motion).

    Raises:
        ConversionError: if b_z is at -1, where R(b) is undefined; flip the joint sense or insert an
            intermediate frame (book lines 1872 and 1993).
    """
    B = np.asarray(B, dtype=np.float64)
    if kind == "revolute":
        V = se3.rot_z(-q) @ B
    elif kind == "prismatic":
        V = se3.trans_z(-q) @ B
    else:
        V = B
    b = V[:3, 2].copy()
    if 1.0 + b[2] < 1e-6:
        raise ConversionError(
            f"{what}: its z axis points against the previous z axis (b_z = {b[2]:.6f}), the CPC singularity; "
            "flip the sense of that joint, or insert an intermediate frame whose z is perpendicular to both")
    R = cpc_rotation(b)
    M = R.T @ V[:3, :3]
    beta = float(np.arctan2(M[1, 0], M[0, 0]))
    l = se3.rot_z(-beta)[:3, :3] @ R.T @ V[:3, 3]
    return b, beta, l


def mcpc_shape(alpha: float, beta: float, gamma: float, l: npt.ArrayLike) -> Array:
    """V = Rx(alpha) Ry(beta) Rz(gamma) Tr(l), eq. 3.4.12."""
    T = se3.rot_x(alpha) @ se3.rot_y(beta) @ se3.rot_z(gamma)
    T[:3, 3] = T[:3, :3] @ np.asarray(l, dtype=np.float64)
    return T


def mcpc_from_matrix(V: npt.ArrayLike, *, what: str = "link") -> Array:
    """MCPC parameters (alpha, beta, gamma, lx, ly, lz) of a shape matrix V (notes 3.7).

    With b = V e_z = (sin beta, -sin alpha cos beta, cos alpha cos beta): beta = atan2(b_x, |(b_y, b_z)|),
    alpha = atan2(-b_y, b_z); then Rz(gamma) = (Rx Ry)^T R_V and l = (Rx Ry Rz)^T p_V.

    Raises:
        ConversionError: when b is along +-x (b_y^2 + b_z^2 = 0), where alpha is undefined (section 3.12).
    """
    V = np.asarray(V, dtype=np.float64)
    b = V[:3, 2]
    if np.hypot(b[1], b[2]) < 1e-9:
        raise ConversionError(
            f"{what}: the next joint axis is parallel to the previous x axis, the MCPC singularity "
            "(book section 3.12); choose the frames so that x is perpendicular to the next axis, or use CPC")
    beta = float(np.arctan2(b[0], np.hypot(b[1], b[2])))
    alpha = float(np.arctan2(-b[1], b[2]))
    M = (se3.rot_x(alpha) @ se3.rot_y(beta))[:3, :3].T @ V[:3, :3]
    gamma = float(np.arctan2(M[1, 0], M[0, 0]))
    R = (se3.rot_x(alpha) @ se3.rot_y(beta) @ se3.rot_z(gamma))[:3, :3]
    return np.array([alpha, beta, gamma, *(R.T @ V[:3, 3])])


def _shape_block_names(n_joints: int) -> list[str]:
    return ["base", *(f"link{i}" for i in range(1, n_joints)), "tool"]


def _shape_redundancy(model: KinematicModel, rotation_about_z: str) -> dict[str, str]:
    """The CPC/MCPC redundant set (book line 3234 and notes 3.6.3): for links 0..n-1 the rotation about
    and shift along the next axis, and l_x, l_y where that next axis is prismatic."""
    out: dict[str, str] = {}
    names = _shape_block_names(model.n_joints)
    for i, block in enumerate(names[:-1]):
        out[f"{block}.{rotation_about_z}"] = f"a rotation about joint {i + 1}'s axis is taken up downstream"
        out[f"{block}.lz"] = f"a shift along joint {i + 1}'s axis is taken up downstream"
        if model.joints[i].kind == "prismatic":
            why = f"joint {i + 1} is prismatic: the location of its axis is immaterial"
            out[f"{block}.lx"] = why
            out[f"{block}.ly"] = why
    return out


@dataclass(frozen=True, eq=False)
class CPCModel(KinematicModel):
    """The CPC model (Zhuang, Roth & Hamano): 7 stored parameters per link, b normalised in FK."""

    convention = "cpc"

    def blocks(self) -> tuple[Block, ...]:
        return tuple((name, CPC_FIELDS) for name in _shape_block_names(self.n_joints))

    def programs(self) -> tuple[tuple[Op, ...], ...]:
        # V_i = R(b_i) Rz(beta_i) Tx(l_x) Ty(l_y) Tz(l_z), eq. 3.4.10.
        return tuple((Op("rb", indices=(7 * i, 7 * i + 1, 7 * i + 2)), Op("rz", 7 * i + 3), Op("tx", 7 * i + 4),
                      Op("ty", 7 * i + 5), Op("tz", 7 * i + 6)) for i in range(self.n_joints + 1))

    def _free_block_values(self, block: str, T: Array) -> Array:
        b, beta, l = cpc_from_matrix(T, kind=None, what=block)
        return np.array([*b, beta, *l])

    def normalized(self, params: npt.ArrayLike) -> Array:
        p = np.array(params, dtype=np.float64).reshape(self.n_joints + 1, 7)
        p[:, 0:3] /= np.linalg.norm(p[:, 0:3], axis=1, keepdims=True)
        return p.reshape(-1)

    def redundant(self) -> dict[str, str]:
        out = _shape_redundancy(self, "beta")
        for name in sorted(self.dependent_parameters(), key=self.param_names.index):
            out[name] = "b is a unit vector: its largest component follows from the other two"
        return out

    def dependent_parameters(self) -> frozenset[str]:
        # b is a unit vector: drop its largest component, as chapter 5 does (the smallest would be singular).
        # The TOOL's is taken where identification starts, with the measured frame the TOOL was placed for:
        # there its b may point elsewhere, and a component near 0 held would leave b a degree of freedom short.
        p = self.nominal.reshape(self.n_joints + 1, 7).copy()
        R_m = self.placement.measured_rotation
        if R_m is not None:
            T_m = np.eye(4)
            T_m[:3, :3] = R_m
            p[-1] = self.block_values("tool", self.block_transform(self.nominal, "tool") @ T_m)
        return frozenset(f"{block}.b{'xyz'[int(np.argmax(np.abs(row[0:3])))]}"
                         for block, row in zip(_shape_block_names(self.n_joints), p, strict=True))

    def singularities(self, params: npt.ArrayLike | None = None, *, tol: float = 1e-3) -> list[Singularity]:
        p = self._params(params).reshape(self.n_joints + 1, 7)
        found = []
        for block, row in zip(_shape_block_names(self.n_joints), p, strict=True):
            b = row[0:3] / np.linalg.norm(row[0:3])
            measure = 1.0 + b[2]
            if measure < tol:
                found.append(Singularity(
                    block, "cpc_antiparallel", float(measure), tol,
                    f"{block}: b_z = {b[2]:.6f} is at -1, the CPC singularity (this z axis points against the "
                    "previous one); flip that joint's sense or insert an intermediate frame (book lines 1872, 1993)"))
        return found


@dataclass(frozen=True, eq=False)
class MCPCModel(KinematicModel):
    """The MCPC model: CPC with the rotation Rx(alpha) Ry(beta) Rz(gamma) (book section 3.7)."""

    convention = "mcpc"

    def blocks(self) -> tuple[Block, ...]:
        return tuple((name, MCPC_FIELDS) for name in _shape_block_names(self.n_joints))

    def programs(self) -> tuple[tuple[Op, ...], ...]:
        # V_i = Rx(alpha_i) Ry(beta_i) Rz(gamma_i) Tx(l_x) Ty(l_y) Tz(l_z), eq. 3.4.12.
        kinds = ("rx", "ry", "rz", "tx", "ty", "tz")
        return tuple(tuple(Op(k, 6 * i + j) for j, k in enumerate(kinds))  # type: ignore[arg-type]
                     for i in range(self.n_joints + 1))

    def redundant(self) -> dict[str, str]:
        return _shape_redundancy(self, "gamma")

    def _free_block_values(self, block: str, T: Array) -> Array:
        return mcpc_from_matrix(T, what=block)

    def singularities(self, params: npt.ArrayLike | None = None, *, tol: float = 1e-3) -> list[Singularity]:
        p = self._params(params).reshape(self.n_joints + 1, 6)
        names = _shape_block_names(self.n_joints)
        found: list[Singularity] = []
        for block, row in zip(names[:-1], p[:-1], strict=True):
            measure = abs(np.cos(row[1]))
            if measure < tol:
                found.append(Singularity(
                    block, "mcpc_x_parallel", float(measure), tol,
                    f"{block}: the next joint axis is parallel to this frame's x axis (|cos beta| = {measure:.1e}), "
                    "the MCPC singularity of book section 3.12: alpha jumps under a tiny tilt. Choose x "
                    "perpendicular to the next axis, or use the CPC model"))
        found += euler_gimbal_check("tool", p[-1, 1], tol, "the MCPC tool rotation Rx Ry Rz")
        return found
