"""One-stage robot and camera calibration from image points (Zhuang & Roth (1996) chapter 7).

The camera is folded into the kinematic chain: the joint readings q of a configuration, the robot's
parameters and the camera's intrinsics together predict the pixels of every board point, and all of them
are estimated at once from the detected pixels, so that an imperfect camera calibration does not pass its
error on to the robot (the two-stage route, per-pose PnP then pose-based identification, does).

Frames (DESIGN.md 4a): with mount "hand" the camera rides on the flange and the board is fixed; the world is
the board's frame and the model's TOOL places the camera on the flange, so the model's FK is T_board_camera.
With mount "fixed" a stationary camera watches a board on the flange; the world is the camera's frame and
the TOOL places the board, so the FK is T_camera_board. The model's BASE is then board-to-base (hand) or
camera-to-base (fixed): the unknowns of the book's A_0 and A_n are the model's own BASE and TOOL blocks, in
any convention of calib.models (the book uses MCPC).

The residual is the reprojection error in pixels (notes ch07-08 section 1.4 recommend it over the book's
algebraic residual C_i phi, which weighs far points more). Its Jacobian is analytic: the camera's
(calib.camera.Camera.jacobians, d pixels / d intrinsics and / d point) chained with the point's motion under
the robot's pose Jacobian (calib.identify._jacobian: world-frame errors [dp; dphi] of the FK pose). That is
the book's route of section III with the change of reference frame of section IV.C done in closed form:

    hand:  p_cam = R^T (p_world - t),    d p_cam = R^T (-dp + [p_world - t]x dphi)
    fixed: p_cam = R p_board + t,        d p_cam = dp - [R p_board]x dphi

for FK = (R, t) (the printed 7.4.6 is wrong, erratum E7-6; these are checked against central differences in
tests/test_one_stage.py). Camera-parameter modes (book section IV.A): "none" keeps the prior camera,
"intrinsics" refines fx, fy, cx, cy, "all" also the distortion; "auto" refines the most the data determine
(the rank of the whitened, unit-scaled Jacobian at the start; on a cell, calib.identify._one_stage_cell lets
cross-validation choose instead, since a good prior camera is better held than refined). Levels (section
IV.B): "tool" (camera mount only: level 1), "base-tool" (level 2), "offsets-lengths", "complete" (level 3).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import numpy.typing as npt
from scipy import optimize

from calib import se3
from calib.camera import Camera, board_pose
from calib.camera._pose import MIN_SIGMA_PX
from calib.errors import CalibrationError
from calib.identify._jacobian import pose_jacobian_and_poses
from calib.identify._observability import Observability, observability
from calib.identify._observations import MeasurementNoise, Observations, covariance_whitening
from calib.identify._solve import (
    CONVERGED_BECAUSE,
    Cancelled,
    ConvergenceError,
    Identification,
    TooFewMeasurementsError,
    identify,
    should_stop,
)
from calib.identify._subsets import SUBSETS, ParameterSelection, select_parameters
from calib.models import KinematicModel

Array = npt.NDArray[np.float64]

MOUNTS: tuple[str, ...] = ("hand", "fixed")
CAMERA_MODES: tuple[str, ...] = ("auto", "none", "intrinsics", "all")
#: The calibration levels of book section IV.B: the camera mount only, plus the base, and the robot's subsets.
LEVELS: tuple[str, ...] = ("tool", *SUBSETS)
INTRINSICS: tuple[str, ...] = ("fx", "fy", "cx", "cy")
#: The fewest board points a view needs for its own pose (PnP), and so for the two-stage start.
MIN_POINTS_PER_VIEW = 4
#: With fewer points a view's own residuals say little about its corner noise (as calib.camera._measure).
MIN_POINTS_FOR_OWN_NOISE = 12
#: A view whose best pose leaves a larger reprojection RMS than this does not show the board it is said to.
MAX_PNP_RMS_PX = 5.0


class ImagePointsError(CalibrationError):
    """Image points that cannot calibrate: mismatched arrays, points that do not match the board, too few."""


@dataclass(frozen=True, eq=False)
class ImagePoints:
    """Board points detected in the images of robot configurations, flattened over the views.

    Attributes:
        mount: "hand" (camera on the flange, board fixed) or "fixed" (board on the flange, camera fixed).
        ids: (N,) row ids, one per view.
        qs: (N, n_joints) joint readings, SI.
        pose_index: (P,) the view of each point.
        object_points: (P, 3) the points in the board frame, m.
        image_points: (P, 2) their detected pixels.
    """

    mount: str
    ids: tuple[str, ...]
    qs: Array
    pose_index: npt.NDArray[np.intp]
    object_points: Array
    image_points: Array

    def __post_init__(self) -> None:
        if self.mount not in MOUNTS:
            raise ImagePointsError(f'the mount is "hand" (camera on the flange) or "fixed" (board on the flange), '
                                   f"got {self.mount!r}")
        qs = np.atleast_2d(np.asarray(self.qs, dtype=np.float64))
        idx = np.asarray(self.pose_index, dtype=np.intp)
        X = np.asarray(self.object_points, dtype=np.float64)
        uv = np.asarray(self.image_points, dtype=np.float64)
        n = len(self.ids)
        if qs.shape[0] != n or idx.ndim != 1 or X.shape != (idx.size, 3) or uv.shape != (idx.size, 2):
            raise ImagePointsError(f"{n} views need {n} joint rows and one view index, board point and pixel per "
                                   f"point; got joints {qs.shape}, indices {idx.shape}, board points {X.shape}, "
                                   f"pixels {uv.shape}")
        if not (np.isfinite(qs).all() and np.isfinite(X).all() and np.isfinite(uv).all()):
            raise ImagePointsError("the joint readings, board points or pixels contain NaN or infinite values")
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise ImagePointsError(f"view indices must lie in 0..{n - 1}")
        object.__setattr__(self, "ids", tuple(self.ids))
        for name, value in (("qs", qs), ("pose_index", idx), ("object_points", X), ("image_points", uv)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @classmethod
    def from_views(cls, mount: str, ids: Sequence[str], qs: npt.ArrayLike,
                   views: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]]) -> ImagePoints:
        """From one (object_points (M, 3), image_points (M, 2)) pair per view, in the order of `ids`."""
        if len(views) != len(ids):
            raise ImagePointsError(f"{len(ids)} views but {len(views)} point sets")
        X = [np.asarray(v[0], dtype=np.float64).reshape(-1, 3) for v in views]
        uv = [np.asarray(v[1], dtype=np.float64).reshape(-1, 2) for v in views]
        for i, (a, b) in enumerate(zip(X, uv, strict=True)):
            if len(a) != len(b):
                raise ImagePointsError(f"view {ids[i]}: {len(a)} board points but {len(b)} pixels; each detected "
                                       "pixel needs its board point")
        idx = np.concatenate([np.full(len(a), i, dtype=np.intp) for i, a in enumerate(X)] + [np.zeros(0, np.intp)])
        return cls(mount, tuple(ids), np.asarray(qs, dtype=np.float64), idx, np.concatenate([*X, np.zeros((0, 3))]),
                   np.concatenate([*uv, np.zeros((0, 2))]))

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def n_points(self) -> int:
        return int(self.pose_index.size)

    def view(self, i: int) -> tuple[Array, Array]:
        """(object_points (M, 3), image_points (M, 2)) of view i."""
        sel = self.pose_index == i
        return self.object_points[sel], self.image_points[sel]

    def subset(self, rows: npt.ArrayLike) -> ImagePoints:
        """The views `rows` (indices), in that order."""
        rows = np.asarray(rows, dtype=np.intp)
        new_index = np.full(len(self), -1, dtype=np.intp)
        new_index[rows] = np.arange(rows.size)
        keep = np.flatnonzero(new_index[self.pose_index] >= 0)
        order = keep[np.argsort(new_index[self.pose_index[keep]], kind="stable")]
        return ImagePoints(self.mount, tuple(self.ids[r] for r in rows), self.qs[rows],
                           new_index[self.pose_index[order]], self.object_points[order], self.image_points[order])


def camera_columns(camera: Camera, mode: str) -> tuple[str, ...]:
    """The intrinsics `mode` ("none", "intrinsics", "all") refines, named as `Camera.parameter_names`."""
    if mode == "none":
        return ()
    if mode == "intrinsics":
        return INTRINSICS
    if mode == "all":
        return INTRINSICS + camera.parameter_names[5:]
    raise CalibrationError(f"the camera mode is one of {', '.join(CAMERA_MODES)}, got {mode!r}")


def predict_camera_points(model: KinematicModel, params: npt.ArrayLike, W: npt.ArrayLike, obs: ImagePoints, *,
                          columns: npt.NDArray[np.intp] | None = None) -> tuple[Array, Array | None]:
    """The board points in the camera frame, and with `columns` their derivative by those parameters.

    Args:
        model: the model; its FK is T_world_measured in the aligned frame (T_world_measured = W^-1 FK).
        params: (n_params,) its parameters.
        W: (4, 4) the rotation of the aligned frame (calib.identify.Identification.W).
        obs: the views.
        columns: parameter indices to differentiate by, or None for none.

    Returns:
        (P, 3) points in the camera frame, m; (P, 3, len(columns)) d p_cam / d params, or None.
    """
    Rw = np.asarray(W, dtype=np.float64)[:3, :3]
    cols = np.arange(model.n_params) if columns is None else columns
    J, T = pose_jacobian_and_poses(model, params, obs.qs, columns=cols)
    i = obs.pose_index
    R, t = T[i, :3, :3], T[i, :3, 3]
    if obs.mount == "hand":
        d = obs.object_points @ Rw.T - t  # the point relative to the camera, aligned frame
        p_cam = np.einsum("pji,pj->pi", R, d)
        if columns is None:
            return p_cam, None
        D = np.swapaxes(R, 1, 2) @ (se3.skew(d) @ J[i, 3:] - J[i, :3])
        return p_cam, D
    b = np.einsum("pij,pj->pi", R, obs.object_points)
    p_cam = (b + t) @ Rw  # W^-1 (R p + t), as row vectors
    if columns is None:
        return p_cam, None
    D = Rw.T @ (J[i, :3] - se3.skew(b) @ J[i, 3:])
    return p_cam, D


def pixel_residuals(model: KinematicModel, params: npt.ArrayLike, W: npt.ArrayLike, camera: Camera,
                    obs: ImagePoints) -> Array:
    """(P, 2) predicted minus detected pixels."""
    p_cam, _ = predict_camera_points(model, params, W, obs)
    return camera.project(p_cam) - obs.image_points


def pixel_jacobian(model: KinematicModel, params: npt.ArrayLike, W: npt.ArrayLike, camera: Camera,
                   obs: ImagePoints, robot_columns: npt.NDArray[np.intp],
                   camera_names: Sequence[str]) -> tuple[Array, Array]:
    """Residuals (P, 2) and their Jacobian (P, 2, len(robot_columns) + len(camera_names)), robot columns first.

    Raises:
        CalibrationError: a board point is behind the camera at these parameters.
    """
    p_cam, D = predict_camera_points(model, params, W, obs, columns=robot_columns)
    assert D is not None
    _check_in_front(p_cam, obs)
    uv, J_theta, J_point = camera.jacobians(p_cam)
    cam_idx = [camera.parameter_names.index(n) for n in camera_names]
    return uv - obs.image_points, np.concatenate([J_point @ D, J_theta[:, :, cam_idx]], axis=2)


def _check_in_front(p_cam: Array, obs: ImagePoints) -> None:
    behind = p_cam[:, 2] <= 0
    if behind.any():
        views = sorted({obs.ids[i] for i in obs.pose_index[behind]})
        raise CalibrationError(f"{int(behind.sum())} board point(s) of views {', '.join(views[:5])} fall behind the "
                               "camera under this model: the start is too far from the truth, or the image points "
                               "do not belong to these joint readings")


@dataclass(frozen=True, eq=False)
class OneStage:
    """A one-stage calibration of robot and camera.

    Attributes:
        model: the kinematic model (nominal as given).
        params: (n_params,) the identified parameters, in the aligned frame (FK = W T_world_measured).
        start: (n_params,) the start (the two-stage answer).
        W: (4, 4) the rotation of the aligned frame, as the two-stage start chose it.
        camera: the refined camera (the prior one with refine_camera "none").
        prior_camera: the camera the fit started from.
        camera_mode: the camera mode used ("none", "intrinsics", "all"; "auto" resolved).
        camera_free: the refined intrinsics' names.
        selection: the robot parameters identified.
        observability: of all identified parameters (robot then camera), whitened, unit-scaled, at the solution.
        covariance: (t, t) of the identified parameters (robot then camera), from the estimated pixel noise.
        std: (n_params,) standard deviations of the robot parameters, NaN for held ones.
        camera_std: intrinsic name -> standard deviation, for the refined ones.
        sigma_px: the pixel noise per coordinate, estimated from the residuals (dof-corrected).
        residuals_px: (P, 2) predicted minus detected pixels of the calibration points.
        iterations, evaluations: Jacobian and residual evaluations of the solver.
        reason: why the solver stopped.
        solve_seconds: wall time of the least-squares solve.
        cost_history: 0.5 * sum of squared pixel residuals at each iteration.
        warnings: in words.
        calibration_ids: the views fitted.
    """

    model: KinematicModel
    params: Array
    start: Array
    W: Array
    camera: Camera
    prior_camera: Camera
    camera_mode: str
    camera_free: tuple[str, ...]
    selection: ParameterSelection
    observability: Observability
    covariance: Array
    std: Array
    camera_std: dict[str, float]
    sigma_px: float
    residuals_px: Array
    iterations: int
    evaluations: int
    reason: str
    solve_seconds: float
    cost_history: list[float] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    calibration_ids: tuple[str, ...] = ()

    @property
    def rms_px(self) -> float:
        """RMS over points of the pixel distance."""
        return float(np.sqrt(np.mean(np.sum(self.residuals_px**2, axis=1))))

    @property
    def free_names(self) -> list[str]:
        """The identified parameters: robot names, then the camera's."""
        robot = [n for n, f in zip(self.model.param_names, self.selection.free, strict=True) if f]
        return robot + [f"camera.{n}" for n in self.camera_free]

    def predict(self, qs: npt.ArrayLike) -> Array:
        """(N, 4, 4) T_world_measured predicted for joint readings qs (N, n): T_board_camera (hand) or
        T_camera_board (fixed)."""
        return se3.inverse(self.W) @ self.model.fk(self.params, qs)

    def residuals(self, obs: ImagePoints) -> Array:
        """(P, 2) predicted minus detected pixels of other views (verification)."""
        return pixel_residuals(self.model, self.params, self.W, self.camera, obs)

    def world_urdf_model(self) -> KinematicModel:
        """The identified robot as a URDF joint-origin model in the world frame (exact); its tool is the camera
        (hand) or the board (fixed)."""
        from calib.models import urdf_model_from_model

        um = urdf_model_from_model(self.model, self.params)
        return um.with_nominal(um.with_base_tool(um.nominal, se3.inverse(self.W), np.eye(4)))


