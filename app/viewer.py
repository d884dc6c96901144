"""The first workbench page: a cell's nominal robot, joint sliders and measured poses, in viser.

`start_viewer(cell_dir, host, port)` loads a cell directory with :func:`calib.cell.load_cell` (the
project's one cell reader), starts a `viser.ViserServer` and returns a :class:`Workbench` handle with
`.cell` (the :class:`calib.cell.Cell`), `.port`, `.url` and `.stop()`.

The robot is drawn with `viser.extras.ViserUrdf`, which needs a `yourdfpy.URDF`: the cell's own URDF
(`cell.robot_text`, meshes resolved next to it), or for a model.json robot a URDF generated from the
kinematic model by :func:`calib.models.urdf_from_model`. See :func:`robot_drawing`.

Scene paths: `/world` (the measurement frame, which the cell calls world), `/world/robot_nominal` (the URDF,
its root link at the origin), `/world/robot_nominal/model_base/candidates` (grey points: nominal tool
positions of the candidate rows, in the robot model's base frame, so they move with the robot),
`/world/measured/calibration` and `/world/measured/verification` (batched axes of the measured poses,
with coloured origin points), `/world/measured/selected` (the row picked in the "Pose" dropdown).

How the measurement frame relates to the robot base is unknown until identification; the Cell panel
says so instead of pretending the measured poses sit on the robot.
"""

from __future__ import annotations

import contextlib
import functools
import io
import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from calib.cell import SPLITS, Cell, load_cell
from calib.errors import CellError

if TYPE_CHECKING:
    import viser
    import yourdfpy
    from viser.extras import ViserUrdf

# Colours (RGB 0-255); deliberately far from the drawn robot's orange and grey.
SPLIT_COLORS = {"calibration": (40, 110, 255), "verification": (20, 170, 70)}
CANDIDATE_COLOR = (150, 150, 150)
SELECTED_COLOR = (255, 0, 200)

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
    """

    urdf: yourdfpy.URDF
    source: str
    base_link: str
    tool_link: str
    T_root_model: np.ndarray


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
        urdf = _load_urdf(text, label, mesh_dir=None)
        return RobotDrawing(urdf, f"{label} (drawn from the model)", MODEL_BASE_LINK, MODEL_TOOL_LINK,
                            _transform(urdf, MODEL_WORLD_LINK))
    label = str(cell.robot["urdf"])
    text = cell.robot_text
    if text is None:  # a cell built in memory always has robot_text; one loaded from disk too
        if cell.path is None:
            raise CellError("the cell has no robot text and no directory to read it from", file=label)
        text = (cell.path / label).read_text(encoding="utf-8")
    mesh_dir = (cell.path / label).parent if cell.path is not None else None
    urdf = _load_urdf(text, label, mesh_dir=mesh_dir)
    base_link, tool_link = str(cell.robot["base_link"]), str(cell.robot["tool_link"])
    return RobotDrawing(urdf, label, base_link, tool_link, _transform(urdf, base_link))


def _load_urdf(text: str, label: str, mesh_dir: Path | None) -> yourdfpy.URDF:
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


def measured_rows(cell: Cell) -> dict[str, np.ndarray]:
    """Row indices drawn as measured, per split ("calibration", "verification"); candidates never are."""
    measured = cell.measured if cell.kind != "image" else np.zeros(len(cell), dtype=bool)
    return {split: np.flatnonzero((cell.splits_array == split) & measured) for split in SPLIT_COLORS}


def candidate_tool_positions(cell: Cell) -> np.ndarray:
    """(K, 3) nominal tool positions of the candidate rows, in the robot model's base frame (m)."""
    rows = cell.indices("candidate")
    if not len(rows):
        return np.zeros((0, 3))
    return cell.robot_model().fk(None, cell.q[rows])[:, :3, 3]


def _wxyz_from_matrix(T: np.ndarray) -> np.ndarray:
    import viser.transforms as tf

    return np.asarray(tf.SO3.from_matrix(T[:3, :3]).wxyz)


# ----------------------------------------------------------------------------------------------------------
# Panels: each builds its widgets in one GUI folder and keeps its handles private.


