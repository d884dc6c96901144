"""Standard Denavit-Hartenberg and Hayati's modified D-H models (book sections 3.3 and 3.4).

Per internal link i (joint i moves it, frame i sits on axis i+1):

- D-H form (eq. 3.3.2): A_i = Rz(q_i + theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i); for a prismatic joint the
  reading adds to d_i instead (A_i = Rz(theta_i) Tz(q_i + d_i) Tx(a_i) Rx(alpha_i), eq. 3.3.3 with a kept
  as a parameter so that any geometry converts exactly).
- Hayati form, for nominally parallel axes i and i+1: A_i = Rz(q_i + theta_i) Tx(a_i) Rx(alpha_i) Ry(beta_i),
  or Tz(q_i + d_i) Rx(alpha_i) Ry(beta_i) for a prismatic joint.

BASE (eq. 3.3.4) and TOOL (eq. 3.3.5, which also holds joint n) use the six-parameter form
Rz(theta) Tz(d) Rx(alpha) Ry(beta) Tr(a, b, 0). Its rotation is singular at cos(alpha) = 0 and its
translation also at cos(beta) = 0 (the frame's z axis horizontal), which `singularities` reports.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import ConversionError, ModelError
from calib.models._base import Array, Block, KinematicModel, Singularity, euler_gimbal_check
from calib.models._program import Op

LinkForm = Literal["dh", "hayati"]

SIX_FORM: tuple[tuple[str, str], ...] = (
    ("theta", "rad"), ("d", "m"), ("alpha", "rad"), ("beta", "rad"), ("a", "m"), ("b", "m"))
DH_LINK: tuple[tuple[str, str], ...] = (("theta", "rad"), ("d", "m"), ("a", "m"), ("alpha", "rad"))
HAYATI_REVOLUTE: tuple[tuple[str, str], ...] = (("theta", "rad"), ("a", "m"), ("alpha", "rad"), ("beta", "rad"))
HAYATI_PRISMATIC: tuple[tuple[str, str], ...] = (("d", "m"), ("alpha", "rad"), ("beta", "rad"))


def six_form_matrix(theta: float, d: float, alpha: float, beta: float, a: float, b: float) -> Array:
    """Rz(theta) Tz(d) Rx(alpha) Ry(beta) Tr(a, b, 0): the BASE/TOOL form of eqs. 3.3.4 and 3.3.5."""
    T = se3.rot_z(theta) @ se3.trans_z(d) @ se3.rot_x(alpha) @ se3.rot_y(beta)
    T[:3, 3] += T[:3, :3] @ np.array([a, b, 0.0])
    return T


def six_form_from_matrix(T: npt.ArrayLike, *, what: str = "transform") -> Array:
    """Inverse of `six_form_matrix`: (theta, d, alpha, beta, a, b) of a rigid transform.

    Raises:
        ConversionError: when the frame's z axis is horizontal (cos(alpha) cos(beta) = 0), where the
            translation cannot be written as d e_z + a x + b y.
    """
    T = np.asarray(T, dtype=np.float64)
    R, p = T[:3, :3], T[:3, 3]
    # Third row of Rz Rx Ry is that of Rx(alpha) Ry(beta): (-ca sb, sa, ca cb).
    alpha = np.arctan2(R[2, 1], np.hypot(R[2, 0], R[2, 2]))
    beta = np.arctan2(-R[2, 0], R[2, 2])
    theta = np.arctan2(-R[0, 1], R[1, 1])
    system = np.column_stack([[0.0, 0.0, 1.0], R[:, 0], R[:, 1]])
    if abs(R[2, 2]) < 1e-9:
        raise ConversionError(
            f"{what}: its z axis is horizontal, so it has no D-H six-parameter form "
            "Rz Tz Rx Ry Tr(a, b, 0); use a CPC or URDF model, or re-choose the frame")
    d, a, b = np.linalg.solve(system, p)
    return np.array([theta, d, alpha, beta, a, b])


@dataclass(frozen=True, eq=False)
class DHModel(KinematicModel):
    """D-H model with an optional Hayati form per internal link.

    Attributes:
        forms: (n_joints - 1,) "dh" or "hayati" for links 1..n-1; all "dh" gives the standard D-H model.
    """

    forms: tuple[LinkForm, ...] = ()

    convention = "dh"

    def __post_init__(self) -> None:
        forms = tuple(self.forms) if self.forms else ("dh",) * (len(self.joints) - 1)
        if len(forms) != len(self.joints) - 1 or any(f not in ("dh", "hayati") for f in forms):
            raise ModelError(f"expected {len(self.joints) - 1} link forms of 'dh' or 'hayati', got {forms}")
        if self.convention == "dh" and "hayati" in forms:
            raise ModelError("a standard D-H model has only 'dh' links; use HayatiModel for Hayati links")
        object.__setattr__(self, "forms", forms)
        super().__post_init__()

    def _link_fields(self, i: int) -> tuple[tuple[str, str], ...]:
        if self.forms[i - 1] == "dh":
            return DH_LINK
        return HAYATI_REVOLUTE if self.joints[i - 1].kind == "revolute" else HAYATI_PRISMATIC

    def blocks(self) -> tuple[Block, ...]:
        links = tuple((f"link{i}", self._link_fields(i)) for i in range(1, self.n_joints))
        return (("base", SIX_FORM), *links, ("tool", SIX_FORM))

    def programs(self) -> tuple[tuple[Op, ...], ...]:
        sl = self.block_slices()

        def six(block: str) -> tuple[Op, ...]:
            i = sl[block].start  # Rz(theta) Tz(d) Rx(alpha) Ry(beta) Tx(a) Ty(b)
            return tuple(Op(k, i + j) for j, k in enumerate(("rz", "tz", "rx", "ry", "tx", "ty")))

        progs = [six("base")]
        for i in range(1, self.n_joints):
            start = sl[f"link{i}"].start
            if self.forms[i - 1] == "dh":
                kinds: tuple[str, ...] = ("rz", "tz", "tx", "rx")  # theta, d, a, alpha
            elif self.joints[i - 1].kind == "revolute":
                kinds = ("rz", "tx", "rx", "ry")  # theta, a, alpha, beta
            else:
                kinds = ("tz", "rx", "ry")  # d, alpha, beta
            progs.append(tuple(Op(k, start + j) for j, k in enumerate(kinds)))  # type: ignore[arg-type]
        progs.append(six("tool"))
        return tuple(progs)

    def structure(self) -> dict[str, Any]:
        return {"forms": list(self.forms)}

    def _free_block_values(self, block: str, T: Array) -> Array:
        return six_form_from_matrix(T, what=block)

    def redundant(self) -> dict[str, str]:
        out: dict[str, str] = {}
        n = self.n_joints
        first = "link1" if n > 1 else "tool"
        if n > 1 and self.forms[0] == "hayati":
            out["link1.theta" if self.joints[0].kind == "revolute" else "link1.d"] = (
                "the 6-parameter BASE already places frame 0 about and along joint 1's axis")
            out["base.d"] = "a shift along joint 1's axis is taken up by BASE a, b and link 1"
        else:
            out[f"{first}.theta"] = "the 6-parameter BASE already fixes the rotation about joint 1's axis"
            out[f"{first}.d"] = "the 6-parameter BASE already fixes the shift along joint 1's axis"
        for i in range(1, n):
            if self.joints[i].kind != "prismatic":
                continue
            # Link i locates axis i+1, and where a prismatic axis lies does not matter (book 3.3.3): two
            # translations go. If link i's d already went to the BASE, the joint's own offset goes instead
            # (book line 1773: least squares pushes a prismatic offset into the BASE translations).
            why = f"joint {i + 1} is prismatic: the location of its axis is immaterial"
            candidates = [f"link{i}.d", f"link{i}.a", f"{'link' + str(i + 1) if i + 1 < n else 'tool'}.d"]
            added = 0
            for name in candidates:
                if added == 2:
                    break
                if name in self.param_names and name not in out:
                    out[name] = why
                    added += 1
        return out

    def singularities(self, params: npt.ArrayLike | None = None, *, tol: float = 1e-3) -> list[Singularity]:
        p = self._params(params)
        sl = self.block_slices()
        found: list[Singularity] = []
        for block in ("base", "tool"):
            _, _, alpha, beta, _, _ = p[sl[block]]
            form = "the D-H six-parameter form Rz Tz Rx Ry Tr"
            found += euler_gimbal_check(block, alpha, tol, form)
            measure = abs(np.cos(alpha) * np.cos(beta))
            if measure < tol and not found:
                found.append(Singularity(block, "dh_base_horizontal", measure, tol,
                                         f"{block}: its z axis is horizontal, where d, a and b of {form} are "
                                         "dependent; use a CPC model or re-choose the world frame"))
        for i in range(1, self.n_joints):
            v = dict(zip((f for f, _ in self._link_fields(i)), p[sl[f"link{i}"]], strict=True))
            if self.forms[i - 1] == "dh":
                measure = abs(np.sin(v["alpha"]))
                if measure < tol:
                    found.append(Singularity(
                        f"link{i}", "dh_parallel", measure, tol,
                        f"link{i}: joints {i} and {i + 1} are parallel (|sin alpha| = {measure:.1e}), so the D-H "
                        f"common normal is not unique and link{i}.d jumps under a tiny tilt; use Hayati's form "
                        "for this link (convert to 'hayati') or the CPC/MCPC model"))
            else:
                cos_angle = abs(np.cos(v["alpha"]) * np.cos(v["beta"]))
                if cos_angle < np.cos(np.deg2rad(45.0)):
                    found.append(Singularity(
                        f"link{i}", "hayati_not_parallel", cos_angle, float(np.cos(np.deg2rad(45.0))),
                        f"link{i}: Hayati's form is used on joints {i} and {i + 1}, which are not parallel "
                        f"(|cos angle| = {cos_angle:.2f}); it jumps near perpendicular axes, so use the D-H form "
                        "for this link"))
        return found


@dataclass(frozen=True, eq=False)
class HayatiModel(DHModel):
    """Hayati's modified D-H model: the D-H model with Hayati's form on nominally parallel links."""

    convention = "hayati"


def parallel_links(model: KinematicModel, *, tol_deg: float = 5.0) -> tuple[bool, ...]:
    """For links 1..n-1: whether joint axes i and i+1 are nominally parallel (within `tol_deg`)."""
    frames = model.zero_frames()
    axes = [model_axis_world(model, frames, i) for i in range(model.n_joints)]
    cos_tol = np.cos(np.deg2rad(tol_deg))
    return tuple(abs(float(axes[i - 1] @ axes[i])) > cos_tol for i in range(1, model.n_joints))


def model_axis_world(model: KinematicModel, frames: Array, i: int) -> Array:
    """Direction of joint i+1's axis (0-based `i`) at q = 0 in the world frame."""
    return frames[i, :3, :3] @ model.motion_axes()[i]
