"""Whether each wizard step's inputs are good enough: green, amber or red, in plain words.

`step_statuses(session)` is a pure function of the session; the panels show it, the HTTP API returns
it, and a step whose status says `can_run=False` has its run button disabled. Green: the step is done
and its result is sound. Amber: the step can run (or has run) but something deserves attention.
Red: the step cannot run yet (an input is missing) or its result is unusable; the text says what to do.
Grey: the cell does not need the step (planning and measuring a cell that is already measured).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.analysis import identification_cell, pool_rows
from app.planning import METHOD_LABELS, chosen_ids
from app.steps import STEPS, step_ref
from calib.cell import joints_outside_limits
from calib.errors import CalibrationError
from calib.identify import accuracy_target, cell_verdict
from calib.select import cost_of

if TYPE_CHECKING:
    from app.state import Session


@dataclass(frozen=True)
class StepStatus:
    level: str
    text: str
    can_run: bool

    def as_dict(self) -> dict[str, object]:
        return {"level": self.level, "text": self.text, "can_run": self.can_run}


def _cell_status(session: Session) -> StepStatus:
    cell = session.cell
    counts = cell.split_counts()
    measured = int(np.sum(cell.measured & (cell.splits_array != "candidate")))
    where = (f"{counts['calibration']} calibration, {counts['verification']} verification and "
             f"{counts['candidate']} candidate rows")
    if cell.kind == "image":
        return StepStatus("amber", f"{where} of board images: {step_ref('Measure')} measures them into a pose cell (a "
                          f"new workspace cell), which {step_ref('Identify')} identifies and {step_ref('Verify')} "
                          f"verifies; or {step_ref('Identify')} calibrates the robot and the camera from the images "
                          "in one stage", True)
    outside = joints_outside_limits(cell)
    if outside:
        rid, joint, _ = outside[0]
        return StepStatus("amber", f"{where}; {len(outside)} joint reading(s) are outside the robot's limits "
                          f"(first: row {rid}, {joint}): check the joint units and order", True)
    if measured == 0 and cell.truth is None:
        return StepStatus("amber", f"{where}, none measured: plan poses, then import their measurements in "
                          f"{step_ref('Measure')}", True)
    twin = f" It is simulated: {step_ref('Measure')} measures with its digital twin." if cell.truth is not None else ""
    return StepStatus("green", f"Cell ready: {where}.{twin}", True)


def _camera_status(session: Session) -> StepStatus:
    """The camera calibration's verdict (app.camera.camera_verdict); grey for a cell measured without a camera."""
    summary = session.camera
    cell = session.cell
    if summary is None:
        if cell.kind != "image":
            return StepStatus("grey", f"This cell's measurements are {cell.kind}s (from a tracker, not board images) "
                              "and it has no camera to calibrate; a camera can still be calibrated here from a zip of "
                              "images and a board.json.", True)
        stated = (cell.config.get("measurement") or {}).get("camera", "camera.json")
        return StepStatus("amber", f"Not calibrated here yet: {step_ref('Measure')} measures the images with the "
                          f"cell's {stated}. Calibrate from the digital twin or the cell's images to check it, and "
                          "save the result to use it.", True)
    verdict = summary.get("verdict") or {}
    level, text = str(verdict.get("level", "amber")), str(verdict.get("text", ""))
    saved = summary.get("saved")
    if saved:
        text += f" Saved as the cell's {saved.get('file')}."
    elif cell.kind == "image":
        text += f" Not saved yet: {step_ref('Measure')} still uses the cell's previous camera."
    return StepStatus(level, text, True)


def _handeye_status(session: Session) -> StepStatus:
    """The hand/eye solution's verdict (app.handeye_step.verdict); grey for a cell without a camera mount. A refusal
    (degenerate or inverted poses) is the step's failure message, which shows red over this light."""
    from app.handeye_step import has_mount, verdict

    cell = session.cell
    if not has_mount(cell):
        return StepStatus("grey", f"This cell's {cell.kind} measurements were not taken by a camera on the hand or "
                          "fixed in the cell (cell.json names no camera mount): there is no camera mount to solve.",
                          False)
    doc = session.handeye
    if doc is None:
        where = "the board's pose in each image (PnP with the cell's camera.json)" if cell.kind == "image" else \
            "the cell's measured camera poses"
        return StepStatus("amber", f"Not solved yet: solve the camera mount from {where} and the flange poses.", True)
    v = verdict(doc, cell.config)
    saved = doc.get("saved")
    text = v.text + (f" Saved as the cell's {saved['file']}: {step_ref('Identify')} starts BASE and TOOL from it."
                     if saved else f" Not saved yet: {step_ref('Identify')} starts BASE and TOOL from the data.")
    return StepStatus(v.level, text, True)