class _CellInfoPanel:
    """Markdown summary: cell name, robot, row counts per split, and what the frames mean."""

    def __init__(self, server: viser.ViserServer, cell: Cell, drawing: RobotDrawing) -> None:
        counts = " | ".join(str(int(np.sum(cell.splits_array == s))) for s in SPLITS)
        text = (f"**{cell.name}**\n\n"
                f"Robot: `{drawing.urdf.robot.name}` ({drawing.source}), {len(cell.joint_names)} joints, "
                f"`{drawing.base_link}` → `{drawing.tool_link}`\n\n"
                f"Measurement: {cell.kind}\n\n"
                f"| {' | '.join(SPLITS)} |\n|{'---:|' * len(SPLITS)}\n| {counts} |\n\n")
        if cell.kind == "image":
            text += "Image measurements are not drawn in 3-D."
        else:
            text += (f"Measured {cell.kind}s are in the measurement frame; they align with the robot after "
                     "identification.")
        with server.gui.add_folder("Cell"):
            self._markdown = server.gui.add_markdown(text)


class _RobotPanel:
    """One slider per actuated URDF joint (degrees or millimetres, as the UI shows), driving the robot.

    The chain's joints (cell.joint_names) use the cell's limits, widened to every row's reading; any
    other actuated joint of the URDF keeps the URDF's limits.
    """

    def __init__(self, server: viser.ViserServer, cell: Cell, robot: ViserUrdf, urdf: yourdfpy.URDF) -> None:
        self._server = server
        self._robot = robot
        self._lock = threading.RLock()  # slider callbacks fire synchronously inside set_configuration
        urdf_limits = robot.get_actuated_joint_limits()
        chain = {name: j for j, name in enumerate(cell.joint_names)}
        kinds = dict(zip(cell.joint_names, cell.resolved_joint_kinds(), strict=True))
        self._names = tuple(robot.get_actuated_joint_names())
        self._to_si: list[float] = []
        self._sliders: list[viser.GuiSliderHandle[float]] = []
        with server.gui.add_folder("Robot"):
            for name in self._names:
                joint = urdf.joint_map[name]
                prismatic = kinds.get(name, joint.type) == "prismatic"
                to_si = 1e-3 if prismatic else math.pi / 180.0
                if name in chain:
                    j = chain[name]
                    lower, upper = (float(v) for v in cell.joint_limits[j])
                    if len(cell):  # widen so that every row's configuration can be shown
                        lower, upper = min(lower, cell.q[:, j].min()), max(upper, cell.q[:, j].max())
                else:
                    lower, upper = urdf_limits[name]
                    lower = (-1.0 if prismatic else -math.pi) if lower is None else lower
                    upper = (1.0 if prismatic else math.pi) if upper is None else upper
                initial = min(max(0.0, lower), upper)
                slider = server.gui.add_slider(
                    f"{name} ({'mm' if prismatic else 'deg'})", min=math.floor(lower / to_si * 10) / 10,
                    max=math.ceil(upper / to_si * 10) / 10, step=0.1, initial_value=round(initial / to_si, 1))
                slider.on_update(lambda _: self._apply())
                self._to_si.append(to_si)
                self._sliders.append(slider)
        self._apply()

    def configuration(self) -> np.ndarray:
        """Current values of the URDF's actuated joints in SI units (rad, m), in the URDF's order."""
        return np.array([s.value * k for s, k in zip(self._sliders, self._to_si, strict=True)])

    def set_joints(self, values: dict[str, float]) -> None:
        """Move the named joints' sliders (and so the robot) to `values` in SI units; others stay."""
        with self._lock, self._server.atomic():
            for name, slider, k in zip(self._names, self._sliders, self._to_si, strict=True):
                if name in values:
                    slider.value = float(np.clip(values[name] / k, slider.min, slider.max))
            self._apply()

    def _apply(self) -> None:
        with self._lock:
            self._robot.update_cfg(self.configuration())


