"""The Compensate step's computations (no GUI here): targets for a cell (an uploaded targets.csv, the
nominal robot's poses at the cell's verification configurations, or random configurations in the joint
limits), their compensation with the identified robot (calib.compensate, book chapter 11), where the
robot lands with and without it (the calibrated model's prediction, and on a simulated cell the twin's
true robot: calib.compensate.inverse_verification), and the record the workbench keeps.

The record is compensation_json's (the JSON beside the corrected CSV, DESIGN.md 4a) with the targets and
the landing points added; it is saved as compensation.json, the corrected CSV as compensation.csv, in the
cell directory. Units: SI.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from app.steps import step_ref
from calib import se3
from calib.cell import Cell
from calib.compensate import (
    METHODS,
    CompensationSetup,
    Targets,
    compensate,
    compensation_json,
    inverse_verification,
    landing_errors,
    read_targets,
    setup_from_result,
    uncompensated_joints,
    write_compensation_csv,
)
from calib.errors import CalibrationError
from calib.identify import Cancelled, accuracy_target
from calib.io import save_json_atomic
from calib.models import random_configurations

Array = npt.NDArray[np.float64]

COMPENSATION_CSV = "compensation.csv"
COMPENSATION_JSON = "compensation.json"
TARGETS_CSV = "targets.csv"  # an uploaded targets file, kept in the cell
#: Where the targets come from.
SOURCE_LABELS = {
    "verification": "the nominal robot's tool poses at the cell's verification configurations",
    "random": "the nominal robot's tool poses at N random configurations within the joint limits",
    "upload": "an uploaded targets.csv (id, x, y, z[, qw, qx, qy, qz] in the world frame)",
}
#: calib.compensate's methods in words, the library's default (its most accurate) first.
METHOD_LABELS = {
    "dls": "damped least squares on the identified robot (the most accurate; bounded near singularities)",
    "lqr": "LQR: damped least squares with weights on the joint moves",
    "newton": "Newton-Raphson on the identified robot (undamped)",
    "redefine": "pose redefinition: the nominal controller's inverse kinematics of corrected targets, iterated",
}
# "map" needs a grid of measured errors (robocal compensate --map ERRORS.csv), which the step does not take.
assert set(METHOD_LABELS) == set(METHODS) - {"map"}, "calib.compensate's methods changed"
#: A target's status (calib.compensate.STATUSES) in a few words; STATUS_TEXT says what to do.
STATUS_WORDS = {"ok": "reached", "unreachable": "out of reach", "joint-limit": "beyond a joint limit",
                "singular": "singular"}
#: Seeds the random targets, so that the same N gives the same targets.
RANDOM_SEED = 11
MAX_TARGETS = 10000
#: Targets per solver batch: small enough that the progress bar and Cancel answer within a second.
CHUNK = 25


def result_key(result: dict[str, Any]) -> str:
    """A fingerprint of an identification result's parameters: a compensation made with another result is stale."""
    values = [(p.get("name"), p.get("identified")) for p in result.get("parameters", [])]
    return hashlib.sha256(json.dumps(values).encode()).hexdigest()[:16]


def compensation_setup(cell: Cell, result: dict[str, Any]) -> CompensationSetup:
    """calib.compensate's setup for the cell's identification.

    Raises:
        CalibrationError: a one-stage (image-point) result, or a result of another robot.
    """
    if result.get("method") == "one-stage" or "measurement_frame_rotation" not in result:
        raise CalibrationError("compensation needs a pose identification (the world frame of measured poses); this "
                               "result is a one-stage calibration from image points: measure the images into a pose "
                               "cell and identify it two-stage to compensate")
    return setup_from_result(cell, result)


def _position_only(cell: Cell) -> bool:
    return cell.kind != "pose"