def _model_status(session: Session) -> StepStatus:
    check = session.identifiability
    if check is None:
        return StepStatus("amber", "Not checked yet: choose the convention and parameter subset, then press "
                          "'Check identifiability'.", True)
    return StepStatus(check["level"], str(check["summary"]), True)


def _already_measured(session: Session) -> StepStatus | None:
    """Plan and Measure are not needed for a cell whose calibration rows are measured and which has no
    candidate configurations to plan from (a FIGAROH import, an uploaded measured cell)."""
    cell = session.cell
    if cell.kind == "image" or session.selection is not None or cell.split_counts()["candidate"]:
        return None  # an image cell's rows hold images, not yet measurements
    measured = int(np.sum(cell.measured & (cell.splits_array == "calibration")))
    if not measured:
        return None
    return StepStatus("grey", f"The cell's {measured} calibration rows are already measured and it has no candidate "
                      f"configurations to plan from: go on to {step_ref('Identify')}.", False)


def _plan_status(session: Session) -> StepStatus:
    check = session.identifiability
    if check is None or check.get("level") == "red":
        return StepStatus("red", f"Check the model in {step_ref('Model')} first (the selection optimises its "
                          "parameters).", False)
    plan = session.settings("plan")
    pool = len(pool_rows(session.cell, plan["pool"], float(plan["margin_deg"])))
    m, t, e = int(plan["m"]), int(check["n_free"]), int(check["equations_per_row"])
    if pool < m:
        return StepStatus("red", f"The pool has {pool} configurations, fewer than m = {m}: lower m, relax the "
                          "joint-limit margin, or pool the calibration rows too.", False)
    if e * m <= t:
        return StepStatus("red", f"m = {m} poses give {e * m} equations for {t} parameters; choose m of at least "
                          f"{int(check['min_poses'])} (about 10 or more).", False)
    sel = session.selection
    if sel is None:
        return StepStatus("amber", f"Ready: select {m} of {pool} configurations.", True)
    before = (sel.get("before") or {}).get("value")
    after = (sel.get("after") or {}).get("value")
    if before is None or after is None:
        return StepStatus("amber", f"Selected {len(chosen_ids(sel))} poses; the measures are not finite.", True)
    measure = str(sel.get("measure"))
    better = cost_of(measure, after) <= cost_of(measure, before)
    method = str(sel.get("method"))
    text = (f"Selected {len(chosen_ids(sel))} poses by {METHOD_LABELS.get(method, method)}: {sel.get('measure')} "
            f"{before:.4g} (a random set) → {after:.4g}.")
    return StepStatus("green" if better else "amber", text if better else text + " No better than the first "
                      "random subset: run more iterations.", True)


def _measure_status(session: Session) -> StepStatus:
    sel = session.selection
    cell = session.cell
    if cell.kind == "image":
        n = len(cell) - cell.split_counts()["candidate"]
        return StepStatus("amber", f"The cell holds {n} board images: measure them here to get the poses that "
                          "identification uses (a new pose cell).", True)
    if sel is None:
        return StepStatus("red", f"Select the poses to measure in {step_ref('Plan poses')} first.", False)
    ids = chosen_ids(sel)
    rows = cell.rows_of(ids).tolist()
    missing = [r for r in rows if not cell.measured[r]]
    flags = session.measure.get("flags", {})
    flagged = [i for i in ids if flags.get(i)]
    if missing:
        how = "acquire them from the digital twin" if cell.truth is not None else "import their measurements (CSV)"
        return StepStatus("amber", f"{len(missing)} of the {len(rows)} selected poses are not measured yet: {how}.",
                          True)
    if flagged:
        return StepStatus("amber", f"All {len(rows)} selected poses are measured; {len(flagged)} carry quality "
                          "flags (listed below): check them before identifying.", True)
    return StepStatus("green", f"All {len(rows)} selected poses are measured and pass the quality checks.", True)


