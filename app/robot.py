"""The robot as drawn: a cell's URDF (or one generated from its model.json) loaded for viser.

`robot_drawing(cell)` gives the `yourdfpy.URDF` that `viser.extras.ViserUrdf` draws: the cell's own URDF
(`cell.robot_text`, meshes resolved next to it, then upwards), or for a model.json robot a URDF generated
from the kinematic model by :func:`calib.models.urdf_from_model`, and where the robot model's frame
(the frame `cell.robot_model().fk` is expressed in) sits in the URDF's root link.

`drawn_points(drawing, joint_names, qs)` is the robot's drawn extent over configurations: the origins and
the visual-geometry bounding-box corners of the robot's links (the subtree of the chain's base link, so
a URDF's support table, walls or world fixtures are not the robot), by a batched forward kinematics of
the URDF's joint tree (:func:`link_poses`) that leaves the drawn URDF's own configuration alone. Those
fixtures' visuals are taken out of the URDF's scene into `RobotDrawing.fixtures`, one static mesh the scene
draws fainter than the robot (the UR10 FIGAROH URDF stands its arm on a 1.0 x 1.2 x 0.88 m box).
"""

from __future__ import annotations

import functools
import io
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import trimesh

from calib.cell import Cell
from calib.errors import CellError

if TYPE_CHECKING:
    import yourdfpy

# The links urdf_from_model writes: world -> base_link -> link1 ... -> flange -> tool0.
MODEL_WORLD_LINK, MODEL_BASE_LINK, MODEL_TOOL_LINK = "world", "base_link", "tool0"


# ----------------------------------------------------------------------------------------------------------
# What is drawn of the robot.


@dataclass(frozen=True)
class RobotDrawing:
    """The URDF drawn for a cell's robot, and where the robot model's frames sit in it.

    Attributes:
        urdf: the loaded URDF (yourdfpy, mutable by design: ViserUrdf moves it).
        source: where it came from, for the GUI: "robot.urdf", or "model.json (drawn from the model)".
        base_link: the chain's first link (cell.json robot.base_link, or base_link for a model.json robot).
        tool_link: the measured link (cell.json robot.tool_link, or tool0).
        T_root_model: (4, 4) pose, in the URDF's root link, of the frame that `cell.robot_model().fk`
            is expressed in (the URDF model's base link; the generated URDF's world link for model.json,
            whose BASE block is the fixed world -> base_link joint). Constant: that frame precedes the chain.
        link_corners: per link of the robot (the base link's subtree), the (K, 3) points in that link's
            frame that bound its visual geometry (the 8 corners of each geometry's bounding box, plus the
            link origin): what :func:`drawn_points` moves with the joints.
        fixtures: the visual geometry of the URDF's other links (supports, tables: fixed, since only the
            chain's joints move) in the URDF's root link, removed from `urdf.scene`; None when there is none.
    """

    urdf: yourdfpy.URDF
    source: str
    base_link: str
    tool_link: str
    T_root_model: np.ndarray
    link_corners: dict[str, np.ndarray]
    fixtures: trimesh.Trimesh | None


def robot_drawing(cell: Cell) -> RobotDrawing:
    """The URDF to draw for `cell`: its robot.urdf, or one generated from its model.json.

    Raises:
        CellError: the robot cannot be drawn (names the robot file).
    """
    if "model" in cell.robot:
        from calib.models import urdf_from_model

        label = str(cell.robot["model"])
        text = urdf_from_model(cell.robot_model(), name=cell.name, base_link=MODEL_BASE_LINK,
                               tool_link=MODEL_TOOL_LINK, world_link=MODEL_WORLD_LINK)
        urdf = load_urdf(text, label, mesh_dir=None)
        return RobotDrawing(urdf, f"{label} (drawn from the model)", MODEL_BASE_LINK, MODEL_TOOL_LINK,
                            _transform(urdf, MODEL_WORLD_LINK), *_split_links(urdf, MODEL_BASE_LINK))
    label = str(cell.robot["urdf"])
    text = cell.robot_text
    if text is None:  # a cell built in memory always has robot_text; one loaded from disk too
        if cell.path is None:
            raise CellError("the cell has no robot text and no directory to read it from", file=label)
        text = (cell.path / label).read_text(encoding="utf-8")
    mesh_dir = (cell.path / label).parent if cell.path is not None else None
    urdf = load_urdf(text, label, mesh_dir=mesh_dir)
    base_link, tool_link = str(cell.robot["base_link"]), str(cell.robot["tool_link"])
    return RobotDrawing(urdf, label, base_link, tool_link, _transform(urdf, base_link), *_split_links(urdf, base_link))


def load_urdf(text: str, label: str, mesh_dir: Path | None) -> yourdfpy.URDF:
    import yourdfpy

    kwargs = {}
    if mesh_dir is not None:  # package:// and relative meshes are looked up next to the URDF, then upwards
        kwargs = {"mesh_dir": str(mesh_dir),
                  "filename_handler": functools.partial(yourdfpy.filename_handler_magic, dir=str(mesh_dir))}
    try:
        return yourdfpy.URDF.load(io.StringIO(text), **kwargs)
    except Exception as exc:  # yourdfpy raises KeyError, TypeError, ValueError... for what it cannot draw
        raise CellError(f"cannot be drawn ({type(exc).__name__}: {exc})", file=label) from exc


def _transform(urdf: yourdfpy.URDF, link: str) -> np.ndarray:
    """Pose of `link` in the URDF's root link at the URDF's current configuration."""
    return np.asarray(urdf.get_transform(frame_to=link, frame_from=urdf.base_link), dtype=float)