def generated_targets(cell: Cell, setup: CompensationSetup, source: str, n: int) -> Targets:
    """Targets where the robot as known before calibration (nominal, base and tool registered) puts its tool
    at the cell's verification configurations ("verification") or at `n` random configurations within the
    joint limits ("random"): the poses a program written with the nominal model asks for. Each target starts
    its inverse kinematics from its configuration (keeping the arm branch).

    Raises:
        CalibrationError: no verification rows, or n out of range.
    """
    model = setup.uncompensated or setup.controller.world_model()
    if source == "verification":
        rows = cell.indices("verification")
        if not rows.size:
            raise CalibrationError("the cell has no verification rows; generate random targets or upload a "
                                   "targets.csv")
        qs = np.asarray(cell.q, dtype=np.float64)[rows]
        ids = tuple(cell.ids[r] for r in rows)
    elif source == "random":
        if not 1 <= n <= MAX_TARGETS:
            raise CalibrationError(f"the number of targets must be 1 to {MAX_TARGETS}, got {n}")
        qs = random_configurations(model, n, np.random.default_rng(RANDOM_SEED))
        ids = tuple(f"t{k:04d}" for k in range(n))
    else:
        raise CalibrationError(f"unknown target source {source!r}; choose one of {', '.join(SOURCE_LABELS)}")
    return Targets(ids, model.fk(None, qs), np.full(len(ids), _position_only(cell)), qs)


def targets_for(cell: Cell, setup: CompensationSetup, source: str, n: int) -> Targets:
    """The targets of the step's settings: generated, or the cell's uploaded targets.csv.

    Raises:
        CalibrationError: nothing uploaded yet, or the file is bad (CellError naming row and column).
    """
    if source != "upload":
        return generated_targets(cell, setup, source, n)
    assert cell.path is not None
    path = cell.path / TARGETS_CSV
    if not path.is_file():
        raise CalibrationError("no targets.csv uploaded yet; upload one (id, x, y, z and optionally qw, qx, qy, qz "
                               "in the cell's world frame and units) or generate targets")
    return read_targets(path, cell)


def run_compensation(cell: Cell, result: dict[str, Any], *, source: str, n: int, method: str,
                     progress: Callable[[float, str], None] | None = None, cancel: Any = None) -> dict[str, Any]:
    """Compensate the step's targets and write compensation.csv and compensation.json into the cell.

    Returns:
        The record (see the module docstring): compensation_json's keys, and `targets` (source, label),
        `rows` (per target: DESIGN.md 4a's columns, `target` [x, y, z], `landing_nominal` and
        `landing_compensated` [x, y, z] where the identified robot lands under the uncompensated and the
        compensated commands, `error_nominal_m` the first's distance from the target, and on a simulated
        cell `true_landing_before` / `true_landing_after` [x, y, z] where the true robot lands and
        `true_before_m` / `true_after_m` its distance from the target), `inverse_verification` (or None),
        `accuracy_target_m`, `result_key`.

    Raises:
        CalibrationError: as compensation_setup and targets_for, Cancelled when cancelled.
    """
    def tick(fraction: float, text: str) -> None:
        if cancel is not None and cancel.is_set():
            raise Cancelled("compensation cancelled")
        if progress is not None:
            progress(fraction, text)

    tick(0.0, "building the calibrated robot and its nominal controller")
    setup = compensation_setup(cell, result)
    targets = targets_for(cell, setup, source, n)
    total = len(targets)
    tick(0.05, f"compensating {total} targets with {method}")
    comp = compensate(setup, targets, method=method, chunk=CHUNK,
                      progress=lambda done, _: tick(0.05 + 0.75 * done / total, f"compensated {done} of {total}"))
    tick(0.8, "the uncompensated commands")
    before = uncompensated_joints(setup, targets)
    T = targets.Ts_world_tool
    landing_before = setup.identified.fk(None, before.q)[:, :3, 3]
    landing_after = setup.identified.fk(None, comp.q)[:, :3, 3]
    ok = comp.status == "ok"
    true: dict[str, Array] = {}  # where the twin's true robot lands, minus the target (N, 6)
    inverse = None  # its summary over the reached targets, as the predicted error's
    if cell.truth is not None:
        tick(0.9, "inverse verification on the digital twin")
        true = {"before": landing_errors(cell.truth, before.q, T), "after": landing_errors(cell.truth, comp.q, T)}
        if ok.any():
            iv = inverse_verification(cell.truth, T[ok], before.q[ok], comp.q[ok],
                                      position_only=targets.position_only[ok])
            inverse = {k: iv[k] for k in ("n", "before", "after")}
    rows = comp.rows(setup.identified.joint_names)
    quats = se3.quat_from_matrix(T)
    for i, row in enumerate(rows):
        row["target"] = T[i, :3, 3].tolist()
        row["target_quaternion"] = None if targets.position_only[i] else quats[i].tolist()
        row["landing_nominal"] = landing_before[i].tolist()
        row["landing_compensated"] = landing_after[i].tolist()
        row["error_nominal_m"] = float(np.linalg.norm(landing_before[i] - T[i, :3, 3]))
        for key, errors in true.items():
            row[f"true_{key}_m"] = float(np.linalg.norm(errors[i, :3]))
            row[f"true_landing_{key}"] = (T[i, :3, 3] + errors[i, :3]).tolist()
    assert cell.path is not None
    write_compensation_csv(cell.path / COMPENSATION_CSV, comp, cell)
    record = compensation_json(comp, cell, extra={
        "targets": {"source": source, "label": SOURCE_LABELS[source], "n": total},
        "rows": rows,
        "inverse_verification": inverse,
        "accuracy_target_m": accuracy_target(cell.config)[0],
        "result_key": result_key(result),
        "csv": COMPENSATION_CSV,
    })
    save_json_atomic(cell.path / COMPENSATION_JSON, record)
    tick(1.0, "done")
    return record


