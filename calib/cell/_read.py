"""Reading and validating a cell directory: cell.json, the robot file and measurements.csv
(:func:`load_cell`, :func:`read_measurements_csv`). Every problem raises :class:`calib.errors.CellError`
naming the file, the 1-based data row (the header is row 0) and the column."""

from __future__ import annotations

import copy
import csv
import io
import logging
import math
import os
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np

from calib.cell._cell import Cell
from calib.cell._files import cell_file, check_robot, model_from_text, read_json_object, read_text, robot_file
from calib.cell._format import (
    CAMERA_JSON,
    CELL_FORMAT,
    CELL_JSON,
    COVARIANCE_COMPONENTS,
    KINDS,
    MAX_ANGLE_RAD,
    MAX_LENGTH_M,
    MAX_WEIGHT,
    MEASUREMENT_COLUMNS,
    MEASUREMENTS_CSV,
    QUATERNION_COLUMNS,
    QUATERNION_NORM_TOL,
    QUATERNION_RENORMALISE_TOL,
    SPLITS,
    TRUTH_JSON,
    AngleUnit,
    Array,
    Kind,
    LengthUnit,
    check_accuracy_target,
    check_noise,
    covariance_columns,
    covariance_scale,
    measurement_columns,
    to_si,
    tool_points_from_config,
    units_of,
)
from calib.errors import CellError
from calib.io import check_comma_separated, check_magnitude, field_count_message, parse_number
from calib.models import Joint

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Measurements:
    """The parsed rows of measurements.csv, SI units; see :class:`Cell` for the meaning and shapes."""

    ids: tuple[str, ...]
    splits: tuple[str, ...]
    q: Array
    positions: Array
    quaternions: Array | None
    weights: Array
    images: tuple[str, ...] | None
    extra_columns: dict[str, tuple[str, ...]]
    points: Array | None = None
    covariances: Array | None = None