def level_names(model: KinematicModel, level: str | Sequence[str]) -> str | list[str]:
    """The subset of calib.identify's selection for a level: "tool" is the TOOL block's names."""
    if isinstance(level, str) and level == "tool":
        return [n for n in model.param_names if n.startswith("tool.")]
    return level if isinstance(level, str) else list(level)


def resolve_camera_mode(model: KinematicModel, params: Array, W: Array, camera: Camera, obs: ImagePoints,
                        robot_columns: npt.NDArray[np.intp], mode: str) -> tuple[str, Observability, list[str]]:
    """The camera mode to use, its observability at `params` and notes.

    "auto" takes the largest of "all", "intrinsics", "none" whose parameters (with the robot's) the data
    determine: full rank of the unit-scaled Jacobian. An explicit mode the data cannot determine is refused.

    Raises:
        CalibrationError: an explicit mode whose parameters are not all observable.
    """
    if mode not in CAMERA_MODES:
        raise CalibrationError(f"--refine-camera is one of {', '.join(CAMERA_MODES)}, got {mode!r}")
    robot_names = [model.param_names[k] for k in robot_columns]
    notes: list[str] = []
    for candidate in ("all", "intrinsics", "none") if mode == "auto" else (mode,):
        names = camera_columns(camera, candidate)
        _, J = pixel_jacobian(model, params, W, camera, obs, robot_columns, names)
        obsv = observability(J.reshape(-1, J.shape[2]), robot_names + [f"camera.{n}" for n in names])
        if obsv.rank == obsv.n_parameters:
            return candidate, obsv, notes
        why = "; ".join(obsv.unobservable[:3])
        if mode != "auto":
            raise CalibrationError(f"the camera mode {mode!r} adds parameters these views do not determine together "
                                   f"with the robot's (rank {obsv.rank} of {obsv.n_parameters}: {why}); use "
                                   "--refine-camera auto or a smaller mode, or add views at other distances and "
                                   "angles")
        notes.append(f"refine-camera auto: not {candidate!r}, the views do not determine it ({why})")
    raise CalibrationError("the robot parameters of this level are not observable from these views even with the "
                           "camera held; identify a smaller level (base-tool) or add views")


