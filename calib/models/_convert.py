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
from calib.models._base import Array, FramePlacement, KinematicModel
from calib.models._cpc import (
    CPCModel,
    MCPCModel,
    cpc_from_matrix,
    cpc_shape,
    mcpc_from_matrix,
    mcpc_shape,
)
from calib.models._dh import DHModel, HayatiModel, LinkForm, six_form_from_matrix
from calib.models._program import cpc_rotation
from calib.models._urdf import urdf_model_from_model

Convention = Literal["dh", "hayati", "cpc", "mcpc", "urdf"]
CONVENTIONS: tuple[str, ...] = ("dh", "hayati", "cpc", "mcpc", "urdf")


def _align_z(axis: Array) -> Array:
    """A rotation (4x4) taking e_z to the unit `axis`, the CPC R(b) where it is defined."""
    a = axis / np.linalg.norm(axis)
    if a[2] > -0.5:
        return se3.make_transform(cpc_rotation(a), np.zeros(3))
    return se3.rot_x(np.pi) @ se3.make_transform(cpc_rotation(se3.rot_x(np.pi)[:3, :3] @ a), np.zeros(3))


def z_chain_shapes(model: KinematicModel, params: npt.ArrayLike | None = None,
                   senses: npt.ArrayLike | None = None) -> Array:
    """Shapes (n + 1, 4, 4) of an FK-equal chain whose joint j moves by Rz(s_j q_j) (or Tz(s_j q_j)).

    With a_j joint j's axis (the motion for reading q is R(a_j, q)) and C_j a rotation taking e_z to
    s_j a_j, R(a_j, q) = C_j Rz(s_j q) C_j^T, so S'_0 = S_0 C_1, S'_j = C_j^T S_j C_{j+1} and
    S'_n = C_n^T S_n. `senses` s_j are +1 (default) or -1: -1 puts local z against the axis.
    """
    S = model.shapes(model.nominal if params is None else np.asarray(params, dtype=np.float64))
    s = np.ones(model.n_joints) if senses is None else np.asarray(senses, dtype=np.float64)
    axes = model.motion_axes() * s[:, None]
    if np.allclose(axes, [0.0, 0.0, 1.0], atol=0.0):
        return S
    C = [_align_z(a) for a in axes]
    out = np.empty_like(S)
    out[0] = S[0] @ C[0]
    for j in range(1, model.n_joints):
        out[j] = C[j - 1].T @ S[j] @ C[j]
    out[-1] = C[-1].T @ S[-1]
    return out


def _zero_frames(S: Array) -> Array:
    """World poses at q = 0 of the frames after S_0, S_0 S_1, ..., the last one the tool: (n + 1, 4, 4)."""
    out = np.empty_like(S)
    T = np.eye(4)
    for i, shape in enumerate(S):
        T = T @ shape
        out[i] = T
    return out


def _block_name(model: KinematicModel, i: int) -> str:
    return "base" if i == 0 else ("tool" if i == model.n_joints else f"link{i}")


def _rotation(R: Array) -> Array:
    T = np.eye(4)
    T[:3, :3] = R[:3, :3]
    return T


#: Below these the BASE/TOOL forms are re-placed (a fixed rotation, `FramePlacement`): 1 + b_z for CPC,
#: |z . z_prev| for the D-H six-parameter form, |(b_y, b_z)| for the MCPC rotation.
REPLACE_BELOW = 0.5


def cpc_senses(model: KinematicModel, params: npt.ArrayLike | None = None) -> tuple[tuple[int, ...], list[str]]:
    """Joint senses that keep every CPC 1 + b_z >= `REPLACE_BELOW`, far from the singularity b_z = -1
    (book lines 1872, 1993).

    Frame 0's z is joint 1's axis and must not point down the world z; each next z must not point
    against the previous one, so a joint whose axis (as its readings define it) does is taken with
    sense -1: its model z points the other way and its model angle is minus the reading. The last
    joint's sense serves the tool frame's z instead where its own link is regular either way.

    Returns:
        The senses (n_joints,) and one plain sentence per flipped joint.
    """
    F = _zero_frames(model.shapes(model.nominal if params is None else np.asarray(params, dtype=np.float64)))
    axes = model.motion_axes()
    n = model.n_joints
    senses: list[int] = []
    choices: list[str] = []
    previous = np.array([0.0, 0.0, 1.0])
    for j, joint in enumerate(model.joints):
        axis = F[j, :3, :3] @ axes[j]
        along = float(previous @ axis)
        sense = -1 if along < -REPLACE_BELOW else 1
        against = "the world z" if j == 0 else f"joint {j}'s z"
        if j == n - 1 and abs(along) < REPLACE_BELOW:
            # The last link is regular either way: let the sense keep the tool's b_z >= 0 instead.
            tool_along = float(axis @ F[n, :3, 2])
            sense = -1 if tool_along < -REPLACE_BELOW else 1
            along, against = tool_along, "the tool frame's z"
        if sense < 0:
            choices.append(f"{_block_name(model, j)}: joint {joint.name}'s axis points against {against} "
                           f"(b_z = {along:+.3f}); its model z is taken the other way (model angle = -reading), "
                           f"so b_z = {-along:+.3f}, clear of the CPC singularity b_z = -1")
        senses.append(sense)
        previous = sense * axis
    return tuple(senses), choices


