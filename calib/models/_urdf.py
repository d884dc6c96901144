"""The URDF joint-origin model, and URDF reading and writing (yourdfpy).

A URDF describes a serial chain as, per joint j, a fixed origin O_j (xyz, then roll-pitch-yaw) followed
by the joint motion about (or along) a unit axis a_j in the joint frame. The model adds a BASE (world
to the first link), a joint offset per joint and a TOOL:

    T_world_tool(q) = BASE . O_1 R(a_1, q_1 + off_1) . O_2 R(a_2, q_2 + off_2) ... R(a_n, q_n + off_n) . TOOL

Seven parameters per joint, of which four are independent for a revolute joint; the independent set is
found numerically (`redundant`), preferring joint offsets, then origin translations.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import os
from dataclasses import dataclass
from typing import Any
from xml.sax.saxutils import escape

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import ModelError
from calib.models._base import Array, Block, Joint, KinematicModel, Singularity
from calib.models._program import Op
from calib.models._rank import greedy_independent, pose_jacobian_fd, random_configurations

POSE_FIELDS: tuple[tuple[str, str], ...] = (
    ("x", "m"), ("y", "m"), ("z", "m"), ("roll", "rad"), ("pitch", "rad"), ("yaw", "rad"))
JOINT_FIELDS: tuple[tuple[str, str], ...] = (*POSE_FIELDS, ("offset", "rad"))
PRISMATIC_JOINT_FIELDS: tuple[tuple[str, str], ...] = (*POSE_FIELDS, ("offset", "m"))


def _pose_matrix(v: npt.ArrayLike) -> Array:
    v = np.asarray(v, dtype=np.float64)
    return se3.transform_from_xyz_rpy(v[..., 0:3], v[..., 3:6])


def pose_vector(T: npt.ArrayLike) -> Array:
    """(x, y, z, roll, pitch, yaw) of a transform, URDF origin convention.

    Within 1e-4 of pitch = +-pi/2 (which URDF origins of CPC frames reach), the textbook atan2 of two
    tiny entries loses up to 1e-9 in roll; there yaw comes first and roll and pitch from
    Rz(-yaw) R = Ry(pitch) Rx(roll), so that roll absorbs the ill-determined yaw and the angles reproduce
    R to round-off. (Elsewhere, and at the lock itself where roll is set to 0, the textbook form, which
    written URDFs keep digit for digit.)
    """
    T = np.asarray(T, dtype=np.float64)
    R = T[:3, :3]
    if not 1e-12 <= np.hypot(R[0, 0], R[1, 0]) <= 1e-4:
        return np.concatenate([T[:3, 3], se3.rpy_from_matrix(T)])
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    M = se3.rot_z(-yaw)[:3, :3] @ R
    return np.array([*T[:3, 3], np.arctan2(-M[1, 2], M[1, 1]), np.arctan2(-M[2, 0], M[0, 0]), yaw])


@dataclass(frozen=True, eq=False)
class URDFModel(KinematicModel):
    """URDF joint-origin model.

    Attributes:
        axes: (n_joints, 3) unit joint axes in each joint frame (URDF <axis>).
    """

    axes: Array = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))

    convention = "urdf"

    def __post_init__(self) -> None:
        axes = np.array(self.axes, dtype=np.float64).reshape(-1, 3)
        if axes.shape[0] != len(self.joints):
            raise ModelError(f"expected {len(self.joints)} joint axes, got {axes.shape[0]}")
        norms = np.linalg.norm(axes, axis=1)
        if np.any(norms < 1e-12):
            raise ModelError("joint axes must be non-zero vectors")
        axes = axes / norms[:, None]
        axes.setflags(write=False)
        object.__setattr__(self, "axes", axes)
        if self.placement.senses or self.placement.base_rotation is not None \
                or self.placement.tool_rotation is not None:
            raise ModelError("the URDF joint-origin model carries its frames in its origins and axes; it takes no "
                             "joint senses or fixed BASE/TOOL rotations")
        if {"base", "tool"} & {j.name for j in self.joints}:
            raise ModelError("joint names 'base' and 'tool' are reserved for the BASE and TOOL blocks")
        super().__post_init__()

    def blocks(self) -> tuple[Block, ...]:
        joints = tuple((j.name, JOINT_FIELDS if j.kind == "revolute" else PRISMATIC_JOINT_FIELDS)
                       for j in self.joints)
        return (("base", POSE_FIELDS), *joints, ("tool", POSE_FIELDS))

    def motion_axes(self) -> Array:
        return np.array(self.axes)

    def _offset_motion(self, i: int, offset: float) -> Array:
        if self.joints[i].kind == "revolute":
            return se3.axis_angle_rotation(self.axes[i], offset)
        return se3.translation(offset * self.axes[i])

    def programs(self) -> tuple[tuple[Op, ...], ...]:
        n = self.n_joints

        def pose_ops(start: int) -> tuple[Op, ...]:
            # Tr(x, y, z) Rz(yaw) Ry(pitch) Rx(roll), the URDF origin.
            return (Op("tx", start), Op("ty", start + 1), Op("tz", start + 2), Op("rz", start + 5),
                    Op("ry", start + 4), Op("rx", start + 3))

        def offset_op(i: int) -> Op:
            kind = "raxis" if self.joints[i].kind == "revolute" else "taxis"
            return Op(kind, 6 + 7 * i + 6, axis=tuple(float(v) for v in self.axes[i]))  # type: ignore[arg-type]

        progs = [pose_ops(0) + pose_ops(6)]
        for i in range(n):
            after = pose_ops(6 + 7 * (i + 1)) if i + 1 < n else pose_ops(6 + 7 * n)
            progs.append((offset_op(i), *after))
        return tuple(progs)

    def structure(self) -> dict[str, Any]:
        return {"axes": self.axes.tolist()}

    def _free_block_values(self, block: str, T: Array) -> Array:
        return pose_vector(T)

    def block_transform(self, params: npt.ArrayLike, block: str) -> Array:
        p = np.asarray(params, dtype=np.float64)
        return _pose_matrix(p[0:6] if block == "base" else p[-6:])

    @functools.cached_property
    def _independent(self) -> npt.NDArray[np.bool_]:
        # A fixed local generator: the test geometry must not depend on any caller's random state.
        qs = random_configurations(self, max(30, 3 * self.n_params // 6), np.random.default_rng(20261212))
        J = pose_jacobian_fd(self, self.nominal, qs)
        names = self.param_names
        order = [i for i, nm in enumerate(names) if nm.startswith("base.")]
        for j in self.joints:
            order += [names.index(f"{j.name}.{f}") for f in ("offset", "x", "y", "z", "roll", "pitch", "yaw")]
        order += [i for i, nm in enumerate(names) if nm.startswith("tool.")]
        return greedy_independent(J, order)

    def redundant(self) -> dict[str, str]:
        return {name: "depends on the parameters before it (numerical rank test at the nominal geometry)"
                for name, keep in zip(self.param_names, self._independent, strict=True) if not keep}

    def singularities(self, params: npt.ArrayLike | None = None, *, tol: float = 1e-3) -> list[Singularity]:
        p = self._params(params)
        found = []
        for block, sl in self.block_slices().items():
            pitch = p[sl][4]
            measure = abs(np.cos(pitch))
            if measure < tol:
                found.append(Singularity(
                    block, "euler_gimbal", float(measure), tol,
                    f"{block}: roll-pitch-yaw is at gimbal lock (pitch = {np.rad2deg(pitch):.3f} deg): roll and "
                    "yaw cannot be told apart; identify this block in a CPC model instead"))
        return found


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


# --------------------------------------------------------------------------------------------------
# Reading URDF files.


def _load_urdf(urdf: Any) -> Any:
    import yourdfpy

    if isinstance(urdf, yourdfpy.URDF):
        return urdf
    text_or_path = os.fspath(urdf) if isinstance(urdf, os.PathLike) else urdf
    if isinstance(text_or_path, str) and text_or_path.lstrip().startswith("<"):
        return yourdfpy.URDF.load(io.StringIO(text_or_path), load_meshes=False, build_scene_graph=False)
    if not os.path.exists(text_or_path):
        raise ModelError(f"URDF file {text_or_path} does not exist")
    try:
        return yourdfpy.URDF.load(text_or_path, load_meshes=False, build_scene_graph=False)
    except Exception as exc:  # yourdfpy raises bare lxml/ValueError types for malformed files
        raise ModelError(f"cannot read URDF {text_or_path}: {exc}") from exc


def urdf_model_from_urdf(urdf: Any, base_link: str, tool_link: str) -> URDFModel:
    """The nominal joint-origin model of the serial chain from `base_link` to `tool_link`.

    Fixed joints are folded into the next joint's origin (or into TOOL after the last joint). BASE starts
    as the identity, each offset at 0.

    Args:
        urdf: a path, URDF text, or a yourdfpy.URDF.
        base_link: the link the chain starts from (its frame is the model's base frame).
        tool_link: the link whose frame is measured.

    Raises:
        ModelError: naming the missing link, a mimic/planar/floating joint, or a chain with no joints.
    """
    robot = _load_urdf(urdf).robot
    links = {link.name for link in robot.links}
    for role, name in (("base", base_link), ("tool", tool_link)):
        if name not in links:
            raise ModelError(f"{role} link {name!r} is not in the URDF; its links are: {', '.join(sorted(links))}")
    parents: dict[str, list[Any]] = {}
    for j in robot.joints:
        parents.setdefault(j.child, []).append(j)
    chain = []
    link = tool_link
    visited = {link}
    while link != base_link:
        if link not in parents:
            raise ModelError(f"link {tool_link!r} does not descend from {base_link!r} in the URDF; the chains from "
                             f"{base_link!r} end at: {', '.join(_chain_ends(robot, base_link)) or 'none'}")
        if len(parents[link]) > 1:
            named = ", ".join(f"{j.name!r} from {j.parent!r}" for j in parents[link])
            raise ModelError(f"link {link!r} has {len(parents[link])} parent joints ({named}): the URDF describes a "
                             f"closed loop between {base_link!r} and {tool_link!r}, which a serial-chain model "
                             "cannot represent; remove the loop-closing joint and load it again")
        joint = parents[link][0]
        chain.append(joint)
        link = joint.parent
        if link in visited:
            raise ModelError(f"the URDF's joints run in a cycle through link {link!r} (joint {joint.name!r}); a URDF "
                             "must be a tree: fix the parent/child links of that joint")
        visited.add(link)
    chain.reverse()

    joints: list[Joint] = []
    axes: list[Array] = []
    origins: list[Array] = []
    pending = np.eye(4)
    for j in chain:
        origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=np.float64)
        if j.mimic is not None:
            raise ModelError(f"joint {j.name!r} mimics another joint; mimic joints are not supported")
        if j.type == "fixed":
            pending = pending @ origin
            continue
        if j.type not in ("revolute", "continuous", "prismatic"):
            raise ModelError(f"joint {j.name!r} is {j.type}; only revolute, continuous and prismatic are supported")
        kind = "prismatic" if j.type == "prismatic" else "revolute"
        lower, upper = (-2 * np.pi, 2 * np.pi) if kind == "revolute" else (-1.0, 1.0)
        if j.type != "continuous" and j.limit is not None and j.limit.lower is not None and j.limit.upper is not None \
                and j.limit.lower < j.limit.upper:
            lower, upper = float(j.limit.lower), float(j.limit.upper)
        joints.append(Joint(j.name, kind, lower, upper))
        axes.append(np.asarray(j.axis if j.axis is not None else [1.0, 0.0, 0.0], dtype=np.float64))
        origins.append(pending @ origin)
        pending = np.eye(4)
    if not joints:
        raise ModelError(f"the chain from {base_link!r} to {tool_link!r} has no actuated joint")
    nominal = [np.zeros(6)]
    nominal += [np.concatenate([pose_vector(o), [0.0]]) for o in origins]
    nominal.append(pose_vector(pending))
    return URDFModel(joints=tuple(joints), nominal=np.concatenate(nominal), axes=np.array(axes))


def _chain_ends(robot: Any, base_link: str) -> list[str]:
    """The leaf links below `base_link` (the tool links a serial chain from it can end at), sorted."""
    children: dict[str, list[str]] = {}
    for j in robot.joints:
        children.setdefault(j.parent, []).append(j.child)
    ends, stack, seen = [], [base_link], {base_link}
    while stack:
        link = stack.pop()
        below = [c for c in children.get(link, []) if c not in seen]
        if not children.get(link):
            ends.append(link)
        seen.update(below)
        stack.extend(below)
    return sorted(e for e in ends if e != base_link)


# --------------------------------------------------------------------------------------------------
# Writing URDF files.


def _fmt(values: npt.ArrayLike) -> str:
    return " ".join(repr(float(v)) for v in np.asarray(values, dtype=np.float64).ravel())


def _origin_xml(T: npt.ArrayLike) -> str:
    v = pose_vector(T)
    return f'<origin xyz="{_fmt(v[:3])}" rpy="{_fmt(v[3:])}"/>'


def _cylinder_between(p0: Array, p1: Array, radius: float, name: str) -> str:
    """A visual and collision cylinder from p0 to p1 in the link frame, or '' when they coincide."""
    v = p1 - p0
    length = float(np.linalg.norm(v))
    if length < 1e-6:
        return ""
    z = v / length
    x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    T = se3.make_transform(np.column_stack([x, np.cross(z, x), z]), (p0 + p1) / 2)
    geometry = f'<geometry><cylinder radius="{radius!r}" length="{length!r}"/></geometry>'
    return (f'    <visual name="{name}">{_origin_xml(T)}{geometry}<material name="link"/></visual>\n'
            f'    <collision name="{name}">{_origin_xml(T)}{geometry}</collision>\n')


def urdf_from_model(model: KinematicModel, params: npt.ArrayLike | None = None, *, name: str = "robot",
                    base_link: str = "base_link", tool_link: str = "tool0", world_link: str = "world") -> str:
    """A URDF (text) whose FK from `world_link` to `tool_link` equals the model's at `params`.

    The chain is world -(fixed BASE)- base_link -(joints)- link1 ... flange -(fixed TOOL)- tool0, with
    cylinders along each joint axis and between joint origins so that a viewer can draw it. Joint
    offsets are folded into the following origin, since URDF has no offset field.
    """
    um = model if isinstance(model, URDFModel) and params is None else urdf_model_from_model(model, params)
    p = um.nominal
    n = um.n_joints
    blocks = p[6:6 + 7 * n].reshape(n, 7)
    origins = [_pose_matrix(b[:6]) for b in blocks] + [_pose_matrix(p[6 + 7 * n:])]
    # Fold each offset into the origin after it: R(a, q + off) O = R(a, q) (R(a, off) O).
    after = [um._offset_motion(i, blocks[i, 6]) @ origins[i + 1] for i in range(n)]
    reach = sum(float(np.linalg.norm(o[:3, 3])) for o in origins) or 1.0
    radius = float(np.clip(0.03 * reach, 0.005, 0.06))

    link_names = [base_link, *(f"link{i}" for i in range(1, n)), "flange"]
    lines = [f'<?xml version="1.0"?>\n<robot name="{escape(name)}">',
             '  <material name="link"><color rgba="0.85 0.55 0.15 1"/></material>',
             '  <material name="joint"><color rgba="0.3 0.3 0.35 1"/></material>',
             f'  <link name="{world_link}"/>',
             f'  <joint name="base_joint" type="fixed"><parent link="{world_link}"/><child link="{base_link}"/>'
             f'{_origin_xml(_pose_matrix(p[0:6]))}</joint>']
    first_origin = origins[0]
    for i, link in enumerate(link_names):
        body = ""
        if i == 0:
            body += _cylinder_between(np.zeros(3), first_origin[:3, 3], radius, "bone")
        else:
            axis = um.axes[i - 1]
            body += (f'    <visual name="joint">{_origin_xml(_axis_frame(axis))}'
                     f'<geometry><cylinder radius="{1.3 * radius!r}" length="{3.5 * radius!r}"/></geometry>'
                     '<material name="joint"/></visual>\n')
            nxt = after[i - 1][:3, 3] if i < n else np.zeros(3)
            if i < n:
                body += _cylinder_between(np.zeros(3), nxt, radius, "bone")
        lines.append(f'  <link name="{link}">\n{body}  </link>')
    for i, joint in enumerate(um.joints):
        origin = first_origin if i == 0 else after[i - 1]
        kind = joint.kind
        lines.append(
            f'  <joint name="{escape(joint.name)}" type="{kind}"><parent link="{link_names[i]}"/>'
            f'<child link="{link_names[i + 1]}"/>{_origin_xml(origin)}<axis xyz="{_fmt(um.axes[i])}"/>'
            f'<limit lower="{joint.lower!r}" upper="{joint.upper!r}" effort="100" velocity="1"/></joint>')
    tool_size = radius
    lines.append(f'  <link name="{tool_link}">\n    <visual name="tool"><origin xyz="0 0 0" rpy="0 0 0"/>'
                 f'<geometry><box size="{tool_size!r} {tool_size!r} {tool_size!r}"/></geometry>'
                 '<material name="joint"/></visual>\n  </link>')
    lines.append(f'  <joint name="tool_joint" type="fixed"><parent link="flange"/><child link="{tool_link}"/>'
                 f'{_origin_xml(after[n - 1])}</joint>')
    lines.append("</robot>\n")
    return "\n".join(lines)


def _axis_frame(axis: Array) -> Array:
    """A frame at the origin whose z is `axis`, for drawing a joint housing along it."""
    z = axis / np.linalg.norm(axis)
    x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return se3.make_transform(np.column_stack([x, np.cross(z, x), z]), np.zeros(3))
