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

A stereo rig (camera.json with `camera2` and `T_camera_camera2`, measurements.csv with an `image2` column
beside `image`) measures each row from both images (calib.camera.stereo_board_pose, on the points both
cameras see). "The camera" of the mount is the first camera: its frame is the world ("fixed") or the
measured frame ("hand"). A row whose board only one camera finds is measured by that camera alone (the
second camera's pose carried into the first's frame by T_camera_camera2, taken as exact), and its message
says so.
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
from calib.camera._detect import Detection, detect
from calib.camera._io import CameraFile, read_camera_json
from calib.camera._model import Camera, CameraError
from calib.camera._pose import MIN_SIGMA_PX, PoseEstimate, board_pose, stereo_board_pose
from calib.cell import Cell
from calib.cell._files import cell_file
from calib.errors import CalibrationError, CellError

Array = npt.NDArray[np.float64]

#: With fewer points than this, a view's own residuals say little about its corner noise (a marker's 4
#: corners leave 2 degrees of freedom): the camera calibration's RMS is used instead.
MIN_POINTS_FOR_OWN_NOISE = 12
MOUNTS = ("hand", "fixed")
#: measurements.csv's column of the second camera's images (a stereo rig, DESIGN.md 4a).
IMAGE2_COLUMN = "image2"
#: A stereo pose needs this many points seen by both cameras; with fewer, the camera that sees more measures.
MIN_STEREO_POINTS = 4


