"""The 3-D scene of the workbench: the cell, the robot nominal and calibrated, and every pose.

Scene paths (README "Conventions"; `/world` is the measurement frame):

- `/world/grid`; `/world/base`, `/world/flange`, `/world/tool` (frames of the displayed robot at the
  displayed configuration; the tool frame is the measured frame); the cameras, board and target of
  cell.json "planning" when it declares them: `/world/camera/frustum_00` (fixed camera),
  `/world/flange/camera/frustum_00` (hand camera), `/world/board`, `/world/flange/target`.
- `/world/robot_nominal`: the cell's own URDF (meshes if it has them) drawn as a grey ghost, placed in the
  measurement frame by a closed-form base/tool fit of the measured rows (the nominal robot as the cell
  registers it, without calibration).
- `/world/robot_calibrated`: once identified, the calibrated robot, solid (a URDF generated from the
  identified parameters by :func:`calib.models.urdf_from_model`; its root link is the measurement frame).
- `/world/poses/measured_calibration`, `/world/poses/measured_verification`: batched axes of the
  measured frames (click one to select that pose); `/world/poses/predicted`: smaller axes where the
  robot (calibrated, else nominal) predicts them; `/world/poses/residuals`: line segments from predicted
  to measured origin, lengthened by the residual scale and coloured by the error size (green 0 mm,
  amber 0.5 mm, red 1 mm or more); `/world/poses/points_<split>`: origin points per split (blue
  calibration, green verification, grey candidates at their predicted positions); `/world/poses/selected`:
  the configuration selection (magenta rings); `/world/poses/current_*`: the selected pose.

All drawing happens under one lock; `push_poses` is the hot path (about 1,000 poses in a few
milliseconds: every array goes to viser in one message per node).
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from app.analysis import ScenePoses, calibrated_urdf, scene_poses
from app.planning import chosen_ids
from app.robot import RobotDrawing, load_urdf, robot_drawing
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
GHOST_COLOR = (0.62, 0.66, 0.74, 0.35)  # the nominal robot: translucent grey-blue
#: Residual colour scale: green at 0, amber at half, red at and beyond this |d| (m).
RESIDUAL_RED_M = 1e-3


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
        self._visible = {"nominal": True, "calibrated": True, "measured": True, "predicted": True,
                         "residuals": True, "candidates": True}
        self._nominal: _Robot | None = None
        self._calibrated: _Robot | None = None
        self._calibrated_for: Any = None  # the result the calibrated robot was built from
        self._drawing: RobotDrawing | None = None
        self._poses: ScenePoses | None = None
        self._current: int | None = None
        self._size = 1.0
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
        elif topics & {"cell-data", "result", "selection"}:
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
            self._drawing = drawing = robot_drawing(cell)
            lo, hi = np.asarray(drawing.urdf.scene.bounds, dtype=float)
            self._size = size = max(float(np.linalg.norm(hi - lo)), 0.05)
            self._server.scene.add_frame("/world", axes_length=0.15 * size, axes_radius=0.006 * size)
            sp = scene_poses(cell, self._session.result)
            self._place_robots(sp)
            self._update_poses(sp)
            self._draw_camera_and_board(cell)
            self._frame_camera()
            if len(cell):
                self.show_pose(0)

    def set_residual_scale(self, scale: float) -> None:
        with self._lock:
            self._residual_scale = float(scale)
            if self._poses is not None:
                self._update_poses(self._poses)

    def set_visible(self, layer: str, visible: bool) -> None:
        """Show or hide a layer: nominal, calibrated, measured, predicted, residuals, candidates."""
        with self._lock:
            self._visible[layer] = visible
            self._apply_visibility()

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
            L = 0.06 * self._size
            self._poses = sp
            splits = np.asarray(sp.splits)
            self._rows_of = {}
            put = self._put
            for split in ("calibration", "verification"):
                rows = np.flatnonzero(sp.measured & (splits == split))
                self._rows_of[split] = rows
                name = f"/world/poses/measured_{split}"
                points = f"/world/poses/points_{split}"
                if not len(rows):
                    self._remove(name)
                    self._remove(points)
                    continue
                T = sp.T_meas[rows]
                axes = put(scene.add_batched_axes(name, se3.quat_from_matrix(T), T[:, :3, 3], axes_length=L,
                                                  axes_radius=0.06 * L, visible=self._visible["measured"]))
                axes.on_click(self._clicked(split))
                put(scene.add_point_cloud(points, T[:, :3, 3], SPLIT_COLORS[split], point_size=0.18 * L,
                                          point_shape="circle", precision="float32", visible=self._visible["measured"]))
            measured = np.flatnonzero(sp.measured)
            if len(measured):
                T = sp.T_pred[measured]
                put(scene.add_batched_axes("/world/poses/predicted", se3.quat_from_matrix(T), T[:, :3, 3],
                                           axes_length=0.6 * L, axes_radius=0.03 * L,
                                           visible=self._visible["predicted"]))
                p_pred, p_meas = T[:, :3, 3], sp.T_meas[measured, :3, 3]
                ends = p_pred + self._residual_scale * (p_meas - p_pred)
                colors = residual_colors(np.linalg.norm(sp.error[measured, :3], axis=1))
                put(scene.add_line_segments("/world/poses/residuals", np.stack([p_pred, ends], axis=1),
                                            np.repeat(colors[:, None, :], 2, axis=1), thickness=2.5,
                                            thickness_units="screen",
                                            visible=self._visible["residuals"]))
            else:
                for name in ("/world/poses/predicted", "/world/poses/residuals"):
                    self._remove(name)
            candidates = np.flatnonzero(splits == "candidate")
            if len(candidates):
                put(scene.add_point_cloud("/world/poses/points_candidate", sp.T_pred[candidates, :3, 3],
                                          SPLIT_COLORS["candidate"], point_size=0.1 * L, point_shape="circle",
                                          visible=self._visible["candidates"]))
            else:
                self._remove("/world/poses/points_candidate")
            index = {rid: i for i, rid in enumerate(sp.ids)}  # sp need not be the session's cell (benchmarks)
            chosen = np.array([index[i] for i in selected_ids if i in index], dtype=np.intp)
            if len(chosen):
                where = np.where(sp.measured[chosen, None], sp.T_meas[chosen, :3, 3], sp.T_pred[chosen, :3, 3])
                put(scene.add_point_cloud("/world/poses/selected", where, SELECTED_COLOR, point_size=0.25 * L,
                                          point_shape="rounded", precision="float32"))
            else:
                self._remove("/world/poses/selected")

    def legend(self) -> str:
        """The scene's colours and what is drawn, in words (markdown)."""
        sp = self._poses
        text = ("Axes: measured frames (long), predicted (short). Points: **blue** calibration, "
                "**green** verification, grey candidates, **magenta** the selected set. Residual lines: "
                f"predicted → measured × scale, green 0 → amber 0.5 → red ≥ {1e3 * RESIDUAL_RED_M:.0f} mm.")
        if sp is not None:
            text += f"\n\nPredictions: {sp.source}."
        if self._calibrated is None:
            text += " Grey ghost: the nominal robot (solid once identified)."
        else:
            text += " Grey ghost: nominal robot; solid: calibrated robot."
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
        nodes = {"nominal": ["/world/robot_nominal"], "calibrated": ["/world/robot_calibrated"],
                 "measured": ["/world/poses/measured_calibration", "/world/poses/measured_verification",
                              "/world/poses/points_calibration", "/world/poses/points_verification"],
                 "predicted": ["/world/poses/predicted"], "residuals": ["/world/poses/residuals"],
                 "candidates": ["/world/poses/points_candidate"]}
        for layer, names in nodes.items():
            for name in names:
                handle = self._handles.get(name)
                if handle is not None:
                    handle.visible = self._visible[layer]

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

    def _add_camera(self, path: str, T: npt.NDArray[np.float64], camera: PinholeCamera, *, scale: float) -> None:
        """A camera frame and frustum, `scale` times the robot's size deep."""
        s = self._size
        fov = 2 * math.atan(0.5 * camera.height_px / float(camera.K[1, 1]))
        self._server.scene.add_frame(path, wxyz=se3.quat_from_matrix(T), position=T[:3, 3],
                                     axes_length=0.08 * s, axes_radius=0.004 * s)
        self._server.scene.add_camera_frustum(f"{path}/frustum_00", fov=fov, aspect=camera.width_px / camera.height_px,
                                              scale=scale * s, color=(60, 60, 60))

    def _add_plate(self, path: str, T: npt.NDArray[np.float64], size_m: tuple[float, float],
                   color: tuple[int, int, int]) -> None:
        """A thin box over a board or target, whose frame sits at a corner with the plate along +x and +y."""
        w, h = (float(v) for v in size_m)
        centre = T[:3, :3] @ np.array([w / 2, h / 2, 0.0]) + T[:3, 3]
        self._server.scene.add_box(path, dimensions=(w, h, 0.004), color=color, wxyz=se3.quat_from_matrix(T),
                                   position=centre)

    def _frame_camera(self) -> None:
        """Look at the robot and every pose from the front right, above, from just far enough to see all.

        Assumes a canvas at least 1.15 times as wide as tall (the GUI panel is docked beside it) and keeps
        15 % free at the edges, where viser shows its notices and the orientation gizmo.
        """
        sp = self._poses
        drawing = self._drawing
        assert drawing is not None and sp is not None and self._nominal is not None
        lo, hi = np.asarray(drawing.urdf.scene.bounds, dtype=float)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        T = self._nominal.T_world_root
        points = [corners @ T[:3, :3].T + T[:3, 3], sp.T_pred[:, :3, 3]]
        if sp.measured.any():
            points.append(sp.T_meas[sp.measured, :3, 3])
        pts = np.vstack(points)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        lo_p, hi_p = pts.min(axis=0), pts.max(axis=0)  # the robot and the poses: the view's centre
        if self._scene_extras:  # the cameras and board only make the view wide enough to show them
            pts = np.vstack([pts, *self._scene_extras])
        extent = max(float(np.max(hi_p - lo_p)), self._size, 0.1)
        cell_size = 10 ** math.floor(math.log10(extent / 4))  # a round number of metres
        floor = float(min(lo_p[2], 0.0))
        self._server.scene.add_grid("/world/grid", width=1.5 * extent, height=1.5 * extent,
                                    position=(0.5 * (lo_p[0] + hi_p[0]), 0.5 * (lo_p[1] + hi_p[1]), floor),
                                    cell_size=cell_size, section_size=5 * cell_size)
        center = 0.5 * (lo_p + hi_p)
        fov = math.radians(50.0)
        direction = np.array([1.0, -0.8, 0.55]) / np.linalg.norm([1.0, -0.8, 0.55])
        right = np.cross(-direction, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, -direction)
        tan_v = 0.85 * math.tan(fov / 2)
        tan_h = 1.15 * tan_v
        rel = pts - center
        distance = float(np.max(rel @ direction + np.maximum(np.abs(rel @ right) / tan_h, np.abs(rel @ up) / tan_v)))
        distance = max(distance, 0.1 * extent, 0.1)
        camera = self._server.initial_camera
        camera.fov = fov
        camera.look_at = tuple(center)
        camera.position = tuple(center + distance * direction)
        camera.near = 0.01 * extent
