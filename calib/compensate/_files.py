"""Compensation files (DESIGN.md 4a): targets.csv in, the corrected CSV and its JSON out, and the
compensation setup of a cell's recorded identification.

targets.csv: `id` and the desired tool pose in the cell's world frame `x,y,z,qw,qx,qy,qz` (or `x,y,z`
for a position-only task), in the cell's length unit; optional joint columns named as the cell's
joints (in the cell's units) give each target's start configuration (a taught point, the nominal
solution) and keep its arm branch. The output CSV: `id`, one column per joint, the redefined target
`cx,cy,cz,cqw,cqx,cqy,cqz` in the robot's base frame, `predicted_error_m`, `predicted_error_rad`, `status`;
numbers at full float64 precision (repr), lengths and joints in the cell's units.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from calib import se3
from calib.cell import RESULT_FILE
from calib.cell._format import MAX_LENGTH_M, QUATERNION_RENORMALISE_TOL, from_si, to_si
from calib.compensate._compensate import Compensation, CompensationSetup, Targets, controller_for
from calib.errors import CalibrationError, CellError
from calib.io import check_comma_separated, check_magnitude, field_count_message, parse_number, write_text_atomic
from calib.models import urdf_model_from_model

if TYPE_CHECKING:
    from calib.cell import Cell

POSE_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz")
OUTPUT_POSE_COLUMNS = ("cx", "cy", "cz", "cqw", "cqx", "cqy", "cqz")


def read_targets(path: str | Path, cell: Cell) -> Targets:
    """Targets from a targets.csv in `cell`'s world frame and units.

    Raises:
        CellError: naming the file, row and column of a missing column, a bad number, a bad quaternion or
            a duplicate id.
    """
    label = Path(path).name
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise CellError(f"cannot be read ({exc.strerror or exc}); check the path", file=str(path)) from exc
    reader = csv.reader(io.StringIO(text))
    header = [h.strip() for h in next(reader, [])]
    if not header:
        raise CellError("is empty; write a header line id,x,y,z,qw,qx,qy,qz and one row per target", file=label)
    check_comma_separated(header, label)
    missing = [c for c in ("id", "x", "y", "z") if c not in header]
    if missing:
        raise CellError(f"has no column {', '.join(missing)}; the header needs id,x,y,z and for a full pose "
                        "qw,qx,qy,qz (the desired tool pose in the cell's world frame)", file=label, row=0)
    quat = [c for c in POSE_COLUMNS[3:] if c in header]
    if quat and len(quat) != 4:
        raise CellError(f"has only {', '.join(quat)} of qw,qx,qy,qz; give all four or none (a position-only "
                        "task)", file=label, row=0)
    joints = [j for j in cell.joint_names if j in header]
    if joints and len(joints) != len(cell.joint_names):
        absent = ", ".join(j for j in cell.joint_names if j not in joints)
        raise CellError(f"has joint columns {', '.join(joints)} but not {absent}; give every joint's start reading "
                        "or none", file=label, row=0)
    col = {h: i for i, h in enumerate(header)}
    unit = cell.length_unit
    kinds = cell.resolved_joint_kinds()
    ids: list[str] = []
    Ts: list[np.ndarray] = []
    seeds: list[list[float]] = []
    for row, record in enumerate(reader, start=1):
        if not record or all(not f.strip() for f in record):
            continue
        if len(record) != len(header):
            raise CellError(field_count_message(record, len(header)), file=label, row=row)
        rid = record[col["id"]].strip()
        if not rid:
            raise CellError("has an empty id; give every target a unique id", file=label, row=row, column="id")
        if rid in ids:
            raise CellError(f"repeats id {rid!r}; ids must be unique", file=label, row=row, column="id")

        def num(name: str, record: list[str] = record, row: int = row) -> float:
            return parse_number(record[col[name]].strip(), label, row, name, nan_hint="enter the target's coordinate")

        p = np.array([num(c) for c in "xyz"])
        for c, v in zip("xyz", p, strict=True):
            check_magnitude(v, MAX_LENGTH_M * (1e3 if unit == "mm" else 1.0), unit, label, row, c)
        T = np.eye(4)
        T[:3, 3] = to_si(p, unit)
        if quat:
            qv = np.array([num(c) for c in POSE_COLUMNS[3:]])
            norm = float(np.linalg.norm(qv))
            if not math.isfinite(norm) or abs(norm - 1.0) > QUATERNION_RENORMALISE_TOL:
                raise CellError(f"quaternion (qw, qx, qy, qz) has norm {norm:.9g}, not 1; check the four values "
                                "and their order (w first)", file=label, row=row, column="qw")
            T[:3, :3] = se3.matrix_from_quat(qv / norm)
        if joints:
            seeds.append([float(to_si(np.array(num(j)), cell.angle_unit if k == "revolute" else unit))
                          for j, k in zip(cell.joint_names, kinds, strict=True)])
        ids.append(rid)
        Ts.append(T)
    if not ids:
        raise CellError("has no target rows; add one row per desired tool pose", file=label)
    return Targets(tuple(ids), np.array(Ts), np.full(len(ids), not quat),
                   np.array(seeds) if joints else None)


def write_compensation_csv(path: str | Path, comp: Compensation, cell: Cell) -> None:
    """The output CSV of DESIGN.md 4a, atomically, lengths and joints in the cell's units."""
    kinds = cell.resolved_joint_kinds()
    length, angle = cell.length_unit, cell.angle_unit
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["id", *cell.joint_names, *OUTPUT_POSE_COLUMNS, "predicted_error_m", "predicted_error_rad", "status"])
    quats = se3.quat_from_matrix(comp.Ts_base_tool)
    for i, rid in enumerate(comp.ids):
        joints = [from_si(np.array(v), angle if k == "revolute" else length)
                  for v, k in zip(comp.q[i], kinds, strict=True)]
        pos = from_si(comp.Ts_base_tool[i, :3, 3], length)
        values = [*joints, *pos, *quats[i], comp.predicted_error_m[i], comp.predicted_error_rad[i]]
        w.writerow([rid, *(repr(float(v)) for v in values), comp.status[i]])
    write_text_atomic(path, out.getvalue())