class MeasurementError(CameraError):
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
        cameras: which cameras measured the pose: "1", "2" (a stereo rig's second camera alone) or "1+2" (the
            stereo pair); "" when not measured.
    """

    id: str
    split: str
    status: str
    message: str
    n_points: int = 0
    rms_px: float = float("nan")
    position_std_m: float = float("nan")
    orientation_std_rad: float = float("nan")
    cameras: str = "1"

    @property
    def measured(self) -> bool:
        return np.isfinite(self.rms_px)


@dataclass(frozen=True, eq=False)
class MeasuredCell:
    """The pose cell an image cell measures to, how each row went, and whether a stereo rig measured it."""

    cell: Cell
    rows: tuple[RowMeasurement, ...]
    mount: str
    stereo: bool = False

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
    assert cell.path is not None and cell.images is not None
    images2 = _second_images(cell, camera_file)
    todo = [r for r in range(len(cell)) if cell.splits[r] != "candidate"]
    poses: dict[int, PoseEstimate] = {}
    outcomes: list[RowMeasurement] = []
    for done, r in enumerate(todo, start=1):
        if cancel is not None and cancel.is_set():
            raise MeasurementError("measuring was cancelled; nothing was written")
        outcome, est = _measure_row(cell, r, images2[r] if images2 else "", camera_file, board)
        if est is not None:
            poses[r] = est.inverse() if mount == "hand" else est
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
    return MeasuredCell(_pose_cell(cell, poses, mount), tuple(outcomes), mount, images2 is not None)


def _second_images(cell: Cell, camera_file: CameraFile) -> tuple[str, ...] | None:
    """The `image2` column of a stereo image cell, or None for one camera.

    Raises:
        MeasurementError: an `image2` column without a second camera in camera.json.
    """
    images2 = cell.extra_columns.get(IMAGE2_COLUMN)
    if images2 is None or not any(images2):
        return None
    if camera_file.camera2 is None:
        raise MeasurementError("measurements.csv has an image2 column (a second camera's images) but camera.json "
                               "holds one camera; give the stereo rig's camera.json (camera2 and T_camera_camera2, "
                               "robocal camera calibrate on both cameras) or remove the column")
    assert cell.path is not None
    for r, name in enumerate(images2):
        if name:
            cell_file(cell.path, name, f"measurements.csv, row {r + 1}, column {IMAGE2_COLUMN}")
    return images2


def _read_and_detect(cell: Cell, name: str, camera: Camera, board: Board) -> tuple[str, str, Detection | None]:
    """(status, message, detection) of one image of a row; the detection is None when the image is unusable."""
    import cv2

    assert cell.path is not None
    image = cv2.imread(str(cell.path / name), cv2.IMREAD_UNCHANGED) if (cell.path / name).is_file() else None
    if image is None:
        return "unreadable", f"{name} is missing or not an image OpenCV can read", None
    w, h = camera.image_size_px
    if (image.shape[1], image.shape[0]) != (w, h):
        return "wrong size", f"{name} is {image.shape[1]}x{image.shape[0]} px; the camera was calibrated at {w}x{h}", \
            None
    det = detect(image, board, name=name)
    return det.status, det.message, det if det.usable else None


def _measure_row(cell: Cell, r: int, image2: str, camera_file: CameraFile,
                 board: Board) -> tuple[RowMeasurement, PoseEstimate | None]:
    """One row: its image (and its second camera's, `image2`, or "") to T_camera_board in the first camera's
    frame. With both cameras' detections the pose is the stereo pair's (on the points both see); with one, that
    camera's alone (the second camera's carried into the first's frame by T_camera_camera2), and the message
    says which and why."""
    assert cell.images is not None
    rid, split = cell.ids[r], cell.splits[r]
    cameras = [(cell.images[r], camera_file.camera)]
    if image2:
        assert camera_file.camera2 is not None
        cameras.append((image2, camera_file.camera2))
    seen = [_read_and_detect(cell, name, camera, board) for name, camera in cameras]
    if any(status == "wrong size" for status, _, _ in seen):
        status, message, _ = next(x for x in seen if x[0] == "wrong size")
        return RowMeasurement(rid, split, status, message), None
    dets = [det for _, _, det in seen]
    message = seen[0][1] if len(cameras) == 1 else f"camera 1: {seen[0][1]}; camera 2: {seen[1][1]}"
    used = [k for k, det in enumerate(dets) if det is not None]
    if not used:
        return RowMeasurement(rid, split, seen[0][0], message, cameras=""), None
    d1, d2 = dets[0], dets[-1]
    common = i1 = i2 = np.zeros(0, np.int64)
    if len(used) == 2:
        assert d1 is not None and d2 is not None
        common, i1, i2 = np.intersect1d(d1.ids, d2.ids, return_indices=True)
        if len(common) < MIN_STEREO_POINTS:
            used = [0 if len(d1.ids) >= len(d2.ids) else 1]
            message += f"; the cameras share {len(common)} points"
    if len(cameras) == 2 and len(used) == 1:
        message += f"; the pose is from camera {used[0] + 1} alone"
    try:
        if len(used) == 2:
            assert d1 is not None and d2 is not None
            est = stereo_board_pose(d1.object_points[i1], d1.image_points[i1], d2.image_points[i2],
                                    camera_file.camera, cameras[1][1], _T_camera_camera2(camera_file),
                                    sigma_px=_sigma_px(2 * len(common), camera_file))
            status = "found" if d1.status == d2.status == "found" else "partial"
            n_points, which = len(common), "1+2"
        else:
            k = used[0]
            det = dets[k]
            assert det is not None
            est = board_pose(det.object_points, det.image_points, cameras[k][1],
                             sigma_px=_sigma_px(len(det.image_points), camera_file))
            if k == 1:
                est = est.seen_from(_T_camera_camera2(camera_file))
            n_points, status, which = len(det.image_points), det.status, str(k + 1)
    except CalibrationError as exc:
        return RowMeasurement(rid, split, "no pose", f"{message}; {exc}", cameras=""), None
    return RowMeasurement(rid, split, status, message, n_points, est.rms_px,
                          float(np.sqrt(np.mean(est.position_std_m**2))),
                          float(np.sqrt(np.mean(est.orientation_std_rad**2))), which), est


def _sigma_px(n_points: int, camera_file: CameraFile) -> float | None:
    # A few points' residuals say little about their noise: the calibration's RMS stands in.
    return None if n_points >= MIN_POINTS_FOR_OWN_NOISE else max(camera_file.rms_px or MIN_SIGMA_PX, MIN_SIGMA_PX)


def _T_camera_camera2(camera_file: CameraFile) -> Array:
    assert camera_file.T_camera_camera2 is not None
    return camera_file.T_camera_camera2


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
                extra_columns={k: tuple(v[r] for r in keep) for k, v in cell.extra_columns.items()
                               if k != IMAGE2_COLUMN},
                robot_text=cell.robot_text, camera=copy.deepcopy(cell.camera), covariances=covariances)


def write_measured_cell(measured: MeasuredCell, out: str | Path) -> Cell:
    """Save the pose cell of `measured` to the directory `out` (calib.cell.save_cell)."""
    from calib.cell import save_cell

    return save_cell(measured.cell, out)
