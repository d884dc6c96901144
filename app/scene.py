"""The 3-D scene of the workbench: the cell, the robot nominal and calibrated, and every pose.

Scene paths (README "Conventions"; `/world` is the measurement frame):

- `/world/grid`; `/world/base`, `/world/flange`, `/world/tool` (frames of the displayed robot at the
  displayed configuration; the tool frame is the measured frame); the cameras, board and target of
  cell.json "planning" when it declares them: `/world/camera/frustum_00` (fixed camera),
  `/world/flange/camera/frustum_00` (hand camera), `/world/board`, `/world/flange/target`.
- `/world/camera_views`: the Camera step's latest calibration (the session's camera summary): for a hand
  camera the board (at cell.json's planning board) and the camera at every pose it saw it from, otherwise the
  camera and every board pose in front of it (blue).
- `/world/robot_nominal`: the cell's own URDF (meshes if it has them) drawn as a grey ghost, placed in the
  measurement frame by a closed-form base/tool fit of the measured rows (the nominal robot as the cell
  registers it, without calibration); `/world/robot_nominal/fixtures`: the URDF's links that are not the
  robot (app.robot.RobotDrawing.fixtures), fainter.
- `/world/robot_calibrated`: once identified, the calibrated robot, solid (a URDF generated from the
  identified parameters by :func:`calib.models.urdf_from_model`; its root link is the measurement frame).
- `/world/poses/measured_<split>` (split calibration or verification): batched axes of the measured
  frames (click one to select that pose); `/world/poses/predicted_<split>`: smaller axes where the robot
  (calibrated, else nominal) predicts them; `/world/poses/residuals_<split>`: line segments from predicted
  to measured origin, lengthened by the residual scale and coloured by the error size (green 0 mm,
  amber 0.5 mm, red 1 mm or more); `/world/poses/points_<split>`: origin points per split (blue
  calibration, green verification, grey candidates at their predicted positions; rows excluded from
  identification, weight 0, light grey, their residual lines too); `/world/poses/selected`:
  the configuration selection (magenta rings); `/world/poses/current_*`: the selected pose.
- `/world/handeye` and `/world/flange/handeye` (layer "handeye"): the Hand/eye step's solution, the robot's base
  in the world and the camera (or target) on the flange, each a frame with its 3-sigma position ellipsoid
  (magnified by a stated power of ten when it would be too small to see), beside the nominal ones.

Layers (:data:`LAYERS`, switched by :meth:`SceneView.set_layers`): the nominal ghost, the calibrated robot,
the calibration and verification poses, their predicted frames and residual lines (shown for the splits
that are shown), the candidates with the selection, the cameras with board and target, and the camera
calibration's views.

The camera: opening a cell frames it (:mod:`app.framing`: the robot's drawn extent over the measured
configurations and the poses in its reach; outliers, cameras and board only widen the view) in every
connected browser and in viser's initial camera; :meth:`SceneView.frame` and :meth:`SceneView.zoom` move
it on request.

All drawing happens under one lock; `push_poses` is the hot path (about 1,000 poses in a few
milliseconds: every array goes to viser in one message per node).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

from app import framing
from app.analysis import ScenePoses, calibrated_urdf, scene_poses
from app.planning import chosen_ids
from app.robot import RobotDrawing, drawn_points, load_urdf, robot_drawing
from calib import se3
from calib.cell import Cell
from calib.errors import CalibrationError
from calib.select import PinholeCamera, planning_inputs

if TYPE_CHECKING:
    import viser
    import yourdfpy
    from viser.extras import ViserUrdf

    from app.state import Session

log = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]

# Colours (RGB 0-255), far from the robot's orange and grey.
SPLIT_COLORS = {"calibration": (40, 110, 255), "verification": (20, 170, 70), "candidate": (150, 150, 150)}
SELECTED_COLOR = (255, 0, 200)
EXCLUDED_COLOR = (200, 200, 200)  # rows excluded from identification (weight 0): points and residual lines
GHOST_COLOR = (0.62, 0.66, 0.74, 0.35)  # the nominal robot: translucent grey-blue
FIXTURE_OPACITY = 0.12  # the URDF's links that are not the robot (a support, a table): fainter still
#: Residual colour scale: green at 0, amber at half, red at and beyond this |d| (m).
RESIDUAL_RED_M = 1e-3
#: What the View panel switches on and off.
LAYERS = ("nominal", "calibrated", "calibration", "verification", "predicted", "residuals", "candidates", "camera",
          "camera_views", "handeye", "compensation")
#: The fixed-camera, hand-camera, board and target nodes of the "camera" layer.
CAMERA_NODES = ("/world/camera", "/world/flange/camera", "/world/board", "/world/flange/target")
#: The Camera step's calibration (layer "camera_views"): the camera and every board pose it saw.
CAMERA_VIEWS = "/world/camera_views"
VIEW_BOARD_COLOR = (70, 140, 230)
#: The Hand/eye step's solution (layer "handeye"): the base in the world, the camera or target on the flange.
HANDEYE_NODES = ("/world/flange/handeye", "/world/handeye")  # (on the flange, in the world)
HANDEYE_COLOR = (190, 30, 200)
#: The 3-sigma ellipsoids are magnified by the power of ten that brings their largest axis nearest this fraction
#: of the robot's size (never shrunk).
HANDEYE_ELLIPSOID_FRACTION = 0.03


@functools.cache
def _unit_sphere() -> Any:
    """A unit icosphere (trimesh), the ellipsoids' template."""
    import trimesh

    return trimesh.creation.icosphere(subdivisions=2)


