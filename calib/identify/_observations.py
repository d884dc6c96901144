"""Measured rows, their noise model, and the whitened residuals and Jacobians of identification.

Three measurement kinds (book section 4.I): the full pose of the measured frame, its position only,
or several known points per pose (each a position). Each residual component is divided by its noise
standard deviation and multiplied by the square root of the row weight, so that the least-squares
cost is a chi-square and (J^T J)^-1 is the parameter covariance.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import CalibrationError
from calib.identify._jacobian import pose_jacobian_and_poses, so3_left_jacobian_inverse
from calib.models import KinematicModel

if TYPE_CHECKING:
    from calib.cell import Cell

Array = npt.NDArray[np.float64]
MeasurementKind = Literal["pose", "position", "points"]


@dataclass(frozen=True)
class MeasurementNoise:
    """Standard deviations of one measured component.

    Attributes:
        position_m: per position component, m.
        orientation_rad: per rotation-vector component, rad.
        given: True when the user (or cell) stated them (identification tests them against the residuals);
            False when they are only a start: identification estimates them from the residuals.
    """

    position_m: float = 1e-4
    orientation_rad: float = 1e-3
    given: bool = False

    def __post_init__(self) -> None:
        if not (self.position_m > 0 and self.orientation_rad > 0):
            raise CalibrationError("measurement noise standard deviations must be positive")


@dataclass(frozen=True, eq=False)
class Observations:
    """Rows of joint readings with what was measured at each.

    Attributes:
        kind: "pose", "position" or "points".
        ids: (N,) row ids.
        qs: (N, n) joint readings, SI.
        T_meas: (N, 4, 4) measured poses of the measured frame in the world (pose kind).
        p_meas: (N, 3) measured positions (position kind).
        points_tool: (k, 3) the known points in the measured (tool) frame (points kind).
        points_meas: (N, k, 3) their measured world positions (points kind).
        weights: (N,) row weights.
        whitening: (N, m, m) per-row whitening, dimensionless (pose: m = 6, position: m = 3), applied to
            a row's error before it is divided by the noise: with the noise at its reference values (D0),
            r = D0^-1 M e has unit covariance for the row's own covariance C (M = D0 L^-1, L L^T = C).
            None: every row has the noise's covariance (M = I).
    """

    kind: MeasurementKind
    ids: tuple[str, ...]
    qs: Array
    T_meas: Array | None = None
    p_meas: Array | None = None
    points_tool: Array | None = None
    points_meas: Array | None = None
    weights: Array | None = None
    whitening: Array | None = None

    def __post_init__(self) -> None:
        n = len(self.ids)
        qs = np.atleast_2d(np.asarray(self.qs, dtype=np.float64))
        object.__setattr__(self, "qs", qs)
        if qs.shape[0] != n:
            raise CalibrationError(f"{n} ids but {qs.shape[0]} joint rows")
        w = np.ones(n) if self.weights is None else np.asarray(self.weights, dtype=np.float64)
        object.__setattr__(self, "weights", w)
        needed = {"pose": ("T_meas",), "position": ("p_meas",), "points": ("points_tool", "points_meas")}
        if self.kind not in needed:
            raise CalibrationError(f"measurement kind must be pose, position or points, got {self.kind!r}")
        for name in needed[self.kind]:
            if getattr(self, name) is None:
                raise CalibrationError(f"{self.kind} observations need {name}")
        bad = ~np.isfinite(qs).all(axis=1)
        for name in needed[self.kind]:
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if name != "points_tool" and n:
                bad |= ~np.isfinite(arr.reshape(n, -1)).all(axis=1)
        if bad.any():
            raise CalibrationError(f"rows {', '.join(np.asarray(self.ids)[bad][:5])} contain NaN or infinite values;"
                                   " remove them or re-measure")
        if self.whitening is not None:
            m = {"pose": 6, "position": 3}.get(self.kind)
            W = np.asarray(self.whitening, dtype=np.float64)
            if m is None or W.shape != (n, m, m) or not np.all(np.isfinite(W)):
                raise CalibrationError(f"per-row whitening of {self.kind} observations must be finite, shape "
                                       f"({n}, {m}, {m}); got {W.shape}")
            object.__setattr__(self, "whitening", W)

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def equations_per_row(self) -> int:
        if self.kind == "pose":
            return 6
        if self.kind == "position":
            return 3
        return 3 * np.asarray(self.points_tool).shape[0]

    def subset(self, rows: npt.ArrayLike) -> Observations:
        """The observations of `rows` (indices or a boolean mask)."""
        idx = np.arange(len(self))[np.asarray(rows)]
        take = {f.name: (None if getattr(self, f.name) is None else np.asarray(getattr(self, f.name))[idx])
                for f in dataclasses.fields(self)
                if f.name in ("qs", "T_meas", "p_meas", "points_meas", "weights", "whitening")}
        return dataclasses.replace(self, ids=tuple(np.asarray(self.ids)[idx]), **take)

    def rotated(self, W: Array) -> Observations:
        """The same observations expressed in a frame rotated by W (4x4, rotation only): W . T."""
        change: dict[str, Array] = {}
        if self.T_meas is not None:
            change["T_meas"] = W @ self.T_meas
        if self.p_meas is not None:
            change["p_meas"] = self.p_meas @ W[:3, :3].T
        if self.points_meas is not None:
            change["points_meas"] = self.points_meas @ W[:3, :3].T
        if self.whitening is not None:  # errors in the rotated frame are B e: whiten them by M B^T
            m = self.whitening.shape[1]
            B = np.kron(np.eye(m // 3), W[:3, :3])
            change["whitening"] = self.whitening @ B.T
        return dataclasses.replace(self, **change)

    def measured_positions(self) -> Array:
        """(N, 3) a representative measured point per row (the measured frame, or the first point)."""
        if self.T_meas is not None:
            return self.T_meas[:, :3, 3]
        if self.p_meas is not None:
            return self.p_meas
        return np.asarray(self.points_meas)[:, 0, :]


def require(value: Array | None, name: str) -> Array:
    """`value`, an optional array of Observations, known to be present for the measurement kind.

    Observations.__post_init__ checks that the arrays a kind needs are given, so this only fails when
    an array is asked of the wrong kind.
    """
    if value is None:
        raise CalibrationError(f"these observations have no {name}")
    return value


def observations_from_cell(cell: Cell, split: str) -> Observations:
    """The measured rows of `split` ("calibration" or "verification") of a cell, SI units.

    A row of weight 0 is excluded: it is not an observation at all, so it enters neither the fit (nor its
    equation count, noise estimate and outlier test) nor the verification figures nor cross-validation;
    :func:`calib.identify.excluded_observations` gives those rows. Other weights scale a row's share of the fit.
    A cell with per-row covariances gives each row its whitening (relative to `noise_from_cell`).
    """
    rows = cell.indices(split)  # type: ignore[arg-type]
    return _observations(cell, rows[cell.weights[rows] > 0])


def excluded_observations(cell: Cell) -> Observations:
    """The measured calibration and verification rows of weight 0 (excluded from identification), SI units."""
    rows = np.flatnonzero((cell.splits_array != "candidate") & cell.measured & (cell.weights == 0))
    return _observations(cell, rows)


def covariance_whitening(covariances: npt.ArrayLike, reference: MeasurementNoise) -> Array:
    """(N, m, m) the whitening M = D0 L^-1 of each row's covariance C = L L^T (Observations.whitening), D0 the
    reference noise's standard deviations (position m, then orientation rad)."""
    C = np.asarray(covariances, dtype=np.float64)
    m = C.shape[1]
    D0 = np.diag([reference.position_m] * 3 + [reference.orientation_rad] * (m - 3))
    L = np.linalg.cholesky(C)
    return np.asarray(D0 @ np.linalg.inv(L), dtype=np.float64)


