"""The identification pipeline on a cell, and its result JSON (DESIGN.md section 4).

`calibrate_cell` runs what `robocal identify` promises: the nominal model in the chosen convention, the
"before" fit (nominal with only BASE and TOOL identified) and the "after" fit (the chosen subset) on
the calibration rows, forward verification of both on the verification rows, and for small data sets
cross-validation of every candidate (subset, and prior strength for all but base-tool) with a
recommendation; subset "auto" fits the recommended candidate.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from calib import __version__
from calib.cell import RESULT_FILE
from calib.errors import CalibrationError
from calib.identify._error_stats import pose_error_stats
from calib.identify._initial import initial_from_poses
from calib.identify._linear_cell import MethodChoice, choose_method
from calib.identify._observations import (
    MeasurementNoise,
    excluded_observations,
    noise_from_cell,
    observations_from_cell,
)
from calib.identify._plausibility import check_changes
from calib.identify._prior import PRIOR_STRENGTHS, prior_from_strength
from calib.identify._solve import Identification, Outlier, Progress, TooFewMeasurementsError, identify
from calib.identify._subsets import SUBSETS
from calib.identify._verify import CrossValidation, cross_validate, error_versus_pose_count, recommend_subset, verify
from calib.io import finite_or_none
from calib.models import KinematicModel, ModelChoice, choose_model

if TYPE_CHECKING:
    from calib.cell import Cell

#: Cross-validation leaves one row out up to this many calibration rows, and uses 10 folds beyond.
LOO_MAX_ROWS = 40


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
    weighted_rows: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    method: dict[str, Any] | None = None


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
                   cancel: Any = None, pose_study: bool = False, pose_study_repeats: int = 5,
                   allow_large_changes: bool = False, prior: float | None = None,
                   prior_strengths: Sequence[float | None] = PRIOR_STRENGTHS,
                   method: str = "error-model") -> CalibrationRun:
    """Identify a cell's robot and verify it.

    Args:
        cell: the cell.
        convention: "auto", "dh", "hayati", "cpc", "mcpc" or "urdf".
        subset: "base-tool", "offsets-lengths", "complete", comma-separated parameter names, or "auto": the
            candidate (subset and prior strength) cross-validation recommends.
        loss: "linear" or a robust loss.
        scaling: column scaling for the observability figures.
        noise: measurement noise; default from cell.json measurement.noise (declared: tested against the
            residuals), else estimated from the residuals.
        cross_validation: "auto" (when the cell has fewer than 40 calibration rows, or no verification
            rows), "always" or "never".
        folds: folds for cross-validation (None: leave-one-out up to 40 rows, 10 folds beyond).
        seed: seeds the folds.
        progress: called with a stage name ("before", "after", "cv:<candidate>") and the solver progress.
        cancel: an Event or callable that stops the run.
        pose_study: also fit random subsets of 2, 3, ... up to all calibration rows and verify each
            (book Fig. 13.3.2: verification error against the number of calibration poses).
        pose_study_repeats: random subsets per count.
        allow_large_changes: accept kinematic parameters that move further than a calibration can (a
            modified robot); otherwise such a fit is refused as a wrong model, joint order or zero.
        prior: the strength of the prior on deviations from nominal of the "after" fit (a multiple of the
            manufacturing tolerances of `calib.identify.TOLERANCES`), None for none; ignored with subset "auto".
        prior_strengths: the prior strengths cross-validation tries with each subset but base-tool (which
            has no parameters with a tolerance).
        method: "error-model" (from the nominal robot), "linear" (the linear solution of book chapter 6,
            BASE and TOOL refined; no cross-validation), "linear+error-model" (the error model from the
            linear solution; the prior, if any, is then about the linear solution), or "auto" (the error
            model from the nominal, unless it fails or ends far above the noise: `_linear_cell`). The run's
            `method` says which was used and why.

    Raises:
        ImplausibleDataError: the data cannot belong to the nominal robot (units, another robot), checked
            before solving, or the identified robot is not a calibration of the nominal one.
        CalibrationError: subset "auto" without cross-validation, and whatever identification raises.
    """
    choice = cell_model_choice(cell, convention)
    model, notes = choice.model, list(choice.warnings)
    noise = noise or noise_from_cell(cell)
    cal = observations_from_cell(cell, "calibration")
    ver = observations_from_cell(cell, "verification")
    if subset == "auto" and cross_validation == "never":
        raise CalibrationError("subset auto takes the subset and prior that cross-validation recommends; allow "
                               "cross-validation or name a subset")
    if method == "linear" and subset == "auto":
        raise CalibrationError("the linear method identifies every parameter; subset auto chooses among "
                               "error-model fits: use --method linear+error-model or name no subset")

    def stage(name: str) -> Callable[[Progress], None] | None:
        if progress is None:
            return None
        report = progress  # narrowed to the callable, which the lambda below captures
        return lambda p: report(name, p)

    common = {"loss": loss, "noise": noise, "scaling": scaling, "cancel": cancel}
    n_excluded = int(np.sum((cell.splits_array == "calibration") & (cell.weights == 0)))

    def fit(fit_model: KinematicModel = model, **kwargs: Any) -> Identification:
        try:
            return identify(fit_model, cal, **kwargs, **common)
        except TooFewMeasurementsError as exc:
            raise after_exclusions(exc, n_excluded) from None

    trial_subset = "complete" if subset == "auto" else subset
    resolved = choose_method(method, model, cal, lambda m: fit(m, subset=trial_subset, progress=stage("after"),
                                                               prior=None if subset == "auto" else
                                                               prior_from_strength(prior)),
                             declared_noise=noise.given) if len(cal) else \
        MethodChoice(method, "error-model", "no calibration rows", model)
    notes += list(resolved.notes)
    fit_model = resolved.model
    before = fit(subset="base-tool", progress=stage("before"))
    cv: list[CrossValidation] = []
    recommendation = None
    run_cv = resolved.used != "linear" and (subset == "auto" or cross_validation == "always" or
                                            (cross_validation == "auto" and (len(cal) < 40 or len(ver) == 0)))
    if run_cv:
        rng = np.random.default_rng(seed)
        n_folds = folds if folds is not None or len(cal) <= LOO_MAX_ROWS else 10
        for sub in SUBSETS:
            for strength in [None] if sub == "base-tool" else dict.fromkeys(prior_strengths):
                candidate = prior_from_strength(strength)
                label = sub if candidate is None else f"{sub}, {candidate.label()}"
                try:
                    cv.append(cross_validate(fit_model, cal, subset=sub, rng=rng, folds=n_folds, prior=candidate,
                                             progress=None if progress is None else
                                             (lambda k, n, s=label: progress(f"cv:{s}", Progress(k, 0.0, n))),
                                             **common))
                except CalibrationError as exc:
                    notes.append(f"cross-validation of {label} failed: {exc}")
        if cv:
            recommendation = recommend_subset(cv)
    if subset == "auto":
        if recommendation is None:
            raise CalibrationError("subset auto needs cross-validation, and it failed for every candidate: "
                                   + "; ".join(notes))
        subset, prior = recommendation["recommended"], recommendation["recommended_prior_strength"]
    if resolved.used == "linear":
        after = fit(fit_model, subset="base-tool", progress=stage("after"))
    elif resolved.trial is not None and subset == trial_subset:
        after = resolved.trial
    else:
        after = fit(fit_model, subset=subset, progress=stage("after"), prior=prior_from_strength(prior))
    if not allow_large_changes:
        check_changes(after.model, after.params, after.start, after.selection.free)
    v_before = verify(before, ver) if len(ver) else None
    v_after = verify(after, ver) if len(ver) else None
    study = None
    if pose_study:
        if not len(ver):
            raise CalibrationError("the pose-count study needs verification rows; mark some rows as verification")
        per = cal.equations_per_row
        smallest = after.selection.n_expected // per + 1
        counts = sorted({int(c) for c in np.linspace(smallest, len(cal), min(8, len(cal) - smallest + 1))})
        study = error_versus_pose_count(fit_model, cal, ver, counts=counts, repeats=pose_study_repeats,
                                        rng=np.random.default_rng(seed + 1), subset=subset,
                                        prior=prior_from_strength(prior), **common)
    return CalibrationRun(cell.name, model if resolved.nominal_frames else fit_model, before, after, v_before,
                          v_after, cv, recommendation, notes, study, seed, choice, weighted_rows(cell, after),
                          resolved.as_dict())


def after_exclusions(exc: TooFewMeasurementsError, n_excluded: int) -> TooFewMeasurementsError:
    """`exc` told in terms of the `n_excluded` calibration rows of weight 0 (unchanged when there are none)."""
    if not n_excluded:
        return exc
    return TooFewMeasurementsError(
        f"too few calibration rows: {exc.rows} remain after excluding {n_excluded} (weight 0), and the fit needs at "
        f"least {exc.needed}; include {exc.needed - exc.rows} of the excluded rows again, measure more "
        "configurations, or identify a smaller subset (base-tool)", rows=exc.rows, needed=exc.needed)


def weighted_rows(cell: Cell, fit: Identification) -> list[dict[str, Any]]:
    """The measured calibration and verification rows whose weight is not 1, in cell order: id, split,
    weight, and for an excluded row (weight 0) the error of `fit` there (`position_m`, `orientation_rad` as
    verification's per-pose rows: measured minus predicted; the fit never saw the row)."""
    rows = np.flatnonzero((cell.splits_array != "candidate") & (cell.weights != 1.0))
    excluded = excluded_observations(cell)
    errors = {r["id"]: r for r in pose_error_stats(excluded, fit.predict(excluded.qs)).per_pose()} if len(excluded) \
        else {}
    out = []
    for i in rows:
        rid = cell.ids[i]
        entry: dict[str, Any] = {"id": rid, "split": cell.splits[i], "weight": float(cell.weights[i])}
        if rid in errors:
            entry["position_m"] = errors[rid]["position_m"]
            entry["orientation_rad"] = errors[rid].get("orientation_rad")
        out.append(entry)
    return out


def _stats_keys(summary: dict[str, Any]) -> dict[str, Any]:
    keys = ("position_rms_m", "position_max_m", "position_mean_m", "position_std_m", "orientation_rms_rad",
            "orientation_max_rad", "orientation_mean_rad", "orientation_std_rad", "per_axis")
    return {k: summary[k] for k in keys}


def _outlier(o: Outlier) -> dict[str, Any]:
    return {"id": o.id, "chi2": o.chi2, "threshold": o.threshold}


def run_to_json(run: CalibrationRun, *, cell_path: str | None = None) -> dict[str, Any]:
    """The result JSON: DESIGN.md section 4's keys, and more (SI units)."""
    a = run.after
    model = run.model
    world_params = a.world_model_params()
    nominal_world = run.before.world_model_params()
    obs = a.observability
    prior_sigma = None if a.prior is None else a.prior.sigma(model)
    params = []
    for k, (name, unit) in enumerate(zip(model.param_names, model.param_units, strict=True)):
        entry = {"name": name, "unit": unit, "nominal": float(model.nominal[k]),
                 "start": float(a.start[k]), "identified": float(a.params[k]),
                 "delta": float(a.params[k] - a.start[k]), "std": finite_or_none(a.std[k]),
                 "identified_world": None if world_params is None else float(world_params[k]),
                 "free": bool(a.selection.free[k])}
        if name in a.selection.removed:
            entry["held_because"] = a.selection.removed[name]
        if prior_sigma is not None and entry["free"] and np.isfinite(prior_sigma[k]):
            entry["prior_std"] = float(prior_sigma[k])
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
        "method": run.method,
        "convergence": {"reason": a.convergence.reason, "method": a.convergence.method,
                        "cost_history": a.convergence.cost_history, "evaluations": a.convergence.evaluations},
        "observability": {**obs.as_dict(), "cond": finite_or_none(obs.cond), "log_det": finite_or_none(obs.log_det)},
        "parameters": params,
        "held_parameters": a.selection.removed,
        "noise": {"position_m": a.noise.position_m, "orientation_rad": a.noise.orientation_rad,
                  "given": a.noise.given, **(a.noise_estimate.as_dict() if a.noise_estimate else {})},
        "prior": None if a.prior is None else a.prior.as_dict(model),
        "variance_factor": a.variance_factor,
        "degrees_of_freedom": {"equations_minus_parameters": a.dof, "measurement_redundancy": a.redundancy},
        "correlation": {"names": a.free_names, "matrix": a.correlation.tolist()},
        "correlation_groups": [g.as_dict() for g in a.correlation_groups],
        "warnings": a.warnings + run.notes,
        "outliers": [_outlier(o) for o in a.outliers],
        "flagged_rows": [_outlier(o) for o in a.flagged_rows],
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
    out["data"] = {"calibration_ids": list(a.calibration_ids),
                   "excluded_ids": [r["id"] for r in run.weighted_rows if r["weight"] == 0],
                   "weights": {r["id"]: r["weight"] for r in run.weighted_rows},
                   "weighted_rows": run.weighted_rows}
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