def read_measurements_csv(path: str | os.PathLike[str], *, joints: Sequence[Joint], kind: Kind,
                          length_unit: LengthUnit = "m", angle_unit: AngleUnit = "rad",
                          other_columns: Collection[str] = (), root: str | os.PathLike[str] | None = None,
                          label: str | None = None, n_points: int = 0) -> Measurements:
    """Read and validate a measurements CSV, converting to SI.

    Args:
        path: the CSV file.
        joints: the chain's joints, whose names are the joint columns (required) and whose kinds pick
            the unit of each reading (revolute: `angle_unit`, prismatic: `length_unit`).
        kind: the measurement kind, which fixes the measurement columns.
        length_unit: unit of x, y, z and of prismatic readings in the file.
        angle_unit: unit of revolute readings in the file.
        other_columns: further allowed columns kept verbatim (the robot's joints outside the chain).
        root: directory that image paths are relative to (image cells); default the CSV's directory.
        label: the file name used in error messages; default the file name.

    Raises:
        CellError: naming the file, the 1-based data row and the column, and what to do.
    """
    p = Path(path)
    label = label or p.name
    text = read_text(p, label)
    root_dir = Path(root) if root is not None else p.parent
    records = list(csv.reader(io.StringIO(text, newline="")))
    if not records or all(not "".join(r).strip() for r in records):
        raise CellError("is empty; it needs a header line such as id,split,<joint names>,x,y,z,... and one line "
                        "per configuration", file=label)
    header = [h.strip() for h in records[0]]
    check_comma_separated(header, label)
    joint_names = [j.name for j in joints]
    meas_cols = measurement_columns(kind, n_points)
    expected = ",".join(["id", "split", *joint_names, *meas_cols])
    seen: set[str] = set()
    for name in header:
        if not name:
            raise CellError(f"a header field is empty; name every column (expected {expected})",
                            file=label, row=0, column=name)
        if name in seen:
            raise CellError("the column appears twice in the header; keep one", file=label, row=0, column=name)
        seen.add(name)
    missing = [c for c in ("id", *joint_names, *meas_cols) if c not in seen]
    if missing:
        raise CellError(f"missing column(s) {', '.join(missing)} for a {kind} cell; the header should read "
                        f"{expected}", file=label, row=0, column=missing[0])
    other_meas = {c for k, cols in MEASUREMENT_COLUMNS.items() if k != kind for c in cols} - set(meas_cols)
    cov_cols = _covariance_header(header, kind, label)
    extra: list[str] = []
    for name in header:
        if name in ("id", "split", "weight", *joint_names, *meas_cols, *cov_cols):
            continue
        if name.startswith("note") or name in other_columns or (kind == "image" and name == "image2"):
            extra.append(name)  # image2: a stereo rig's second images, kept verbatim for calib.camera to read
        elif name in other_meas:
            raise CellError(f"is a measurement column of another kind, but this cell's measurement kind is "
                            f"{kind!r}; remove the column or change measurement.kind in cell.json",
                            file=label, row=0, column=name)
        else:
            raise CellError(f"unknown joint {name!r}: the robot's joints are {', '.join(joint_names)}; rename the "
                            "column to one of them, or start its name with 'note' to keep it as a comment",
                            file=label, row=0, column=name)
    col = {name: i for i, name in enumerate(header)}

    # The largest plausible value of each numeric column, in the file's units.
    length_limit = (MAX_LENGTH_M * 1000.0 if length_unit == "mm" else MAX_LENGTH_M, length_unit)
    angle_limit = (float(np.rad2deg(MAX_ANGLE_RAD)) if angle_unit == "deg" else MAX_ANGLE_RAD, angle_unit)
    limits = {j.name: length_limit if j.kind == "prismatic" else angle_limit for j in joints} | {"x": length_limit}
    renormalised: list[tuple[str, float]] = []
    ids: list[str] = []
    first_row: dict[str, int] = {}
    splits: list[str] = []
    q_rows: list[list[float]] = []
    meas_rows: list[list[float]] = []
    weights: list[float] = []
    images: list[str] = []
    cov_rows: list[list[float] | None] = []
    extras: dict[str, list[str]] = {name: [] for name in extra}
    for row, record in enumerate(records[1:], start=1):
        if not "".join(record).strip():
            continue  # blank lines (a trailing newline, spacing) carry nothing
        if len(record) != len(header):
            raise CellError(field_count_message(record, len(header)), file=label, row=row)
        fields = {name: record[i].strip() for name, i in col.items()}
        rid = fields["id"]
        if not rid:
            raise CellError("id is empty; give every row a unique id", file=label, row=row, column="id")
        if rid in first_row:
            raise CellError(f"duplicate id {rid!r} (first used in row {first_row[rid]}); ids must be unique",
                            file=label, row=row, column="id")
        first_row[rid] = row
        split = fields.get("split", "") or "calibration"
        if split not in SPLITS:
            raise CellError(f"split {split!r} is not one of {', '.join(SPLITS)} (empty means calibration)",
                            file=label, row=row, column="split")
        qs: list[float] = []
        for name in joint_names:
            if not fields[name]:
                raise CellError("joint reading is empty; every row, candidates included, needs all joint "
                                "readings", file=label, row=row, column=name)
            value = parse_number(fields[name], label, row, name)
            check_magnitude(value, *limits[name], label, row, name)
            qs.append(value)
        values = [fields[c] for c in meas_cols]
        filled = [bool(v) for v in values]
        if split == "candidate" and not any(filled):
            meas = [math.nan] * len(meas_cols)
            image = ""
        else:
            if not all(filled):
                empty = meas_cols[filled.index(False)]
                hint = ("fill all of them or leave them all empty" if split == "candidate"
                        else "fill it, or set split to candidate if this configuration has not been measured yet")
                raise CellError(f"measurement value is empty in a {split} row; {hint}",
                                file=label, row=row, column=empty)
            if kind == "image":
                image = values[0]
                _check_image(image, root_dir, label, row)
                meas = []
            else:
                image = ""
                meas = [parse_number(v, label, row, c) for v, c in zip(values, meas_cols, strict=True)]
                for v, c in zip(meas, meas_cols, strict=True):
                    if c not in QUATERNION_COLUMNS:
                        check_magnitude(v, *limits["x"], label, row, c)
                if kind == "pose":
                    norm = math.sqrt(sum(v * v for v in meas[3:]))
                    if abs(norm - 1.0) > QUATERNION_RENORMALISE_TOL or norm == 0.0:
                        raise CellError(
                            f"quaternion (qw, qx, qy, qz) has norm {norm:.9g}, not 1 (values off by less than "
                            f"{QUATERNION_RENORMALISE_TOL:g} are normalised); check the four values and their "
                            "order (w first)", file=label, row=row, column="qw")
                    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
                        meas[3:] = [v / norm for v in meas[3:]]
                        renormalised.append((rid, norm))
        weight = 1.0
        if fields.get("weight"):
            weight = parse_number(fields["weight"], label, row, "weight")
            if not 0 <= weight <= MAX_WEIGHT:
                raise CellError(f"weight {weight!r} is not between 0 and {MAX_WEIGHT:g}; weights are relative: use 0 "
                                "to ignore the row, 1 for a normal one", file=label, row=row, column="weight")
        cov_rows.append(_covariance_fields(fields, cov_cols, label, row) if cov_cols else None)
        ids.append(rid)
        splits.append(split)
        q_rows.append(qs)
        meas_rows.append(meas)
        weights.append(weight)
        images.append(image)
        for name in extra:
            extras[name].append(record[col[name]])
    if not ids:
        raise CellError("has a header but no data rows; add one line per robot configuration", file=label, row=1)
    if renormalised:
        worst = max(abs(n - 1.0) for _, n in renormalised)
        log.warning("%s: normalised the quaternions of %d row(s) whose norm was off 1 by up to %.2g (rows %s)",
                    label, len(renormalised), worst, ", ".join(rid for rid, _ in renormalised[:10])
                    + (", ..." if len(renormalised) > 10 else ""))

    N = len(ids)
    q_raw = np.array(q_rows, dtype=np.float64).reshape(N, len(joints))
    q = np.column_stack([to_si(q_raw[:, i], length_unit if j.kind == "prismatic" else angle_unit)
                         for i, j in enumerate(joints)]) if joints else q_raw
    if kind == "image":
        positions = np.full((N, 3), np.nan)
        quaternions = None
    else:
        M = np.array(meas_rows, dtype=np.float64).reshape(N, len(meas_cols))
        positions = to_si(M[:, :3], length_unit)
        quaternions = M[:, 3:7] if kind == "pose" else None
    points = to_si(np.array(meas_rows, dtype=np.float64).reshape(N, n_points, 3), length_unit) \
        if kind == "points" else None
    covariances = _covariances(cov_rows, splits, kind, length_unit, angle_unit, label) if cov_cols else None
    return Measurements(ids=tuple(ids), splits=tuple(splits), q=q, positions=positions, quaternions=quaternions,
                        weights=np.array(weights), images=tuple(images) if kind == "image" else None,
                        extra_columns={k: tuple(v) for k, v in extras.items()}, points=points,
                        covariances=covariances)