def _observations(cell: Cell, rows: npt.NDArray[np.intp]) -> Observations:
    obs = _observations_of_rows(cell, rows)
    if cell.covariances is not None and cell.kind in ("pose", "position"):
        obs = dataclasses.replace(obs, whitening=covariance_whitening(cell.covariances[rows], noise_from_cell(cell)))
    return obs


def _observations_of_rows(cell: Cell, rows: npt.NDArray[np.intp]) -> Observations:
    ids = tuple(cell.ids[i] for i in rows)
    if cell.kind == "pose":
        return Observations("pose", ids, cell.q[rows], T_meas=cell.Ts_world_measured()[rows],
                            weights=cell.weights[rows])
    if cell.kind == "position":
        return Observations("position", ids, cell.q[rows], p_meas=cell.positions[rows], weights=cell.weights[rows])
    if cell.kind == "points":
        from calib.cell import tool_points_from_config

        assert cell.points is not None
        return Observations("points", ids, cell.q[rows], points_tool=tool_points_from_config(cell.config),
                            points_meas=cell.points[rows], weights=cell.weights[rows])
    raise CalibrationError(f"cell kind {cell.kind!r} has no direct pose or position measurements; measure its images "
                           "into a pose cell first (robocal measure CELL --out POSE_CELL) and identify that")