#: The Compensate step's targets and landing points (layer "compensation").
COMPENSATION = "/world/compensation"
TARGET_COLOR = (40, 40, 40)
NOMINAL_LANDING_COLOR = (255, 120, 0)  # where the uncompensated commands put the identified robot
TRUE_BEFORE_COLOR = (200, 0, 160)  # where they put the twin's true robot
TRUE_AFTER_COLOR = (0, 150, 220)  # where the compensated commands put it


_NODE_LAYERS = {"/world/robot_nominal": ("nominal",), "/world/robot_calibrated": ("calibrated",),
                CAMERA_VIEWS: ("camera_views",), COMPENSATION: ("compensation",),
                **dict.fromkeys(CAMERA_NODES, ("camera",)), **dict.fromkeys(HANDEYE_NODES, ("handeye",))}


def node_layers(name: str) -> tuple[str, ...]:
    """The layers that must all be on for scene node `name` to show (none: always shown)."""
    if name in _NODE_LAYERS:
        return _NODE_LAYERS[name]
    kind, _, split = name.removeprefix("/world/poses/").partition("_")
    if name == "/world/poses/selected" or split == "candidate":
        return ("candidates",)
    if split in ("calibration", "verification"):
        return (split,) if kind in ("measured", "points") else (kind, split)
    return ()


def residual_colors(norms_m: Array) -> npt.NDArray[np.uint8]:
    """(N, 3) RGB for position errors |d| (m): green -> amber -> red at RESIDUAL_RED_M."""
    t = np.clip(np.nan_to_num(np.asarray(norms_m) / RESIDUAL_RED_M, nan=0.0), 0.0, 1.0)[:, None]
    green, amber, red = np.array([40, 180, 60]), np.array([255, 170, 0]), np.array([230, 30, 30])
    low = green + (amber - green) * np.minimum(t, 0.5) * 2
    high = amber + (red - amber) * (np.maximum(t, 0.5) - 0.5) * 2
    return np.where(t <= 0.5, low, high).astype(np.uint8)


@dataclass(frozen=True)
class _Robot:
    """One drawn robot: its ViserUrdf, URDF, and how the chain's joints map to its actuated joints."""

    viser_urdf: ViserUrdf
    urdf: yourdfpy.URDF
    T_world_root: Array

    def configure(self, joint_names: tuple[str, ...], q: Array) -> None:
        values = dict(zip(joint_names, map(float, q), strict=True))
        self.viser_urdf.update_cfg(np.array([values.get(n, 0.0) for n in self.urdf.actuated_joint_names]))

    def link(self, name: str) -> Array | None:
        """T_world_link at the current configuration, or None when the URDF has no such link."""
        if name not in self.urdf.link_map:
            return None
        return self.T_world_root @ np.asarray(self.urdf.get_transform(frame_to=name, frame_from=self.urdf.base_link))


