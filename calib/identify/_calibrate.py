"""The identification pipeline on a cell, and its result JSON (DESIGN.md section 4).

`calibrate_cell` runs what `robocal identify` promises: the nominal model in the chosen convention, the
"before" fit (nominal with only BASE and TOOL identified) and the "after" fit (the chosen subset) on
the calibration rows, forward verification of both on the verification rows, and for small data sets
cross-validation of every subset with a recommendation.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from calib import __version__
from calib.cell import RESULT_FILE
from calib.errors import CalibrationError
from calib.identify._initial import initial_from_poses
from calib.identify._observations import MeasurementNoise, noise_from_cell, observations_from_cell
from calib.identify._solve import Identification, Progress, identify
from calib.identify._subsets import SUBSETS
from calib.identify._verify import CrossValidation, cross_validate, error_versus_pose_count, recommend_subset, verify
from calib.io import finite_or_none
from calib.models import KinematicModel, ModelChoice, choose_model

if TYPE_CHECKING:
    from calib.cell import Cell



@dataclass(frozen=True, eq=False)
class CalibrationRun:
    """Everything one identification of a cell produced."""

    cell_name: str
    model: KinematicModel
    before: Identification
    after: Identification
    verification_before: Any
    verification_after: Any
    cross_validation: list[CrossValidation]
    recommendation: dict[str, Any] | None
    notes: list[str]
    pose_study: list[dict[str, Any]] | None = None
    seed: int = 0
    choice: ModelChoice | None = None


def _measured_tool(cell: Cell) -> np.ndarray | None:
    """The measured frame in the robot's tool frame, fitted to the cell's calibration poses, or None
    (not a pose cell, fewer than 3 rows, or a fit the data cannot make)."""
    if cell.kind != "pose":
        return None
    obs = observations_from_cell(cell, "calibration")
    if len(obs) < 3:
        return None
    try:
        return initial_from_poses(cell.robot_model().fk(None, obs.qs), np.asarray(obs.T_meas)).T_tool_measured
    except CalibrationError:
        return None


def cell_model_choice(cell: Cell, convention: str) -> ModelChoice:
    """`calib.models.choose_model` for the cell's robot, its TOOL placed for the measured frame that the
    calibration poses fit (so that identification, starting there, is regular too).

    Raises:
        CalibrationError: the robot cannot be written in the requested convention.
    """
    return choose_model(cell.robot_model(), convention, T_tool_measured=_measured_tool(cell))


def nominal_model(cell: Cell, convention: str) -> tuple[KinematicModel, list[str]]:
    """The cell's nominal robot in `convention` ("auto": CPC, or the URDF model where CPC is singular) and
    its warnings (`cell_model_choice` says why, and which frames it placed).

    Raises:
        CalibrationError: the robot cannot be written in the requested convention.
    """
    choice = cell_model_choice(cell, convention)
    return choice.model, list(choice.warnings)


def calibrate_cell(cell: Cell, *, convention: str = "auto", subset: str = "complete", loss: str = "linear",
                   scaling: str = "unit", noise: MeasurementNoise | None = None, cross_validation: str = "auto",
                   folds: int | None = None, seed: int = 0, progress: Callable[[str, Progress], None] | None = None,
                   cancel: Any = None, pose_study: bool = False, pose_study_repeats: int = 5) -> CalibrationRun:
    """Identify a cell's robot and verify it.

    Args:
        cell: the cell.
        convention: "auto", "dh", "hayati", "cpc", "mcpc" or "urdf".
        subset: "base-tool", "offsets-lengths", "complete", or comma-separated parameter names.
        loss: "linear" or a robust loss.
        scaling: column scaling for the observability figures.
        noise: measurement noise; default from cell.json measurement.noise, else a default.
        cross_validation: "auto" (when the cell has fewer than 40 calibration rows, or no verification
            rows), "always" or "never".
        folds: folds for cross-validation (None: leave-one-out).
        seed: seeds the folds.
        progress: called with a stage name ("before", "after", "cv:<subset>") and the solver progress.
        cancel: an Event or callable that stops the run.
        pose_study: also fit random subsets of 2, 3, ... up to all calibration rows and verify each
            (book Fig. 13.3.2: verification error against the number of calibration poses).
        pose_study_repeats: random subsets per count.
    """
    choice = cell_model_choice(cell, convention)
    model, notes = choice.model, list(choice.warnings)
    noise = noise or noise_from_cell(cell)
    cal = observations_from_cell(cell, "calibration")
    ver = observations_from_cell(cell, "verification")

    def stage(name: str) -> Callable[[Progress], None] | None:
        if progress is None:
            return None
        report = progress  # narrowed to the callable, which the lambda below captures
        return lambda p: report(name, p)

    common = {"loss": loss, "noise": noise, "scaling": scaling, "cancel": cancel}
    before = identify(model, cal, subset="base-tool", progress=stage("before"), **common)
    after = identify(model, cal, subset=subset, progress=stage("after"), **common)
    v_before = verify(before, ver) if len(ver) else None
    v_after = verify(after, ver) if len(ver) else None
    cv: list[CrossValidation] = []
    recommendation = None
    run_cv = cross_validation == "always" or (cross_validation == "auto" and (len(cal) < 40 or len(ver) == 0))
    if run_cv:
        rng = np.random.default_rng(seed)
        wanted = list(dict.fromkeys([*SUBSETS, subset] if subset in SUBSETS else [*SUBSETS]))
        for sub in wanted:
            try:
                cv.append(cross_validate(model, cal, subset=sub, rng=rng, folds=folds,
                                         progress=None if progress is None else
                                         (lambda k, n, s=sub: progress(f"cv:{s}", Progress(k, 0.0, n))),
                                         **common))
            except CalibrationError as exc:
                notes.append(f"cross-validation of {sub} failed: {exc}")
        if cv:
            recommendation = recommend_subset(cv)
    study = None
    if pose_study:
        if not len(ver):
            raise CalibrationError("the pose-count study needs verification rows; mark some rows as verification")
        per = cal.equations_per_row
        smallest = after.selection.n_expected // per + 1
        counts = sorted({int(c) for c in np.linspace(smallest, len(cal), min(8, len(cal) - smallest + 1))})
        study = error_versus_pose_count(model, cal, ver, counts=counts, repeats=pose_study_repeats,
                                        rng=np.random.default_rng(seed + 1), subset=subset, **common)
    return CalibrationRun(cell.name, model, before, after, v_before, v_after, cv, recommendation, notes, study, seed,
                          choice)


def _stats_keys(summary: dict[str, Any]) -> dict[str, Any]:
    keys = ("position_rms_m", "position_max_m", "position_mean_m", "position_std_m", "orientation_rms_rad",
            "orientation_max_rad", "orientation_mean_rad", "orientation_std_rad", "per_axis")
    return {k: summary[k] for k in keys}


def run_to_json(run: CalibrationRun, *, cell_path: str | None = None) -> dict[str, Any]:
    """The result JSON: DESIGN.md section 4's keys, and more (SI units)."""
    a = run.after
    model = run.model
    world_params = a.world_model_params()
    nominal_world = run.before.world_model_params()
    obs = a.observability
    params = []
    for k, (name, unit) in enumerate(zip(model.param_names, model.param_units, strict=True)):
        entry = {"name": name, "unit": unit, "nominal": float(model.nominal[k]),
                 "start": float(a.start[k]), "identified": float(a.params[k]),
                 "delta": float(a.params[k] - a.start[k]), "std": finite_or_none(a.std[k]),
                 "identified_world": None if world_params is None else float(world_params[k]),
                 "free": bool(a.selection.free[k])}
        if name in a.selection.removed:
            entry["held_because"] = a.selection.removed[name]
        params.append(entry)
    out: dict[str, Any] = {
        "format": "robocal-result/1",
        "software": {"robocal": __version__},
        "cell": {"name": run.cell_name, "path": cell_path},
        "model": model.convention,
        "model_choice": None if run.choice is None else run.choice.as_dict(),
        "subset": a.selection.subset,
        "loss": a.loss,
        "seeds": {"cross_validation": run.seed},
        "converged": a.convergence.converged,
        "iterations": a.convergence.iterations,
        "convergence": {"reason": a.convergence.reason, "method": a.convergence.method,
                        "cost_history": a.convergence.cost_history, "evaluations": a.convergence.evaluations},
        "observability": {**obs.as_dict(), "cond": finite_or_none(obs.cond), "log_det": finite_or_none(obs.log_det)},
        "parameters": params,
        "held_parameters": a.selection.removed,
        "noise": {"position_m": a.noise.position_m, "orientation_rad": a.noise.orientation_rad,
                  "given": a.noise.given},
        "variance_factor": a.variance_factor,
        "correlation": {"names": a.free_names, "matrix": a.correlation.tolist()},
        "warnings": a.warnings + run.notes,
        "outliers": [{"id": o.id, "chi2": o.chi2, "threshold": o.threshold} for o in a.outliers],
        "initial_base_tool": {"method": a.initial.method, "position_rms_m": finite_or_none(a.initial.rms_m)},
        "T_world_base": a.T_world_base().tolist(),
        "measurement_frame_rotation": a.W[:3, :3].tolist(),
        "calibration": {"n": len(a.calibration_ids), "position_rms_m": a.calibration_rms[0],
                        "orientation_rms_rad": finite_or_none(a.calibration_rms[1]),
                        "before": {"position_rms_m": run.before.calibration_rms[0],
                                   "orientation_rms_rad": finite_or_none(run.before.calibration_rms[1])}},
        "nominal_world_parameters": None if nominal_world is None else nominal_world.tolist(),
    }
    if run.verification_after is not None:
        sb, sa = run.verification_before.summary(), run.verification_after.summary()
        out["verification"] = {"n": sa["n"], "before": _stats_keys(sb), "after": _stats_keys(sa),
                               "per_pose": {"before": run.verification_before.per_pose(),
                                            "after": run.verification_after.per_pose()}}
    else:
        out["verification"] = {"n": 0, "before": None, "after": None}
    if run.pose_study is not None:
        out["pose_study"] = run.pose_study
    if run.cross_validation:
        out["cross_validation"] = {"results": [c.as_dict() for c in run.cross_validation],
                                   **(run.recommendation or {})}
    return out


def record_in_cell(cell_dir: str | Path, result: dict[str, Any]) -> Path:
    """Store `result` as the cell's latest identification (identification.json, atomically) and point
    cell.json at it, so that the workbench and `robocal report` find it."""
    from calib.io import save_json_atomic

    cell_dir = Path(cell_dir)
    save_json_atomic(cell_dir / RESULT_FILE, result)
    config_path = cell_dir / "cell.json"
    config = json.loads(config_path.read_text())
    if config.get("latest_identification") != RESULT_FILE:
        config["latest_identification"] = RESULT_FILE
        save_json_atomic(config_path, config)
    return cell_dir / RESULT_FILE