def _tool_placement(V: Array, T_tool_measured: Array | None, *, signed: bool) -> Array:
    """The fixed rotation F after a TOOL block V (frame before it to the tool) whose z keeps both the nominal
    tool and the measured frame regular: F's z, seen from the frame before TOOL, lies midway between the
    two frames' z axes (for D-H, `signed` False, between z and -z of the measured one where that is nearer).

    TOOL's own z (its b) is then R_V F^T e_z = the frame before's z in F's terms, so with u = F^T e_z, the
    nominal b_z = (R_V u)_z and the measured one (R_V R_m u)_z; u bisects R_V^T e_z and (R_V R_m)^T e_z.
    """
    w = [V[:3, :3].T[:, 2]]
    if T_tool_measured is not None:
        w.append((V[:3, :3] @ T_tool_measured[:3, :3]).T[:, 2])
    u = w[0]
    if len(w) == 2:
        other = w[1] if signed or w[0] @ w[1] >= 0 else -w[1]
        mid = w[0] + other
        # Opposite z axes (a board facing the flange): any u perpendicular to both gives b_z = 0 for both.
        u = mid if np.linalg.norm(mid) > 1e-6 else np.cross(w[0], [1.0, 0, 0] if abs(w[0][0]) < 0.9 else [0, 1.0, 0])
        u = u / np.linalg.norm(u)
    return _align_z(u)[:3, :3].T


def cpc_from_model(model: KinematicModel, params: npt.ArrayLike | None = None, *,
                   canonical: bool = True, T_tool_measured: npt.ArrayLike | None = None) -> CPCModel:
    """The CPC model FK-equal to `model` at `params` (book eq. 3.5.4: B_i = A_i, then extraction).

    The frames are placed away from the singularity b_z = -1: joint senses by `cpc_senses`, and where
    the tool frame's z (or the measured frame's) points against the last joint axis (1 + b_z <
    `REPLACE_BELOW`) the TOOL block ends in a fixed rotation (`_tool_placement`). Both are recorded in
    the model's `placement`. With `canonical`, beta_i and l_iz of links 0..n-1 are pushed downstream
    (notes 3.9), leaving them zero as the book's tables have them; the TOOL keeps its beta and l_z.

    Args:
        T_tool_measured: (4, 4) the measured frame in the tool frame, as identification will fit it
            (its TOOL becomes TOOL . T_tool_measured); None: the tool frame is measured.
    """
    senses, choices = cpc_senses(model, params)
    S = z_chain_shapes(model, params, senses)
    T_m = None if T_tool_measured is None else np.asarray(T_tool_measured, dtype=np.float64)
    rows = []
    carry = np.eye(4)
    tool_rotation = None
    for i in range(model.n_joints + 1):
        V = carry @ S[i]
        if i == model.n_joints:
            b_z = [V[2, 2]] + ([] if T_m is None else [(V @ T_m)[2, 2]])
            if 1.0 + min(b_z) < REPLACE_BELOW:
                tool_rotation = _tool_placement(V, T_m, signed=True)
                which = "tool frame's" if 1.0 + b_z[0] < REPLACE_BELOW else "measured frame's"
                kept = "its b_z" if T_m is None else "the tool's and the measured frame's b_z"
                choices.append(f"tool: the {which} z points against joint {model.n_joints}'s axis (b_z = "
                               f"{min(b_z):+.3f}); the TOOL block ends in a fixed rotation that keeps {kept} >= 0")
                V = V @ _rotation(tool_rotation).T
        b, beta, l = cpc_from_matrix(V, kind=None, what=_block_name(model, i))
        if canonical and i < model.n_joints:
            # V = R(b) Tr(Rz(beta) (lx, ly, 0)) . Rz(beta) Tz(lz), and the last factor commutes with Q_{i+1}.
            lxy = se3.rot_z(beta)[:3, :3] @ np.array([l[0], l[1], 0.0])
            carry = se3.rot_z(beta) @ se3.trans_z(l[2])
            beta, l = 0.0, lxy
        rows.append([*b, beta, *l])
    placement = FramePlacement(senses=senses if -1 in senses else (), tool_rotation=tool_rotation,
                               measured_rotation=None if T_m is None else T_m[:3, :3], choices=tuple(choices))
    return CPCModel(joints=model.joints, nominal=np.array(rows).reshape(-1), placement=placement)