def noise_from_cell(cell: Cell) -> MeasurementNoise:
    """The cell's stated noise: the RMS of its per-row covariances' standard deviations when it has them (they
    also shape each row's whitening), else cell.json measurement.noise (standard deviations), else a default
    start for the estimation from the residuals."""
    if cell.covariances is not None:  # each row states its own: the reference is their RMS standard deviation
        C = cell.covariances[cell.measured]
        if len(C):
            position = float(np.sqrt(np.mean(np.trace(C[:, :3, :3], axis1=1, axis2=2)) / 3))
            orientation = float(np.sqrt(np.mean(np.trace(C[:, 3:, 3:], axis1=1, axis2=2)) / 3)) \
                if C.shape[1] == 6 else 1e-3
            return MeasurementNoise(position, orientation, given=True)
    spec = cell.config.get("measurement", {}).get("noise")
    if isinstance(spec, dict) and "position_m" in spec:
        return MeasurementNoise(float(spec["position_m"]), float(spec.get("orientation_rad", 1e-3)), given=True)
    return MeasurementNoise()


@dataclass(frozen=True, eq=False)
class Evaluation:
    """The model evaluated at one parameter vector: what residuals and Jacobians share.

    Attributes:
        params: (n_params,) the parameters.
        frames: (N, n + 1, 4, 4) world poses of the frames after each shape (the last is the tool).
        residuals: (N, equations_per_row) whitened residuals, predicted - measured.
        phi: (N, 3) rotation vectors of R_pred R_meas^T (pose rows), else None.
    """

    params: Array
    frames: Array
    residuals: Array
    phi: Array | None


def evaluate(model: KinematicModel, params: Array, obs: Observations, noise: MeasurementNoise) -> Evaluation:
    """Evaluate the whitened residuals, keeping the frames for the Jacobian at the same point."""
    frames = model.link_frames(params, obs.qs)
    T = frames[:, -1]
    sw = np.sqrt(np.asarray(obs.weights))[:, None]
    phi = None
    if obs.kind == "pose":
        e = se3.pose_error(T, require(obs.T_meas, "T_meas"))
        phi = e[:, 3:]
        if obs.whitening is not None:
            e = np.einsum("nij,nj->ni", obs.whitening, e)
        r = np.concatenate([e[:, :3] / noise.position_m, e[:, 3:] / noise.orientation_rad], axis=1) * sw
    elif obs.kind == "position":
        e = T[:, :3, 3] - require(obs.p_meas, "p_meas")
        if obs.whitening is not None:
            e = np.einsum("nij,nj->ni", obs.whitening, e)
        r = e / noise.position_m * sw
    else:
        pts = np.einsum("nij,kj->nki", T[:, :3, :3], require(obs.points_tool, "points_tool")) + T[:, None, :3, 3]
        r = ((pts - require(obs.points_meas, "points_meas")) / noise.position_m).reshape(len(obs), -1) * sw
    return Evaluation(params, frames, r, phi)


