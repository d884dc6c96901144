"""The first workbench page: a cell's nominal robot, joint sliders and measured poses, in viser.

`start_viewer(cell_dir, host, port)` reads a cell directory (DESIGN.md section 4), starts a
`viser.ViserServer` and returns a :class:`Workbench` handle with `.port`, `.url` and `.stop()`.

Scene paths: `/world` (world frame), `/world/robot_nominal` (the URDF), `/world/measured/calibration`
and `/world/measured/verification` (batched axes of the measured poses, with coloured origin points),
`/world/measured/selected` (the row picked in the "Pose" dropdown).

The cell is read here with the csv and json modules on purpose: this page only needs the basics of the
format and must not wait for `calib.cell`. Every problem a user can cause raises
:class:`calib.errors.CellError` naming the file, so the CLI prints one line instead of a traceback.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import io
import json
import math
import threading
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from calib.errors import CellError

if TYPE_CHECKING:
    import viser
    import yourdfpy
    from viser.extras import ViserUrdf

CELL_FORMAT = "robocal-cell/1"
SPLITS = ("calibration", "verification", "candidate")
POSE_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz")
POSITION_COLUMNS = ("x", "y", "z")

# Colours of the measured-pose origins (RGB 0-255); deliberately far from the URDF's own colours.
SPLIT_COLORS = {"calibration": (40, 110, 255), "verification": (20, 170, 70)}
_LENGTH_TO_M = {"m": 1.0, "mm": 1e-3}
_ANGLE_TO_RAD = {"rad": 1.0, "deg": math.pi / 180.0}


# ----------------------------------------------------------------------------------------------------------
# Reading the cell (the subset of the format this page needs).


@dataclass(frozen=True)
class MeasurementRow:
    """One row of measurements.csv, in SI units.

    Attributes:
        id: the row's unique id.
        split: `calibration`, `verification` or `candidate`.
        q: joint values (rad or m) in the order of `CellView.joint_names`, shape (n,).
        position_m: measured position in the world frame, shape (3,), or None (candidate / image rows).
        wxyz: measured orientation as a unit quaternion (w, x, y, z), or None (position-only cells).
    """

    id: str
    split: str
    q: np.ndarray
    position_m: np.ndarray | None
    wxyz: np.ndarray | None


@dataclass(frozen=True)
class CellView:
    """What the viewer shows of a cell. `urdf` is the loaded nominal robot (yourdfpy, mutable by design)."""

    root: Path
    name: str
    urdf_path: Path
    urdf: yourdfpy.URDF
    base_link: str
    tool_link: str
    measurement_kind: str
    joint_names: tuple[str, ...]
    rows: tuple[MeasurementRow, ...]

    def count(self, split: str) -> int:
        return sum(1 for row in self.rows if row.split == split)


def read_cell(cell_dir: str | Path) -> CellView:
    """Read cell.json, the URDF and measurements.csv of `cell_dir`; raise CellError naming the bad file."""
    root = Path(cell_dir)
    if not root.is_dir():
        raise CellError(f"cell directory {str(root)!r} does not exist (expected a folder holding cell.json)")
    meta = _read_cell_json(root)

    robot = meta.get("robot")
    if not isinstance(robot, dict):
        raise CellError('"robot" must be an object such as {"urdf": "robot.urdf", ...}', file="cell.json")
    if "urdf" not in robot:
        raise CellError('the workbench viewer draws URDF robots only; "robot" has no "urdf" entry '
                        '(model.json robots are not drawn yet)', file="cell.json")
    urdf_name = str(robot["urdf"])
    urdf_path = root / urdf_name
    urdf = _load_urdf(urdf_path, urdf_name)
    base_link = str(robot.get("base_link", urdf.base_link))
    tool_link = str(robot.get("tool_link", ""))
    for key, link in (("base_link", base_link), ("tool_link", tool_link)):
        if link and link not in urdf.link_map:
            raise CellError(f'robot.{key} {link!r} is not a link of {urdf_name} '
                            f'(links: {", ".join(sorted(urdf.link_map))})', file="cell.json")

    measurement, units = meta.get("measurement", {}), meta.get("units", {})
    if not isinstance(measurement, dict) or not isinstance(units, dict):
        raise CellError('"measurement" and "units" must be JSON objects', file="cell.json")
    kind = str(measurement.get("kind", "pose"))
    if kind not in ("pose", "position", "image"):
        raise CellError(f'measurement.kind {kind!r} is not one of "pose", "position", "image"', file="cell.json")
    length_unit, angle_unit = str(units.get("length", "m")), str(units.get("angle", "rad"))
    if length_unit not in _LENGTH_TO_M:
        raise CellError(f'units.length {length_unit!r} is not "m" or "mm"', file="cell.json")
    if angle_unit not in _ANGLE_TO_RAD:
        raise CellError(f'units.angle {angle_unit!r} is not "rad" or "deg"', file="cell.json")

    joint_names = tuple(urdf.actuated_joint_names)
    joint_scale = np.array([_LENGTH_TO_M[length_unit] if urdf.joint_map[name].type == "prismatic"
                            else _ANGLE_TO_RAD[angle_unit] for name in joint_names])
    rows = _read_measurements(root / "measurements.csv", joint_names, joint_scale, kind,
                              _LENGTH_TO_M[length_unit])
    return CellView(root=root, name=str(meta.get("name", root.name)), urdf_path=urdf_path, urdf=urdf,
                    base_link=base_link, tool_link=tool_link, measurement_kind=kind,
                    joint_names=joint_names, rows=rows)


def _read_cell_json(root: Path) -> dict[str, Any]:
    path = root / "cell.json"
    if not path.is_file():
        raise CellError(f"not found in {str(root)!r}: is this a robocal cell directory?", file="cell.json")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CellError(f"cannot be read as JSON ({exc})", file="cell.json") from exc
    if not isinstance(meta, dict):
        raise CellError("must hold a JSON object", file="cell.json")
    if meta.get("format") != CELL_FORMAT:
        raise CellError(f'"format" is {meta.get("format")!r}, expected {CELL_FORMAT!r}', file="cell.json")
    return meta


def _load_urdf(path: Path, name: str) -> yourdfpy.URDF:
    import yourdfpy

    if not path.is_file():
        raise CellError("not found (cell.json robot.urdf names it)", file=name)
    # yourdfpy reports malformed XML with assorted exception types and stray prints: check the XML first.
    try:
        tag = ET.parse(path).getroot().tag
    except (OSError, ET.ParseError) as exc:
        raise CellError(f"is not readable XML ({exc})", file=name) from exc
    if tag != "robot":
        raise CellError(f"root element is <{tag}>, expected <robot>", file=name)
    try:
        return yourdfpy.URDF.load(
            str(path), filename_handler=functools.partial(yourdfpy.filename_handler_magic, dir=str(path.parent)))
    except Exception as exc:  # yourdfpy raises KeyError, TypeError, ValueError... for malformed URDFs
        raise CellError(f"is not a valid URDF ({type(exc).__name__}: {exc})", file=name) from exc


def _read_measurements(path: Path, joint_names: Sequence[str], joint_scale: np.ndarray, kind: str,
                       length_to_m: float) -> tuple[MeasurementRow, ...]:
    file = path.name
    if not path.is_file():
        raise CellError("not found (a cell needs one row per robot configuration)", file=file)
    measured = {"pose": POSE_COLUMNS, "position": POSITION_COLUMNS}.get(kind, ())
    rows: list[MeasurementRow] = []
    seen: set[str] = set()
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            header = reader.fieldnames or []
            missing = [c for c in ("id", *joint_names, *measured) if c not in header]
            if missing:
                raise CellError(f"missing columns {', '.join(missing)} (header: {', '.join(header)})", file=file)
            for i, rec in enumerate(reader, start=1):
                row_id = (rec["id"] or "").strip()
                if not row_id:
                    raise CellError("empty id", file=file, row=i, column="id")
                if row_id in seen:
                    raise CellError(f"duplicate id {row_id!r}", file=file, row=i, column="id")
                seen.add(row_id)
                split = (rec.get("split") or "").strip() or "calibration"
                if split not in SPLITS:
                    raise CellError(f"split {split!r} is not one of {', '.join(SPLITS)}", file=file, row=i,
                                    column="split")
                q = np.array([_number(rec, c, file, i) for c in joint_names]) * joint_scale
                values = [(rec.get(c) or "").strip() for c in measured]
                position = wxyz = None
                if measured and (split != "candidate" or any(values)):
                    position = np.array([_number(rec, c, file, i) for c in POSITION_COLUMNS]) * length_to_m
                if kind == "pose" and position is not None:
                    wxyz = np.array([_number(rec, c, file, i) for c in ("qw", "qx", "qy", "qz")])
                    norm = float(np.linalg.norm(wxyz))
                    if not norm > 1e-9:
                        raise CellError("quaternion qw,qx,qy,qz is zero", file=file, row=i, column="qw")
                    wxyz = wxyz / norm
                rows.append(MeasurementRow(row_id, split, q, position, wxyz))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise CellError(f"cannot be read as CSV ({exc})", file=file) from exc
    return tuple(rows)


def _number(rec: dict[str, str | None], column: str, file: str, row: int) -> float:
    text = (rec.get(column) or "").strip()
    try:
        value = float(text)
    except ValueError:
        raise CellError(f"{text!r} is not a number", file=file, row=row, column=column) from None
    if not math.isfinite(value):
        raise CellError(f"{text!r} is not finite", file=file, row=row, column=column)
    return value


# ----------------------------------------------------------------------------------------------------------
# Panels: each builds its widgets in one GUI folder and keeps its handles private.


class _CellInfoPanel:
    """Markdown summary: cell name, robot, row counts per split."""

    def __init__(self, server: viser.ViserServer, cell: CellView) -> None:
        counts = " | ".join(str(cell.count(s)) for s in SPLITS)
        tool = f" → `{cell.tool_link}`" if cell.tool_link else ""
        with server.gui.add_folder("Cell"):
            self._markdown = server.gui.add_markdown(
                f"**{cell.name}**\n\n"
                f"Robot: `{cell.urdf.robot.name}` ({cell.urdf_path.name}), {len(cell.joint_names)} joints, "
                f"`{cell.base_link}`{tool}\n\n"
                f"Measurement: {cell.measurement_kind}\n\n"
                f"| {' | '.join(SPLITS)} |\n|{'---:|' * len(SPLITS)}\n| {counts} |"
            )


class _RobotPanel:
    """One slider per actuated joint (degrees or millimetres, as the UI shows), driving the nominal robot."""

    def __init__(self, server: viser.ViserServer, cell: CellView, robot: ViserUrdf) -> None:
        self._server = server
        self._robot = robot
        self._lock = threading.RLock()  # slider callbacks fire synchronously inside set_configuration
        limits = robot.get_actuated_joint_limits()
        measured_q = np.array([row.q for row in cell.rows]).reshape(len(cell.rows), len(cell.joint_names))
        self._to_si: list[float] = []
        self._sliders: list[viser.GuiSliderHandle[float]] = []
        with server.gui.add_folder("Robot"):
            for j, name in enumerate(cell.joint_names):
                prismatic = cell.urdf.joint_map[name].type == "prismatic"
                to_si = 1e-3 if prismatic else math.pi / 180.0
                lower, upper = limits[name]
                lower = -1.0 if prismatic and lower is None else -math.pi if lower is None else lower
                upper = 1.0 if prismatic and upper is None else math.pi if upper is None else upper
                if measured_q.shape[0]:  # widen so that every measured configuration can be shown
                    lower, upper = min(lower, measured_q[:, j].min()), max(upper, measured_q[:, j].max())
                initial = min(max(0.0, lower), upper)
                slider = server.gui.add_slider(
                    f"{name} ({'mm' if prismatic else 'deg'})", min=round(lower / to_si, 1),
                    max=round(upper / to_si, 1), step=0.1, initial_value=round(initial / to_si, 1))
                slider.on_update(lambda _: self._apply())
                self._to_si.append(to_si)
                self._sliders.append(slider)
        self._apply()

    def configuration(self) -> np.ndarray:
        """Current joint values in SI units (rad, m)."""
        return np.array([s.value * k for s, k in zip(self._sliders, self._to_si, strict=True)])

    def set_configuration(self, q: np.ndarray) -> None:
        """Move the sliders (and so the robot) to joint values `q` in SI units."""
        with self._lock, self._server.atomic():
            for slider, k, value in zip(self._sliders, self._to_si, q, strict=True):
                slider.value = float(np.clip(value / k, slider.min, slider.max))
            self._apply()

    def _apply(self) -> None:
        with self._lock:
            self._robot.update_cfg(self.configuration())


class _MeasurementsPanel:
    """Measured poses as batched axes per split, and a "Pose" dropdown that drives the robot to a row."""

    _NONE = "(none)"

    def __init__(self, server: viser.ViserServer, cell: CellView, robot_panel: _RobotPanel,
                 axes_length: float) -> None:
        self._server = server
        self._robot_panel = robot_panel
        self._rows = {f"{row.id} ({row.split})": row for row in cell.rows}
        for split, color in SPLIT_COLORS.items():
            rows = [r for r in cell.rows if r.split == split and r.position_m is not None]
            if not rows:
                continue
            positions = np.array([r.position_m for r in rows])
            server.scene.add_point_cloud(f"/world/measured/{split}_points", positions, color,
                                         point_size=axes_length * 0.2, point_shape="circle")
            if rows[0].wxyz is not None:
                server.scene.add_batched_axes(f"/world/measured/{split}", np.array([r.wxyz for r in rows]),
                                              positions, axes_length=axes_length, axes_radius=axes_length * 0.06)
        self._selected = server.scene.add_frame("/world/measured/selected", axes_length=axes_length * 1.8,
                                                axes_radius=axes_length * 0.1, origin_radius=axes_length * 0.3,
                                                origin_color=(255, 0, 200),
                                                visible=False)
        with server.gui.add_folder("Measurements"):
            server.gui.add_markdown("Origins: blue = calibration, green = verification; "
                                    "magenta = the selected row.")
            self._pose = server.gui.add_dropdown("Pose", (self._NONE, *self._rows), initial_value=self._NONE,
                                                 hint="drive the robot to this row's joint configuration")
        self._pose.on_update(lambda _: self._select(self._pose.value))

    def _select(self, label: str) -> None:
        row = self._rows.get(label)
        if row is None:
            self._selected.visible = False
            return
        with self._server.atomic():
            self._robot_panel.set_configuration(row.q)
            if row.position_m is not None:
                self._selected.position = row.position_m
                self._selected.wxyz = row.wxyz if row.wxyz is not None else (1.0, 0.0, 0.0, 0.0)
            self._selected.visible = row.position_m is not None


# ----------------------------------------------------------------------------------------------------------
# The server.


class Workbench:
    """A running viser server showing one cell. Create it with :func:`start_viewer`; stop it with `.stop()`."""

    def __init__(self, cell_dir: str | Path, host: str = "127.0.0.1", port: int = 8080) -> None:
        cell = read_cell(cell_dir)  # fail before binding a port
        import viser
        from viser.extras import ViserUrdf

        self.cell = cell
        self.host = host
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner; callers print `.url` themselves
            self._server = viser.ViserServer(host=host, port=port, verbose=False)
        try:
            server = self._server
            server.gui.configure_theme(show_share_button=False)  # the share tunnel needs the internet
            extent = self._scene_extent(cell)
            size = self._robot_size(cell)  # markers scale with the robot, the grid with the whole scene
            server.scene.add_frame("/world", axes_length=0.3 * size, axes_radius=0.012 * size)
            server.scene.add_grid("/world/grid", width=2 * extent, height=2 * extent,
                                  cell_size=extent / 10, section_size=extent / 2)
            robot = ViserUrdf(server, cell.urdf, root_node_name="/world/robot_nominal")
            _CellInfoPanel(server, cell)
            self._robot_panel = _RobotPanel(server, cell, robot)
            self._measurements_panel = _MeasurementsPanel(server, cell, self._robot_panel,
                                                          axes_length=0.1 * size)
            self._frame_camera(cell, extent)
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
    def _points_of_interest(cell: CellView) -> np.ndarray:
        """The world origin, the corners of the robot's bounding box at zero configuration, the measured positions."""
        lo, hi = np.asarray(cell.urdf.scene.bounds, dtype=float)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        measured = [row.position_m for row in cell.rows if row.position_m is not None]
        return np.vstack([np.zeros(3), corners, *measured])

    @staticmethod
    def _robot_size(cell: CellView) -> float:
        """Diagonal of the robot's bounding box at zero configuration (m)."""
        lo, hi = np.asarray(cell.urdf.scene.bounds, dtype=float)
        return max(float(np.linalg.norm(hi - lo)), 0.05)

    def _scene_extent(self, cell: CellView) -> float:
        points = self._points_of_interest(cell)
        return max(float(np.linalg.norm(points, axis=1).max()), 0.1)

    def _frame_camera(self, cell: CellView, extent: float) -> None:
        points = self._points_of_interest(cell)
        center = 0.5 * (points.min(axis=0) + points.max(axis=0))
        radius = max(float(np.linalg.norm(points - center, axis=1).max()), 0.05)
        direction = np.array([1.0, -0.8, 0.7]) / np.linalg.norm([1.0, -0.8, 0.7])  # from the front right, above
        self._server.initial_camera.look_at = tuple(center)
        self._server.initial_camera.position = tuple(center + 2.0 * radius * direction)
        self._server.initial_camera.near = 0.01 * extent


def start_viewer(cell_dir: str | Path, host: str = "127.0.0.1", port: int = 8080) -> Workbench:
    """Read the cell at `cell_dir` and serve its workbench page; raise CellError on bad input."""
    return Workbench(cell_dir, host=host, port=port)