def _covariance_header(header: Sequence[str], kind: str, label: str) -> tuple[str, ...]:
    """The covariance columns of the header: none, or every one of the kind's (in the kind's order)."""
    given = [h for h in header if h.startswith("cov_")]
    if not given:
        return ()
    expected = covariance_columns(kind)
    if not expected:
        raise CellError(f"per-row covariance columns are for pose and position cells; this cell measures {kind}",
                        file=label, row=0, column=given[0])
    unknown = [h for h in given if h not in expected]
    if unknown:
        raise CellError(f"is not a covariance column of a {kind} cell; they are cov_<a>_<b> for a, b in "
                        f"{', '.join(COVARIANCE_COMPONENTS[kind])} (a before b)", file=label, row=0, column=unknown[0])
    missing = [c for c in expected if c not in given]
    if missing:
        raise CellError(f"the per-row covariance needs all {len(expected)} columns of its upper triangle; missing "
                        f"{', '.join(missing[:4])}{' ...' if len(missing) > 4 else ''}", file=label, row=0,
                        column=missing[0])
    return expected


def _covariance_fields(fields: dict[str, str], cov_cols: Sequence[str], label: str, row: int) -> list[float] | None:
    values = [fields[c] for c in cov_cols]
    if not any(values):
        return None
    if not all(values):
        raise CellError("covariance value is empty; fill the row's whole covariance or leave it all empty",
                        file=label, row=row, column=cov_cols[[bool(v) for v in values].index(False)])
    return [parse_number(v, label, row, c) for v, c in zip(values, cov_cols, strict=True)]


