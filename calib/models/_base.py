"""The kinematic-model interface shared by every convention (book chapter 3).

Every model here writes the world-to-tool transform as a product of fixed *shape* factors and joint
*motions* (the motion/shape split of book eq. 3.4.6, which holds for D-H too because
A_i(q) = Q_i(q) A_i(0)):

    T_world_tool(q) = S_0 . M_1(q_1) . S_1 . M_2(q_2) ... M_n(q_n) . S_n

S_0 is the BASE (world to frame 0), S_n contains the TOOL, and M_i is a rotation about (revolute) or a
translation along (prismatic) the joint axis expressed in the frame before it, the local z axis for
D-H, Hayati, CPC and MCPC. A model is its structure (joints, per-link forms) plus a nominal parameter
vector; the parameters themselves are a flat float64 vector with parallel names and units, passed
explicitly to every function so that identification can evaluate any candidate.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import warnings
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import ModelError, SingularityWarning
from calib.models._program import CompiledPrograms, Op

Array = npt.NDArray[np.float64]
JointKind = Literal["revolute", "prismatic"]

#: One parameter block: its name ("base", "link2", "tool", a URDF joint name) and its (suffix, unit) pairs.
Block = tuple[str, tuple[tuple[str, str], ...]]


@dataclass(frozen=True)
class Joint:
    """An actuated joint.

    Attributes:
        name: joint name, as in the URDF or `q1..qN`.
        kind: "revolute" (reading in rad) or "prismatic" (reading in m).
        lower: lower limit of the reading (rad or m).
        upper: upper limit of the reading (rad or m).
    """

    name: str
    kind: JointKind = "revolute"
    lower: float = -np.pi
    upper: float = np.pi

    def __post_init__(self) -> None:
        if self.kind not in ("revolute", "prismatic"):
            raise ModelError(f"joint {self.name!r}: kind must be 'revolute' or 'prismatic', got {self.kind!r}")
        if not self.lower < self.upper:
            raise ModelError(f"joint {self.name!r}: lower limit {self.lower} must be below upper {self.upper}")


@dataclass(frozen=True)
class Singularity:
    """A parameterisation at or near a singularity (book section 3.13).

    Attributes:
        block: the parameter block concerned ("base", "link3", "tool").
        kind: a short tag: "dh_parallel", "hayati_not_parallel", "cpc_antiparallel", "mcpc_x_parallel",
            "euler_gimbal", "dh_base_horizontal".
        measure: the monitored quantity (for example 1 + b_z); small means singular.
        threshold: the value below which the warning is raised.
        message: what is wrong and what to do, in plain words.
    """

    block: str
    kind: str
    measure: float
    threshold: float
    message: str


def _frozen_array(values: npt.ArrayLike) -> Array:
    a = np.array(values, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class FramePlacement:
    """The frames a conversion chose where the book leaves them free, so that the model is regular.

    Attributes:
        senses: (n_joints,) +1 or -1, or () for all +1: the model's z axis of joint i points along (+1)
            or against (-1) the joint's axis as the joint readings define it, and the joint moves by
            Rz(sense * q) for reading q, so readings stay those of the URDF / controller.
        base_rotation: (3, 3) fixed rotation before the BASE block (T_world_base0, no parameters), or None:
            the BASE block then describes frame 0 from this intermediate frame.
        tool_rotation: (3, 3) fixed rotation after the TOOL block (T_tool0_tool), or None.
        measured_rotation: (3, 3) the orientation of the measured frame in the tool frame that the TOOL was
            placed for (identification sets TOOL to TOOL . T_tool_measured), or None for the tool frame.
        choices: what was chosen and why, in plain words, for the CLI, the result and the workbench.
    """

    senses: tuple[int, ...] = ()
    base_rotation: Array | None = None
    tool_rotation: Array | None = None
    measured_rotation: Array | None = None
    choices: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "senses", tuple(int(s) for s in self.senses))
        object.__setattr__(self, "choices", tuple(self.choices))
        if any(s not in (1, -1) for s in self.senses):
            raise ModelError(f"joint senses must be +1 or -1, got {self.senses}")
        for name in ("base_rotation", "tool_rotation", "measured_rotation"):
            R = getattr(self, name)
            if R is None:
                continue
            R = _frozen_array(R)[:3, :3]
            if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
                raise ModelError(f"frame placement {name} must be a 3x3 rotation matrix")
            object.__setattr__(self, name, R)

    def is_default(self) -> bool:
        return (all(s == 1 for s in self.senses) and self.base_rotation is None and self.tool_rotation is None
                and self.measured_rotation is None and not self.choices)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form, for model.json."""
        return {"senses": list(self.senses),
                "base_rotation": None if self.base_rotation is None else self.base_rotation.tolist(),
                "tool_rotation": None if self.tool_rotation is None else self.tool_rotation.tolist(),
                "measured_rotation": None if self.measured_rotation is None else self.measured_rotation.tolist(),
                "choices": list(self.choices)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FramePlacement:
        return cls(senses=tuple(data.get("senses") or ()), base_rotation=data.get("base_rotation"),
                   tool_rotation=data.get("tool_rotation"), measured_rotation=data.get("measured_rotation"),
                   choices=tuple(data.get("choices") or ()))


def _fixed_rotation_op(R: Array) -> Op:
    rotvec = se3.rotation_log(R)
    angle = float(np.linalg.norm(rotvec))
    axis = rotvec / angle if angle > 0 else np.array([0.0, 0.0, 1.0])
    return Op("raxis", -1, value=angle, axis=(float(axis[0]), float(axis[1]), float(axis[2])))


@dataclass(frozen=True, eq=False)
class KinematicModel(abc.ABC):
    """A serial-chain kinematic model with BASE and TOOL transforms.

    Attributes:
        joints: the actuated joints, base to tool.
        nominal: (n_params,) nominal parameter vector, SI units, ordered as `param_names`.
    """

    joints: tuple[Joint, ...]
    nominal: Array = None  # type: ignore[assignment]  # None: all zeros, for building from names
    placement: FramePlacement = dataclasses.field(default_factory=FramePlacement)

    #: The convention tag used in model.json, results and the CLI ("dh", "hayati", "cpc", "mcpc", "urdf").
    convention: ClassVar[str]

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", tuple(self.joints))
        if not self.joints:
            raise ModelError("a kinematic model needs at least one joint")
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            raise ModelError(f"joint names must be unique, got {names}")
        nominal = _frozen_array(np.zeros(self.n_params) if self.nominal is None else self.nominal)
        if nominal.shape != (self.n_params,):
            raise ModelError(
                f"{type(self).__name__}: expected {self.n_params} nominal parameters, got shape {nominal.shape}")
        if not np.all(np.isfinite(nominal)):
            raise ModelError(f"{type(self).__name__}: nominal parameters must be finite")
        object.__setattr__(self, "nominal", nominal)
        if self.placement.senses and len(self.placement.senses) != len(self.joints):
            raise ModelError(f"expected {len(self.joints)} joint senses, got {len(self.placement.senses)}")

    # ----------------------------------------------------------------------------------------------
    # Structure to be provided by each convention.

    @abc.abstractmethod
    def blocks(self) -> tuple[Block, ...]:
        """The parameter blocks, base to tool, each with its (suffix, unit) pairs."""

    @abc.abstractmethod
    def programs(self) -> tuple[tuple[Op, ...], ...]:
        """For each shape S_0..S_n, the elementary factors it is the product of (see `_program`)."""

    @abc.abstractmethod
    def redundant(self) -> dict[str, str]:
        """Parameters to hold fixed in a complete calibration, each with the reason (book 3.3.3, 3.6.3, 3.7).

        The remaining parameters are the model's independent set; their number equals
        `complete_count()` for the usual geometries, which the tests check by a Jacobian rank test.
        """

    def dependent_parameters(self) -> frozenset[str]:
        """Parameters that follow from others (a unit vector's component): held in every subset, since no
        measurement can move them independently. None for most conventions."""
        return frozenset()

    @abc.abstractmethod
    def _free_block_values(self, block: str, T: Array) -> Array:
        """The "base" or "tool" block's parameters whose own factors (the fixed placement rotation
        excluded) make T."""

    def block_values(self, block: str, T: npt.ArrayLike) -> Array:
        """The parameter values of the "base" or "tool" block that make its own transform equal T.

        Raises:
            ConversionError: where T has no representation in this block's form (a singularity).
        """
        T = np.array(T, dtype=np.float64)
        R = self.placement.base_rotation if block == "base" else self.placement.tool_rotation
        if R is not None:
            F = np.eye(4)
            F[:3, :3] = R
            T = F.T @ T if block == "base" else T @ F.T
        return self._free_block_values(block, T)

    def block_transform(self, params: npt.ArrayLike, block: str) -> Array:
        """The transform of the "base" or "tool" block alone (for most conventions S_0 or S_n)."""
        shapes = self.shapes(params)
        return shapes[0] if block == "base" else shapes[-1]

    def with_base_tool(self, params: npt.ArrayLike, T_world_model: npt.ArrayLike,
                       T_tool_measured: npt.ArrayLike) -> Array:
        """Parameters whose FK is T_world_model . FK(params) . T_tool_measured (BASE and TOOL re-set)."""
        p = np.array(params, dtype=np.float64)
        sl = self.block_slices()
        p[sl["base"]] = self.block_values("base", np.asarray(T_world_model) @ self.block_transform(p, "base"))
        p[sl["tool"]] = self.block_values("tool", self.block_transform(p, "tool") @ np.asarray(T_tool_measured))
        return p

    def singularities(self, params: npt.ArrayLike | None = None, *, tol: float = 1e-3) -> list[Singularity]:
        """Singularities of the parameterisation at `params` (default: nominal) closer than `tol`."""
        del params, tol
        return []

    def motion_axes(self) -> Array:
        """(n_joints, 3) joint axis directions in the frame before each motion; the local z by default,
        or -z for a joint whose sense the placement flipped."""
        axes = np.tile([0.0, 0.0, 1.0], (self.n_joints, 1))
        if self.placement.senses:
            axes[:, 2] = self.placement.senses
        return axes

    def normalized(self, params: npt.ArrayLike) -> Array:
        """The canonical form of a parameter vector (CPC renormalises b); the identity by default."""
        return np.array(params, dtype=np.float64)

    def structure(self) -> dict[str, Any]:
        """Model-specific structure for model.json beyond joints and parameters (for example link forms)."""
        return {}

    # ----------------------------------------------------------------------------------------------
    # Derived quantities.

    @functools.cached_property
    def _compiled(self) -> CompiledPrograms:
        programs = list(self.programs())
        if self.placement.base_rotation is not None:
            programs[0] = (_fixed_rotation_op(self.placement.base_rotation), *programs[0])
        if self.placement.tool_rotation is not None:
            programs[-1] = (*programs[-1], _fixed_rotation_op(self.placement.tool_rotation))
        return CompiledPrograms(tuple(programs), self.n_params)

    def shapes(self, params: npt.ArrayLike) -> Array:
        """The fixed factors S_0..S_n, shape (n_joints + 1, 4, 4), for the parameter vector `params`."""
        p = np.asarray(params, dtype=np.float64)
        return self._compiled.shapes(p)

    def shape_twists(self, params: npt.ArrayLike) -> Array:
        """(n_joints + 1, 6, n_params): column j of entry i is vee6(S_i^-1 dS_i/dp_j), translation first.

        These are the book's per-link maps K_i (eq. 5.4.8) for every parameter at once.
        """
        p = np.asarray(params, dtype=np.float64)
        return self._compiled.twists(p)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def n_params(self) -> int:
        return sum(len(fields) for _, fields in self.blocks())

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(f"{block}.{suffix}" for block, fields in self.blocks() for suffix, _ in fields)

    @property
    def param_units(self) -> tuple[str, ...]:
        return tuple(unit for _, fields in self.blocks() for _, unit in fields)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def joint_limits(self) -> Array:
        """(n_joints, 2) lower and upper limits of the joint readings."""
        return np.array([[j.lower, j.upper] for j in self.joints])

    def block_slices(self) -> dict[str, slice]:
        """Where each block's parameters sit in the flat vector."""
        out: dict[str, slice] = {}
        start = 0
        for block, fields in self.blocks():
            out[block] = slice(start, start + len(fields))
            start += len(fields)
        return out

    def index(self, name: str) -> int:
        """Position of parameter `name` in the flat vector."""
        try:
            return self.param_names.index(name)
        except ValueError:
            raise ModelError(f"{self.convention} model has no parameter {name!r}") from None

    def params_dict(self, params: npt.ArrayLike | None = None) -> dict[str, float]:
        values = self.nominal if params is None else np.asarray(params, dtype=np.float64)
        return dict(zip(self.param_names, (float(v) for v in values), strict=True))

    def params_from_dict(self, values: dict[str, float], *, base: npt.ArrayLike | None = None) -> Array:
        """A parameter vector from `values` by name, the others taken from `base` (default: nominal)."""
        out = np.array(self.nominal if base is None else base, dtype=np.float64)
        for name, value in values.items():
            out[self.index(name)] = value
        return out

    def with_nominal(self, params: npt.ArrayLike) -> KinematicModel:
        """The same structure with a new nominal parameter vector."""
        return dataclasses.replace(self, nominal=self.normalized(params))

    def complete_count(self) -> int:
        """The number of independent parameters of a complete model: 4R + 2P + 6 (book eq. 3.3.6)."""
        n_rev = sum(j.kind == "revolute" for j in self.joints)
        return 4 * n_rev + 2 * (self.n_joints - n_rev) + 6

    def independent_mask(self) -> npt.NDArray[np.bool_]:
        """(n_params,) True for the parameters of the independent set (all but `redundant()`)."""
        red = self.redundant()
        return np.array([name not in red for name in self.param_names])

    # ----------------------------------------------------------------------------------------------
    # Kinematics.

    def _params(self, params: npt.ArrayLike | None) -> Array:
        p = self.nominal if params is None else np.asarray(params, dtype=np.float64)
        if p.shape != (self.n_params,):
            raise ModelError(f"expected {self.n_params} parameters for this {self.convention} model, got {p.shape}")
        return p

    def _joint_array(self, qs: npt.ArrayLike) -> Array:
        q = np.asarray(qs, dtype=np.float64)
        if q.ndim == 0 or q.shape[-1] != self.n_joints:
            raise ModelError(f"expected joint arrays of shape (..., {self.n_joints}), got {q.shape}")
        return q

    def motions(self, qs: npt.ArrayLike) -> Array:
        """Joint motions M_1..M_n for readings qs (*batch, n): (*batch, n, 4, 4)."""
        q = self._joint_array(qs)
        axes = self.motion_axes()
        out = np.empty((*q.shape, 4, 4))
        for i, joint in enumerate(self.joints):
            axis = axes[i]
            on_z = axis[0] == 0.0 and axis[1] == 0.0 and abs(axis[2]) == 1.0
            if joint.kind == "revolute":
                out[..., i, :, :] = se3.rot_z(axis[2] * q[..., i]) if on_z else \
                    se3.axis_angle_rotation(axis, q[..., i])
            else:
                out[..., i, :, :] = se3.trans_z(axis[2] * q[..., i]) if on_z else \
                    se3.translation(q[..., i, None] * axis)
        return out

    def link_frames(self, params: npt.ArrayLike | None, qs: npt.ArrayLike) -> Array:
        """Poses of frames 0..n in the world: (*batch, n + 1, 4, 4).

        Frame 0 is the base frame (after S_0), frame i the frame after joint i and its shape S_i, and
        frame n the tool (measured) frame.
        """
        S = self.shapes(self._params(params))
        M = self.motions(qs)
        batch = M.shape[:-3]
        frames = np.empty((*batch, self.n_joints + 1, 4, 4))
        T = np.broadcast_to(S[0], (*batch, 4, 4))
        frames[..., 0, :, :] = T
        for i in range(self.n_joints):
            T = T @ M[..., i, :, :] @ S[i + 1]
            frames[..., i + 1, :, :] = T
        return frames

    def fk(self, params: npt.ArrayLike | None, qs: npt.ArrayLike) -> Array:
        """T_world_tool for joint readings qs (*batch, n): (*batch, 4, 4).

        Args:
            params: (n_params,) parameter vector, or None for the nominal one.
            qs: (*batch, n_joints) joint readings, rad or m.
        """
        S = self.shapes(self._params(params))
        M = self.motions(qs)
        T = np.broadcast_to(S[0], (*M.shape[:-3], 4, 4))
        for i in range(self.n_joints):
            T = T @ M[..., i, :, :] @ S[i + 1]
        return np.array(T)

    def zero_frames(self, params: npt.ArrayLike | None = None) -> Array:
        """Frames before each joint motion at q = 0, (n + 1, 4, 4): entry i-1 holds joint i's axis frame.

        Entry i (i < n) is the frame in which joint i+1 moves, entry n the tool; these give the joint
        axis lines at zero (the Zero-Reference parameters, book section 3.10.4) that conversions use.
        """
        S = self.shapes(self._params(params))
        out = np.empty((self.n_joints + 1, 4, 4))
        T = S[0]
        out[0] = T
        for i in range(self.n_joints):
            T = T @ S[i + 1]
            out[i + 1] = T
        return out

    def warn_singularities(self, params: npt.ArrayLike | None = None, *, tol: float = 1e-3) -> list[Singularity]:
        """Like `singularities`, and issue a SingularityWarning for each one found."""
        found = self.singularities(params, tol=tol)
        for s in found:
            warnings.warn(s.message, SingularityWarning, stacklevel=2)
        return found


def euler_gimbal_check(block: str, beta: float, tol: float, form: str) -> list[Singularity]:
    """The Rx(alpha) Ry(beta) pair of the 6-parameter BASE/TOOL forms is singular at beta = +-pi/2."""
    measure = abs(np.cos(beta))
    if measure >= tol:
        return []
    return [Singularity(block, "euler_gimbal", measure, tol,
                        f"{block}: {form} is at gimbal lock (|cos beta| = {measure:.1e}); its alpha and the "
                        "rotation about z cannot be told apart. Use a CPC base/tool or re-choose the frame.")]
