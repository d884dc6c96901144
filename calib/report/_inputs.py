"""What a report is built from: a cell directory, its latest identification result and, when present,
its configuration selection (book notes ch. 12-13, section 6).

Everything is read once, here, with errors that name the file and say what to run; the rest of the
package only formats what this module loaded.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from calib.cell import CELL_JSON, RESULT_FILE, SELECTION_FILE, Cell, load_cell
from calib.errors import CalibrationError, CellError
from calib.report._format import get_key


@dataclass(frozen=True, eq=False)
class ReportInputs:
    """The loaded inputs of one report.

    Attributes:
        cell: the validated cell (SI units).
        cell_dir: the cell directory.
        result: the identification result JSON (robocal-result/1, SI units).
        result_path: where `result` was read from.
        selection: the selection JSON written by `robocal select`, or None when the cell has none.
            Every key is optional: the report renders what is there.
        selection_path: where `selection` was read from, or None.
    """

    cell: Cell
    cell_dir: Path
    result: dict[str, Any]
    result_path: Path
    selection: dict[str, Any] | None
    selection_path: Path | None


def read_json_object(path: Path, label: str) -> dict[str, Any]:
    """A JSON object from `path`; errors name `label` (the file as the user knows it).

    Raises:
        CellError: the file is missing, unreadable, not UTF-8, not JSON, or not an object.
    """
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError as exc:
        raise CellError(f"file not found at {path}", file=label) from exc
    except OSError as exc:
        raise CellError(f"cannot read the file ({exc.strerror or exc}); check its permissions", file=label) from exc
    except UnicodeDecodeError as exc:
        raise CellError(f"is not UTF-8 text (byte {exc.start}); it is not a robocal JSON file", file=label) from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CellError(f"is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}; re-create it "
                        "(robocal identify / robocal select write it) or fix the syntax", file=label) from exc
    if not isinstance(data, dict):
        raise CellError(f"must hold a JSON object, got a {type(data).__name__}", file=label)
    return data


def _inside(cell_dir: Path, rel: object, key: str) -> Path:
    """The file a cell.json key points to, which must be a relative path inside the cell."""
    if not isinstance(rel, str) or not rel:
        raise CellError(f'"{key}" must be a file name relative to the cell directory, got {rel!r}', file=CELL_JSON)
    p = Path(rel)
    if p.is_absolute() or ".." in p.parts:
        raise CellError(f'"{key}" must point inside the cell directory, got {rel!r}', file=CELL_JSON)
    return cell_dir / p


def _check_result(result: dict[str, Any], label: str) -> None:
    """The keys the report cannot do without (DESIGN.md section 4); the rest is optional."""
    missing = [k for k in ("model", "observability", "parameters", "calibration", "verification") if k not in result]
    if missing:
        raise CellError(f"is not an identification result: it lacks {', '.join(missing)}; re-run "
                        "robocal identify CELL --out result.json", file=label)
    if not isinstance(result["parameters"], list) or not all(isinstance(p, dict) for p in result["parameters"]):
        raise CellError('"parameters" must be a list of objects {name, unit, nominal, identified, std}', file=label)
    for key in ("observability", "calibration", "verification"):
        if not isinstance(result[key], dict):
            raise CellError(f'"{key}" must be an object', file=label)


def changed_weights(cell: Cell, result: dict[str, Any]) -> list[str]:
    """The rows whose weight in `cell` differs from the one the result recorded (`data.weights`, 1 when not
    listed), among the rows the result knows: those it recorded a weight for, fitted, or verified (a row
    outside the workbench's selection is none of its business). Empty for a result that recorded none."""
    recorded = get_key(result, "data", "weights")
    if not isinstance(recorded, dict):
        return []
    used = get_key(result, "data", "calibration_ids")
    known = set(recorded) | {str(i) for i in (used if isinstance(used, list) else ())} \
        | {cell.ids[i] for i in cell.indices("verification")}
    return sorted(i for i in known if i in cell.row_of and recorded.get(i, 1.0) != float(cell.weights[cell.row_of[i]]))


def result_mismatches(cell: Cell, result: dict[str, Any]) -> list[str]:
    """How an identification result differs from `cell` as it is now; empty when it is this cell's.

    Compared: the cell name, the robot (parameter names and nominal values in the result's convention),
    the rows (calibration count, verification ids, the weights of the rows it used or excluded: a row
    excluded or brought back since) and the measurements themselves: the identified
    model's prediction of each verification row, subtracted from the cell's measurement, must give the
    per-pose error the result recorded (exactly, up to round-off).
    """
    from calib.identify import nominal_model

    out = []
    name = get_key(result, "cell", "name")
    if isinstance(name, str) and name != cell.name:
        out.append(f"the result was computed for a cell named {name!r}, not {cell.name!r}")
    # The workbench identifies from the selected poses, a subset of the calibration rows, and records them:
    # judge the result against the rows it was identified from (the nominal TOOL placement depends on them).
    included = cell.weights > 0  # weight 0: excluded from identification and verification
    cal_ids = {cell.ids[i] for i in cell.indices("calibration") if included[i]}
    used = get_key(result, "data", "calibration_ids")
    used_ids = [str(i) for i in used] if isinstance(used, list) else None
    basis = cell
    if used_ids is not None:
        missing = [i for i in used_ids if i not in cal_ids]
        if missing:
            out.append(f"it was identified from calibration rows the cell no longer has ({', '.join(missing[:3])})")
        else:
            basis = cell.with_rows(np.sort(np.concatenate([cell.rows_of(used_ids), cell.indices("verification")])))
    params = result["parameters"]
    try:
        model, _ = nominal_model(basis, str(result.get("model")))
    except CalibrationError:
        model = None
    same_robot = model is not None and [p.get("name") for p in params] == list(model.param_names) and all(
        isinstance(p.get("nominal"), int | float) and abs(p["nominal"] - v) <= 1e-9
        for p, v in zip(params, model.nominal, strict=True))
    if not same_robot:
        out.append(f"its robot is not this cell's (the nominal {result.get('model')} parameters differ)")
    ver_ids = {cell.ids[i] for i in cell.indices("verification") if included[i]}
    changed = changed_weights(cell, result)
    if changed:
        out.append(f"rows were excluded or reweighted since it was computed ({', '.join(changed[:3])}"
                   f"{', ...' if len(changed) > 3 else ''})")
    per_pose = get_key(result, "verification", "per_pose", "after")
    rows = [r for r in per_pose if isinstance(r, dict)] if isinstance(per_pose, list) else []
    reported = {str(r.get("id")) for r in rows}
    if reported and reported != ver_ids:
        out.append(f"its verification rows ({len(reported)}) are not the cell's current verification rows "
                   f"({len(ver_ids)})")
    elif same_robot and model is not None and rows and cell.kind in ("pose", "position"):
        world = [p.get("identified_world") for p in params]
        try:
            errors = np.array([[r["dx_m"], r["dy_m"], r["dz_m"]] for r in rows], dtype=np.float64)
            params_world = np.array(world, dtype=np.float64)
        except (KeyError, TypeError, ValueError):  # an older or partial result: nothing to compare
            errors = params_world = None
        if errors is not None and params_world is not None and np.all(np.isfinite(params_world)):
            k = cell.rows_of([str(r["id"]) for r in rows])
            predicted = model.fk(params_world, cell.q[k])[:, :3, 3]
            if not np.allclose(cell.positions[k] - predicted, errors, rtol=1e-9, atol=1e-9):
                out.append("its verification errors are not those of this cell's measurements")
    n_cal = get_key(result, "calibration", "n")
    if used_ids is None and isinstance(n_cal, int) and n_cal != len(cal_ids):
        out.append(f"it used {n_cal} calibration rows, the cell now has {len(cal_ids)}")
    return out


def load_inputs(cell_dir: str | Path, *, result: str | Path | None = None) -> ReportInputs:
    """Load a cell, its identification result and its selection for a report.

    Args:
        cell_dir: the cell directory (or its cell.json).
        result: an identification result file to report instead of the cell's latest one
            (cell.json "latest_identification", else identification.json in the cell).

    Raises:
        CellError: the cell is invalid, or a JSON file is malformed (the message names the file).
        CalibrationError: the cell has no identification result yet.
    """
    cell = load_cell(cell_dir)
    directory = cell.path
    assert directory is not None  # a loaded cell knows its directory
    if result is not None:
        result_path = Path(result)
        label = str(result_path)
        if not result_path.is_file():
            raise CalibrationError(f"identification result {result_path} not found; run robocal identify "
                                   f"{directory} --out {result_path} first")
    else:
        latest = cell.config.get("latest_identification", RESULT_FILE)
        result_path = _inside(directory, latest, "latest_identification")
        label = result_path.name
        if not result_path.is_file():
            raise CalibrationError(f"{directory} has no identification result ({label}); run robocal identify "
                                   f"{directory} --out result.json first")
    data = read_json_object(result_path, label)
    _check_result(data, label)
    if result is not None:
        # A result file named on the command line may be another cell's: refuse rather than mix the two.
        mismatches = result_mismatches(cell, data)
        if mismatches:
            theirs = f"{get_key(data, 'cell', 'name')!r} ({get_key(data, 'cell', 'path') or 'path not recorded'})"
            raise CalibrationError(f"{label} is not the identification of this cell {cell.name!r} ({directory}) but "
                                   f"of cell {theirs}: {'; '.join(mismatches)}; report that cell with it, or run "
                                   f"robocal identify {directory} --out result.json")
    selection_key = cell.config.get("latest_selection", SELECTION_FILE)
    selection_path = _inside(directory, selection_key, "latest_selection")
    selection = read_json_object(selection_path, selection_path.name) if selection_path.is_file() else None
    return ReportInputs(cell=cell, cell_dir=directory, result=data, result_path=result_path, selection=selection,
                        selection_path=selection_path if selection is not None else None)