def one_stage(model: KinematicModel, obs: ImagePoints, camera: Camera, *, start: npt.ArrayLike, W: npt.ArrayLike,
              level: str | Sequence[str] = "complete", refine_camera: str = "auto", max_iterations: int = 100,
              progress: Callable[[int, float], None] | None = None, cancel: Any = None) -> OneStage:
    """Identify robot and camera together from image points (module docstring).

    Args:
        model: the kinematic model whose FK is the world-to-measured transform (module docstring).
        obs: the calibration views.
        camera: the prior camera (camera.json).
        start: (n_params,) the start, in the aligned frame: the two-stage answer (`Identification.params`).
        W: (4, 4) the aligned frame's rotation of that answer (`Identification.W`).
        level: "tool", "base-tool", "offsets-lengths", "complete" or a list of parameter names.
        refine_camera: "auto", "none", "intrinsics" or "all".
        max_iterations: Jacobian evaluations allowed; reaching them is an error.
        progress: called with (iteration, cost) once per iteration.
        cancel: an Event or callable that stops the solve (Cancelled).

    Raises:
        TooFewMeasurementsError: fewer equations (two per point) than parameters.
        CalibrationError: a camera mode the data cannot determine, non-convergence, points behind the camera.
    """
    W = np.asarray(W, dtype=np.float64)
    p0 = np.array(start, dtype=np.float64)
    if len(obs) == 0:
        raise TooFewMeasurementsError("there are no views to calibrate from; measure some configurations first",
                                      rows=0, needed=1)
    all_cols = np.arange(model.n_params)
    _, J_all = pixel_jacobian(model, p0, W, camera, obs, all_cols, ())
    selection = select_parameters(model, J_all.reshape(-1, model.n_params), level_names(model, level))
    robot_cols = np.flatnonzero(selection.free)
    n_eq = 2 * obs.n_points
    t_robot = max(selection.n_free, selection.n_expected)
    # Each view fixes at most the 6 degrees of freedom of its pose, whatever its number of points.
    if 6 * len(obs) <= t_robot or n_eq <= t_robot + len(INTRINSICS):
        need = t_robot // 6 + 1
        raise TooFewMeasurementsError(
            f"too few views: {len(obs)} view(s) ({obs.n_points} image points) fix at most {6 * len(obs)} of the "
            f"{t_robot} robot parameters of level {selection.subset!r} (each view fixes a pose: 6 per view); measure "
            f"at least {need} views or identify a smaller level (base-tool)", rows=len(obs), needed=need)
    mode, _, notes = resolve_camera_mode(model, p0, W, camera, obs, robot_cols, refine_camera)
    cam_names = camera_columns(camera, mode)
    cam_idx = np.array([camera.parameter_names.index(n) for n in cam_names], dtype=np.intp)
    theta0 = camera.intrinsics()
    n_r = robot_cols.size

    def unpack(x: Array) -> tuple[Array, Camera]:
        p = p0.copy()
        p[robot_cols] = x[:n_r]
        theta = theta0.copy()
        theta[cam_idx] = x[n_r:]
        return p, camera.with_intrinsics(theta)

    history: list[float] = []
    counters = {"jac": 0, "fun": 0}

    def fun(x: Array) -> Array:
        if should_stop(cancel):
            raise Cancelled("one-stage calibration cancelled")
        counters["fun"] += 1
        p, cam = unpack(x)
        p_cam, _ = predict_camera_points(model, p, W, obs)
        # A trial step that throws points behind the camera gets a large residual, so LM shrinks its step.
        if np.any(p_cam[:, 2] <= 0):
            return np.full(n_eq, 1e6)
        return (cam.project(p_cam) - obs.image_points).ravel()

    def jac(x: Array) -> Array:
        counters["jac"] += 1
        if counters["jac"] > max_iterations:
            raise _IterationLimit
        p, cam = unpack(x)
        r, J = pixel_jacobian(model, p, W, cam, obs, robot_cols, cam_names)
        history.append(0.5 * float(np.sum(r * r)))
        if progress is not None:
            progress(counters["jac"], history[-1])
        return J.reshape(n_eq, -1)

    x0 = np.concatenate([p0[robot_cols], theta0[cam_idx]])
    t_solve = time.perf_counter()
    try:
        sol = optimize.least_squares(fun, x0, jac=cast(Any, jac), method="lm", x_scale="jac", ftol=1e-15,
                                     xtol=1e-15, gtol=1e-15, max_nfev=50 * max_iterations)
    except _IterationLimit:
        raise ConvergenceError(f"the one-stage calibration did not converge in {max_iterations} iterations (pixel "
                               f"cost {history[-1]:.4g}); check that the image points belong to the joint readings, "
                               "or identify a smaller level (base-tool)") from None
    t_solve = time.perf_counter() - t_solve
    if sol.status <= 0:
        raise ConvergenceError(f"the one-stage calibration failed: {sol.message}; identify a smaller level")
    p, cam = unpack(sol.x)
    p = model.normalized(p)
    r, J = pixel_jacobian(model, p, W, cam, obs, robot_cols, cam_names)
    J = J.reshape(n_eq, -1)
    history.append(0.5 * float(np.sum(r * r)))
    t = J.shape[1]
    dof = n_eq - t
    sigma = float(np.sqrt(np.sum(r * r) / dof)) if dof > 0 else float("nan")
    names_free = [model.param_names[k] for k in robot_cols] + [f"camera.{n}" for n in cam_names]
    obsv = observability(J, names_free)
    _, s, Vt = np.linalg.svd(np.linalg.qr(J, mode="r"))
    inv_s2 = np.where(s > 1e-12 * s[0], 1.0 / (s * s), 0.0)
    cov = (Vt.T * inv_s2) @ Vt * sigma**2
    std_free = np.sqrt(np.diag(cov))
    std = np.full(model.n_params, np.nan)
    std[robot_cols] = std_free[:n_r]
    warnings = list(notes)
    if obsv.rank < t:
        warnings.append(f"the identified set is rank-deficient at the solution ({obsv.rank} of {t}): "
                        + "; ".join(obsv.unobservable[:3]))
    return OneStage(model=model, params=p, start=p0, W=W, camera=cam, prior_camera=camera, camera_mode=mode,
                    camera_free=cam_names, selection=selection, observability=obsv, covariance=cov, std=std,
                    camera_std={n: float(s_) for n, s_ in zip(cam_names, std_free[n_r:], strict=True)},
                    sigma_px=sigma, residuals_px=r, iterations=counters["jac"], evaluations=counters["fun"],
                    reason=CONVERGED_BECAUSE.get(int(sol.status), str(sol.message)), solve_seconds=t_solve,
                    cost_history=history, warnings=warnings, calibration_ids=obs.ids)