def _identify_status(session: Session) -> StepStatus:
    cell = session.cell
    if cell.kind == "image":
        return _image_identify_status(session)
    check = session.identifiability
    try:
        data_cell, label = identification_cell(cell, session.selection, session.settings("identify")["data"])
    except CalibrationError as exc:
        return StepStatus("red", str(exc), False)
    calibration = (data_cell.splits_array == "calibration") & data_cell.measured
    n = int(np.sum(calibration & (data_cell.weights > 0)))  # weight 0: excluded from identification
    excluded = int(np.sum(calibration)) - n
    need = ""
    if check is not None:  # its equations per row count a points cell's points
        t, e = int(check["n_free"]), int(check["equations_per_row"])
        need = f" ({e}m > {t} needs m >= {int(check['min_poses'])})" if e * n <= t else ""
    if n == 0 or need:
        more = f"; {excluded} are excluded: include some again (Undo in the View panel)" if excluded else ""
        return StepStatus("red", f"Too few measured calibration poses: {n}{need}{more}; measure more in "
                          f"{step_ref('Measure')}.",
                          False)
    return _result_status(session, f"Ready: identify from {label}.")


def _image_identify_status(session: Session) -> StepStatus:
    """An image cell: two-stage needs its poses measured first (a pose cell); one-stage runs on the images."""
    if session.settings("identify")["approach"] != "one-stage":
        return StepStatus("red", f"The cell holds board images: measure them in {step_ref('Measure')} first "
                          "(two-stage: the pose cell it makes is identified), or choose the one-stage approach "
                          "here to calibrate the robot and the camera from the image points.", False)
    n = session.cell.split_counts()["calibration"]
    return _result_status(session, f"Ready: one-stage calibration from the image points of {n} calibration views.")


def _result_status(session: Session, ready: str) -> StepStatus:
    """The Identify light once the inputs are there: `ready` before a result, then the result's health."""
    result = session.result
    if result is None:
        return StepStatus("amber", ready, True)
    if session.result_stale:
        return StepStatus("amber", "The measurements or the excluded rows changed since the last identification: "
                          "identify again.", True)
    notes = []
    if result.get("warnings"):
        notes.append(f"{len(result['warnings'])} warning(s)")
    if result.get("outliers"):
        notes.append(f"{len(result['outliers'])} outlier pose(s)")
    cal = result.get("calibration") or {}
    text = (f"Converged in {result.get('iterations')} iterations; calibration RMS "
            f"{1e3 * float(cal.get('position_rms_m') or 0):.3f} mm.")
    if notes:
        return StepStatus("amber", text + " " + ", ".join(notes) + ": see below.", True)
    return StepStatus("green", text, True)


def _verify_status(session: Session) -> StepStatus:
    """The one verdict (calib.identify.verdict, as the CLI and the report give it), as the step's light."""
    result = session.result
    if result is None:
        return StepStatus("red", f"Identify in {step_ref('Identify')} first.", False)
    v = cell_verdict(result, session.cell.config, workbench=True)
    return StepStatus(v.light, f"{v.level.capitalize()} ({v.rule}). {v.text()}", True)


def _compensate_status(session: Session) -> StepStatus:
    """Grey before an identification; then the compensation's verdict (app.compensation.verdict)."""
    from app.compensation import result_key, verdict

    result = session.result
    if result is None:
        return StepStatus("grey", f"Identify in {step_ref('Identify')} first: compensation corrects the robot's "
                          "commands with the identified model.", False)
    if result.get("method") == "one-stage":
        return StepStatus("red", "Compensation needs a pose identification; this one is one-stage from image points: "
                          f"measure the images in {step_ref('Measure')} and identify the pose cell.", False)
    record = session.compensation
    if record is None:
        return StepStatus("amber", "Ready: choose the targets and compensate them with the identified robot.", True)
    if record.get("result_key") != result_key(result):
        return StepStatus("amber", "The robot was identified again since the last compensation: compensate again.",
                          True)
    level, text = verdict(record, accuracy_target(session.cell.config)[0])
    return StepStatus(level, text, True)


def _report_status(session: Session) -> StepStatus:
    if session.result is None:
        return StepStatus("red", f"Identify in {step_ref('Identify')} first: the report and the calibrated URDF "
                          "need a result.", False)
    return StepStatus("green", "Everything can be downloaded.", True)


_RULES = {"Cell": _cell_status, "Camera": _camera_status, "Hand/eye": _handeye_status, "Model": _model_status,
          "Plan poses": _plan_status, "Measure": _measure_status, "Identify": _identify_status,
          "Verify": _verify_status, "Compensate": _compensate_status, "Report and export": _report_status}
assert tuple(_RULES) == STEPS


def step_statuses(session: Session) -> dict[int, StepStatus]:
    """Status of every step, by its number (app.steps.STEPS)."""
    not_needed = _already_measured(session)
    return {k: not_needed if not_needed is not None and title in ("Plan poses", "Measure") else _RULES[title](session)
            for k, title in enumerate(STEPS, start=1)}
