"""Nonlinear least-squares identification of kinematic parameters (book sections 5.I and 13.2).

From the nominal model, BASE and TOOL are first placed from the data in closed form (`_initial`), the
measurements are expressed in a frame rotated so that this BASE has no rotation (every convention's
BASE form is then far from its singularities; the rotation is undone in every reported pose), the
identifiable parameters of the chosen subset are selected (`_subsets`), and Levenberg-Marquardt
(scipy's MINPACK `lm`, or `trf` for a robust loss) refines them with the analytic Jacobian. The
covariance, standard deviations and correlations come from the whitened Jacobian at the solution.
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
from calib.identify._subsets import ParameterSelection, select_parameters
from calib.models import KinematicModel

Array = npt.NDArray[np.float64]
Loss = Literal["linear", "soft_l1", "huber", "cauchy"]
LOSSES: tuple[str, ...] = ("linear", "soft_l1", "huber", "cauchy")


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
        iterations: Jacobian evaluations, one per Levenberg-Marquardt iteration.
        evaluations: residual evaluations.
        cost_history: 0.5 * sum of squared whitened residuals at each iteration's start, and at the end.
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
        variance_factor: a-posteriori variance factor s0^2 = sum r^2 / (m - t) of the whitened residuals.
        noise: the measurement noise used for whitening.
        W: (4, 4) rotation of the measurement frame used internally: aligned = W . world.
        initial: the closed-form BASE/TOOL guess.
        outliers: rows far outside the noise model.
        warnings: correlation and other warnings, in words.
        loss: the loss function.
        calibration_rms: in-sample position RMS (m) and orientation RMS (rad).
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
             start: npt.ArrayLike | None = None, outlier_probability: float = 0.999) -> Identification:
    """Identify the parameters of `model` from calibration observations.

    Args:
        model: the nominal model (BASE and TOOL need not be known).
        obs: the calibration rows.
        subset: "base-tool", "offsets-lengths", "complete" or a list of parameter names.
        loss: "linear" (Levenberg-Marquardt) or a robust loss of scipy ("soft_l1", "huber", "cauchy"),
            with `f_scale` in units of the noise standard deviation.
        noise: measurement noise for whitening; a default when None (then the covariance is scaled by
            the a-posteriori variance factor).
        scaling: column scaling for the observability figures ("none", "unit", "expected").
        max_iterations: iteration limit; reaching it is an error.
        jacobian: "analytic", or "fd" (scipy's finite differences, for comparison only).
        progress: called once per iteration.
        cancel: an Event or callable; when set, the solve stops with `Cancelled`.
        start: a start vector instead of the closed-form BASE/TOOL placement (in the world frame).
        outlier_probability: rows whose chi-square exceeds this quantile are reported as outliers.

    Raises:
        CalibrationError: too few rows for the parameters (6m > t for poses, 3m > t for positions),
            identical configurations, readings outside the joint limits, non-convergence, cancellation.
    """
    if loss not in LOSSES:
        raise CalibrationError(f"loss must be one of {', '.join(LOSSES)}, got {loss!r}")
    noise = noise or MeasurementNoise()
    check_rows(model, obs)

    if start is None:
        guess = _initial_guess(model, obs)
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
    t_needed = max(t, selection.n_expected)
    if m_eq <= t_needed:
        per = obs.equations_per_row
        t = t_needed
        need = t // per + 1
        raise CalibrationError(
            f"too few measurements: {len(obs)} rows give {m_eq} equations for {t} parameters ({per}m > t needs "
            f"m >= {need}); measure at least {need} configurations or identify a smaller subset (base-tool)")

    history: list[float] = []
    counters = {"jac": 0, "fun": 0}

    def full(x: Array) -> Array:
        p = p0.copy()
        p[free] = x
        return p

    last: dict[str, object] = {}

    def fun(x: Array) -> Array:
        if should_stop(cancel):
            raise Cancelled("identification cancelled")
        counters["fun"] += 1
        ev = evaluate(model, full(x), obs_a, noise)
        last["x"], last["ev"] = x.copy(), ev
        return ev.residuals.reshape(-1)

    def jac(x: Array) -> Array:
        counters["jac"] += 1
        # The solver evaluates the residuals at x just before asking for the Jacobian there: reuse them.
        if not ("x" in last and np.array_equal(last["x"], x)):  # type: ignore[arg-type]
            fun(x)
        ev = last["ev"]
        assert isinstance(ev, Evaluation)
        r = ev.residuals.reshape(-1)
        history.append(0.5 * float(r @ r))
        if progress is not None:
            progress(Progress(counters["jac"], history[-1], max_iterations))
        if counters["jac"] > max_iterations:
            raise _IterationLimit
        return residual_jacobian(model, ev.params, obs_a, noise, evaluation=ev, columns=free_idx).reshape(m_eq, -1)

    method = "lm" if loss == "linear" else "trf"
    kwargs: dict[str, Any] = {"method": method, "x_scale": "jac", "ftol": 1e-12, "xtol": 1e-10, "gtol": 1e-12,
                              "max_nfev": 50 * max_iterations}
    if loss != "linear":
        kwargs.update(loss=loss, f_scale=f_scale)
    t_solve = time.perf_counter()
    try:
        sol = optimize.least_squares(fun, p0[free], jac=_jac_arg(jac if jacobian == "analytic" else "2-point"),
                                     **kwargs)
    except _IterationLimit:
        raise ConvergenceError(
            f"identification did not converge in {max_iterations} iterations (cost {history[-1]:.4g}); try more "
            "or better-spread configurations, a smaller parameter subset (offsets-lengths or base-tool), a robust "
            "loss (--loss soft_l1) if some rows are outliers, or check the joint order and units") from None
    t_solve = time.perf_counter() - t_solve
    if sol.status <= 0:
        raise ConvergenceError(f"identification failed: {sol.message}; try a smaller parameter subset or more "
                               "configurations")
    params = model.normalized(full(sol.x))
    ev = evaluate(model, params, obs_a, noise)  # residuals, Jacobian and predictions at the solution share it
    r = ev.residuals
    history.append(0.5 * float(np.sum(r * r)))
    iterations = counters["jac"] if jacobian == "analytic" else int(sol.nfev) // (t + 1)
    convergence = Convergence(True, iterations, counters["fun"], history, str(sol.message), method, t_solve)

    Jw = residual_jacobian(model, params, obs_a, noise, evaluation=ev, columns=free_idx).reshape(m_eq, -1)
    dof = m_eq - t
    s0 = float(np.sum(r * r) / dof)
    # The SVD of the small triangular factor gives J's singular values and right vectors exactly,
    # without forming the tall left factor.
    _, s, Vt = np.linalg.svd(np.linalg.qr(Jw, mode="r"))
    inv_s2 = np.where(s > 1e-12 * s[0], 1.0 / (s * s), 0.0)
    cov = (Vt.T * inv_s2) @ Vt * (1.0 if noise.given else s0)
    std_free = np.sqrt(np.diag(cov))
    corr = cov / np.outer(std_free, std_free)
    std = np.full(model.n_params, np.nan)
    std[free] = std_free
    names = [n for n, f in zip(model.param_names, free, strict=True) if f]
    units = [u for u, f in zip(model.param_units, free, strict=True) if f]
    obsv = observability(Jw, names, units, scaling=scaling)
    warnings_out = []
    iu = np.triu_indices(t, 1)
    high = np.abs(corr[iu]) > 0.9
    for a, b in sorted(zip(iu[0][high], iu[1][high], strict=True), key=lambda ab: -abs(corr[ab]))[:12]:
        warnings_out.append(f"{names[a]} and {names[b]} are strongly correlated ({corr[a, b]:+.3f}); their "
                            "individual values are poorly determined by these configurations")
    if obsv.rank < t:
        warnings_out.append(f"the identified set is rank-deficient at the solution ({obsv.rank} of {t}): "
                            + "; ".join(obsv.unobservable[:3]))

    threshold = float(stats.chi2.ppf(outlier_probability, obs.equations_per_row))
    outliers = _outliers(model, params, free, obs_a, noise, r, s0, threshold, loss)
    T_pred = ev.frames[:, -1]
    calib_rms = _rms_errors(obs_a, T_pred)
    return Identification(model=model, params=params, start=p0, selection=selection, convergence=convergence,
                          observability=obsv, covariance=cov, std=std, correlation=corr, variance_factor=s0,
                          noise=noise, W=W, initial=guess, outliers=outliers, warnings=warnings_out, loss=loss,
                          calibration_rms=calib_rms, calibration_ids=obs.ids)


class _IterationLimit(Exception):
    pass


def _jac_arg(jac: Callable[[Array], Array] | str) -> Any:
    """least_squares' `jac` as its signature should accept it.

    scipy's least_squares is unannotated, so the type checker infers `jac: str` from the default
    '2-point'; a callable returning the Jacobian is documented and accepted.
    """
    return cast(Any, jac)


def _outliers(model: KinematicModel, params: Array, free: npt.NDArray[np.bool_], obs: Observations,
              noise: MeasurementNoise, r: Array, s0: float, threshold: float, loss: str) -> list[Outlier]:
    """Rows whose chi-square is beyond `threshold`, judged against a robust fit.

    A least-squares fit spreads one blunder over every row (swamping), so when the plain fit flags
    anything, the rows are judged on the residuals of a soft-L1 refit instead, which the blunder does
    not pull.
    """
    scale = 1.0 if noise.given else max(s0, 1e-300)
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