class _IterationLimit(Exception):
    pass


def view_poses(obs: ImagePoints, camera: Camera) -> tuple[Array, Array]:
    """Each view's pose by PnP with `camera` (calib.camera.board_pose), in the mount's frames: T_world_measured
    (N, 4, 4) and its covariance (N, 6, 6) (the pose error of calib.se3.pose_error, from the corner noise).

    Raises:
        ImagePointsError: a view with fewer than MIN_POINTS_PER_VIEW points, or whose points fix no pose.
    """
    Ts = np.empty((len(obs), 4, 4))
    covs = np.empty((len(obs), 6, 6))
    for i in range(len(obs)):
        X, uv = obs.view(i)
        if len(X) < MIN_POINTS_PER_VIEW:
            raise ImagePointsError(f"view {obs.ids[i]} has {len(X)} board points; a view needs at least "
                                   f"{MIN_POINTS_PER_VIEW} (leave it out or detect the board again)")
        try:
            est = board_pose(X, uv, camera, sigma_px=None if len(X) >= MIN_POINTS_FOR_OWN_NOISE else MIN_SIGMA_PX)
        except CalibrationError as exc:
            raise ImagePointsError(f"view {obs.ids[i]}: {exc}") from None
        if est.rms_px > MAX_PNP_RMS_PX:
            raise ImagePointsError(
                f"view {obs.ids[i]}: its image points do not match the board (reprojection RMS {est.rms_px:.1f} px "
                "after the best pose); check board.json (rows, columns, square size) against the printed board and "
                "the point order of the detection")
        if obs.mount == "hand":
            est = est.inverse()
        Ts[i], covs[i] = est.T, est.covariance
    return Ts, covs