def read_compensation(cell_dir: Path) -> dict[str, Any] | None:
    """The cell's saved compensation record, or None (absent or not one)."""
    path = cell_dir / COMPENSATION_JSON
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("format") == "robocal-compensation/1" and "rows" in data \
        else None


def verdict(record: dict[str, Any], target_m: float | None) -> tuple[str, str]:
    """The Compensate step's light and its words: green when every target is reached and the predicted error
    (RMS over the reached targets) is within the accuracy target, amber when some targets fail or the error
    is above it."""
    s = record["summary"]
    failed = {k: v for k, v in s["status"].items() if k != "ok" and v}
    rms = s["predicted_error_m"]["rms"]
    text = (f"{s['status']['ok']} of {s['n']} targets reached with {s['method']}"
            + ("" if rms is None else f"; predicted error {1e3 * rms:.3f} mm RMS (max "
                                      f"{1e3 * s['predicted_error_m']['max']:.3f} mm)"))
    iv = record.get("inverse_verification")
    if iv:
        text += (f"; on the twin the true robot lands {1e3 * iv['before']['position_rms_m']:.3f} mm RMS from the "
                 f"{iv['n']} reached targets uncompensated, {1e3 * iv['after']['position_rms_m']:.3f} mm compensated")
    text += "."
    if failed:
        words = ", ".join(f"{v} {STATUS_WORDS[k]}" for k, v in failed.items())
        return "amber", f"{text} Not compensated: {words}; see the table."
    if target_m is None:
        return "green", f"{text} No accuracy target is set (in {step_ref('Verify')}) to judge the predicted error."
    if rms is None or rms > target_m:
        return "amber", f"{text} Above the accuracy target of {1e3 * target_m:.3f} mm."
    return "green", f"{text} Within the accuracy target of {1e3 * target_m:.3f} mm."



def save_uploaded_targets(cell: Cell, name: str, content: bytes) -> int:
    """Check an uploaded targets.csv against the cell and keep it as the cell's targets.csv; returns its count.

    Raises:
        CellError: naming the uploaded file, row and column of what is wrong (nothing is kept).
    """
    import tempfile

    from calib.io import write_text_atomic

    assert cell.path is not None
    label = Path(name or TARGETS_CSV).name
    try:
        text = content.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise CalibrationError(f"{label} is not UTF-8 text; save it as a CSV file") from exc
    with tempfile.TemporaryDirectory(prefix="robocal-targets-") as tmp:
        path = Path(tmp) / label
        path.write_text(text, encoding="utf-8")
        n = len(read_targets(path, cell))  # raises naming the file as uploaded
    write_text_atomic(cell.path / TARGETS_CSV, text)
    return n