# ----------------------------------------------------------------------------------------------------------
# The robot's drawn extent.


def link_poses(urdf: yourdfpy.URDF, cfg: dict[str, npt.ArrayLike]) -> dict[str, np.ndarray]:
    """T_root_link of every link reachable from the URDF's root, for a batch of joint values.

    The URDF's joint tree walked from its root: T_root_child = T_root_parent @ origin @ motion(q), the motion a
    rotation about the joint axis (revolute, continuous) or a translation along it (prismatic); fixed,
    floating and planar joints contribute their origin only, and a mimic joint follows its joint as
    multiplier * q + offset (as yourdfpy draws them). The drawn URDF's own configuration is not touched.

    Args:
        urdf: the drawn URDF.
        cfg: joint name -> (N,) values (rad or m); a joint not named is at 0.

    Returns:
        link name -> (N, 4, 4) poses in the URDF's root link.
    """
    values = {name: np.atleast_1d(np.asarray(q, dtype=float)) for name, q in cfg.items()}
    n = max((len(v) for v in values.values()), default=1)
    children: dict[str, list] = {}
    for joint in urdf.robot.joints:
        children.setdefault(str(joint.parent), []).append(joint)
    root = str(urdf.base_link)
    poses = {root: np.broadcast_to(np.eye(4), (n, 4, 4)).copy()}
    stack = [root]
    while stack:
        parent = stack.pop()
        for joint in children.get(parent, []):
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=float)
            T = poses[parent] @ origin
            if joint.type in ("revolute", "continuous", "prismatic"):
                q = _joint_value(joint, values, n)
                axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=float)
                axis = axis / np.linalg.norm(axis)
                motion = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
                if joint.type == "prismatic":
                    motion[:, :3, 3] = q[:, None] * axis
                else:
                    motion[:, :3, :3] = _rotation(axis, q)
                T = T @ motion
            poses[str(joint.child)] = T
            stack.append(str(joint.child))
    return poses


def drawn_points(drawing: RobotDrawing, joint_names: tuple[str, ...] | list[str], qs: npt.ArrayLike) -> np.ndarray:
    """The robot's drawn extent at configurations `qs`: (N * K, 3) points in the URDF's root link.

    Args:
        drawing: the robot as drawn (its `link_corners` are moved).
        joint_names: the chain's joints, the columns of `qs` (the cell's joint names).
        qs: (N, n_joints) joint values (rad or m).
    """
    qs = np.atleast_2d(np.asarray(qs, dtype=float))
    poses = link_poses(drawing.urdf, {name: qs[:, k] for k, name in enumerate(joint_names)})
    points = [Ts[:, :3, :3] @ drawing.link_corners[link].T + Ts[:, :3, 3:4]
              for link, Ts in poses.items() if link in drawing.link_corners]
    return np.concatenate(points, axis=2).transpose(0, 2, 1).reshape(-1, 3)


def _joint_value(joint: object, values: dict[str, np.ndarray], n: int) -> np.ndarray:
    mimic = getattr(joint, "mimic", None)
    if mimic is not None:
        q = values.get(mimic.joint, np.zeros(1))
        return np.broadcast_to(q * (mimic.multiplier if mimic.multiplier is not None else 1.0)
                               + (mimic.offset or 0.0), (n,))
    return np.broadcast_to(values.get(getattr(joint, "name", ""), np.zeros(1)), (n,))


def _rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations by `angle` (N,) about the unit `axis` (Rodrigues)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def _split_links(urdf: yourdfpy.URDF, base_link: str) -> tuple[dict[str, np.ndarray], trimesh.Trimesh | None]:
    """The robot's link corners (see RobotDrawing.link_corners) and its fixtures' mesh, which leaves the
    URDF's scene. Read from that scene, which yourdfpy built at the URDF's loaded configuration."""
    graph = urdf.scene.graph
    robot = {str(n) for n in graph.transforms.successors(base_link)} & set(urdf.link_map) \
        if base_link in graph.nodes else set()
    corners: dict[str, list[np.ndarray]] = {link: [np.zeros((1, 3))] for link in robot}
    parents = graph.transforms.parents
    fixtures: dict[str, trimesh.Trimesh] = {}
    for node in graph.nodes_geometry:
        T_root_node, geom_name = graph.get(node)
        link = parents.get(node)
        while link is not None and link not in urdf.link_map:
            link = parents.get(link)
        geometry = urdf.scene.geometry.get(geom_name)
        if geometry is None or geometry.bounds is None:
            continue
        if link not in corners:
            if isinstance(geometry, trimesh.Trimesh):
                fixtures[str(geom_name)] = geometry.copy().apply_transform(np.asarray(T_root_node, dtype=float))
            continue
        lo, hi = np.asarray(geometry.bounds, dtype=float)
        box = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        T_link_node = np.linalg.inv(graph.get(link)[0]) @ np.asarray(T_root_node, dtype=float)
        corners[link].append((box @ T_link_node.T)[:, :3])
    fixture_mesh = None
    if robot and fixtures:  # a URDF whose base link is not in its scene keeps its drawing whole
        urdf.scene.delete_geometry(set(fixtures))
        mesh = trimesh.util.concatenate(list(fixtures.values()))
        fixture_mesh = mesh if isinstance(mesh, trimesh.Trimesh) else None
    return {link: np.vstack(c) for link, c in corners.items()}, fixture_mesh