class _MeasurementsPanel:
    """Measured poses per split, candidates' nominal tool positions, and a "Pose" dropdown that drives
    the robot to a row's configuration."""

    _NONE = "(none)"

    def __init__(self, server: viser.ViserServer, cell: Cell, drawing: RobotDrawing, robot_panel: _RobotPanel,
                 axes_length: float) -> None:
        self._server = server
        self._cell = cell
        self._robot_panel = robot_panel
        self._rows = {f"{row_id} ({split})": i for i, (row_id, split) in enumerate(zip(cell.ids, cell.splits,
                                                                                         strict=True))}
        self._Ts = cell.Ts_world_measured() if cell.kind == "pose" else None
        legend = []
        drawn = measured_rows(cell)
        for split, color in SPLIT_COLORS.items():
            rows = drawn[split]
            if not len(rows):
                continue
            legend.append(f"{'blue' if split == 'calibration' else 'green'} = {split}")
            positions = cell.positions[rows]
            server.scene.add_point_cloud(f"/world/measured/{split}_points", positions, color,
                                         point_size=axes_length * 0.2, point_shape="circle")
            if self._Ts is not None:
                wxyz = np.array([_wxyz_from_matrix(T) for T in self._Ts[rows]])
                server.scene.add_batched_axes(f"/world/measured/{split}", wxyz, positions,
                                              axes_length=axes_length, axes_radius=axes_length * 0.06)
        candidates = candidate_tool_positions(cell)
        if len(candidates):
            # In the model's base frame: a child of the robot's root node, placed where that frame sits.
            T = drawing.T_root_model
            server.scene.add_frame("/world/robot_nominal/model_base", show_axes=False,
                                   wxyz=_wxyz_from_matrix(T), position=T[:3, 3])
            server.scene.add_point_cloud("/world/robot_nominal/model_base/candidates", candidates,
                                         CANDIDATE_COLOR, point_size=axes_length * 0.08, point_shape="circle")
        self._selected = server.scene.add_frame("/world/measured/selected", axes_length=axes_length * 1.8,
                                                axes_radius=axes_length * 0.1, origin_radius=axes_length * 0.3,
                                                origin_color=SELECTED_COLOR, visible=False)
        text = ("Measured origins: " + ", ".join(legend) + "; magenta = the selected row.") if legend else \
            "No measured poses to draw."
        if len(candidates):
            text += (f"\n\nSmall grey points: nominal tool positions of the {len(candidates)} candidate "
                     "configurations (not measured yet), drawn relative to the robot base.")
        with server.gui.add_folder("Measurements"):
            server.gui.add_markdown(text)
            self._pose = server.gui.add_dropdown("Pose", (self._NONE, *self._rows), initial_value=self._NONE,
                                                 hint="drive the robot to this row's joint configuration")
        self._measured = np.zeros(len(cell), dtype=bool)
        self._measured[np.concatenate(list(drawn.values()))] = True
        self._pose.on_update(lambda _: self._select(self._pose.value))

    def _select(self, label: str) -> None:
        i = self._rows.get(label)
        if i is None:
            self._selected.visible = False
            return
        cell = self._cell
        with self._server.atomic():
            self._robot_panel.set_joints(dict(zip(cell.joint_names, map(float, cell.q[i]), strict=True)))
            if self._measured[i]:
                self._selected.position = cell.positions[i]
                self._selected.wxyz = (_wxyz_from_matrix(self._Ts[i]) if self._Ts is not None
                                       else (1.0, 0.0, 0.0, 0.0))
            self._selected.visible = bool(self._measured[i])


# ----------------------------------------------------------------------------------------------------------
# The server.


