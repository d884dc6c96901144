"""Measuring an image cell (DESIGN.md 4a): every row's image to the board's pose, the equivalent pose cell.

`measurement.mount` says which frame is the world and which is measured:

- "hand": the camera rides on the flange and the board is fixed. The world frame is the board's and the
  measured (tool) frame the camera's: a row's pose is T_board_camera, the inverse of the camera's view.
- "fixed": the board rides on the flange and a stationary camera watches it. The world frame is the
  camera's and the measured frame the board's: a row's pose is T_camera_board.

Each pose keeps its covariance (calib.camera._pose, from the corner noise), so the pose cell has the
per-row cov_ columns and identification whitens each row by its own. A row whose board is not found, or
whose points do not fix a pose, is reported and left out of the pose cell; candidate rows (no image yet)
stay candidates. An image of another size than camera.json's refuses the whole cell (it is not from that
camera, or it was resized).
"""

from __future__ import annotations

import copy
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.camera._board import Board, read_board
from calib.camera._detect import detect
from calib.camera._io import CameraFile, read_camera_json
from calib.camera._pose import MIN_SIGMA_PX, PoseEstimate, board_pose
from calib.cell import Cell
from calib.errors import CalibrationError, CellError

Array = npt.NDArray[np.float64]

#: With fewer points than this, a view's own residuals say little about its corner noise (a marker's 4
#: corners leave 2 degrees of freedom): the camera calibration's RMS is used instead.
MIN_POINTS_FOR_OWN_NOISE = 12
MOUNTS = ("hand", "fixed")


class MeasurementError(CalibrationError):
    """An image cell cannot be measured (its camera, board or mount is missing or wrong, or no row measures)."""


@dataclass(frozen=True)
class RowMeasurement:
    """What measuring one row gave.

    Attributes:
        id, split: the row.
        status: the detection's status ("found", "partial", "not found", ...), or "no pose" when the points
            found do not fix one.
        message: in plain words.
        n_points: points used.
        rms_px: reprojection RMS of the pose, px (NaN when not measured).
        position_std_m, orientation_std_rad: the RMS per-axis standard deviation of the measured pose (NaN
            when not measured).
    """

    id: str
    split: str
    status: str
    message: str
    n_points: int = 0
    rms_px: float = float("nan")
    position_std_m: float = float("nan")
    orientation_std_rad: float = float("nan")

    @property
    def measured(self) -> bool:
        return np.isfinite(self.rms_px)


@dataclass(frozen=True, eq=False)
class MeasuredCell:
    """The pose cell an image cell measures to, and how each row went."""

    cell: Cell
    rows: tuple[RowMeasurement, ...]
    mount: str

    @property
    def failed(self) -> tuple[RowMeasurement, ...]:
        return tuple(r for r in self.rows if not r.measured)


def image_cell_setup(cell: Cell) -> tuple[CameraFile, Board, str]:
    """The camera, board and mount an image cell's cell.json names (measurement.camera, .board, .mount).

    Raises:
        MeasurementError / CellError: not an image cell, a missing key or file, an unknown mount.
    """
    if cell.kind != "image":
        raise MeasurementError(f"this cell measures {cell.kind}s, not board images: there is nothing to measure")
    if cell.path is None:
        raise MeasurementError("the image cell has no directory to read its images from; save it first")
    spec = cell.config.get("measurement") or {}
    mount = spec.get("mount")
    if mount not in MOUNTS:
        raise CellError(f'measurement.mount must be "hand" (camera on the flange, board fixed) or "fixed" (board on '
                        f"the flange, camera fixed), got {mount!r}", file="cell.json")
    files = {}
    for key, default in (("camera", "camera.json"), ("board", "board.json")):
        name = spec.get(key, default)
        if not isinstance(name, str) or not name:
            raise CellError(f"measurement.{key} must name a file in the cell directory, such as {default!r}",
                            file="cell.json")
        files[key] = cell.path / name
    return read_camera_json(files["camera"]), read_board(files["board"]), str(mount)


