"""The identification method of a cell: error model, linear (book chapter 6), or linear then error model.

The error-model solver (`_solve`) starts from the nominal robot and, like every linearised method, fails
when the nominal is far off (the book: past about 15 degrees of axis misalignment, line 3996). The
linear methods (`_linear`) need no nominal; their solution, written in the cell's convention, starts the
error-model solver instead. `auto` runs the error model from the nominal and falls back to the linear
start when that fit fails, is refused as implausible against the nominal, or ends far above the noise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from calib.errors import CalibrationError
from calib.identify._initial import frames_from_points
from calib.identify._linear import LinearIdentificationError, LinearSolution, linear_identify
from calib.identify._observations import Observations
from calib.identify._plausibility import ImplausibleDataError, implausible_changes, preflight, robot_reach_m
from calib.identify._solve import ConvergenceError, Identification
from calib.models import KinematicModel, convert

METHODS: tuple[str, ...] = ("auto", "error-model", "linear", "linear+error-model")

#: auto: the error-model fit from the nominal "ends far above the noise" when its in-sample position RMS
#: exceeds this multiple of the linear solution's own (and FAR_FLOOR_M), or, with declared noise, when its
#: a-posteriori variance factor exceeds FAR_VARIANCE_FACTOR (residuals 3 times the noise).
FAR_ABOVE_LINEAR = 2.0
FAR_FLOOR_M = 1e-6
FAR_VARIANCE_FACTOR = 9.0
#: The linear robot's reach against the nominal's beyond this ratio (either way) is another robot or unit.
REACH_RATIO = 1.5


@dataclass(frozen=True, eq=False)
class MethodChoice:
    """Which method identified the cell, and why.

    Attributes:
        requested: the method asked for (one of METHODS).
        used: "error-model", "linear" or "linear+error-model".
        reason: why, in words.
        model: the model the "after" fit runs in: the nominal one, or its structure with the linear
            solution as its nominal parameters.
        linear: the linear solution, when one was computed.
        trial: auto's error-model fit from the nominal, to reuse when it was kept.
        notes: warnings in words.
        nominal_frames: False when `model` has frames of its own (see `start_model`): results then report
            its nominal (the linear solution) as the nominal column.
    """

    requested: str
    used: str
    reason: str
    model: KinematicModel
    linear: LinearSolution | None = None
    trial: Identification | None = None
    notes: tuple[str, ...] = ()
    nominal_frames: bool = True

    def as_dict(self) -> dict[str, Any]:
        return {"requested": self.requested, "used": self.used, "reason": self.reason,
                "linear": None if self.linear is None else self.linear.as_dict()}


def measured_poses(obs: Observations) -> np.ndarray:
    """(N, 4, 4) the measured frame's full pose per row: pose rows as they are, points rows by the point-set
    fit of their known points (three or more, not on one line).

    Raises:
        LinearIdentificationError: position-only rows, or points that do not fix a frame.
    """
    if obs.kind == "pose" and obs.T_meas is not None:
        return np.asarray(obs.T_meas)
    if obs.kind == "points" and obs.points_tool is not None and obs.points_meas is not None:
        frames = frames_from_points(obs.points_tool, obs.points_meas)
        if frames is not None:
            return frames
    raise LinearIdentificationError(
        f"the linear methods need full pose measurements (orientation too: chapter 6 solves the orientation "
        f"parameters from measured orientations), and this cell measures {obs.kind}s"
        + (" of points that do not fix a frame (fewer than 3, or on one line)" if obs.kind == "points" else "")
        + ": use the error-model method (--method error-model), or measure poses")


def linear_solution(model: KinematicModel, obs: Observations) -> LinearSolution:
    """The hybrid linear solution of the rows, or the recursive one where the rows suit only that.

    Raises:
        LinearIdentificationError: neither method can run on the rows (the hybrid method's reason, and
            the recursive one's when it differs).
    """
    poses = measured_poses(obs)
    try:
        return linear_identify(model.joints, obs.qs, poses, method="hybrid")
    except LinearIdentificationError as hybrid:
        try:
            return linear_identify(model.joints, obs.qs, poses, method="recursive")
        except LinearIdentificationError as recursive:
            text = str(hybrid) if str(recursive) == str(hybrid) else f"{hybrid}; and {recursive}"
            raise LinearIdentificationError(text) from None


def _same_structure(a: KinematicModel, b: KinematicModel) -> bool:
    """Whether the parameters of `b` mean the same joint geometry in `a` (BASE and TOOL aside)."""
    ones = (1,) * a.n_joints
    return (type(a) is type(b) and a.param_names == b.param_names and a.structure() == b.structure()
            and (a.placement.senses or ones) == (b.placement.senses or ones))


def start_model(model: KinematicModel, solution: LinearSolution) -> tuple[KinematicModel, list[str]]:
    """The linear solution as a model to identify in: `model`'s structure with the solution as its nominal
    parameters where the converted solution has that structure (BASE and TOOL are placed from the data
    again by the solver), else the converted solution itself, with a note.

    Raises:
        ImplausibleDataError: the solution is far larger or smaller than the nominal robot (length units).
    """
    converted = convert(solution.model, model.convention)
    ratio = robot_reach_m(converted) / max(robot_reach_m(model), 1e-12)
    if not 1.0 / REACH_RATIO < ratio < REACH_RATIO:
        raise ImplausibleDataError(
            f"the linear solution reaches {ratio:.3g} times as far as the nominal robot: the measurements are "
            "probably in another length unit than cell.json says, or belong to another robot")
    if _same_structure(model, converted):
        return model.with_nominal(converted.nominal), []
    return converted, [f"the linear solution's {model.convention} frames differ from the nominal model's (joint "
                       "senses or frame placement); its parameters are reported in its own frames, and their "
                       "'nominal' column is the linear solution"]


def _changes_note(model: KinematicModel, start: KinematicModel) -> list[str]:
    if start.param_names != model.param_names or start is model:
        return []
    changes = implausible_changes(model, start.nominal, model.nominal, np.ones(model.n_params, dtype=bool))
    if not changes:
        return []
    more = f" (and {len(changes) - 4} more)" if len(changes) > 4 else ""
    return [f"the linear solution differs from the nominal robot more than a calibration would: "
            f"{'; '.join(changes[:4])}{more}; the linear method found it from the data alone, so it is kept: check "
            "the robot description if this is not expected"]


def choose_method(requested: str, model: KinematicModel, cal: Observations,
                  fit: Callable[[KinematicModel], Identification], *, declared_noise: bool) -> MethodChoice:
    """Resolve `requested` (one of METHODS) on the calibration rows.

    Args:
        requested: "auto", "error-model", "linear" or "linear+error-model".
        model: the nominal robot in the cell's convention.
        cal: the calibration rows.
        fit: auto's trial: the error-model fit of a model from its nominal (the "after" fit's settings).
        declared_noise: whether the noise is declared (auto then also tests the trial's variance factor).

    Raises:
        CalibrationError: an unknown method; the linear methods on rows that do not suit them (requested);
            the preflight's refusal of data that cannot belong to the nominal robot (error-model).
    """
    if requested not in METHODS:
        raise CalibrationError(f"the identification method is one of {', '.join(METHODS)}, got {requested!r}")
    if requested == "error-model":
        return MethodChoice(requested, "error-model", "requested: the error model from the nominal robot", model,
                            notes=tuple(preflight(model, cal)))
    if requested != "auto":
        solution = linear_solution(model, cal)
        start, notes = start_model(model, solution)
        notes += preflight(start, cal) + _changes_note(model, start)
        what = "the linear solution" if requested == "linear" else "the error model from the linear solution"
        return MethodChoice(requested, requested, f"requested: {what} ({solution.method} method)", start, solution,
                            notes=tuple(notes), nominal_frames=_same_structure(model, start))
    try:
        solution = linear_solution(model, cal)
    except LinearIdentificationError as exc:
        return MethodChoice(requested, "error-model", f"the error model from the nominal: the linear methods cannot "
                            f"run on these rows ({exc})", model, notes=tuple(preflight(model, cal)))
    why = None
    trial = None
    notes: list[str] = []
    try:
        notes = preflight(model, cal)
        trial = fit(model)
    except (ConvergenceError, ImplausibleDataError) as exc:
        why = f"the error-model fit from the nominal failed ({exc})"
    if trial is not None:
        rms = trial.calibration_rms[0]
        if rms > FAR_ABOVE_LINEAR * solution.position_rms_m and rms > FAR_FLOOR_M:
            why = (f"the error-model fit from the nominal ended far above the noise: {rms * 1e3:.4g} mm in-sample "
                   f"RMS, {rms / solution.position_rms_m:.3g} times the linear solution's "
                   f"{solution.position_rms_m * 1e3:.4g} mm (a wrong minimum)")
        elif declared_noise and trial.variance_factor > FAR_VARIANCE_FACTOR:
            why = (f"the error-model fit from the nominal ended far above the declared noise (variance factor "
                   f"{trial.variance_factor:.3g})")
        else:
            return MethodChoice(requested, "error-model", f"the error model from the nominal converged to "
                                f"{rms * 1e3:.4g} mm in-sample RMS (the linear solution: "
                                f"{solution.position_rms_m * 1e3:.4g} mm)", model, solution, trial, tuple(notes))
    start, notes = start_model(model, solution)  # refuses a solution of another size (units, another robot)
    notes += _changes_note(model, start)
    return MethodChoice(requested, "linear+error-model", f"{why}; so the error model from the linear solution "
                        f"({solution.method} method)", start, solution, notes=tuple(notes),
                        nominal_frames=_same_structure(model, start))
