"""Exact conversions between kinematic conventions (book section 3.10, with the notes' corrections).

Every conversion keeps the joint readings (and so the encoder zeros) and the world and tool frames, and
reproduces the source FK exactly. They all start from the *z-chain* of a model: its shapes rewritten so
that every joint moves about or along its local z axis (already so for D-H, Hayati, CPC and MCPC; the
URDF model is conjugated by a rotation per axis). Then:

- to CPC / MCPC: extract each shape (eqs. 3.5.1 to 3.5.3 corrected, or the MCPC analogue) and push the
  redundant rotation about and shift along each next axis downstream (notes 3.9, "canonicalising"), so
  that only the TOOL keeps beta (gamma) and l_z;
- to D-H / Hayati: the corrected three-step CPC-to-D-H procedure (notes 3.10.2) on the joint-axis lines;
- to the URDF joint-origin model: each shape becomes a joint origin.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import ConversionError, ModelError
from calib.models._base import Array, KinematicModel
from calib.models._cpc import (
    CPCModel,
    MCPCModel,
    cpc_from_matrix,
    cpc_rotation,
    cpc_shape,
    mcpc_from_matrix,
    mcpc_shape,
)
from calib.models._dh import DHModel, HayatiModel, LinkForm, six_form_from_matrix
from calib.models._urdf import URDFModel, pose_vector

Convention = Literal["dh", "hayati", "cpc", "mcpc", "urdf"]
CONVENTIONS: tuple[str, ...] = ("dh", "hayati", "cpc", "mcpc", "urdf")


def _align_z(axis: Array) -> Array:
    """A rotation (4x4) taking e_z to the unit `axis`, the CPC R(b) where it is defined."""
    a = axis / np.linalg.norm(axis)
    if a[2] > -0.5:
        return se3.make_transform(cpc_rotation(a), np.zeros(3))
    return se3.rot_x(np.pi) @ se3.make_transform(cpc_rotation(se3.rot_x(np.pi)[:3, :3] @ a), np.zeros(3))


def z_chain_shapes(model: KinematicModel, params: npt.ArrayLike | None = None) -> Array:
    """Shapes (n + 1, 4, 4) of an FK-equal chain whose joints all move about or along local z.

    With C_j a rotation taking e_z to joint j's axis, R(a_j, q) = C_j Rz(q) C_j^T, so
    S'_0 = S_0 C_1, S'_j = C_j^T S_j C_{j+1} and S'_n = C_n^T S_n.
    """
    S = model.shapes(model.nominal if params is None else np.asarray(params, dtype=np.float64))
    axes = model.motion_axes()
    if np.allclose(axes, [0.0, 0.0, 1.0], atol=0.0):
        return S
    C = [_align_z(a) for a in axes]
    out = np.empty_like(S)
    out[0] = S[0] @ C[0]
    for j in range(1, model.n_joints):
        out[j] = C[j - 1].T @ S[j] @ C[j]
    out[-1] = C[-1].T @ S[-1]
    return out


def _motion_z(kind: str, q: float) -> Array:
    return se3.rot_z(q) if kind == "revolute" else se3.trans_z(q)


def cpc_from_model(model: KinematicModel, params: npt.ArrayLike | None = None, *,
                   canonical: bool = True) -> CPCModel:
    """The CPC model FK-equal to `model` at `params` (book eq. 3.5.4: B_i = A_i, then extraction).

    With `canonical`, beta_i and l_iz of links 0..n-1 are pushed downstream (notes 3.9), leaving them
    zero as the book's tables have them; the TOOL keeps its beta and l_z.

    Raises:
        ConversionError: where a link's z axis points against the previous one (b_z = -1).
    """
    S = z_chain_shapes(model, params)
    rows = []
    carry = np.eye(4)
    for i in range(model.n_joints + 1):
        what = "base" if i == 0 else ("tool" if i == model.n_joints else f"link{i}")
        b, beta, l = cpc_from_matrix(carry @ S[i], kind=None, what=what)
        if canonical and i < model.n_joints:
            # V = R(b) Tr(Rz(beta) (lx, ly, 0)) . Rz(beta) Tz(lz), and the last factor commutes with Q_{i+1}.
            lxy = se3.rot_z(beta)[:3, :3] @ np.array([l[0], l[1], 0.0])
            carry = se3.rot_z(beta) @ se3.trans_z(l[2])
            beta, l = 0.0, lxy
        rows.append([*b, beta, *l])
    return CPCModel(joints=model.joints, nominal=np.array(rows).reshape(-1))


def mcpc_from_model(model: KinematicModel, params: npt.ArrayLike | None = None, *,
                    canonical: bool = True) -> MCPCModel:
    """The MCPC model FK-equal to `model`; with `canonical`, gamma_i and l_iz of links 0..n-1 are zero.

    Raises:
        ConversionError: where a next axis lies along the previous x axis (the MCPC singularity).
    """
    S = z_chain_shapes(model, params)
    rows = []
    carry = np.eye(4)
    for i in range(model.n_joints + 1):
        what = "base" if i == 0 else ("tool" if i == model.n_joints else f"link{i}")
        alpha, beta, gamma, lx, ly, lz = mcpc_from_matrix(carry @ S[i], what=what)
        if canonical and i < model.n_joints:
            lxy = se3.rot_z(gamma)[:3, :3] @ np.array([lx, ly, 0.0])
            carry = se3.rot_z(gamma) @ se3.trans_z(lz)
            gamma, lx, ly, lz = 0.0, lxy[0], lxy[1], 0.0
        rows.append([alpha, beta, gamma, lx, ly, lz])
    return MCPCModel(joints=model.joints, nominal=np.array(rows).reshape(-1))


def _dh_link(u0: Array, u1: Array, p_prev: Array, p_next: Array, w_i: Array, n_prev: Array,
             eps: float) -> tuple[Array, Array, Array]:
    """Corrected steps 2 and 3 of notes 3.10.2 for one link: (theta, d, a, alpha), w_{i+1}, n_i."""
    c = float(u0 @ u1)
    delta = p_next - p_prev
    cross = np.cross(u0, u1)
    if np.linalg.norm(cross) > eps:
        n_i = cross / np.linalg.norm(cross)
        s_i = p_prev + (delta @ (c * u1 - u0)) / (c * c - 1.0) * u0
        w_next = p_next + (delta @ (u1 - c * u0)) / (c * c - 1.0) * u1
    else:
        s_i = w_i  # parallel axes: the D-H rule d_i = 0
        w_next = p_next + ((s_i - p_next) @ u1) * u1
        gap = w_next - s_i
        n_i = gap / np.linalg.norm(gap) if np.linalg.norm(gap) > eps else n_prev
    d = float(u0 @ (s_i - w_i))
    theta = float(np.arctan2(np.cross(n_prev, n_i) @ u0, n_prev @ n_i))
    alpha = float(np.arctan2(np.cross(u0, u1) @ n_i, c))
    a = float(n_i @ (w_next - s_i))
    return np.array([theta, d, a, alpha]), w_next, n_i


def _hayati_link(u0: Array, u1: Array, p_next: Array, D_prev: Array, eps: float) -> tuple[Array, Array]:
    """Hayati's frame for link i (book section 3.4): (theta, a, alpha, beta) and the new frame D_i.

    O_i is where axis i+1 meets the plane through O_{i-1} perpendicular to axis i; Rz(theta) turns x_{i-1}
    toward O_i, Tx(a) moves there, and Rx(alpha) Ry(beta) tilts z onto axis i+1.
    """
    w_i, n_prev = D_prev[:3, 3], D_prev[:3, 0]
    c = float(u0 @ u1)
    if abs(c) < 0.1:
        raise ConversionError("Hayati's form needs nearly parallel axes; these are close to perpendicular")
    t = float(u0 @ (w_i - p_next)) / c
    O_i = p_next + t * u1
    gap = O_i - w_i
    a = float(np.linalg.norm(gap))
    x1 = gap / a if a > eps else n_prev
    theta = float(np.arctan2(np.cross(n_prev, x1) @ u0, n_prev @ x1))
    frame = np.column_stack([x1, np.cross(u0, x1), u0])
    z_local = frame.T @ u1
    beta = float(np.arctan2(z_local[0], np.hypot(z_local[1], z_local[2])))
    alpha = float(np.arctan2(-z_local[1], z_local[2]))
    D_i = D_prev @ se3.rot_z(theta) @ se3.trans_x(a) @ se3.rot_x(alpha) @ se3.rot_y(beta)
    return np.array([theta, a, alpha, beta]), D_i


def dh_family_from_model(model: KinematicModel, params: npt.ArrayLike | None = None, *,
                         forms: tuple[LinkForm, ...] | None = None, eps: float = 1e-9) -> DHModel:
    """The D-H (or, with Hayati `forms`, Hayati) model FK-equal to `model` (notes 3.10.2, corrected).

    Step 1 takes the joint-axis lines at q = 0 from the z-chain; step 2 the common normals (or Hayati's
    planes); step 3 reads off the parameters. BASE is the frame of joint 1's axis in the six-parameter form
    (3.3.4) and TOOL the rest in form (3.3.5).

    Raises:
        ConversionError: if the BASE or TOOL frame has a horizontal z axis (no six-parameter form), or a
            Hayati link is requested on non-parallel axes.
    """
    n = model.n_joints
    forms = forms if forms is not None else ("dh",) * (n - 1)
    S = z_chain_shapes(model, params)
    F = [S[0]]
    for i in range(1, n):
        F.append(F[-1] @ S[i])
    tool_zero = F[-1] @ S[n]
    base = six_form_from_matrix(F[0], what="base")
    D = F[0].copy()
    links: list[Array] = []
    for i in range(1, n):
        u0, u1 = D[:3, 2], F[i][:3, 2]
        if forms[i - 1] == "hayati":
            if model.joints[i - 1].kind != "revolute":
                raise ConversionError(f"link{i}: Hayati's form is supported on revolute joints only")
            v, D = _hayati_link(u0, u1, F[i][:3, 3], D, eps)
        else:
            v, w_next, n_i = _dh_link(u0, u1, D[:3, 3], F[i][:3, 3], D[:3, 3], D[:3, 0], eps)
            D = D @ se3.rot_z(v[0]) @ se3.trans_z(v[1]) @ se3.trans_x(v[2]) @ se3.rot_x(v[3])
            if not np.allclose(D[:3, 3], w_next, atol=1e-6 * max(1.0, np.linalg.norm(w_next))):
                raise ConversionError(f"link{i}: D-H frame construction failed to land on joint {i + 1}'s axis")
        links.append(v)
    tool = six_form_from_matrix(se3.inverse(D) @ tool_zero, what="tool")
    nominal = np.concatenate([base, *links, tool])
    cls = HayatiModel if "hayati" in forms else DHModel
    return cls(joints=model.joints, nominal=nominal, forms=forms)


def hayati_from_model(model: KinematicModel, params: npt.ArrayLike | None = None, *,
                      forms: tuple[LinkForm, ...] | None = None, tol_deg: float = 5.0) -> HayatiModel:
    """Hayati's model: Hayati's form on links whose axes i, i+1 are nominally parallel (within `tol_deg`)
    and revolute, the D-H form elsewhere (book section 3.4: a per-link switch)."""
    if forms is None:
        S = z_chain_shapes(model, params)
        F = [S[0]]
        for i in range(1, model.n_joints):
            F.append(F[-1] @ S[i])
        cos_tol = np.cos(np.deg2rad(tol_deg))
        forms = tuple("hayati" if abs(F[i - 1][:3, 2] @ F[i][:3, 2]) > cos_tol
                      and model.joints[i - 1].kind == "revolute" else "dh" for i in range(1, model.n_joints))
    out = dh_family_from_model(model, params, forms=forms)
    if not isinstance(out, HayatiModel):
        out = HayatiModel(joints=out.joints, nominal=out.nominal, forms=out.forms)
    return out


def urdf_model_from_model(model: KinematicModel, params: npt.ArrayLike | None = None) -> URDFModel:
    """The URDF joint-origin model FK-equal to `model`: BASE = S_0, joint origins S_1..S_{n-1}, TOOL = S_n."""
    if isinstance(model, URDFModel):
        return model.with_nominal(model.nominal if params is None else params)  # type: ignore[return-value]
    S = model.shapes(model.nominal if params is None else np.asarray(params, dtype=np.float64))
    blocks = [pose_vector(S[0])]
    blocks.append(np.zeros(7))  # joint 1 moves in the BASE frame itself
    for i in range(1, model.n_joints):
        blocks.append(np.concatenate([pose_vector(S[i]), [0.0]]))
    blocks.append(pose_vector(S[-1]))
    return URDFModel(joints=model.joints, nominal=np.concatenate(blocks), axes=model.motion_axes())


def convert(model: KinematicModel, convention: str, params: npt.ArrayLike | None = None) -> KinematicModel:
    """`model` (at `params`, default nominal) rewritten in `convention`, FK-equal for every joint reading."""
    if convention == "cpc":
        return cpc_from_model(model, params)
    if convention == "mcpc":
        return mcpc_from_model(model, params)
    if convention == "dh":
        return dh_family_from_model(model, params)
    if convention == "hayati":
        return hayati_from_model(model, params)
    if convention == "urdf":
        return urdf_model_from_model(model, params)
    raise ModelError(f"unknown convention {convention!r}; choose one of {', '.join(CONVENTIONS)}")


def max_fk_difference(a: KinematicModel, b: KinematicModel, qs: npt.ArrayLike, *,
                      params_a: npt.ArrayLike | None = None,
                      params_b: npt.ArrayLike | None = None) -> tuple[float, float]:
    """Largest position (m) and orientation (rad) difference between two models' FK over `qs`."""
    e = se3.pose_error(a.fk(params_a, qs), b.fk(params_b, qs))
    return float(np.abs(np.linalg.norm(e[..., :3], axis=-1)).max()), float(np.linalg.norm(e[..., 3:], axis=-1).max())


__all__ = ["CONVENTIONS", "convert", "cpc_from_model", "cpc_shape", "dh_family_from_model", "hayati_from_model",
           "max_fk_difference", "mcpc_from_model", "mcpc_shape", "urdf_model_from_model", "z_chain_shapes"]