class Workbench:
    """A running viser server showing one cell. Create it with :func:`start_viewer`; stop it with `.stop()`."""

    def __init__(self, cell_dir: str | Path, host: str = "127.0.0.1", port: int = 8080) -> None:
        cell = load_cell(cell_dir)  # fail before binding a port
        drawing = robot_drawing(cell)
        import viser
        from viser.extras import ViserUrdf

        self.cell = cell
        self.drawing = drawing
        self.host = host
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner; callers print `.url` themselves
            self._server = viser.ViserServer(host=host, port=port, verbose=False)
        try:
            server = self._server
            server.gui.configure_theme(show_share_button=False)  # the share tunnel needs the internet
            server.gui.main_panel.dock_right()  # beside the 3-D view, not over it
            points = self._points_of_interest(cell, drawing)
            lo, hi = points.min(axis=0), points.max(axis=0)
            size = self._robot_size(drawing)  # markers scale with the robot, the grid with the whole scene
            extent = max(float(np.max(hi - lo)), size, 0.1)
            server.scene.add_frame("/world", axes_length=0.3 * size, axes_radius=0.012 * size)
            cell_size = 10 ** math.floor(math.log10(extent / 4))  # a round number of metres
            server.scene.add_grid("/world/grid", width=1.5 * extent, height=1.5 * extent,
                                  position=(0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.0),
                                  cell_size=cell_size, section_size=5 * cell_size)
            robot = ViserUrdf(server, drawing.urdf, root_node_name="/world/robot_nominal")
            _CellInfoPanel(server, cell, drawing)
            self._robot_panel = _RobotPanel(server, cell, robot, drawing.urdf)
            self._measurements_panel = _MeasurementsPanel(server, cell, drawing, self._robot_panel,
                                                          axes_length=0.1 * size)
            self._frame_camera(points, extent)
        except BaseException:
            self._server.stop()
            raise

    @property
    def server(self) -> viser.ViserServer:
        return self._server

    @property
    def port(self) -> int:
        """The port actually bound (viser moves to the next free one when the requested port is busy)."""
        return self._server.get_port()

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}"

    def stop(self) -> None:
        self._server.stop()

    def __enter__(self) -> Workbench:
        return self

    def __exit__(self, *_: object) -> None:
        self.stop()

    @staticmethod
    def _points_of_interest(cell: Cell, drawing: RobotDrawing) -> np.ndarray:
        """In /world: the robot's bounding box corners at zero configuration, the measured positions and
        the candidates' nominal tool positions."""
        lo, hi = np.asarray(drawing.urdf.scene.bounds, dtype=float)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        T = drawing.T_root_model
        candidates = candidate_tool_positions(cell) @ T[:3, :3].T + T[:3, 3]
        measured = cell.positions[np.concatenate(list(measured_rows(cell).values()))]
        return np.vstack([corners, measured, candidates])

    @staticmethod
    def _robot_size(drawing: RobotDrawing) -> float:
        """Diagonal of the robot's bounding box at zero configuration (m)."""
        lo, hi = np.asarray(drawing.urdf.scene.bounds, dtype=float)
        return max(float(np.linalg.norm(hi - lo)), 0.05)

    def _frame_camera(self, points: np.ndarray, extent: float) -> None:
        """Look at the middle of `points` from the front right, above, from just far enough to see all.

        Assumes a canvas at least 1.15 times as wide as tall (the GUI panel is docked beside it) and keeps
        15 % free at the edges, where viser shows its notices and the orientation gizmo.
        """
        center = 0.5 * (points.min(axis=0) + points.max(axis=0))
        fov = math.radians(50.0)  # vertical; less distortion than three.js's 75 degrees
        direction = np.array([1.0, -0.8, 0.55]) / np.linalg.norm([1.0, -0.8, 0.55])  # camera from center
        right = np.cross(-direction, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, -direction)
        tan_v = 0.85 * math.tan(fov / 2)
        tan_h = 1.15 * tan_v
        rel = points - center
        # A point is inside the view when |x| <= depth tan_h and |y| <= depth tan_v, depth = D - rel . direction.
        distance = float(np.max(rel @ direction + np.maximum(np.abs(rel @ right) / tan_h, np.abs(rel @ up) / tan_v)))
        distance = max(distance, 0.1 * extent, 0.1)
        camera = self._server.initial_camera
        camera.fov = fov
        camera.look_at = tuple(center)
        camera.position = tuple(center + distance * direction)
        camera.near = 0.01 * extent


def start_viewer(cell_dir: str | Path, host: str = "127.0.0.1", port: int = 8080) -> Workbench:
    """Load the cell at `cell_dir` and serve its workbench page; raise CellError on bad input."""
    return Workbench(cell_dir, host=host, port=port)