def _perpendicular_x(c: Array, eps: float = 1e-9) -> float:
    """The angle phi nearest 0 for which (cos phi, sin phi, 0) is perpendicular to c, or 0 when c is along z."""
    if np.hypot(c[0], c[1]) < eps:
        return 0.0
    phi = float(np.arctan2(c[0], -c[1]))
    other = phi - np.pi if phi > 0 else phi + np.pi
    return phi if abs(phi) <= abs(other) else other


def mcpc_from_model(model: KinematicModel, params: npt.ArrayLike | None = None, *,
                    canonical: bool = True, T_tool_measured: npt.ArrayLike | None = None) -> MCPCModel:
    """The MCPC model FK-equal to `model`, its frames placed away from the singularity of section 3.12.

    Where the next joint axis (or the tool's z) lies within 60 deg of a frame's x axis (|cos beta| <
    `REPLACE_BELOW`), that x (free in the book: the held gamma_i) is turned about z to be perpendicular
    to it, so its b_x = 0 and |cos beta| = 1; where joint 1's axis lies near the world x axis, the BASE
    block starts from a fixed frame whose z is that axis. Both are recorded in the model's `placement`.
    With `canonical`, l_iz of links 0..n-1 is zero and gamma_i is that turn (zero elsewhere).
    `T_tool_measured` (see `cpc_from_model`) adds the measured frame's z to the last frame's choice.
    """
    S = z_chain_shapes(model, params)
    n = model.n_joints
    T_m = None if T_tool_measured is None else np.asarray(T_tool_measured, dtype=np.float64)
    choices: list[str] = []
    base_rotation = None
    if np.hypot(S[0][1, 2], S[0][2, 2]) < REPLACE_BELOW:
        base_rotation = _align_z(S[0][:3, 2])[:3, :3]
        choices.append("base: joint 1's axis lies near the world x axis (the MCPC singularity); the BASE block "
                       "starts from a fixed frame whose z is that axis")
    rows = []
    carry = np.eye(4) if base_rotation is None else _rotation(base_rotation).T
    for i in range(n + 1):
        what = _block_name(model, i)
        alpha, beta, gamma, lx, ly, lz = mcpc_from_matrix(carry @ S[i], what=what)
        if canonical and i < n:
            # The x axis of this frame may turn about z (gamma is held): make it perpendicular to the next axis.
            nexts = [S[i + 1]] if i + 1 < n or T_m is None else [S[n], S[n] @ T_m]
            cs = [se3.rot_z(gamma)[:3, :3] @ T[:3, 2] for T in nexts]
            c = cs[0] if len(cs) == 1 else cs[0] + (cs[1] if cs[0] @ cs[1] >= 0 else -cs[1])
            if np.linalg.norm(c) < 1e-6:
                c = cs[0]  # opposite z axes: x perpendicular to one is perpendicular to both
            phi = _perpendicular_x(c) if min(np.hypot(v[1], v[2]) for v in cs) < REPLACE_BELOW else 0.0
            if abs(phi) > 1e-9:
                nxt = "the tool's z" if i + 1 == n else f"joint {i + 2}'s axis"
                if len(cs) == 2:
                    nxt = "the tool's and the measured frame's z"
                near = min(np.rad2deg(np.arccos(min(1.0, abs(v[0] / np.linalg.norm(v))))) for v in cs)
                choices.append(f"{what}: x turned by {np.rad2deg(phi):+.1f} deg about z to be perpendicular to "
                               f"{nxt}, which lay {near:.1f} deg from x (the MCPC singularity, book section 3.12)")
            lxy = se3.rot_z(gamma - phi)[:3, :3] @ np.array([lx, ly, 0.0])
            carry = se3.rot_z(gamma - phi) @ se3.trans_z(lz)
            gamma, lx, ly, lz = phi, lxy[0], lxy[1], 0.0
        rows.append([alpha, beta, gamma, lx, ly, lz])
    placement = FramePlacement(base_rotation=base_rotation, choices=tuple(choices))
    return MCPCModel(joints=model.joints, nominal=np.array(rows).reshape(-1), placement=placement)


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
                         forms: tuple[LinkForm, ...] | None = None, eps: float = 1e-9,
                         T_tool_measured: npt.ArrayLike | None = None) -> DHModel:
    """The D-H (or, with Hayati `forms`, Hayati) model FK-equal to `model` (notes 3.10.2, corrected).

    Step 1 takes the joint-axis lines at q = 0 from the z-chain; step 2 the common normals (or Hayati's
    planes); step 3 reads off the parameters. BASE is the frame of joint 1's axis in the six-parameter form
    (3.3.4) and TOOL the rest in form (3.3.5).

    Where frame 0's z or the tool's (or measured frame's, `T_tool_measured` as in `cpc_from_model`) z is
    near horizontal relative to the frame before it (|z . z_prev| < `REPLACE_BELOW`), the six-parameter
    form has no regular value; BASE then starts from (TOOL ends in) a fixed rotation recorded in the
    model's `placement`.

    Raises:
        ConversionError: if a Hayati link is requested on non-parallel axes.
    """
    n = model.n_joints
    forms = forms if forms is not None else ("dh",) * (n - 1)
    S = z_chain_shapes(model, params)
    F = [S[0]]
    for i in range(1, n):
        F.append(F[-1] @ S[i])
    tool_zero = F[-1] @ S[n]
    choices: list[str] = []
    base_rotation = tool_rotation = None
    if abs(F[0][2, 2]) < REPLACE_BELOW:
        # Frame 0's z (joint 1's axis) near horizontal: start BASE from a fixed frame whose z is that axis.
        base_rotation = _align_z(F[0][:3, 2])[:3, :3]
        choices.append("base: joint 1's axis is near horizontal, where the six-parameter BASE has no regular form; "
                       "the BASE block starts from a fixed frame whose z is that axis")
    base = six_form_from_matrix(F[0] if base_rotation is None else _rotation(base_rotation).T @ F[0], what="base")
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
    tool_in_last = se3.inverse(D) @ tool_zero
    T_m = None if T_tool_measured is None else np.asarray(T_tool_measured, dtype=np.float64)
    b_z = [tool_in_last[2, 2]] + ([] if T_m is None else [(tool_in_last @ T_m)[2, 2]])
    if min(abs(v) for v in b_z) < REPLACE_BELOW:
        tool_rotation = _tool_placement(tool_in_last, T_m, signed=False)
        which = "tool frame's" if abs(b_z[0]) < REPLACE_BELOW else "measured frame's"
        kept = "its z along" if T_m is None else "the tool's and the measured frame's z within 45 deg of"
        choices.append(f"tool: the {which} z is near perpendicular to joint {n}'s axis, where the six-parameter "
                       f"TOOL has no regular form; the TOOL block ends in a fixed rotation that keeps {kept} "
                       "that axis")
        tool_in_last = tool_in_last @ _rotation(tool_rotation).T
    tool = six_form_from_matrix(tool_in_last, what="tool")
    nominal = np.concatenate([base, *links, tool])
    cls = HayatiModel if "hayati" in forms else DHModel
    placement = FramePlacement(base_rotation=base_rotation, tool_rotation=tool_rotation, choices=tuple(choices))
    return cls(joints=model.joints, nominal=nominal, forms=forms, placement=placement)


