"""Writing a cell directory (:func:`save_cell`), each file atomically, measurements.csv in the cell's
declared units at full float64 precision."""

from __future__ import annotations

import copy
import csv
import io
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from calib.cell._cell import Cell
from calib.cell._files import cell_file, read_bytes, read_text
from calib.cell._format import (
    CAMERA_JSON,
    CELL_FORMAT,
    CELL_JSON,
    MEASUREMENTS_CSV,
    TRUTH_JSON,
    covariance_columns,
    covariance_scale,
    from_si,
    is_inside,
    measurement_columns,
    units_of,
)
from calib.errors import CellError
from calib.io import save_json_atomic, write_bytes_atomic, write_text_atomic


def _fmt(value: float) -> str:
    # repr is the shortest text that reads back to the same double, so the SI round trip is exact.
    return "" if math.isnan(value) else repr(float(value))


def measurements_csv_text(cell: Cell) -> str:
    """measurements.csv for `cell`, in the cell's declared units (floats in repr precision)."""
    length_unit, angle_unit = units_of(cell.config)
    kinds = cell.resolved_joint_kinds()
    q = np.column_stack([from_si(cell.q[:, i], length_unit if k == "prismatic" else angle_unit)
                         for i, k in enumerate(kinds)]) if kinds else cell.q
    positions = from_si(cell.positions, length_unit)
    write_weight = bool(np.any(cell.weights != 1.0))
    n_points = 0 if cell.points is None else cell.points.shape[1]
    meas_cols = measurement_columns(cell.kind, n_points)
    cov_cols = covariance_columns(cell.kind) if cell.covariances is not None else ()
    cov_file = np.zeros((len(cell), 0))
    if cell.covariances is not None:
        upper = np.triu_indices(cell.covariances.shape[1])
        cov_file = (cell.covariances / covariance_scale(cell.kind, length_unit, angle_unit))[:, upper[0], upper[1]]
    header = ["id", "split", *cell.joint_names, *meas_cols, *cov_cols, *(["weight"] if write_weight else []),
              *cell.extra_columns]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    for r in range(len(cell)):
        row = [cell.ids[r], cell.splits[r], *(_fmt(v) for v in q[r])]
        if cell.kind == "image":
            assert cell.images is not None
            row.append(cell.images[r])
        elif cell.points is not None:
            row += [_fmt(v) for v in from_si(cell.points[r], length_unit).reshape(-1)]
        else:
            row += [_fmt(v) for v in positions[r]]
            if cell.quaternions is not None:
                row += [_fmt(v) for v in cell.quaternions[r]]
        if cov_cols:
            row += [_fmt(v) for v in cov_file[r]]
        if write_weight:
            row.append(_fmt(cell.weights[r]))
        row += [vals[r] for vals in cell.extra_columns.values()]
        writer.writerow(row)
    return out.getvalue()


def save_cell(cell: Cell, path: str | os.PathLike[str]) -> Cell:
    """Save `cell` as a cell directory at `path` (created if needed); returns the cell as saved.

    Writes measurements.csv in the cell's declared units, the robot file (robot.urdf or model.json),
    camera.json and truth.json when the cell has them, the images and the board file an image cell
    references (when saving elsewhere), and cell.json last, each atomically. Keys of cell.json this module does not know
    are kept. A robot file referenced from outside the cell directory is copied into it under its base
    name, so the saved cell is self-contained.

    Raises:
        CellError: a file cannot be written, the cell has no rows, or it lacks its robot file.
    """
    directory = Path(path)
    if len(cell) == 0:
        # load_cell rejects a header-only measurements.csv, so refuse to write one.
        raise CellError("the cell has no rows; add at least one configuration before saving", file=str(directory))
    if directory.exists() and not directory.is_dir():
        raise CellError("exists and is not a directory; choose another path for the cell", file=str(directory))
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CellError(f"cannot create the cell directory ({exc.strerror or exc})", file=str(directory)) from exc

    robot = copy.deepcopy(cell.robot)
    key = "urdf" if "urdf" in robot else "model"
    robot_rel = str(robot[key])
    robot_text = cell.robot_text
    if robot_text is None:
        if cell.path is None:
            raise CellError("the cell has no robot file to save; build it with new_cell or load_cell", file=robot_rel)
        robot_text = read_text(cell_file(cell.path, robot_rel, robot_rel), robot_rel)
    if not is_inside(robot_rel):
        robot_rel = Path(robot_rel).name
        robot[key] = robot_rel

    config = copy.deepcopy(cell.config)
    old_measurement = config.get("measurement")
    measurement: dict[str, Any] = dict(old_measurement) if isinstance(old_measurement, dict) else {}
    length_unit, angle_unit = units_of(config)
    units: dict[str, Any] = dict(config.get("units") or {})
    units.update({"length": length_unit, "angle": angle_unit})
    config.update({"format": CELL_FORMAT, "name": cell.name, "robot": robot,
                   "measurement": {**measurement, "kind": cell.kind}, "units": units})
    saved = cell.replace(path=directory, robot=robot, config=config, robot_text=robot_text)

    write_text_atomic(directory / MEASUREMENTS_CSV, measurements_csv_text(saved))
    robot_path = directory / robot_rel
    robot_path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(robot_path, robot_text)
    if cell.images is not None and cell.path is not None and cell.path.resolve() != directory.resolve():
        # a stereo rig's second images (the image2 column) travel with the cell as well
        referenced = {*cell.images, *cell.extra_columns.get("image2", ())}
        # the board the images show, and a camera file cell.json names other than camera.json
        referenced |= {str(measurement[k]) for k in ("board", "camera")
                       if isinstance(measurement.get(k), str) and is_inside(str(measurement[k]))
                       and str(measurement[k]) != CAMERA_JSON}
        for image in sorted(s for s in referenced if s):
            source = cell_file(cell.path, image, image)
            if source.is_file():
                (directory / image).parent.mkdir(parents=True, exist_ok=True)
                write_bytes_atomic(directory / image, read_bytes(source, image))
    if cell.camera is not None:
        save_json_atomic(directory / CAMERA_JSON, cell.camera)
    if cell.truth is not None:
        save_json_atomic(directory / TRUTH_JSON, cell.truth)
    save_json_atomic(directory / CELL_JSON, config)
    return saved