def residuals(model: KinematicModel, params: Array, obs: Observations, noise: MeasurementNoise) -> Array:
    """Whitened residuals predicted - measured, (N, equations_per_row)."""
    return evaluate(model, params, obs, noise).residuals


def residual_jacobian(model: KinematicModel, params: Array, obs: Observations, noise: MeasurementNoise, *,
                      evaluation: Evaluation | None = None, columns: npt.NDArray[np.intp] | None = None) -> Array:
    """d residuals / d params, whitened, (N, equations_per_row, n_params), analytic.

    Pass the `evaluation` at the same parameters to reuse its frames (the solver always has it), and
    `columns` to get only those parameters' columns.
    """
    ev = evaluation if evaluation is not None and evaluation.params is params else evaluate(model, params, obs, noise)
    J, T = pose_jacobian_and_poses(model, params, obs.qs, frames=ev.frames, columns=columns)
    sw = np.sqrt(np.asarray(obs.weights))[:, None, None]
    if obs.kind == "pose":
        assert ev.phi is not None
        J[:, 3:] = so3_left_jacobian_inverse(ev.phi) @ J[:, 3:]
        if obs.whitening is not None:
            J = obs.whitening @ J
        J[:, :3] *= sw / noise.position_m
        J[:, 3:] *= sw / noise.orientation_rad
        return J
    if obs.kind == "position":
        Jp = J[:, :3] if obs.whitening is None else obs.whitening @ J[:, :3]
        return Jp / noise.position_m * sw
    Rx = np.einsum("nij,kj->nki", T[:, :3, :3], require(obs.points_tool, "points_tool"))  # (N, k, 3)
    # d(R x + p) = dp + w x (R x) = J_p - [R x]x J_w
    Jp = J[:, None, :3, :] - np.einsum("nkij,njp->nkip", se3.skew(Rx), J[:, 3:, :])
    return (Jp / noise.position_m).reshape(len(obs), -1, J.shape[2]) * sw


def whitened_jacobian(model: KinematicModel, params: npt.ArrayLike, qs: npt.ArrayLike, kind: str,
                      noise: MeasurementNoise, *, points_tool: npt.ArrayLike | None = None) -> Array:
    """(N, equations_per_row, n_params) the whitened identification Jacobian at configurations qs (N, n)
    before anything is measured: `residual_jacobian` at zero residual, the model's own predictions taken
    as the measurements (what the identifiability check and configuration selection study).

    Raises:
        CalibrationError: a kind other than pose, position or points (with `points_tool`).
    """
    p = np.asarray(params, dtype=np.float64)
    q = np.atleast_2d(np.asarray(qs, dtype=np.float64))
    T = model.fk(p, q)
    ids = tuple(f"q{i}" for i in range(len(q)))
    if kind == "pose":
        obs = Observations("pose", ids, q, T_meas=T)
    elif kind == "position":
        obs = Observations("position", ids, q, p_meas=T[:, :3, 3])
    elif kind == "points" and points_tool is not None:
        pts = np.asarray(points_tool, dtype=np.float64)
        obs = Observations("points", ids, q, points_tool=pts,
                           points_meas=np.einsum("nij,kj->nki", T[:, :3, :3], pts) + T[:, None, :3, 3])
    else:
        raise CalibrationError(f"a Jacobian before measuring needs pose, position or points (with their known "
                               f"points) measurements, got {kind!r}")
    return residual_jacobian(model, p, obs, noise)