def hayati_from_model(model: KinematicModel, params: npt.ArrayLike | None = None, *,
                      forms: tuple[LinkForm, ...] | None = None, tol_deg: float = 5.0,
                      T_tool_measured: npt.ArrayLike | None = None) -> HayatiModel:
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
    out = dh_family_from_model(model, params, forms=forms, T_tool_measured=T_tool_measured)
    if not isinstance(out, HayatiModel):
        out = HayatiModel(joints=out.joints, nominal=out.nominal, forms=out.forms, placement=out.placement)
    return out


def convert(model: KinematicModel, convention: str, params: npt.ArrayLike | None = None, *,
            T_tool_measured: npt.ArrayLike | None = None) -> KinematicModel:
    """`model` (at `params`, default nominal) rewritten in `convention`, FK-equal for every joint reading.

    Args:
        T_tool_measured: (4, 4) the frame identification will measure, in the tool frame (a data fit),
            so that the converter places the TOOL frame regular for it too; None: the tool frame itself.
    """
    if convention == "cpc":
        return cpc_from_model(model, params, T_tool_measured=T_tool_measured)
    if convention == "mcpc":
        return mcpc_from_model(model, params, T_tool_measured=T_tool_measured)
    if convention == "dh":
        return dh_family_from_model(model, params, T_tool_measured=T_tool_measured)
    if convention == "hayati":
        return hayati_from_model(model, params, T_tool_measured=T_tool_measured)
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
           "max_fk_difference", "mcpc_from_model", "mcpc_shape", "z_chain_shapes"]
