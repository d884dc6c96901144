"""The nonlinear bundle calibration: every view's pose and the intrinsics by least squares (method "nonlinear").

The residual is the reprojection error in pixels of every board point in every view (predicted minus
observed), minimised by scipy.optimize.least_squares (trust region reflective) with an analytic sparse
Jacobian: each view's rows depend on the intrinsics and on that view's six pose parameters only. A few exact
Gauss-Newton steps on the (small, dense) normal equations polish the optimum to machine precision.

Poses are parameterized as T_camera_board = [R(omega) | t] with omega a rotation vector; d(R p)/d omega =
-[R p]x J_l(omega), J_l the left Jacobian of SO(3). The same machinery handles a rig of several cameras
(`_stereo.py`): camera c > 0 sees view v through T_cameraC_camera0 @ T_camera0_board_v.

Starting values come from Zhang's closed form (planar boards) or the DLT (non-planar points), `_zhang.py`.
Parameters can be held fixed by name (`fix=("k3", "tangential", "aspect", ...)`); the covariance of the
free ones is sigma^2 (J^T J)^-1 with sigma^2 the dof-corrected residual variance (`_uncertainty.py`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import numpy.typing as npt
import scipy.optimize
import scipy.sparse
from scipy.spatial.transform import Rotation

from calib.camera._model import DIST_NAMES, MODELS, Camera, CameraError, DegenerateViewsError
from calib.camera._zhang import initial_estimate

Array = npt.NDArray[np.float64]
log = logging.getLogger(__name__)

METHODS: tuple[str, ...] = ("nonlinear", "opencv")
# Groups accepted in `fix` besides single parameter names.
FIX_GROUPS: dict[str, tuple[str, ...]] = {
    "tangential": ("p1", "p2"),
    "principal_point": ("cx", "cy"),
    "distortion": ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "k"),
}
# A column-scaled Jacobian this ill-conditioned has a direction the data do not determine.
_MAX_CONDITION = 1e14
_GN_POLISH_STEPS = 3


# --- rotations -----------------------------------------------------------------------------------------------


def rotvec_from_matrix(R: Array) -> Array:
    """Rotation vectors (..., 3) of rotation matrices (..., 3, 3)."""
    return Rotation.from_matrix(np.asarray(R).reshape(-1, 3, 3)).as_rotvec().reshape(*np.shape(R)[:-2], 3)


def matrix_from_rotvec(w: Array) -> Array:
    """Rotation matrices (..., 3, 3) of rotation vectors (..., 3)."""
    return Rotation.from_rotvec(np.asarray(w).reshape(-1, 3)).as_matrix().reshape(*np.shape(w)[:-1], 3, 3)


def _skew(v: Array) -> Array:
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def left_jacobian(w: Array) -> Array:
    """(3, 3) left Jacobian of SO(3) at rotation vector w: R(w + d) = exp([J_l d]x) R(w) to first order."""
    theta = float(np.linalg.norm(w))
    W = _skew(w)
    if theta < 1e-5:  # Taylor terms: the closed form loses digits as theta -> 0
        return np.eye(3) + 0.5 * W + W @ W / 6.0
    return (np.eye(3) + (1.0 - np.cos(theta)) / theta**2 * W
            + (theta - np.sin(theta)) / theta**3 * (W @ W))


def pose_vector(T: Array) -> Array:
    """(6,) [omega, t] of a pose (4, 4)."""
    return np.concatenate([rotvec_from_matrix(T[:3, :3]), T[:3, 3]])


def pose_matrix(x: npt.ArrayLike) -> Array:
    """(4, 4) pose of [omega, t] (6,)."""
    x = np.asarray(x, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = matrix_from_rotvec(x[:3])
    T[:3, 3] = x[3:]
    return T


# --- results -------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """A camera calibrated from views of a board, with its per-view poses, residuals and uncertainty.

    Attributes:
        camera: the calibrated camera.
        Ts_camera_board: (V, 4, 4) pose of the board in the camera frame per view, metres.
        names: (V,) view names (image file names).
        residuals_px: per view (M_i, 2) observed minus reprojected pixels.
        view_rms_px: (V,) per-view RMS of the residual length, px (OpenCV's perViewErrors).
        rms_px: overall RMS of the residual length over all points, px (cv2.calibrateCamera's return value).
        parameter_names: names of the camera's intrinsics vector (Camera.parameter_names).
        std: name -> 1-sigma standard deviation of every intrinsic parameter (0 for fixed ones).
        covariance: (n, n) covariance of the intrinsics vector, rows/columns as `parameter_names` (zeros for
            fixed parameters), marginal over the poses.
        correlation: (n, n) correlation matrix of the same (0 off-diagonal and 1 on it for fixed parameters).
        pose_std: (V, 6) 1-sigma of each view's pose: translation (m), then rotation vector (rad); for the
            second camera of a stereo rig, of the view's pose in the first camera.
        sigma_px: estimated noise per image coordinate, sqrt(sum r^2 / dof), px.
        dof: residual degrees of freedom (2 * points - free parameters).
        method: "nonlinear", "opencv", ...
        model: camera model.
        iterations: function evaluations of the optimiser (OpenCV: not reported, 0).
        fixed: names of the intrinsic parameters held fixed, and "aspect" when fy/fx is held (fy then
            follows fx: its std is fy/fx times fx's).
    """

    camera: Camera
    Ts_camera_board: Array
    names: tuple[str, ...]
    residuals_px: tuple[Array, ...]
    view_rms_px: Array
    rms_px: float
    parameter_names: tuple[str, ...]
    std: dict[str, float]
    covariance: Array
    correlation: Array
    pose_std: Array
    sigma_px: float
    dof: int
    method: str
    iterations: int
    fixed: tuple[str, ...] = field(default=())

    @property
    def model(self) -> str:
        """The camera model ("opencv5", "opencv8" or "book")."""
        return self.camera.model


# --- the problem -------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Block:
    """One camera's observations of one view: camera index, view index, board points and pixels."""

    camera: int
    view: int
    object_points: Array
    image_points: Array


@dataclass(frozen=True, eq=False)
class Parameterization:
    """Intrinsics of one camera as theta = theta0 + M z over its free parameters z.

    A plain free parameter is a unit column of M; with the aspect ratio fixed fy follows fx (fx's column
    holds fy/fx in fy's row).
    """

    camera: Camera
    theta0: Array
    M: Array
    fixed: tuple[str, ...]

    @property
    def n_free(self) -> int:
        return self.M.shape[1]

    def z0(self) -> Array:
        """Start values of the free parameters (each column's first parameter, e.g. fx for the aspect pair)."""
        return np.array([self.theta0[int(np.flatnonzero(col)[0])] for col in self.M.T])

    def camera_at(self, z: Array) -> Camera:
        theta = self.theta0 + self.M @ (z - self.z0())
        return self.camera.with_intrinsics(theta)


def parameterize(camera: Camera, fix: Collection[str]) -> Parameterization:
    """The free-parameter map of `camera` with the parameters (or groups, or "aspect") in `fix` held.

    Raises:
        CameraError: an unknown name in `fix`.
    """
    names = camera.parameter_names
    held: set[str] = set()
    for f in fix:
        if f in FIX_GROUPS:
            held |= set(FIX_GROUPS[f]) & set(names)
        elif f in names or f == "aspect":
            held.add(f)
        else:
            raise CameraError(f"cannot fix {f!r}: the {camera.model} model's parameters are {', '.join(names)} "
                              f"(groups: {', '.join(FIX_GROUPS)}, and 'aspect' for fy/fx)")
    if camera.model == "book":
        held.add("skew")
    theta0 = camera.intrinsics()
    cols = []
    for i, n in enumerate(names):
        if n in held or (n == "fy" and "aspect" in held):
            continue
        col = np.zeros(len(names))
        col[i] = 1.0
        if n == "fx" and "aspect" in held:
            col[1] = theta0[1] / theta0[0]
        cols.append(col)
    M = np.array(cols).T if cols else np.zeros((len(names), 0))
    fixed = tuple(n for n in (*names, "aspect") if n in held)
    return Parameterization(camera, theta0, M, fixed)


@dataclass(frozen=True, eq=False)
class BundleSolution:
    """The optimum of a bundle problem (internal; `calibrate` and `stereo_calibrate` wrap it)."""

    cameras: tuple[Camera, ...]
    Ts_rig: Array  # (C, 4, 4) T_cameraC_camera0; identity for camera 0
    Ts_view: Array  # (V, 4, 4) T_camera0_board
    residuals: tuple[Array, ...]  # per block (M, 2), observed minus predicted
    covariance: Array  # (n, n) over all free parameters
    layout: tuple[slice, ...]  # per camera its intrinsics' slice, then rig slices, then view slices
    n_cam: int
    sigma_px: float
    dof: int
    nfev: int
    params: tuple[Parameterization, ...]


class BundleProblem:
    """The residuals and analytic sparse Jacobian of a bundle over cameras' intrinsics, a rig and view poses.

    The unknowns x are, in order: each camera's free intrinsics (its Parameterization's z), each further camera's
    T_cameraC_camera0 as [omega, t], and each view's T_camera0_board as [omega, t]. The residuals are predicted
    minus observed pixels, two rows per point, blocks in the given order.

    Args:
        blocks: the observations.
        params: per camera its parameterization (start values included).
        Ts_rig0: (C, 4, 4) start T_cameraC_camera0 (camera 0's is the identity and stays fixed).
        Ts_view0: (V, 4, 4) start T_camera0_board.

    Raises:
        DegenerateViewsError: fewer residuals than unknowns.
    """

    def __init__(self, blocks: Sequence[Block], params: Sequence[Parameterization], Ts_rig0: Array,
                 Ts_view0: Array) -> None:
        self.blocks, self.params = tuple(blocks), tuple(params)
        self.n_cam, self.n_view = n_cam, n_view = len(params), len(Ts_view0)
        sizes = [p.n_free for p in params] + [6] * (n_cam - 1) + [6] * n_view
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.layout = layout = tuple(slice(int(a), int(b)) for a, b in zip(offsets[:-1], offsets[1:], strict=True))
        self.x0 = np.concatenate([p.z0() for p in params] + [pose_vector(T) for T in Ts_rig0[1:]]
                                 + [pose_vector(T) for T in Ts_view0])
        self.n_x = len(self.x0)

        # Sparsity pattern: each block's rows touch its camera's intrinsics, its rig pose and its view pose.
        rows_idx, cols_idx, row0 = [], [], 0
        block_rows = []
        for b in blocks:
            m = 2 * len(b.object_points)
            cols = list(range(layout[b.camera].start, layout[b.camera].stop))
            if b.camera > 0:
                s = layout[n_cam + b.camera - 1]
                cols += list(range(s.start, s.stop))
            s = layout[2 * n_cam - 1 + b.view]
            cols += list(range(s.start, s.stop))
            rows_idx.append(np.repeat(np.arange(row0, row0 + m), len(cols)))
            cols_idx.append(np.tile(cols, m))
            block_rows.append((row0, m, len(cols)))
            row0 += m
        block_data = np.concatenate([[0], np.cumsum([m * k for _, m, k in block_rows])]).astype(int)
        self._rows, self._cols = np.concatenate(rows_idx), np.concatenate(cols_idx)
        self.n_res = row0
        if self.n_res <= self.n_x:
            raise DegenerateViewsError(f"{self.n_res // 2} points cannot determine {self.n_x} unknowns (intrinsics "
                                       "and 6 per view); detect more points per view or add views")
        # All blocks of one camera are evaluated together: per point its view index.
        self._groups = []
        for c in range(n_cam):
            idx = [k for k, b in enumerate(blocks) if b.camera == c]
            if not idx:
                continue
            self._groups.append((
                c,
                np.concatenate([blocks[k].object_points for k in idx]),
                np.concatenate([blocks[k].image_points for k in idx]),
                np.concatenate([np.full(len(blocks[k].object_points), blocks[k].view) for k in idx]),
                np.concatenate([np.arange(block_rows[k][0], block_rows[k][0] + block_rows[k][1]) for k in idx]),
                np.concatenate([np.arange(block_data[k], block_data[k] + block_rows[k][1] * block_rows[k][2])
                                for k in idx])))

    def unpack(self, x: Array) -> tuple[list[Camera], list[Array], list[Array]]:
        """Cameras, rig pose vectors (camera 0's zero) and view pose vectors at x."""
        n_cam, layout = self.n_cam, self.layout
        cams = [p.camera_at(x[layout[c]]) for c, p in enumerate(self.params)]
        rig = [np.zeros(6)] + [x[layout[n_cam + c - 1]] for c in range(1, n_cam)]
        views = [x[layout[2 * n_cam - 1 + v]] for v in range(self.n_view)]
        return cams, rig, views

    def _evaluate(self, x: Array, *, jac: bool) -> tuple[Array, scipy.sparse.csr_matrix | None]:
        cams, rig, views = self.unpack(x)
        V = np.array(views)
        Rv = matrix_from_rotvec(V[:, :3])
        res = np.empty(self.n_res)
        data = np.empty(len(self._rows))
        Jl = np.array([left_jacobian(v[:3]) for v in V]) if jac else np.empty(0)
        for c, P, q, view_of, rows, data_pos in self._groups:
            cam = cams[c]
            p_rot = np.einsum("nij,nj->ni", Rv[view_of], P)
            p0 = p_rot + V[view_of, 3:]
            Rc = matrix_from_rotvec(rig[c][:3])
            pc = p0 @ Rc.T + rig[c][3:] if c > 0 else p0
            if not jac:
                if np.any(pc[:, 2] <= 0):
                    res[rows] = 1e6  # a pose behind the camera: far off, not NaN
                    continue
                res[rows] = (cam._pixels(*cam._distort(pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2])[:2]) - q).ravel()
                continue
            _, J_theta, J_point = cam.jacobians(pc)
            eye = np.broadcast_to(np.eye(3), (len(pc), 3, 3))
            parts = [J_theta @ self.params[c].M]
            if c > 0:
                J_rig = np.concatenate([-_skew(p0 @ Rc.T) @ left_jacobian(rig[c][:3]), eye], axis=2)
                parts.append(J_point @ J_rig)
                J_point = J_point @ Rc
            J_view = np.concatenate([-_skew(p_rot) @ Jl[view_of], eye], axis=2)
            parts.append(J_point @ J_view)
            data[data_pos] = np.concatenate(parts, axis=2).reshape(-1)
        if not jac:
            return res, None
        return res, scipy.sparse.csr_matrix((data, (self._rows, self._cols)), shape=(self.n_res, self.n_x))

    def residuals(self, x: Array) -> Array:
        """(n_res,) predicted minus observed pixels."""
        return self._evaluate(x, jac=False)[0]

    def jacobian(self, x: Array) -> scipy.sparse.csr_matrix:
        """(n_res, n_x) analytic sparse Jacobian of :meth:`residuals`."""
        J = self._evaluate(x, jac=True)[1]
        assert J is not None
        return J


def solve_bundle(blocks: Sequence[Block], params: Sequence[Parameterization], Ts_rig0: Array, Ts_view0: Array,
                 *, max_nfev: int = 200, optimize: bool = True) -> BundleSolution:
    """Minimise all blocks' reprojection errors over the cameras' free intrinsics, the rig and the view poses.

    Args:
        blocks, params, Ts_rig0, Ts_view0: the problem and its start (see BundleProblem).
        max_nfev: evaluation budget of least_squares.
        optimize: False evaluates residuals and covariance at the start values (another solver's optimum).

    Raises:
        DegenerateViewsError: too few points, or a parameter the views do not determine.
    """
    problem = BundleProblem(blocks, params, Ts_rig0, Ts_view0)
    fun, jac = problem.residuals, problem.jacobian
    if not optimize:
        x, nfev = problem.x0, 0
    else:
        x, nfev = _minimize(fun, jac, problem.x0, max_nfev)
    r, J = fun(x), jac(x)
    _check_conditioning(J.toarray(), params, problem.n_cam)
    dof = problem.n_res - problem.n_x
    sigma2 = float(r @ r) / dof
    cov = sigma2 * np.linalg.inv((J.T @ J).toarray())
    cams, rig, views = problem.unpack(x)
    residuals, row = [], 0
    for b in blocks:
        m = len(b.object_points)
        residuals.append(-r[row : row + 2 * m].reshape(m, 2))
        row += 2 * m
    return BundleSolution(tuple(cams), np.array([pose_matrix(v) for v in rig]),
                          np.array([pose_matrix(v) for v in views]), tuple(residuals), cov, problem.layout,
                          problem.n_cam, float(np.sqrt(sigma2)), dof, nfev, tuple(params))


def _minimize(fun: Callable[[Array], Array], jac: Callable[[Array], scipy.sparse.csr_matrix], x0: Array,
              max_nfev: int) -> tuple[Array, int]:
    # cast: scipy is unannotated and pyright infers jac: str from its default.
    sol = scipy.optimize.least_squares(fun, x0, jac=cast(Any, jac), method="trf", x_scale="jac", ftol=1e-10, xtol=1e-10,
                                       gtol=1e-10, max_nfev=max_nfev, tr_solver="lsmr",
                                       tr_options={"atol": 1e-8, "btol": 1e-8})
    x = sol.x
    # Exact Gauss-Newton polish on the dense normal equations: lsmr's inexact steps stop short of 1e-8.
    for _ in range(_GN_POLISH_STEPS):
        r, J = fun(x), jac(x)
        x_new = x - _solve_psd((J.T @ J).toarray(), J.T @ r)
        if np.sum(fun(x_new) ** 2) > np.sum(r**2):
            break
        x = x_new
    return x, int(sol.nfev)


def _solve_psd(A: Array, b: Array) -> Array:
    d = np.sqrt(np.maximum(np.diag(A), 1e-300))
    return np.linalg.lstsq(A / np.outer(d, d), b / d, rcond=None)[0] / d


def _check_conditioning(J: Array, params: Sequence[Parameterization], n_cam: int) -> None:
    """Refuse a rank-deficient problem, naming the intrinsics that dominate its weakest direction."""
    sv, Vt = np.linalg.svd(J / np.maximum(np.linalg.norm(J, axis=0), 1e-300), full_matrices=False)[1:]
    log.debug("bundle: condition number of the column-scaled Jacobian %.3g", sv[0] / sv[-1])
    if sv[-1] > sv[0] / _MAX_CONDITION:
        return
    names = [n if n_cam == 1 else f"camera{c + 1}.{n}" for c, p in enumerate(params)
             for n in (p.camera.parameter_names[int(np.flatnonzero(col)[0])] for col in p.M.T)]
    weak = Vt[-1, : len(names)]
    top = [names[i] for i in np.argsort(-np.abs(weak))[:3] if abs(weak[i]) > 0.1]
    which = f" (mostly {', '.join(top)})" if top else " (the view poses)"
    raise DegenerateViewsError(
        f"the views do not determine every parameter{which}: the board poses are too similar (for example all "
        "parallel, or only translated); tilt the board 20-45 degrees in different directions, or fix those "
        "parameters")


# --- single-camera calibration ------------------------------------------------------------------------------


def check_observations(object_points: Sequence[npt.ArrayLike], image_points: Sequence[npt.ArrayLike],
                       names: Sequence[str] | None) -> tuple[list[Array], list[Array], tuple[str, ...]]:
    """The observations as float arrays with names, or a CameraError saying which view is malformed."""
    if len(object_points) != len(image_points):
        raise CameraError(f"{len(object_points)} sets of board points but {len(image_points)} sets of image points; "
                          "give one of each per view")
    if names is None:
        names = [f"view{i}" for i in range(len(object_points))]
    if len(names) != len(object_points):
        raise CameraError(f"{len(names)} view names for {len(object_points)} views")
    if len(object_points) == 0:
        raise DegenerateViewsError("no views; give at least 3 views of the board")
    P_out, q_out = [], []
    for P_in, q_in, name in zip(object_points, image_points, names, strict=True):
        # OpenCV-style (M, 1, 3) and (M, 1, 2) arrays are accepted as well.
        P = np.asarray(P_in, dtype=np.float64)
        q = np.asarray(q_in, dtype=np.float64)
        P = P.reshape(-1, 3) if P.ndim == 3 and P.shape[1:] == (1, 3) else P
        q = q.reshape(-1, 2) if q.ndim == 3 and q.shape[1:] == (1, 2) else q
        if P.ndim != 2 or P.shape[1] != 3 or q.ndim != 2 or q.shape[1] != 2 or len(P) != len(q):
            raise CameraError(f"view {name!r}: expected (M, 3) board points and (M, 2) pixels in the same order, got "
                              f"{np.shape(P)} and {np.shape(q)}")
        if not (np.all(np.isfinite(P)) and np.all(np.isfinite(q))):
            raise CameraError(f"view {name!r}: NaN or infinite coordinates; drop the undetected points")
        P_out.append(P)
        q_out.append(q)
    return P_out, q_out, tuple(str(n) for n in names)


def calibrate(object_points: Sequence[npt.ArrayLike], image_points: Sequence[npt.ArrayLike],
              image_size_px: Sequence[int], *, method: str = "nonlinear", model: str = "opencv5",
              names: Sequence[str] | None = None, fix: Collection[str] = ("skew",),
              initial: Camera | None = None) -> CameraCalibration:
    """Calibrate one camera from views of a board.

    Args:
        object_points: per view (M_i, 3) board points, metres, in the board frame (DESIGN.md 4a).
        image_points: per view (M_i, 2) pixels of the same points, same order.
        image_size_px: (width, height).
        method: "nonlinear" (this module's bundle) or "opencv" (cv2.calibrateCamera, `_opencv.py`).
        model: "opencv5", "opencv8" or "book".
        names: per view its name (the image file name), for messages and reports.
        fix: parameters held at their start values: names such as "k3", groups "tangential",
            "principal_point", "distortion", and "aspect" (fy/fx). Skew is fixed by default (OpenCV has
            none); the book's model never has skew. Without `initial`, held distortion is 0, a held principal
            point the image centre ((w - 1)/2, (h - 1)/2), a held aspect 1 (square pixels), a held focal length
            the closed form's.
        initial: start from this camera instead of the closed form (its fixed parameters stay as given).

    Returns:
        the calibration, with per-view poses, residuals and the covariance of the intrinsics.

    Raises:
        DegenerateViewsError: too few views or points, collinear points, parallel boards, or an undetermined
            parameter.
        CameraError: malformed input or an unknown method/model.
    """
    if model not in MODELS:
        raise CameraError(f"unknown camera model {model!r}; use one of {', '.join(MODELS)}")
    if method not in METHODS:
        raise CameraError(f"unknown calibration method {method!r}; use one of {', '.join(METHODS)}")
    P, q, view_names = check_observations(object_points, image_points, names)
    w, h = (int(x) for x in image_size_px)
    _check_inside_image(q, view_names, (w, h))
    init = initial_estimate(P, q, (w, h), view_names, skew="skew" not in fix and model != "book")
    if initial is not None:
        if initial.model != model:
            raise CameraError(f"the initial camera is a {initial.model} model but model={model!r} was asked")
        start = initial
    else:
        start = Camera(_held_start(init.K, fix, (w, h)), np.zeros(len(DIST_NAMES[model])), (w, h), model)
    if method == "opencv":
        from calib.camera._opencv import calibrate_opencv

        cal = calibrate_opencv(P, q, (w, h), model=model, names=view_names, fix=fix, initial=start,
                               planar=init.planar, use_guess=initial is not None)
    else:
        param = parameterize(start, fix)
        blocks = [Block(0, v, Pv, qv) for v, (Pv, qv) in enumerate(zip(P, q, strict=True))]
        sol = solve_bundle(blocks, [param], np.eye(4)[None], init.Ts_camera_board)
        cal = calibration_from_solution(sol, view_names, method="nonlinear")
    check_unfolded(cal.camera, q)
    return cal


def _check_inside_image(image_points: Sequence[Array], names: Sequence[str], image_size_px: tuple[int, int]) -> None:
    w, h = image_size_px
    for qv, name in zip(image_points, names, strict=True):
        out = (qv[:, 0] < -0.5) | (qv[:, 0] > w - 0.5) | (qv[:, 1] < -0.5) | (qv[:, 1] > h - 0.5)
        if np.any(out):
            u, v = qv[np.flatnonzero(out)[0]]
            raise CameraError(f"view {name!r}: point ({u:.1f}, {v:.1f}) px lies outside the {w}x{h} image; check "
                              "image_size_px (all images of one calibration must have the same size)")


def check_unfolded(camera: Camera, image_points: Sequence[Array]) -> None:
    """Refuse a fitted camera whose distortion folds over where points were observed (a wrong camera).

    Raises:
        CameraError: naming the model and what to fix.
    """
    q = np.concatenate(image_points)
    bad = ~camera.valid_pixels(q)
    if np.any(bad):
        raise CameraError(f"the fitted {camera.model} distortion folds over at {int(bad.sum())} observed point(s) "
                          "(its inverse is not unique there), so the calibration is unusable; fix the higher "
                          "coefficients (fix k3, or use opencv5 instead of opencv8) or add views covering the image "
                          "corners")


def _held_start(K: Array, fix: Collection[str], image_size_px: tuple[int, int]) -> Array:
    """The closed-form K with the held principal point at the image centre and a held aspect ratio at 1."""
    K = np.array(K)
    held = {n for f in fix for n in FIX_GROUPS.get(f, (f,))}
    if "aspect" in held:
        K[0, 0] = K[1, 1] = float(np.sqrt(K[0, 0] * K[1, 1]))
    if "cx" in held:
        K[0, 2] = (image_size_px[0] - 1) / 2.0
    if "cy" in held:
        K[1, 2] = (image_size_px[1] - 1) / 2.0
    return K


def calibration_from_solution(sol: BundleSolution, names: tuple[str, ...], *, method: str, camera: int = 0,
                              residuals: tuple[Array, ...] | None = None) -> CameraCalibration:
    """The single-camera result of one camera of a bundle solution.

    Args:
        sol: the solution.
        names: view names.
        method: the method to report.
        camera: which camera of the rig.
        residuals: that camera's per-view residuals (default all of the solution's, for one camera).
    """
    param = sol.params[camera]
    cam = sol.cameras[camera]
    s = sol.layout[camera]
    cov_theta = param.M @ sol.covariance[s, s] @ param.M.T
    std_theta = np.sqrt(np.maximum(np.diag(cov_theta), 0.0))
    outer = np.outer(std_theta, std_theta)
    corr = np.divide(cov_theta, outer, out=np.zeros_like(cov_theta), where=outer > 0)
    np.fill_diagonal(corr, 1.0)
    # Pose parameters are [omega, t]; reported translation first, [d; delta], as everywhere in robocal.
    pose_std = np.array([np.sqrt(np.maximum(np.diag(sol.covariance[sl, sl]), 0.0))[[3, 4, 5, 0, 1, 2]]
                         for sl in sol.layout[2 * sol.n_cam - 1 :]])
    Ts = sol.Ts_view if camera == 0 else sol.Ts_rig[camera] @ sol.Ts_view
    res = sol.residuals if residuals is None else residuals
    sq = [np.sum(r**2, axis=1) for r in res]
    return CameraCalibration(
        camera=cam, Ts_camera_board=Ts, names=names, residuals_px=res,
        view_rms_px=np.array([np.sqrt(np.mean(s_)) for s_ in sq]), rms_px=float(np.sqrt(np.mean(np.concatenate(sq)))),
        parameter_names=cam.parameter_names, std=dict(zip(cam.parameter_names, map(float, std_theta), strict=True)),
        covariance=cov_theta, correlation=corr, pose_std=pose_std, sigma_px=sol.sigma_px, dof=sol.dof, method=method,
        iterations=sol.nfev, fixed=param.fixed)