class SceneView:
    """Draws the session's cell and results, and follows the session (subscribe `refresh`)."""

    def __init__(self, server: viser.ViserServer, session: Session) -> None:
        self._server = server
        self._session = session
        self._lock = threading.RLock()
        self._residual_scale = float(session.settings("view")["residual_scale"])
        self._visible: dict[str, bool] = dict.fromkeys(LAYERS, True)
        self._nominal: _Robot | None = None
        self._calibrated: _Robot | None = None
        self._calibrated_for: Any = None  # the result the calibrated robot was built from
        self._drawing: RobotDrawing | None = None
        self._poses: ScenePoses | None = None
        self._current: int | None = None
        self._size = 1.0  # the robot's size (m): frames and axes are drawn in proportion
        self._axes_m = 0.06  # length of the measured frames' axes
        self._robot_world: Array = np.zeros((0, 3))  # the robot's drawn extent (set by _home_view), for the grid
        self._scene_extras: list[npt.NDArray[np.float64]] = []  # camera and board positions, for the framing
        self._pose_listeners: list[Any] = []
        self._handles: dict[str, viser.SceneNodeHandle] = {}  # the pose layers, by scene path
        self._rows_of: dict[str, npt.NDArray[np.intp]] = {}
        self.rebuild()

    # ------------------------------------------------------------------------------------------
    # Public.

    @property
    def poses(self) -> ScenePoses | None:
        with self._lock:
            return self._poses

    @property
    def current(self) -> int | None:
        """Row index of the displayed pose, or None."""
        with self._lock:
            return self._current

    def on_pose(self, listener: Any) -> None:
        """Call `listener(row_index)` when a pose is selected (from a click in the scene, for example)."""
        self._pose_listeners.append(listener)

    def refresh(self, topics: frozenset[str]) -> None:
        """Session observer: rebuild on a new cell, redraw the poses and robots when data change."""
        if "cell" in topics:
            self.rebuild()
            return
        if "camera" in topics:
            with self._lock, self._server.atomic():
                self._draw_camera_views()
        if "handeye" in topics:
            with self._lock, self._server.atomic():
                self._draw_handeye()
        if "compensation" in topics:
            with self._lock, self._server.atomic():
                self._draw_compensation()
        if topics & {"cell-data", "result", "selection"}:
            with self._lock:
                sp = scene_poses(self._session.cell, self._session.result)
                if topics & {"cell-data", "result"}:
                    self._place_robots(sp)
                self._update_poses(sp)

    def rebuild(self) -> None:
        """Draw everything anew for the session's cell."""
        with self._lock, self._server.atomic():
            self._server.scene.reset()
            self._server.scene.configure_default_lights(cast_shadow=False)  # shadows cost frames, show nothing
            self._handles.clear()
            self._nominal = self._calibrated = self._calibrated_for = None
            self._current = None
            cell = self._session.cell
            self._drawing = robot_drawing(cell)
            sp = scene_poses(cell, self._session.result)
            self._measure_robot(sp)
            size = self._size
            self._server.scene.add_frame("/world", axes_length=0.15 * size, axes_radius=0.006 * size)
            self._place_robots(sp)
            self._update_poses(sp)
            self._draw_camera_and_board(cell)
            self._draw_camera_views()
            self._draw_handeye()
            self._draw_compensation()
            self._frame_home()
            if len(cell):
                self.show_pose(0)

    def set_residual_scale(self, scale: float) -> None:
        with self._lock:
            self._residual_scale = float(scale)
            if self._poses is not None:
                self._update_poses(self._poses)
            self._draw_compensation()

    def set_layers(self, layers: dict[str, bool]) -> None:
        """Show or hide layers (names in :data:`LAYERS`)."""
        with self._lock, self._server.atomic():
            unknown = set(layers) - set(LAYERS)
            assert not unknown, f"unknown layers {sorted(unknown)}"
            self._visible.update(layers)
            self._apply_visibility()

    @property
    def layers(self) -> dict[str, bool]:
        with self._lock:
            return dict(self._visible)

    def frame(self, kind: Literal["all", "robot"], clients: list[viser.ClientHandle] | None = None) -> None:
        """Move the browsers' cameras (every connected one unless `clients` is given) to frame the cell
        ("all": the robot over its measured configurations and the poses, the view the cell opened with)
        or the robot as it stands at the displayed pose ("robot")."""
        with self._lock:
            if kind == "robot":
                sp = self._poses
                q = sp.q[self._current] if sp is not None and self._current is not None else None
                subject = self._robot_points(None if q is None else q[None])

                def make(aspect: float) -> framing.View:
                    return framing.frame_points(subject, aspect=aspect)
            else:
                make = self._home_view
        targets = list(self._server.get_clients().values()) if clients is None else clients
        for client in targets:
            aspect = _known_aspect(client)
            if aspect is not None:
                _move_camera(client, make(aspect))

    def zoom(self, factor: float, clients: list[viser.ClientHandle] | None = None) -> None:
        """Dolly the browsers' cameras `factor` times as far from the point they orbit (< 1 zooms in)."""
        targets = list(self._server.get_clients().values()) if clients is None else clients
        for client in targets:
            if _known_aspect(client) is not None:
                camera = client.camera
                with client.atomic():
                    look_at = np.array(camera.look_at)
                    camera.position = framing.zoomed(camera.position, look_at, factor)
                    camera.look_at = look_at

    def show_pose(self, row: int | None) -> None:
        """Drive the robots to row `row`'s configuration and mark its measured and predicted frames."""
        with self._lock, self._server.atomic():
            sp = self._poses
            if sp is None or row is None or not 0 <= row < len(sp.ids):
                self._current = None
                return
            self._current = row
            cell = self._session.cell
            q = sp.q[row]
            for robot in (self._nominal, self._calibrated):
                if robot is not None:
                    robot.configure(cell.joint_names, q)
            self._draw_robot_frames(row)
            L = 0.12 * self._size
            if sp.measured[row]:
                T = sp.T_meas[row]
                self._put(self._server.scene.add_frame(
                    "/world/poses/current_measured", wxyz=se3.quat_from_matrix(T), position=T[:3, 3], axes_length=L,
                    axes_radius=0.05 * L, origin_radius=0.12 * L, origin_color=SELECTED_COLOR))
            else:
                self._remove("/world/poses/current_measured")
            T = sp.T_pred[row]
            self._put(self._server.scene.add_frame(
                "/world/poses/current_predicted", wxyz=se3.quat_from_matrix(T), position=T[:3, 3],
                axes_length=0.7 * L, axes_radius=0.03 * L, origin_radius=0.06 * L, origin_color=(255, 255, 255)))

    def push_poses(self, sp: ScenePoses, selected_ids: list[str] | tuple[str, ...]) -> None:
        """Send every pose layer for `sp` (the hot path measured by tests/bench/bench_app.py)."""
        with self._lock, self._server.atomic():
            scene = self._server.scene
            L = self._axes_m
            self._poses = sp
            splits = np.asarray(sp.splits)
            self._rows_of = {}
            put, shown = self._put, self._shown
            for split in ("calibration", "verification"):
                rows = np.flatnonzero(sp.measured & (splits == split))
                self._rows_of[split] = rows
                names = [f"/world/poses/{kind}_{split}" for kind in ("measured", "points", "predicted", "residuals")]
                if not len(rows):
                    for name in names:
                        self._remove(name)
                    continue
                measured, points, predicted, residuals = names
                T = sp.T_meas[rows]
                axes = put(scene.add_batched_axes(measured, se3.quat_from_matrix(T), T[:, :3, 3], axes_length=L,
                                                  axes_radius=0.06 * L, visible=shown(measured)))
                axes.on_click(self._clicked(split))
                excluded = sp.excluded[rows] if sp.excluded is not None else np.zeros(len(rows), dtype=bool)
                point_colors = np.where(excluded[:, None], EXCLUDED_COLOR, SPLIT_COLORS[split]).astype(np.uint8)
                put(scene.add_point_cloud(points, T[:, :3, 3], point_colors, point_size=0.18 * L,
                                          point_shape="circle", precision="float32", visible=shown(points)))
                T_pred = sp.T_pred[rows]
                put(scene.add_batched_axes(predicted, se3.quat_from_matrix(T_pred), T_pred[:, :3, 3],
                                           axes_length=0.6 * L, axes_radius=0.03 * L, visible=shown(predicted)))
                p_pred, p_meas = T_pred[:, :3, 3], T[:, :3, 3]
                ends = p_pred + self._residual_scale * (p_meas - p_pred)
                colors = residual_colors(np.linalg.norm(sp.error[rows, :3], axis=1))
                colors[excluded] = EXCLUDED_COLOR
                put(scene.add_line_segments(residuals, np.stack([p_pred, ends], axis=1),
                                            np.repeat(colors[:, None, :], 2, axis=1), thickness=2.5,
                                            thickness_units="screen", visible=shown(residuals)))
            candidates = np.flatnonzero(splits == "candidate")
            name = "/world/poses/points_candidate"
            if len(candidates):
                put(scene.add_point_cloud(name, sp.T_pred[candidates, :3, 3], SPLIT_COLORS["candidate"],
                                          point_size=0.1 * L, point_shape="circle", visible=shown(name)))
            else:
                self._remove(name)
            index = {rid: i for i, rid in enumerate(sp.ids)}  # sp need not be the session's cell (benchmarks)
            chosen = np.array([index[i] for i in selected_ids if i in index], dtype=np.intp)
            name = "/world/poses/selected"
            if len(chosen):
                where = np.where(sp.measured[chosen, None], sp.T_meas[chosen, :3, 3], sp.T_pred[chosen, :3, 3])
                put(scene.add_point_cloud(name, where, SELECTED_COLOR, point_size=0.4 * L, point_shape="rounded",
                                          precision="float32", visible=shown(name)))
            else:
                self._remove(name)

    def legend(self) -> str:
        """The scene's colours and what is drawn, in words (markdown)."""
        sp = self._poses
        text = ("Axes: measured frames (long), predicted (short). Points: **blue** calibration, "
                "**green** verification, grey candidates, **light grey** (with a grey residual line) rows "
                "excluded from identification, **magenta** the selected set. Residual lines: "
                f"predicted → measured × scale, green 0 → amber 0.5 → red ≥ {1e3 * RESIDUAL_RED_M:.0f} mm.")
        if sp is not None:
            text += f"\n\nPredictions: {sp.source}."
        if self._session.camera is not None:
            text += (" Blue: the Camera step's calibration, the camera at every pose it saw the board from (a hand "
                     "camera) or every board pose in front of the camera.")
        if self._calibrated is None:
            text += " Grey ghost: the nominal robot (solid once identified)."
        else:
            text += " Grey ghost: nominal robot; solid: calibrated robot."
        text += ("\n\nLayers follow the step (a switch you flip holds until the step changes). Mouse: drag to "
                 "orbit, right-drag to pan, wheel to zoom; the buttons above frame the cell or the robot again.")
        return text

    # ------------------------------------------------------------------------------------------
    # Internals (called with the lock held).

    def _clicked(self, split: str) -> Any:
        def callback(event: Any) -> None:
            k = event.instance_index
            rows = self._rows_of.get(split)
            if k is None or rows is None or not 0 <= k < len(rows):
                return
            row = int(rows[k])
            if not self._pose_listeners:
                self.show_pose(row)
            for listener in list(self._pose_listeners):  # the View panel shows it and follows in its list
                listener(row)

        return callback

    def _put(self, handle: Any) -> Any:
        self._handles[handle.name] = handle
        return handle

    def _shown(self, name: str) -> bool:
        return all(self._visible[layer] for layer in node_layers(name))

    def _remove(self, name: str) -> None:
        handle = self._handles.pop(name, None)
        if handle is not None:
            handle.remove()

    def _update_poses(self, sp: ScenePoses) -> None:
        self.push_poses(sp, chosen_ids(self._session.selection))
        if self._current is not None:
            self.show_pose(self._current)

    def _place_robots(self, sp: ScenePoses) -> None:
        """The nominal ghost where the closed-form base/tool fit puts it; the calibrated robot when identified."""
        from viser.extras import ViserUrdf

        cell = self._session.cell
        drawing = self._drawing
        assert drawing is not None
        T_world_root = sp.T_world_model @ se3.inverse(drawing.T_root_model)
        if self._nominal is None:
            self._put(self._server.scene.add_frame("/world/robot_nominal", show_axes=False,
                                                   wxyz=se3.quat_from_matrix(T_world_root),
                                                   position=T_world_root[:3, 3]))
            viser_urdf = ViserUrdf(self._server, drawing.urdf, root_node_name="/world/robot_nominal",
                                   mesh_color_override=GHOST_COLOR)
            if drawing.fixtures is not None:
                self._server.scene.add_mesh_simple("/world/robot_nominal/fixtures", drawing.fixtures.vertices,
                                                   drawing.fixtures.faces, color=GHOST_COLOR[:3],
                                                   opacity=FIXTURE_OPACITY)
            self._nominal = _Robot(viser_urdf, drawing.urdf, T_world_root)
        else:  # the placement moves with the data: move the root frame only
            root = self._handles["/world/robot_nominal"]
            root.wxyz, root.position = se3.quat_from_matrix(T_world_root), T_world_root[:3, 3]
            self._nominal = _Robot(self._nominal.viser_urdf, self._nominal.urdf, T_world_root)
        result = self._session.result
        if result is not None and result is self._calibrated_for:  # new measurements, same result: keep it
            self._apply_visibility()
            return
        if self._calibrated is not None:  # removing the root frame removes the robot's nodes beneath it
            self._remove("/world/robot_calibrated")
            self._calibrated = None
        self._calibrated_for = result
        if result is not None:
            try:
                urdf = load_urdf(calibrated_urdf(cell, result), "calibrated robot", mesh_dir=None)
            except CalibrationError as exc:
                log.warning("calibrated robot not drawn: %s", exc)
            else:
                self._put(self._server.scene.add_frame("/world/robot_calibrated", show_axes=False))
                viser_urdf = ViserUrdf(self._server, urdf, root_node_name="/world/robot_calibrated")
                self._calibrated = _Robot(viser_urdf, urdf, np.eye(4))
        self._apply_visibility()

    def _apply_visibility(self) -> None:
        for name, handle in self._handles.items():
            if node_layers(name):
                handle.visible = self._shown(name)

    def _draw_robot_frames(self, row: int) -> None:
        sp = self._poses
        assert sp is not None
        L = 0.1 * self._size
        frames: dict[str, Array | None] = {}
        if self._calibrated is not None:
            frames = {"base": self._calibrated.link("base_link"), "flange": self._calibrated.link("flange"),
                      "tool": self._calibrated.link("tool0")}
        else:
            F = sp.T_world_model @ self._session.cell.robot_model().fk(None, sp.q[row])
            frames = {"base": sp.T_world_model, "flange": F, "tool": F @ sp.T_tool_measured}
        for name, T in frames.items():
            path = f"/world/{name}"
            if T is None:
                self._remove(path)
                continue
            handle = self._handles.get(path)
            if handle is None:  # added once, then moved (the camera may ride on /world/tool)
                self._put(self._server.scene.add_frame(path, wxyz=se3.quat_from_matrix(T), position=T[:3, 3],
                                                       axes_length=L, axes_radius=0.04 * L))
                self._server.scene.add_label(f"{path}/label", name, font_screen_scale=0.7)
            else:
                handle.wxyz, handle.position = se3.quat_from_matrix(T), T[:3, 3]

    def _draw_camera_and_board(self, cell: Cell) -> None:
        """The cameras, board and tool target of cell.json "planning" (calib.select.planning_inputs): a
        fixed camera at /world/camera, a hand camera and the target riding on /world/flange (the
        planning's tool frame is the nominal tool link), the board at /world/board."""
        self._scene_extras = []
        try:
            feasibility = planning_inputs(cell, cell.robot_model(), filters=["hand-camera", "fixed-camera"]).feasibility
        except CalibrationError as exc:  # the Plan step reports it; the scene just goes without
            log.warning("cameras and board not drawn: %s", exc)
            return
        fixed, hand = feasibility.fixed_camera, feasibility.hand_camera
        if fixed is not None:
            self._add_camera("/world/camera", fixed.T_world_camera, fixed.camera, scale=0.15)
            self._scene_extras.append(fixed.T_world_camera[:3, 3])
            w, h = fixed.target_size_m
            if w > 0 and h > 0:
                self._add_plate("/world/flange/target", fixed.T_tool_target, (w, h), (255, 170, 40))
        if hand is not None:
            self._add_camera("/world/flange/camera", hand.T_tool_camera, hand.camera, scale=0.05)  # arm-sized
            self._add_plate("/world/board", hand.T_world_board, hand.board_size_m, (235, 235, 235))
            self._scene_extras.append(hand.T_world_board[:3, 3])
        if fixed is None and hand is None:
            return
        self._server.scene.add_label("/world/camera/label" if fixed is not None else "/world/flange/camera/label",
                                     "camera", font_screen_scale=0.7)

    def _draw_camera_views(self) -> None:
        """The Camera step's latest calibration (the session's camera summary) under CAMERA_VIEWS: for a hand
        camera watching a fixed board, the board where cell.json's planning puts it and the camera at every
        pose it saw the board from; otherwise the camera (at the fixed camera's place when cell.json gives one)
        and every board pose in front of it."""
        self._remove(CAMERA_VIEWS)
        summary = self._session.camera
        if summary is None or not summary.get("Ts_camera_board"):
            return
        cell = self._session.cell
        K = np.asarray(summary["camera"]["K"], dtype=float)
        w, h = summary["image_size_px"]
        (lo_x, lo_y), (hi_x, hi_y) = summary["board_extent_m"]
        Ts = np.array(list(summary["Ts_camera_board"].values()), dtype=float)
        fixed = hand = None
        with contextlib.suppress(CalibrationError):  # the scene goes without the placement; the panel says why
            feasibility = planning_inputs(cell, cell.robot_model(), filters=["hand-camera", "fixed-camera"]).feasibility
            fixed, hand = feasibility.fixed_camera, feasibility.hand_camera
        board_centric = (cell.config.get("measurement") or {}).get("mount") == "hand" and hand is not None
        if board_centric:
            assert hand is not None
            T_world_root = hand.T_world_board
        else:
            T_world_root = fixed.T_world_camera if fixed is not None else np.eye(4)
        scene = self._server.scene
        self._put(scene.add_frame(CAMERA_VIEWS, wxyz=se3.quat_from_matrix(T_world_root), position=T_world_root[:3, 3],
                                  show_axes=False, visible=self._shown(CAMERA_VIEWS)))
        fov = 2 * math.atan(0.5 * h / K[1, 1])
        depth = 0.15 * float(np.median(Ts[:, 2, 3]))  # small beside the viewing distance: the views do not hide it
        outline = np.array([[lo_x, lo_y, 0], [hi_x, lo_y, 0], [hi_x, hi_y, 0], [lo_x, hi_y, 0]])
        segments = np.stack([outline, np.roll(outline, -1, axis=0)], axis=1)  # (4, 2, 3) the board's edges
        if board_centric:  # the board, and the camera at every pose it saw it from
            scene.add_line_segments(f"{CAMERA_VIEWS}/board", segments, VIEW_BOARD_COLOR, thickness=3.0,
                                    thickness_units="screen")
            for k, T in enumerate(Ts):
                T_board_camera = se3.inverse(T)
                scene.add_camera_frustum(f"{CAMERA_VIEWS}/camera_{k:02d}", fov=fov, aspect=w / h, scale=depth,
                                         thickness=1.5, thickness_units="screen", color=VIEW_BOARD_COLOR,
                                         wxyz=se3.quat_from_matrix(T_board_camera), position=T_board_camera[:3, 3])
        else:  # the camera, and every board pose in front of it
            scene.add_camera_frustum(f"{CAMERA_VIEWS}/camera", fov=fov, aspect=w / h, scale=depth, thickness=1.5,
                                     thickness_units="screen", color=(40, 40, 40))
            boards = np.einsum("vij,skj->vski", Ts[:, :3, :3], segments) + Ts[:, None, None, :3, 3]
            scene.add_line_segments(f"{CAMERA_VIEWS}/boards", boards.reshape(-1, 2, 3), VIEW_BOARD_COLOR,
                                    thickness=2.0, thickness_units="screen")

    def _draw_handeye(self) -> None:
        """The session's hand/eye solution under HANDEYE_NODES (app.handeye_step.solved_frames): the solved frame
        (magenta origin) with its 3-sigma position ellipsoid, labelled with the magnification; the nominal frame
        on the flange that cell.json planning states, smaller with a grey origin, beside it."""
        from app.handeye_step import nominal_hand_frame, solved_frames

        for name in HANDEYE_NODES:
            self._remove(name)
        doc = self._session.handeye
        if doc is None:
            return
        try:
            frames = solved_frames(doc)
        except (KeyError, TypeError, ValueError) as exc:  # a summary of another version: the panel still shows it
            log.warning("hand/eye solution not drawn: %s", exc)
            return
        scene, s = self._server.scene, self._size
        for frame in frames:
            root = HANDEYE_NODES[0] if frame.parent == "flange" else HANDEYE_NODES[1]
            largest = 3.0 * math.sqrt(max(float(np.linalg.eigvalsh(frame.position_cov).max()), 0.0))
            wanted = HANDEYE_ELLIPSOID_FRACTION * s
            magnification = 10.0 ** max(0, round(math.log10(wanted / largest))) if largest > 0 else 1.0
            times = f" ×{magnification:g}" if magnification > 1 else ""
            self._put(scene.add_frame(root, show_axes=False, visible=self._shown(root)))
            T = frame.T
            scene.add_frame(f"{root}/{frame.label}", wxyz=se3.quat_from_matrix(T), position=T[:3, 3],
                            axes_length=0.08 * s, axes_radius=0.005 * s, origin_radius=0.008 * s,
                            origin_color=HANDEYE_COLOR)
            lam, V = np.linalg.eigh(frame.position_cov)
            axes = V * (3.0 * magnification * np.sqrt(np.clip(lam, 0.0, None)))  # columns: the semi-axes
            sphere = _unit_sphere()
            scene.add_mesh_simple(f"{root}/{frame.label}_3sigma", sphere.vertices @ axes.T + T[:3, 3], sphere.faces,
                                  color=HANDEYE_COLOR, opacity=0.35)
            scene.add_label(f"{root}/{frame.label}/label", f"{frame.label} (hand/eye, 3σ{times})",
                            font_screen_scale=0.7)
        nominal = nominal_hand_frame(self._session.cell)
        if nominal is not None:
            scene.add_frame(f"{HANDEYE_NODES[0]}/nominal", wxyz=se3.quat_from_matrix(nominal), position=nominal[:3, 3],
                            axes_length=0.05 * s, axes_radius=0.003 * s, origin_radius=0.005 * s,
                            origin_color=(120, 120, 120))
    def _draw_compensation(self) -> None:
        """The Compensate step's targets (dark points) under COMPENSATION, with the identified robot's landing
        points: under the uncompensated commands (orange, with a line from the target) and the compensated ones
        (coloured by the predicted error, as the residuals); on a simulated cell also the true robot's landing
        points before (magenta) and after (blue). Offsets are drawn `residual scale` times their length."""
        self._remove(COMPENSATION)
        record = self._session.compensation
        rows = (record or {}).get("rows") or []
        if not rows:
            return
        scene, L, k = self._server.scene, self._axes_m, self._residual_scale
        self._put(scene.add_frame(COMPENSATION, show_axes=False, visible=self._shown(COMPENSATION)))
        target = np.array([r["target"] for r in rows], dtype=float)

        def scaled(key: str) -> Array:
            return target + k * (np.array([r[key] for r in rows], dtype=float) - target)

        scene.add_point_cloud(f"{COMPENSATION}/targets", target, TARGET_COLOR, point_size=0.12 * L,
                              point_shape="circle", precision="float32")
        predicted = residual_colors(np.array([r["predicted_error_m"] for r in rows], dtype=float))
        scene.add_point_cloud(f"{COMPENSATION}/compensated", scaled("landing_compensated"), predicted,
                              point_size=0.3 * L, point_shape="rounded", precision="float32")
        layers = [("nominal", "landing_nominal", NOMINAL_LANDING_COLOR)]
        if "true_landing_before" in rows[0]:
            layers += [("true_before", "true_landing_before", TRUE_BEFORE_COLOR),
                       ("true_after", "true_landing_after", TRUE_AFTER_COLOR)]
        for name, key, color in layers:
            ends = scaled(key)
            scene.add_point_cloud(f"{COMPENSATION}/{name}", ends, color, point_size=0.2 * L, point_shape="circle",
                                  precision="float32")
            scene.add_line_segments(f"{COMPENSATION}/{name}_lines", np.stack([target, ends], axis=1), color,
                                    thickness=2.0, thickness_units="screen")

    def _add_camera(self, path: str, T: npt.NDArray[np.float64], camera: PinholeCamera, *, scale: float) -> None:
        """A camera frame and frustum, `scale` times the robot's size deep."""
        s = self._size
        fov = 2 * math.atan(0.5 * camera.height_px / float(camera.K[1, 1]))
        self._put(self._server.scene.add_frame(path, wxyz=se3.quat_from_matrix(T), position=T[:3, 3],
                                               axes_length=0.08 * s, axes_radius=0.004 * s,
                                               visible=self._shown(path)))
        self._server.scene.add_camera_frustum(f"{path}/frustum_00", fov=fov, aspect=camera.width_px / camera.height_px,
                                              scale=scale * s, color=(60, 60, 60))

    def _add_plate(self, path: str, T: npt.NDArray[np.float64], size_m: tuple[float, float],
                   color: tuple[int, int, int]) -> None:
        """A thin box over a board or target, whose frame sits at a corner with the plate along +x and +y."""
        w, h = (float(v) for v in size_m)
        centre = T[:3, :3] @ np.array([w / 2, h / 2, 0.0]) + T[:3, 3]
        self._put(self._server.scene.add_box(path, dimensions=(w, h, 0.004), color=color,
                                             wxyz=se3.quat_from_matrix(T), position=centre, visible=self._shown(path)))

    def _robot_points(self, qs: Array | None = None) -> Array:
        """(M, 3) the nominal robot's drawn extent in the world frame at configurations `qs` (N, n_joints),
        or at zero joint values."""
        drawing, robot = self._drawing, self._nominal
        assert drawing is not None and robot is not None
        cell = self._session.cell
        if qs is None or not len(qs):
            qs = np.zeros((1, len(cell.joint_names)))
        T = robot.T_world_root
        return drawn_points(drawing, cell.joint_names, qs) @ T[:3, :3].T + T[:3, 3]

    def _measure_robot(self, sp: ScenePoses) -> None:
        """The robot's size (drawn at zero joint values: frames and axes are drawn in proportion) and the
        length of the measured frames' axes, shorter where poses crowd (a third of their median spacing)."""
        drawing = self._drawing
        assert drawing is not None
        names = self._session.cell.joint_names
        at_zero = drawn_points(drawing, names, np.zeros((1, len(names))))
        self._size = size = max(float(np.linalg.norm(np.ptp(at_zero, axis=0))), 0.05)
        L = 0.06 * size
        positions = sp.T_meas[sp.measured, :3, 3]
        if len(positions) > 1:
            from scipy.spatial import KDTree

            spacing, _ = KDTree(positions).query(positions, k=2)
            L = float(np.clip(np.median(spacing[:, 1]) / 3, 0.025 * size, L))
        self._axes_m = L

    def _home_view(self, aspect: float = 1.15) -> framing.View:
        """The robot over the measured configurations (every configuration when none is measured) and the
        poses in its reach; the rest of the poses and the cameras and board widen the view a little."""
        sp = self._poses
        assert sp is not None
        rows = sp.measured if sp.measured.any() else np.ones(len(sp.q), dtype=bool)
        qs = sp.q[rows]
        if len(qs) > 60:  # the extent is what matters, not every row: an even subsample keeps this at ~1 ms
            qs = qs[np.linspace(0, len(qs) - 1, 60).astype(int)]
        self._robot_world = robot = self._robot_points(qs)
        poses = np.vstack([sp.T_pred[:, :3, 3], sp.T_meas[sp.measured, :3, 3]])
        extras = np.vstack(self._scene_extras) if self._scene_extras else None
        return framing.frame_cell(robot, poses, extras=extras, aspect=aspect)

    def _frame_home(self) -> None:
        """Frame the new cell in viser's initial camera and in every connected browser; lay the grid under it."""
        view = self._home_view()
        camera = self._server.initial_camera
        camera.fov = view.fov_rad
        camera.look_at = tuple(view.look_at)
        camera.position = tuple(view.position)
        camera.near = view.near_m
        self._draw_grid(view)
        self.frame("all")

    def _draw_grid(self, view: framing.View) -> None:
        """A floor grid of round-numbered cells under the framed robot: at the bottom of the URDF's fixtures
        (the robot's support, when the URDF has one) unless that is far below the robot."""
        drawing, robot = self._drawing, self._nominal
        assert drawing is not None and robot is not None
        extent = view.extent_m
        floor = lowest = float(self._robot_world[:, 2].min())
        if drawing.fixtures is not None:
            T = robot.T_world_root
            support = float((drawing.fixtures.vertices @ T[2, :3] + T[2, 3]).min())
            floor = max(min(lowest, support), lowest - 0.5 * extent)
        cell_size = 10 ** math.floor(math.log10(extent / 4))  # a round number of metres
        self._server.scene.add_grid("/world/grid", width=1.5 * extent, height=1.5 * extent,
                                    position=(float(view.look_at[0]), float(view.look_at[1]), floor),
                                    cell_size=cell_size, section_size=5 * cell_size)


def _known_aspect(client: viser.ClientHandle) -> float | None:
    """The client's canvas aspect once its camera has reported (viser asserts on a camera not heard from)."""
    try:
        camera = client.camera
        return camera.aspect if camera.update_timestamp > 0 and camera.image_height > 0 else None
    except AssertionError:
        return None


def _move_camera(client: viser.ClientHandle, view: framing.View) -> None:
    camera = client.camera
    with client.atomic():
        camera.fov = view.fov_rad
        camera.near = view.near_m
        camera.up_direction = tuple(view.up)
        camera.position = tuple(view.position)
        camera.look_at = tuple(view.look_at)
        camera.max_orbit_distance = 20 * view.distance_m  # the wheel cannot walk the robot out of sight