def pose_observations(obs: ImagePoints, camera: Camera) -> tuple[Observations, MeasurementNoise]:
    """The views as pose observations (PnP with `camera`), each whitened by its own covariance, and the
    reference noise (their RMS standard deviations), as calib.identify.noise_from_cell states an image cell's."""
    Ts, covs = view_poses(obs, camera)
    noise = MeasurementNoise(float(np.sqrt(np.mean(np.trace(covs[:, :3, :3], axis1=1, axis2=2)) / 3)),
                             float(np.sqrt(np.mean(np.trace(covs[:, 3:, 3:], axis1=1, axis2=2)) / 3)), given=True)
    return Observations("pose", obs.ids, obs.qs, T_meas=Ts, whitening=covariance_whitening(covs, noise)), noise


def two_stage(model: KinematicModel, obs: ImagePoints, camera: Camera, *,
              level: str | Sequence[str] = "complete", cancel: Any = None) -> Identification:
    """The two-stage calibration: each view's pose by PnP with the prior camera, then pose-based identification
    (calib.identify.identify) at `level` ("tool" identifies base and tool: the base needs a value too). It is the
    one-stage calibration's start."""
    poses, noise = pose_observations(obs, camera)
    subset = "base-tool" if isinstance(level, str) and level == "tool" else level
    return identify(model, poses, subset=subset, noise=noise, cancel=cancel)
