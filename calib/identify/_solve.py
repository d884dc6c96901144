"""Nonlinear least-squares identification of kinematic parameters (book sections 5.I and 13.2).

From the nominal model, BASE and TOOL are first placed from the data in closed form (`_initial`), the
measurements are expressed in a frame rotated so that this BASE has no rotation (every convention's
BASE form is then far from its singularities; the rotation is undone in every reported pose), the
identifiable parameters of the chosen subset are selected (`_subsets`), and Levenberg-Marquardt
(scipy's MINPACK `lm`, or `trf` for a robust loss) refines them with the analytic Jacobian. Noise the
cell does not declare is estimated from the residuals, one variance component per measurement type,
alternating with the fit (`_variance`); declared noise is tested against them. An optional prior on
the deviations from nominal (`_prior`) adds one row per parameter: a MAP fit. The covariance (the
posterior one with a prior), standard deviations and correlations come from the whitened Jacobian at
the solution.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, cast

import numpy as np
import numpy.typing as npt
from scipy import optimize, stats

from calib import se3
from calib.errors import CalibrationError, ConversionError
from calib.identify._correlation import CorrelationGroup, correlation_groups, correlation_summary
from calib.identify._error_stats import pose_error_stats
from calib.identify._initial import BaseToolGuess, frames_from_points, initial_from_poses, initial_from_positions
from calib.identify._observability import Observability, observability
from calib.identify._observations import (
    Evaluation,
    MeasurementNoise,
    Observations,
    evaluate,
    residual_jacobian,
    residuals,
)
from calib.identify._prior import Prior
from calib.identify._subsets import ParameterSelection, select_parameters
from calib.identify._variance import MAX_ROUNDS as VCE_MAX_ROUNDS
from calib.identify._variance import TOLERANCE as VCE_TOLERANCE
from calib.identify._variance import (
    NoiseEstimate,
    component_groups,
    group_factors,
    noise_estimate,
    redundancy_numbers,
    updated_noise,
)
from calib.models import KinematicModel

Array = npt.NDArray[np.float64]
Loss = Literal["linear", "soft_l1", "huber", "cauchy"]
LOSSES: tuple[str, ...] = ("linear", "soft_l1", "huber", "cauchy")


#: scipy's least_squares stopping statuses in plain words (its own messages name its tolerances).
CONVERGED_BECAUSE = {
    1: "converged: the gradient vanished",
    2: "converged: the cost stopped decreasing (relative change below 1e-12)",
    3: "converged: the parameters stopped changing (relative step below 1e-10)",
    4: "converged: the cost and the parameters both stopped changing",
}


class ConvergenceError(CalibrationError):
    """The solver stopped without converging."""


class Cancelled(CalibrationError):
    """The user cancelled a long computation."""


@dataclass(frozen=True)
class Progress:
    """One solver iteration, for progress bars and live plots."""

    iteration: int
    cost: float
    max_iterations: int


@dataclass(frozen=True)
class Convergence:
    """How the solver ran.

    Attributes:
        converged: whether a tolerance was met.
        iterations: Jacobian evaluations, one per Levenberg-Marquardt iteration (of every round, when the
            noise is estimated: each round re-solves with the noise of the previous one).
        evaluations: residual evaluations.
        cost_history: 0.5 * sum of squared whitened residuals (and prior rows) at each iteration's start, and at
            the end; it jumps between rounds of the noise estimation, which whiten differently.
        reason: the stopping reason in words.
        method: "lm" or "trf".
        solve_seconds: wall time of the least-squares solve alone (start point to solution).
    """

    converged: bool
    iterations: int
    evaluations: int
    cost_history: list[float]
    reason: str
    method: str
    solve_seconds: float = float("nan")


@dataclass(frozen=True)
class Outlier:
    """A row whose residual is far outside the noise model."""

    id: str
    chi2: float
    threshold: float


@dataclass(frozen=True, eq=False)
class Identification:
    """An identified model and how sure we are of it.

    Attributes:
        model: the model (its nominal parameters are the nominal robot, BASE and TOOL as given).
        params: (n_params,) identified parameters, in the aligned measurement frame (see `W`).
        start: (n_params,) the start point: nominal with BASE and TOOL from the data.
        selection: which parameters were identified, and why the others were held.
        convergence: the solver report.
        observability: of the identified parameters at the solution (whitened, scaled Jacobian).
        covariance: (t, t) of the identified parameters, SI units.
        std: (n_params,) standard deviations, NaN for held parameters.
        correlation: (t, t).
        variance_factor: a-posteriori variance factor s0^2 = sum r^2 / redundancy of the whitened measurement
            residuals (1 when the noise was estimated).
        noise: the measurement noise used for whitening: declared, or estimated from the residuals.
        W: (4, 4) rotation of the measurement frame used internally: aligned = W . world.
        initial: the closed-form BASE/TOOL guess.
        outliers: rows far outside the noise model.
        warnings: correlation and other warnings, in words.
        loss: the loss function.
        calibration_rms: in-sample position RMS (m) and orientation RMS (rad).
        calibration_ids: the rows fitted.
        noise_estimate: where the noise came from: estimated per measurement type with its uncertainty,
            or declared and tested against the residuals.
        prior: the prior on deviations from nominal (a MAP fit), or None.
        dof: equations minus identified parameters.
        redundancy: the measurement rows' share of the degrees of freedom (dof without a prior; a prior
            takes some).
        flagged_rows: every row beyond the outlier threshold; `outliers` is empty when most rows are
            flagged (then the model, not the rows, is wrong, and a warning says so).
        correlation_groups: groups of strongly correlated parameters (one summary line in `warnings`).
    """

    model: KinematicModel
    params: Array
    start: Array
    selection: ParameterSelection
    convergence: Convergence
    observability: Observability
    covariance: Array
    std: Array
    correlation: Array
    variance_factor: float
    noise: MeasurementNoise
    W: Array
    initial: BaseToolGuess
    outliers: list[Outlier]
    warnings: list[str]
    loss: str
    calibration_rms: tuple[float, float]
    calibration_ids: tuple[str, ...] = field(default_factory=tuple)
    noise_estimate: NoiseEstimate | None = None
    prior: Prior | None = None
    dof: int = 0
    redundancy: float = float("nan")
    flagged_rows: list[Outlier] = field(default_factory=list)
    correlation_groups: list[CorrelationGroup] = field(default_factory=list)

    @property
    def free_names(self) -> list[str]:
        return [n for n, f in zip(self.model.param_names, self.selection.free, strict=True) if f]

    def predict(self, qs: npt.ArrayLike) -> Array:
        """T_world_measured predicted for joint readings qs (N, n), in the original measurement frame."""
        return se3.inverse(self.W) @ self.model.fk(self.params, qs)

    def T_world_base(self) -> Array:  # noqa: N802 (frame-named transform, DESIGN.md section 3)
        """The identified BASE transform in the original measurement frame."""
        return se3.inverse(self.W) @ self.model.block_transform(self.params, "base")

    def world_model_params(self) -> Array | None:
        """The identified parameters with the frame rotation folded back into BASE (original world), or
        None where this convention's BASE cannot express that placement (its singularity); the
        URDF form (`world_urdf_model`) always can."""
        try:
            return self.model.with_base_tool(self.params, se3.inverse(self.W), np.eye(4))
        except ConversionError:
            return None

    def world_urdf_model(self) -> KinematicModel:
        """The identified robot as a URDF joint-origin model in the original measurement frame (exact)."""
        from calib.models import urdf_model_from_model

        um = urdf_model_from_model(self.model, self.params)
        return um.with_nominal(um.with_base_tool(um.nominal, se3.inverse(self.W), np.eye(4)))


def check_rows(model: KinematicModel, obs: Observations) -> None:
    """Refuse data that cannot calibrate: no rows, identical configurations, readings outside the limits."""
    if len(obs) == 0:
        raise CalibrationError("there are no measured calibration rows; measure some configurations first")
    if obs.qs.shape[1] != model.n_joints:
        raise CalibrationError(f"the rows have {obs.qs.shape[1]} joint readings but the robot has {model.n_joints}")
    if len(obs) > 1 and np.ptp(obs.qs, axis=0).max() < 1e-9:
        raise CalibrationError(f"all {len(obs)} calibration configurations are identical; calibration needs the "
                               "robot measured in different configurations")
    lim = model.joint_limits
    tol = 1e-9
    out = (obs.qs < lim[:, 0] - tol) | (obs.qs > lim[:, 1] + tol)
    if out.any():
        r, j = np.argwhere(out)[0]
        unit = "rad" if model.joints[j].kind == "revolute" else "m"
        raise CalibrationError(
            f"row {obs.ids[r]}: joint {model.joint_names[j]} = {obs.qs[r, j]:.6g} {unit} is outside its limits "
            f"[{lim[j, 0]:.6g}, {lim[j, 1]:.6g}] ({int(out.sum())} readings outside in all); check the joint units "
            "(rad vs deg) and the joint order, or correct the limits in the robot description")


class TooFewMeasurementsError(CalibrationError):
    """Fewer measured rows than the selected parameters need.

    Attributes:
        rows: the rows there are.
        needed: the rows the parameters need.
    """

    def __init__(self, message: str, *, rows: int, needed: int) -> None:
        super().__init__(message)
        self.rows, self.needed = rows, needed


def check_row_count(obs: Observations, selection: ParameterSelection) -> None:
    """Refuse fewer equations than the selected parameters need (6m > t for poses, 3m > t for positions).

    Raises:
        TooFewMeasurementsError: naming the rows there are and the rows needed.
    """
    per = obs.equations_per_row
    m_eq = len(obs) * per
    t = max(selection.n_free, selection.n_expected)
    if m_eq <= t:
        need = t // per + 1
        raise TooFewMeasurementsError(
            f"too few measurements: {len(obs)} rows give {m_eq} equations for {t} parameters ({per}m > t needs "
            f"m >= {need}); measure at least {need} configurations or identify a smaller subset (base-tool)",
            rows=len(obs), needed=need)


def _initial_guess(model: KinematicModel, obs: Observations) -> BaseToolGuess:
    F = model.fk(None, obs.qs)
    if obs.kind == "pose":
        return initial_from_poses(F, np.asarray(obs.T_meas))
    if obs.kind == "position":
        return initial_from_positions(F, np.asarray(obs.p_meas))
    pts_tool = np.asarray(obs.points_tool)
    poses = frames_from_points(pts_tool, np.asarray(obs.points_meas))
    if poses is not None:  # each row's pose from its points (point-set fit), then as for poses
        return initial_from_poses(F, poses)
    guess = initial_from_positions(F, np.asarray(obs.points_meas)[:, 0, :])
    T_tool = guess.T_tool_measured.copy()
    T_tool[:3, 3] -= pts_tool[0]
    return BaseToolGuess(guess.T_world_base, T_tool, guess.rms_m, guess.method)


def should_stop(cancel: threading.Event | Callable[[], bool] | None) -> bool:
    """True when `cancel` (an Event, a callable or None) asks to stop."""
    if cancel is None:
        return False
    return cancel.is_set() if isinstance(cancel, threading.Event) else bool(cancel())


def identify(model: KinematicModel, obs: Observations, *, subset: str | Sequence[str] = "complete",
             loss: str = "linear", f_scale: float = 3.0, noise: MeasurementNoise | None = None,
             scaling: str = "unit", max_iterations: int = 100, jacobian: Literal["analytic", "fd"] = "analytic",
             progress: Callable[[Progress], None] | None = None,
             cancel: threading.Event | Callable[[], bool] | None = None,
             start: npt.ArrayLike | None = None, outlier_probability: float = 0.999,
             prior: Prior | None = None, initial: BaseToolGuess | None = None) -> Identification:
    """Identify the parameters of `model` from calibration observations.

    Args:
        model: the nominal model (BASE and TOOL need not be known).
        obs: the calibration rows.
        subset: "base-tool", "offsets-lengths", "complete" or a list of parameter names.
        loss: "linear" (Levenberg-Marquardt) or a robust loss of scipy ("soft_l1", "huber", "cauchy"),
            with `f_scale` in units of the noise standard deviation.
        noise: measurement noise for whitening. Declared (`given`), it is used as it is and tested against
            the a-posteriori variance factor (a warning when they disagree). Otherwise (and when None) it is
            only the start of the estimation: one variance component per measurement type (position,
            orientation) is estimated from the residuals (Helmert/Förstner, `_variance`), iterated with
            the fit until it is consistent with them.
        scaling: column scaling for the observability figures ("none", "unit", "expected").
        max_iterations: iteration limit; reaching it is an error.
        jacobian: "analytic", or "fd" (scipy's finite differences, for comparison only).
        progress: called once per iteration.
        cancel: an Event or callable; when set, the solve stops with `Cancelled`.
        start: a start vector instead of the closed-form BASE/TOOL placement (in the world frame).
        outlier_probability: rows whose chi-square exceeds this quantile are reported as outliers.
        prior: a prior on the deviations from the model's nominal parameters (`_prior`): the fit is then
            maximum a posteriori and the covariance the posterior one.
        initial: BASE and TOOL to start from (for the model's nominal forward kinematics, as `_initial`
            gives them) instead of the closed-form placement from `obs`, such as a hand/eye solution's.

    Raises:
        CalibrationError: too few rows for the parameters (6m > t for poses, 3m > t for positions),
            identical configurations, readings outside the joint limits, non-convergence, cancellation.
    """
    if loss not in LOSSES:
        raise CalibrationError(f"loss must be one of {', '.join(LOSSES)}, got {loss!r}")
    noise = noise or MeasurementNoise()
    check_rows(model, obs)

    if start is None:
        guess = initial or _initial_guess(model, obs)
        W = se3.make_transform(guess.T_world_base[:3, :3].T, np.zeros(3))
        obs_a = obs.rotated(W)
        try:
            p0 = model.with_base_tool(model.nominal, W @ guess.T_world_base, guess.T_tool_measured)
        except ConversionError as exc:
            raise CalibrationError(f"the data-fitted BASE/TOOL cannot be written in the {model.convention} "
                                   f"model: {exc}") from exc
    else:
        guess = BaseToolGuess(np.eye(4), np.eye(4), float("nan"), "given start vector")
        W = np.eye(4)
        obs_a = obs
        p0 = np.asarray(start, dtype=np.float64)
    p0 = model.normalized(p0)

    J0 = residual_jacobian(model, p0, obs_a, noise).reshape(-1, model.n_params)
    selection = select_parameters(model, J0, subset)
    free = selection.free
    free_idx = np.flatnonzero(free)
    t = selection.n_free
    m_eq = J0.shape[0]
    check_row_count(obs, selection)

    sigma_prior = prior.sigma(model)[free] if prior is not None else np.full(t, np.inf)
    prior_cols = np.flatnonzero(np.isfinite(sigma_prior))
    prior_center = model.nominal[free][prior_cols]
    prior_weight = 1.0 / sigma_prior[prior_cols]
    n_prior = prior_cols.size
    J_prior = np.zeros((n_prior, t))
    J_prior[np.arange(n_prior), prior_cols] = prior_weight

    history: list[float] = []
    counters = {"jac": 0, "fun": 0, "round_jac": 0}
    state: dict[str, MeasurementNoise] = {"noise": noise}

    def full(x: Array) -> Array:
        p = p0.copy()
        p[free] = x
        return p

    last: dict[str, object] = {}

    def fun(x: Array) -> Array:
        if should_stop(cancel):
            raise Cancelled("identification cancelled")
        counters["fun"] += 1
        ev = evaluate(model, full(x), obs_a, state["noise"])
        last["x"], last["ev"] = x.copy(), ev
        return np.concatenate([ev.residuals.reshape(-1), (x[prior_cols] - prior_center) * prior_weight])

    def jac(x: Array) -> Array:
        counters["jac"] += 1
        counters["round_jac"] += 1
        # The solver evaluates the residuals at x just before asking for the Jacobian there: reuse them.
        if not ("x" in last and np.array_equal(last["x"], x)):  # type: ignore[arg-type]
            fun(x)
        ev = last["ev"]
        assert isinstance(ev, Evaluation)
        r = np.concatenate([ev.residuals.reshape(-1), (x[prior_cols] - prior_center) * prior_weight])
        history.append(0.5 * float(r @ r))
        if progress is not None:
            progress(Progress(counters["jac"], history[-1], max_iterations))
        if counters["round_jac"] > max_iterations:
            raise _IterationLimit
        Jm = residual_jacobian(model, ev.params, obs_a, state["noise"], evaluation=ev, columns=free_idx)
        return np.vstack([Jm.reshape(m_eq, -1), J_prior])

    method = "lm" if loss == "linear" else "trf"
    kwargs: dict[str, Any] = {"method": method, "x_scale": "jac", "ftol": 1e-12, "xtol": 1e-10, "gtol": 1e-12,
                              "max_nfev": 50 * max_iterations}
    if loss != "linear":
        kwargs.update(loss=loss, f_scale=f_scale)
    estimate = not noise.given
    groups = component_groups(obs.kind, obs.equations_per_row)
    x = p0[free]
    t_solve = time.perf_counter()
    separate, converged_noise, rounds, change = True, True, 0, 0.0
    while True:
        rounds += 1
        counters["round_jac"] = 0
        try:
            sol = optimize.least_squares(fun, x, jac=_jac_arg(jac if jacobian == "analytic" else "2-point"), **kwargs)
        except _IterationLimit:
            raise ConvergenceError(
                f"identification did not converge in {max_iterations} iterations (cost {history[-1]:.4g}); try "
                "more or better-spread configurations, a smaller parameter subset (offsets-lengths or base-tool), a "
                "robust loss (--loss soft_l1) if some rows are outliers, or check the joint order and units") from None
        if sol.status <= 0:
            raise ConvergenceError(f"identification failed: {sol.message}; try a smaller parameter subset or more "
                                   "configurations")
        ev = evaluate(model, model.normalized(full(sol.x)), obs_a, state["noise"])
        x = ev.params[free]
        Jw = residual_jacobian(model, ev.params, obs_a, state["noise"], evaluation=ev,
                               columns=free_idx).reshape(m_eq, -1)
        red = redundancy_numbers(Jw, J_prior).reshape(len(obs), -1)
        factors = group_factors(ev.residuals, red, groups)
        if not estimate:
            break
        new, separate = updated_noise(state["noise"], factors, groups)
        change = max(abs(np.log(new.position_m / state["noise"].position_m)),
                     abs(np.log(new.orientation_rad / state["noise"].orientation_rad)))
        state["noise"] = new
        if change < VCE_TOLERANCE or rounds >= VCE_MAX_ROUNDS:
            converged_noise = change < VCE_TOLERANCE
            # The step left the solution where it was to within the tolerance: evaluate at the final noise.
            ev = evaluate(model, ev.params, obs_a, new)
            Jw = residual_jacobian(model, ev.params, obs_a, new, evaluation=ev, columns=free_idx).reshape(m_eq, -1)
            factors = group_factors(ev.residuals, red, groups)
            break
    t_solve = time.perf_counter() - t_solve
    noise = state["noise"]
    params = ev.params
    r = ev.residuals
    history.append(0.5 * float(np.sum(r * r)))
    iterations = counters["jac"] if jacobian == "analytic" else int(sol.nfev) // (t + 1)
    convergence = Convergence(True, iterations, counters["fun"], history,
                              CONVERGED_BECAUSE.get(int(sol.status), str(sol.message)), method, t_solve)
    noise_report = noise_estimate(noise, factors, groups, len(obs), estimated=estimate, separate=separate,
                                  rounds=rounds, converged=converged_noise)

    dof = m_eq - t
    s0 = float(np.sum(r * r) / max(float(red.sum()), 1e-300))
    # The SVD of the small triangular factor gives J's singular values and right vectors exactly,
    # without forming the tall left factor. With a prior, the normal matrix is J^T J + P^T P: the posterior.
    _, s, Vt = np.linalg.svd(np.linalg.qr(np.vstack([Jw, J_prior]), mode="r"))
    inv_s2 = np.where(s > 1e-12 * s[0], 1.0 / (s * s), 0.0)
    # Declared noise is taken as it is (its test says whether it fits); estimated noise has s0 = 1 by
    # construction, except when it is one pooled factor on a default ratio (then the covariance carries s0).
    cov = (Vt.T * inv_s2) @ Vt * (1.0 if noise.given or separate else s0)
    std_free = np.sqrt(np.diag(cov))
    corr = cov / np.outer(std_free, std_free)
    std = np.full(model.n_params, np.nan)
    std[free] = std_free
    names = [n for n, f in zip(model.param_names, free, strict=True) if f]
    units = [u for u, f in zip(model.param_units, free, strict=True) if f]
    obsv = observability(Jw, names, units, scaling=scaling)
    groups_corr = correlation_groups(corr, names, model, obs)
    warnings_out = list(noise_report.warnings)
    if not noise_report.converged:
        warnings_out.append(f"the noise estimate did not settle in {rounds} rounds (last change {change:.2g}); its "
                            "values and the covariance are approximate: declare the noise in cell.json")
    if groups_corr:
        warnings_out.append(correlation_summary(groups_corr))
    if obsv.rank < t:
        warnings_out.append(f"the identified set is rank-deficient at the solution ({obsv.rank} of {t}): "
                            + "; ".join(obsv.unobservable[:3]))

    threshold = float(stats.chi2.ppf(outlier_probability, obs.equations_per_row))
    scale = 1.0 if noise.given or separate else s0
    flagged = _outliers(model, params, free, obs_a, noise, r, scale, threshold, loss)
    outliers = flagged
    if len(flagged) > max(2, len(obs) // 2):
        # When most rows disagree with the fit, the model (or the data's units) is wrong, not the rows.
        outliers = []
        warnings_out.append(
            f"{len(flagged)} of {len(obs)} rows are outside the noise model: the model, not the data, is likely "
            "wrong: the parameter subset may be too small for this robot (try offsets-lengths or complete), the "
            "kinematic convention, joint order or robot description may not match the robot, or the units of the "
            "measurements (m vs mm, rad vs deg) may be wrong" + ("; the declared noise may also be too small"
                                                                 if noise.given else ""))
    elif outliers and estimate:
        warnings_out.append(
            f"the noise was estimated with the {len(outliers)} outlier row(s) in, which inflate it (position "
            f"{noise.position_m * 1e3:.3g} mm per component): remove or re-measure them, or declare the noise in "
            "cell.json")
    T_pred = ev.frames[:, -1]
    calib_rms = _rms_errors(obs_a, T_pred)
    return Identification(model=model, params=params, start=p0, selection=selection, convergence=convergence,
                          observability=obsv, covariance=cov, std=std, correlation=corr, variance_factor=s0,
                          noise=noise, W=W, initial=guess, outliers=outliers, warnings=warnings_out, loss=loss,
                          calibration_rms=calib_rms, calibration_ids=obs.ids, noise_estimate=noise_report,
                          prior=prior, dof=dof, redundancy=float(red.sum()), flagged_rows=flagged,
                          correlation_groups=groups_corr)


class _IterationLimit(Exception):
    pass


def _jac_arg(jac: Callable[[Array], Array] | str) -> Any:
    """least_squares' `jac` as its signature should accept it.

    scipy's least_squares is unannotated, so the type checker infers `jac: str` from the default
    '2-point'; a callable returning the Jacobian is documented and accepted.
    """
    return cast(Any, jac)


def _outliers(model: KinematicModel, params: Array, free: npt.NDArray[np.bool_], obs: Observations,
              noise: MeasurementNoise, r: Array, scale: float, threshold: float, loss: str) -> list[Outlier]:
    """Rows whose chi-square (whitened residuals over `scale`, the variance factor the noise lacks) is
    beyond `threshold`, judged against a robust fit.

    A least-squares fit spreads one blunder over every row (swamping), so when the plain fit flags
    anything, the rows are judged on the residuals of a soft-L1 refit instead, which the blunder does
    not pull.
    """
    scale = max(scale, 1e-300)
    chi2 = np.sum(r * r, axis=1) / scale
    if loss == "linear" and np.any(chi2 > threshold):
        p0 = params.copy()

        def fun(x: Array) -> Array:
            p = p0.copy()
            p[free] = x
            return residuals(model, p, obs, noise).reshape(-1) / np.sqrt(scale)

        def jac(x: Array) -> Array:
            p = p0.copy()
            p[free] = x
            return residual_jacobian(model, p, obs, noise, columns=np.flatnonzero(free)).reshape(r.size, -1) \
                / np.sqrt(scale)

        robust = optimize.least_squares(fun, params[free], jac=_jac_arg(jac), method="trf", loss="soft_l1", f_scale=3.0,
                                        x_scale="jac", max_nfev=200)
        chi2 = np.sum(robust.fun.reshape(r.shape) ** 2, axis=1)
    return [Outlier(obs.ids[i], float(chi2[i]), threshold) for i in np.flatnonzero(chi2 > threshold)]


def _rms_errors(obs: Observations, T_pred: Array) -> tuple[float, float]:
    """Position RMS (m) and orientation RMS (rad, NaN without orientations) of the rows' errors, as
    verification reports them (`pose_error_stats`), so that in-sample and held-out figures compare."""
    stats = pose_error_stats(obs, T_pred)
    pn, rn = stats.position_norms, stats.rotation_norms
    return float(np.sqrt(np.mean(pn**2))), float(np.sqrt(np.mean(rn**2))) if rn.size else float("nan")