def measure_image_cell(cell: Cell, *, progress: Callable[[int, int, RowMeasurement], None] | None = None,
                       cancel: threading.Event | None = None) -> MeasuredCell:
    """Detect the board in every measured row's image and write the equivalent pose cell (in memory).

    Args:
        cell: an image cell (measurement.kind "image").
        progress: called after each row with (done, total, that row's outcome).
        cancel: set it to stop; what was measured so far is discarded (MeasurementError).

    Raises:
        MeasurementError: see image_cell_setup; an image of another size than the camera's; no row measured;
            cancelled.
    """
    camera_file, board, mount = image_cell_setup(cell)
    camera = camera_file.camera
    assert cell.path is not None and cell.images is not None
    import cv2

    todo = [r for r in range(len(cell)) if cell.splits[r] != "candidate"]
    poses: dict[int, PoseEstimate] = {}
    outcomes: list[RowMeasurement] = []
    for done, r in enumerate(todo, start=1):
        if cancel is not None and cancel.is_set():
            raise MeasurementError("measuring was cancelled; nothing was written")
        rid, split = cell.ids[r], cell.splits[r]
        image = cv2.imread(str(cell.path / cell.images[r]), cv2.IMREAD_UNCHANGED)
        if image is None:
            outcome = RowMeasurement(rid, split, "unreadable", f"{cell.images[r]} is not an image OpenCV can read")
        elif (image.shape[1], image.shape[0]) != tuple(camera.image_size_px):
            outcome = RowMeasurement(rid, split, "wrong size", f"{cell.images[r]} is {image.shape[1]}x"
                                     f"{image.shape[0]} px; the camera was calibrated at {camera.image_size_px[0]}x"
                                     f"{camera.image_size_px[1]}")
        else:
            det = detect(image, board, name=cell.images[r])
            if not det.usable:
                outcome = RowMeasurement(rid, split, det.status, det.message)
            else:
                sigma = None if len(det.image_points) >= MIN_POINTS_FOR_OWN_NOISE else \
                    max(camera_file.rms_px or MIN_SIGMA_PX, MIN_SIGMA_PX)
                try:
                    est = board_pose(det.object_points, det.image_points, camera, sigma_px=sigma)
                except CalibrationError as exc:
                    outcome = RowMeasurement(rid, split, "no pose", str(exc), len(det.image_points))
                else:
                    if mount == "hand":
                        est = est.inverse()
                    poses[r] = est
                    outcome = RowMeasurement(rid, split, det.status, det.message, len(det.image_points), est.rms_px,
                                             float(np.sqrt(np.mean(est.position_std_m**2))),
                                             float(np.sqrt(np.mean(est.orientation_std_rad**2))))
        outcomes.append(outcome)
        if progress is not None:
            progress(done, len(todo), outcome)
    wrong_size = [o for o in outcomes if o.status == "wrong size"]
    if wrong_size:
        # An image of another size is not from the calibrated camera (or was resized): its pose would be wrong.
        raise MeasurementError(f"{len(wrong_size)} of the {len(todo)} images are not of the size camera.json was "
                               f"calibrated at ({wrong_size[0].message}); give the camera.json of the camera that "
                               "took them, or retake them at that size")
    if not poses:
        worst = "; ".join(f"{o.id}: {o.message}" for o in outcomes[:3])
        raise MeasurementError(f"the board was measured in none of the {len(todo)} images ({worst}); check board.json "
                               "against the printed board and camera.json against the camera")
    return MeasuredCell(_pose_cell(cell, poses, mount), tuple(outcomes), mount)


def _pose_cell(cell: Cell, poses: dict[int, PoseEstimate], mount: str) -> Cell:
    keep = [r for r in range(len(cell)) if r in poses or cell.splits[r] == "candidate"]
    N = len(keep)
    positions = np.full((N, 3), np.nan)
    quaternions = np.full((N, 4), np.nan)
    covariances = np.full((N, 6, 6), np.nan)
    for k, r in enumerate(keep):
        if r in poses:
            positions[k] = poses[r].T[:3, 3]
            quaternions[k] = se3.quat_from_matrix(poses[r].T[:3, :3])
            covariances[k] = poses[r].covariance
    config: dict[str, Any] = copy.deepcopy(cell.config)
    source = config.get("measurement") or {}
    config["measurement"] = {"kind": "pose", "measured_from": {
        "image_cell": cell.name, "mount": mount, "camera": source.get("camera", "camera.json"),
        "board": source.get("board", "board.json"),
        "world": "board" if mount == "hand" else "camera", "measured_frame": "camera" if mount == "hand" else "board"}}
    config["units"] = {"length": "m", "angle": "rad"}
    config["name"] = f"{cell.name} (measured)"
    return Cell(path=None, name=config["name"], robot=copy.deepcopy(cell.robot), kind="pose",
                joint_names=cell.joint_names, joint_limits=cell.joint_limits,
                ids=tuple(cell.ids[r] for r in keep), splits=tuple(cell.splits[r] for r in keep),
                q=cell.q[keep], positions=positions, quaternions=quaternions, weights=cell.weights[keep],
                config=config, truth=copy.deepcopy(cell.truth), joint_kinds=cell.joint_kinds,
                extra_columns={k: tuple(v[r] for r in keep) for k, v in cell.extra_columns.items()},
                robot_text=cell.robot_text, camera=copy.deepcopy(cell.camera), covariances=covariances)


def write_measured_cell(measured: MeasuredCell, out: str | Path) -> Cell:
    """Save the pose cell of `measured` to the directory `out` (calib.cell.save_cell)."""
    from calib.cell import save_cell

    return save_cell(measured.cell, out)