def compensation_json(comp: Compensation, cell: Cell, *, result_path: str | None = None,
                      extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The JSON written beside the CSV: the controller's tool, the method, the units and the summary."""
    return {"format": "robocal-compensation/1", "cell": {"name": cell.name, "path": None if cell.path is None
                                                          else str(cell.path)},
            "identification": result_path, "method": comp.method,
            "T_flange_tool": comp.T_flange_tool.tolist(),
            "units": {"length": cell.length_unit, "angle": cell.angle_unit,
                      "predicted_error": "m and rad (SI, as the column names say)"},
            "frames": {"targets": "world (the cell's measurement frame)",
                       "cx..cqz": "the robot's base frame (base_link), for a controller that knows only its nominal "
                                  "model, configured with T_flange_tool"},
            "summary": comp.summary(), **(extra or {})}


def result_path_of(cell: Cell, result: str | Path | None) -> Path:
    """The identification result to compensate with: `result`, else the cell's latest one.

    Raises:
        CalibrationError: the file does not exist (with the command that makes it).
    """
    assert cell.path is not None
    if result is not None:
        path = Path(result)
    else:
        path = cell.path / str(cell.config.get("latest_identification", RESULT_FILE))
    if not path.is_file():
        raise CalibrationError(f"no identification result {path}; run robocal identify {cell.path} --out result.json "
                               "first, or give --result")
    return path


def load_result(path: str | Path) -> dict[str, Any]:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise CellError(f"cannot be read as JSON ({exc}); run robocal identify again", file=str(path)) from exc
    if not isinstance(data, dict) or "parameters" not in data or "measurement_frame_rotation" not in data:
        raise CellError("is not a robocal identification result (no parameters or measurement_frame_rotation); "
                        "give the JSON robocal identify wrote", file=str(path))
    return data


def setup_from_result(cell: Cell, result: dict[str, Any]) -> CompensationSetup:
    """The compensation setup of a cell and its identification result (the `robocal identify` JSON):
    the calibrated robot in the world frame (as `--export-urdf` writes it), the nominal controller, the
    nominal robot with base and tool fitted (the "before" fit) for the uncompensated commands, the
    identified parameters' covariance and the cell's configurations as start points.

    Raises:
        CalibrationError: the result does not belong to this cell's robot.
    """
    from calib.identify import nominal_model

    model, _ = nominal_model(cell, str(result.get("model", "auto")))
    entries = result["parameters"]
    if [p.get("name") for p in entries] != list(model.param_names) or not np.allclose(
            [p.get("nominal", np.nan) for p in entries], model.nominal, atol=1e-9):
        raise CalibrationError("the identification result does not belong to this cell's robot (its parameters "
                               "differ); identify the cell again or give the matching --result")
    params = np.array([float(p["identified"]) for p in entries])
    W = np.eye(4)
    W[:3, :3] = np.asarray(result["measurement_frame_rotation"], dtype=np.float64)
    um = urdf_model_from_model(model, params)
    identified = um.with_nominal(um.with_base_tool(um.nominal, se3.inverse(W), np.eye(4)))
    before = result.get("nominal_world_parameters")
    uncompensated = None if before is None else model.with_nominal(np.asarray(before, dtype=np.float64))
    cov = cov_model = None
    names = (result.get("correlation") or {}).get("names") or []
    if names:
        std = {p["name"]: p.get("std") for p in entries}
        s = np.array([std.get(n) if std.get(n) is not None else np.nan for n in names], dtype=np.float64)
        R = np.asarray(result["correlation"]["matrix"], dtype=np.float64)
        if np.all(np.isfinite(s)) and R.shape == (len(s), len(s)):
            cov = R * np.outer(s, s)
            cov_model = (model, params, np.array([model.index(n) for n in names], dtype=np.intp))
    return CompensationSetup(identified=identified,  # type: ignore[arg-type]
                             controller=controller_for(cell.robot_model(), model, identified),  # type: ignore[arg-type]
                             uncompensated=uncompensated, configurations=np.asarray(cell.q, dtype=np.float64),
                             covariance=cov, covariance_model=cov_model)