def _covariances(cov_rows: list[list[float] | None], splits: Sequence[str], kind: str, length_unit: str,
                 angle_unit: str, label: str) -> Array:
    """(N, m, m) SI covariances from the rows' upper triangles; NaN for rows without one (candidates)."""
    m = len(COVARIANCE_COMPONENTS[kind])
    scale = covariance_scale(kind, length_unit, angle_unit)
    upper = np.triu_indices(m)
    out = np.full((len(cov_rows), m, m), np.nan)
    for r, (values, split) in enumerate(zip(cov_rows, splits, strict=True), start=1):
        if values is None:
            if split != "candidate":
                raise CellError("a measured row without its covariance, in a file that gives covariances; give "
                                "every measured row one, or remove the cov_ columns", file=label, row=r,
                                column=covariance_columns(kind)[0])
            continue
        C = np.zeros((m, m))
        C[upper] = values
        C = (C + C.T - np.diag(np.diag(C))) * scale
        try:
            np.linalg.cholesky(C)
        except np.linalg.LinAlgError:
            raise CellError("the row's covariance is not positive definite (a variance is zero or negative, or a "
                            "correlation exceeds 1); check the cov_ values", file=label, row=r,
                            column=covariance_columns(kind)[0]) from None
        out[r - 1] = C
    return out


def _check_image(image: str, root: Path, label: str, row: int) -> None:
    try:
        cell_file(root, image, image)
    except CellError as exc:
        raise CellError(f"image {exc}; such as images/0001.png", file=label, row=row, column="image") from None
    if not (root / image).is_file():
        raise CellError(f"image file {image!r} not found in the cell directory; copy it there or fix the path",
                        file=label, row=row, column="image")


def load_cell(path: str | os.PathLike[str]) -> Cell:
    """Load and validate a cell directory (or its cell.json).

    Joint readings outside the robot's limits are accepted here; see :func:`joints_outside_limits`.

    Raises:
        CellError: naming the file (relative to the cell), the 1-based data row and the column of the
            first problem found, and what to do about it.
    """
    directory = Path(path)
    if directory.name == CELL_JSON and directory.is_file():
        directory = directory.parent
    if not directory.is_dir():
        raise CellError("cell directory not found; give the path of a directory holding cell.json and "
                        "measurements.csv", file=str(directory))
    config = read_json_object(cell_file(directory, CELL_JSON, CELL_JSON), CELL_JSON)
    if config.get("format") != CELL_FORMAT:
        raise CellError(f'"format" must be "{CELL_FORMAT}", got {config.get("format")!r}; this is not a '
                        "robocal cell, or it was written by an incompatible version", file=CELL_JSON)
    name = config.get("name", directory.name)
    if not isinstance(name, str):
        raise CellError(f'"name" must be a string, got {name!r}', file=CELL_JSON)
    measurement = config.get("measurement")
    kind = measurement.get("kind") if isinstance(measurement, dict) else None
    if not isinstance(measurement, dict) or kind not in KINDS:
        raise CellError(f'unknown measurement kind {kind!r}; set "measurement": {{"kind": ...}} to one of '
                        f"{', '.join(KINDS)}", file=CELL_JSON)
    length_unit, angle_unit = units_of(config)
    check_noise(measurement)
    check_accuracy_target(config)
    robot = check_robot(config.get("robot"))
    robot_label = robot_file(robot)
    robot_text = read_text(cell_file(directory, robot_label, robot_label), robot_label)
    model, other_joints = model_from_text(robot, robot_text, robot_label)

    n_points = tool_points_from_config(config).shape[0] if kind == "points" else 0
    csv_path = cell_file(directory, MEASUREMENTS_CSV, MEASUREMENTS_CSV)
    m = read_measurements_csv(csv_path, joints=model.joints, kind=cast(Kind, kind),
                              length_unit=cast(LengthUnit, length_unit), angle_unit=cast(AngleUnit, angle_unit),
                              other_columns=other_joints, root=directory, label=MEASUREMENTS_CSV, n_points=n_points)
    truth, camera = (read_json_object(cell_file(directory, name, name), name) if (directory / name).exists() else None
                     for name in (TRUTH_JSON, CAMERA_JSON))
    cell = Cell(path=directory, name=name, robot=copy.deepcopy(robot), kind=cast(Kind, kind),
                joint_names=model.joint_names, joint_limits=model.joint_limits, ids=m.ids, splits=m.splits, q=m.q,
                positions=m.positions, quaternions=m.quaternions, weights=m.weights, config=config, truth=truth,
                joint_kinds=tuple(j.kind for j in model.joints), images=m.images, extra_columns=m.extra_columns,
                robot_text=robot_text, camera=camera, points=m.points, covariances=m.covariances)
    cell.__dict__["_model"] = model
    return cell
