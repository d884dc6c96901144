"""How good is a calibration: projection uncertainty over the image, cross-validation, outlier corners.

The parameter covariance itself (sigma^2 (J^T J)^-1, sigma^2 = sum r^2 / (2 M - n), J the bundle's Jacobian at
the optimum) comes with every CameraCalibration (`_bundle.py`); its std equals OpenCV's
stdDeviationsIntrinsics on the same data.

Projection uncertainty (mrcal's idea, https://mrcal.secretsauce.net/uncertainty.html): for each pixel q of a
grid, take the ray the calibrated camera sees there, and ask how far the camera's noisy intrinsics move that
ray's image: Sigma_q = J_theta(p) Sigma_theta J_theta(p)^T with p on the ray and J_theta = d pixel / d
intrinsics. The map is the 1-sigma shift sqrt(trace Sigma_q) in px (the RMS length of the shift), which is
what the "true projection error" |pi_true(ray_estimated(q)) - q| measures on simulated data.

The camera frame itself is not observable apart from the boards' poses: a calibration whose principal point is
off by a pixel, with every board turned by the matching angle, fits the corners as well. Comparing two cameras
in a frame held fixed counts that arbitrary turn as projection error (several times the corner noise). So, as
mrcal's "compensating rotation" does, both the observed difference and the predicted uncertainty first remove
the rotation R of the camera frame that best aligns the two (least squares of |pi_b(R ray_a(q)) - q| over the
grid, or the part of it given as `region`): the observed difference is taken after fitting R, and the predicted
one is the intrinsics' shift J_theta dtheta less its least-squares part along the rotation's own shift J_omega
omega over the same pixels, dq = (I - J_omega (J_omega^T J_omega)^-1 J_omega^T) J_theta dtheta, so the two stay
comparable. A rotation moves a ray's image whatever the depth along it: no working distance enters (mrcal
also fits a translation at a chosen distance; at the boards' distances of a calibration it adds little).
`align=False` gives the fixed-frame figures.
"""

from __future__ import annotations

import logging
from collections.abc import Collection, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from calib.camera._bundle import Block, CameraCalibration, calibrate, check_observations, parameterize, solve_bundle
from calib.camera._model import Camera, DegenerateViewsError, pixel_grid
from calib.camera._zhang import plane_frame

Array = npt.NDArray[np.float64]
log = logging.getLogger(__name__)
#: Gauss-Newton steps of the compensating rotation (it converges in 2-3: the rotation is small).
_ALIGN_ITERATIONS = 10


@dataclass(frozen=True, eq=False)
class ProjectionMap:
    """A per-pixel map over a regular grid of the image.

    Attributes:
        pixels: (rows, cols, 2) the grid's pixel coordinates.
        values_px: (rows, cols) the map, px; NaN where the pixel is outside the camera model's valid region.
    """

    pixels: Array
    values_px: Array

    @property
    def rms_px(self) -> float:
        """RMS of the map over its valid pixels."""
        v = self.values_px[np.isfinite(self.values_px)]
        return float(np.sqrt(np.mean(v**2))) if v.size else float("nan")

    @property
    def max_px(self) -> float:
        """Largest value over the valid pixels."""
        v = self.values_px[np.isfinite(self.values_px)]
        return float(v.max()) if v.size else float("nan")


def _rays(camera: Camera, q: Array) -> tuple[Array, npt.NDArray[np.bool_]]:
    """Rays (N, 3) (z = 1) through pixels (N, 2) and the mask of valid ones (others are NaN)."""
    ok = camera.valid_pixels(q)
    rays = np.full((len(q), 3), np.nan)
    if ok.any():
        rays[ok] = np.column_stack([camera.normalize(q[ok]), np.ones(int(ok.sum()))])
    return rays, ok


def _fitted(ok: npt.NDArray[np.bool_], region: npt.ArrayLike | None) -> npt.NDArray[np.bool_]:
    """Of the valid grid pixels `ok` (N,), those the compensating rotation is fitted on (the region's)."""
    if region is None:
        return ok
    fit = ok & np.asarray(region, dtype=bool).reshape(-1)
    if fit.sum() < 3:
        raise DegenerateViewsError("the region to align the camera frames on holds fewer than 3 valid pixels; give "
                                   "a larger region (such as the covered hull) or align=False")
    return fit


def _rotation_jacobian(camera: Camera, rays: Array) -> tuple[Array, Array, Array]:
    """Pixels (N, 2) of `rays` (N, 3), d pixels / d intrinsics (N, 2, n), and d pixels / d omega (N, 2, 3) for
    the rays turned by exp([omega]x)."""
    uv, J_theta, J_point = camera.jacobians(rays)
    return uv, J_theta, -J_point @ _skew(rays)


def _skew(v: Array) -> Array:
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    return S - np.swapaxes(S, 1, 2)


def projection_std_map(camera: Camera, covariance: Array, *, grid_cols: int = 32, align: bool = True,
                       region: npt.ArrayLike | None = None) -> ProjectionMap:
    """1-sigma re-projection shift (px) over the image from the covariance of the intrinsics.

    Args:
        camera: the calibrated camera.
        covariance: (n, n) covariance of camera.intrinsics() (CameraCalibration.covariance).
        grid_cols: columns of the pixel grid (rows follow the aspect ratio).
        align: remove the shift the compensating rotation of the camera frame absorbs (module docstring).
        region: (rows, cols) mask of the grid pixels the rotation is fitted on; None fits all valid pixels.

    Raises:
        DegenerateViewsError: a region of fewer than 3 valid pixels.
    """
    grid = pixel_grid(camera.image_size_px, cols=grid_cols)
    q = grid.reshape(-1, 2)
    rays, ok = _rays(camera, q)
    values = np.full(len(q), np.nan)
    if ok.any():
        _, J, J_omega = _rotation_jacobian(camera, rays[ok])
        if align:
            fit = _fitted(ok, region)[ok]
            # omega = -pinv(A) B dtheta, the rotation that best cancels the intrinsics' shift over the fitted pixels
            A, B = J_omega[fit].reshape(-1, 3), J[fit].reshape(-1, J.shape[2])
            J = J - J_omega @ np.linalg.lstsq(A, B, rcond=None)[0]
        cov_q = J @ covariance @ np.swapaxes(J, 1, 2)
        values[ok] = np.sqrt(np.maximum(np.trace(cov_q, axis1=1, axis2=2), 0.0))
    return ProjectionMap(grid, values.reshape(grid.shape[:2]))


def projection_uncertainty(calibration: CameraCalibration, *, grid_cols: int = 32, align: bool = True,
                           region: npt.ArrayLike | None = None) -> ProjectionMap:
    """The calibration's own projection uncertainty map (see the module docstring and projection_std_map)."""
    return projection_std_map(calibration.camera, calibration.covariance, grid_cols=grid_cols, align=align,
                              region=region)


def projection_difference(camera_a: Camera, camera_b: Camera, *, grid_cols: int = 32, align: bool = True,
                          region: npt.ArrayLike | None = None) -> ProjectionMap:
    """|pi_b(R ray_a(q)) - q| over a grid of pixels q: how differently two cameras image the same rays, after
    the rotation R of the camera frame that best aligns them (the identity with align=False).

    With `camera_a` an estimate and `camera_b` the truth this is the true projection error of the estimate.

    Args:
        camera_a, camera_b: the two cameras.
        grid_cols: columns of the pixel grid.
        align: fit R (module docstring); region: (rows, cols) mask of the grid pixels it is fitted on (None: all
            valid pixels).

    Raises:
        DegenerateViewsError: a region of fewer than 3 valid pixels.
    """
    grid = pixel_grid(camera_a.image_size_px, cols=grid_cols)
    q = grid.reshape(-1, 2)
    rays, ok = _rays(camera_a, q)
    values = np.full(len(q), np.nan)
    if ok.any():
        v = rays[ok]
        if align:
            fit = _fitted(ok, region)[ok]
            for _ in range(_ALIGN_ITERATIONS):
                uv, _, J_omega = _rotation_jacobian(camera_b, v[fit])
                omega = np.linalg.lstsq(J_omega.reshape(-1, 3), -(uv - q[ok][fit]).ravel(), rcond=None)[0]
                v = v @ Rotation.from_rotvec(omega).as_matrix().T
                if np.linalg.norm(omega) < 1e-14:
                    break
        values[ok] = np.linalg.norm(camera_b.project(v) - q[ok], axis=1)
    return ProjectionMap(grid, values.reshape(grid.shape[:2]))


def covered(image_points: Sequence[npt.ArrayLike], pixels: Array) -> npt.NDArray[np.bool_]:
    """Mask (...) of `pixels` (..., 2) inside the convex hull of all observed points: where the calibration was
    measured rather than extrapolated (outside it the distortion polynomial is unconstrained and the
    linearised uncertainty is no longer a fair prediction)."""
    hull = cv2.convexHull(np.concatenate([np.asarray(q, dtype=np.float32).reshape(-1, 2) for q in image_points]))
    flat = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    inside = np.array([cv2.pointPolygonTest(hull, (float(u), float(v)), False) >= 0 for u, v in flat])
    return inside.reshape(np.shape(pixels)[:-1])


@dataclass(frozen=True, eq=False)
class CrossValidation:
    """Two calibrations from disjoint image sets, compared.

    Attributes:
        calibration_a, calibration_b: the two calibrations.
        views_a, views_b: indices of the views each used.
        difference: |pi_b(ray_a(q)) - q| per pixel, px.
        predicted: the 1-sigma of that difference from both covariances, sqrt(trace J (S_a + S_b) J^T), px.
        seen: (rows, cols) mask of the grid inside the hull of both sets' observed points.
        ratio: RMS difference / RMS predicted over `seen`: about 1 when the model fits and the noise is as
            estimated; well above 1 means a model error (wrong distortion model, a moving lens, bad corners).
    """

    calibration_a: CameraCalibration
    calibration_b: CameraCalibration
    views_a: tuple[int, ...]
    views_b: tuple[int, ...]
    difference: ProjectionMap
    predicted: ProjectionMap
    seen: npt.NDArray[np.bool_]

    @property
    def ratio(self) -> float:
        m = self.seen & np.isfinite(self.difference.values_px) & np.isfinite(self.predicted.values_px)
        return float(np.sqrt(np.mean(self.difference.values_px[m] ** 2) / np.mean(self.predicted.values_px[m] ** 2)))


def cross_validate(object_points: Sequence[npt.ArrayLike], image_points: Sequence[npt.ArrayLike],
                   image_size_px: Sequence[int], *, split: Sequence[int] | None = None,
                   names: Sequence[str] | None = None, grid_cols: int = 32, **calibrate_kwargs: object,
                   ) -> CrossValidation:
    """Calibrate on two disjoint sets of views and compare the two cameras against their predicted spread.

    Args:
        object_points, image_points, image_size_px, names: as for `calibrate`.
        split: indices of the views of set A (the rest form set B); default alternate views (0, 2, 4, ...).
        grid_cols: columns of the comparison grid.
        **calibrate_kwargs: passed to `calibrate` for both sets (model, fix, method).

    Raises:
        DegenerateViewsError: a set has too few views to calibrate (each needs 3 or more).
    """
    n = len(object_points)
    a = tuple(sorted(set(split))) if split is not None else tuple(range(0, n, 2))
    b = tuple(i for i in range(n) if i not in a)
    if len(a) < 3 or len(b) < 3:
        raise DegenerateViewsError(f"cross-validation needs two disjoint sets of at least 3 views each; {n} views give "
                                   f"{len(a)} and {len(b)}: take more images")
    view_names = list(names) if names is not None else [f"view{i}" for i in range(n)]

    def sub(idx: tuple[int, ...]) -> CameraCalibration:
        return calibrate([object_points[i] for i in idx], [image_points[i] for i in idx], image_size_px,
                         names=[view_names[i] for i in idx], **calibrate_kwargs)  # type: ignore[arg-type]

    cal_a, cal_b = sub(a), sub(b)
    grid = pixel_grid(cal_a.camera.image_size_px, cols=grid_cols)
    seen = covered([image_points[i] for i in a], grid) & covered([image_points[i] for i in b], grid)
    # the two frames aligned where both sets saw the board (outside, the distortion extrapolates)
    region = seen if seen.sum() >= 3 else None
    diff = projection_difference(cal_a.camera, cal_b.camera, grid_cols=grid_cols, region=region)
    predicted = projection_std_map(cal_a.camera, cal_a.covariance + cal_b.covariance, grid_cols=grid_cols,
                                   region=region)
    return CrossValidation(cal_a, cal_b, a, b, diff, predicted, seen)


@dataclass(frozen=True)
class Outlier:
    """One observed point whose residual is far beyond the noise.

    Attributes:
        view: index of the view; name: its name; index: the point's index within the view.
        residual_px: (2,) observed minus reprojected, px.
        normalized: |residual| / sigma (sigma estimated from the inliers, per coordinate).
    """

    view: int
    name: str
    index: int
    residual_px: tuple[float, float]
    normalized: float


@dataclass(frozen=True, eq=False)
class OutlierReport:
    """The outlier search's result.

    Attributes:
        outliers: the points found, worst first.
        calibration: the calibration without them (when refitted), else the original.
        sigma_px: noise per coordinate estimated from the inliers.
        rounds: fit-and-flag rounds run.
        threshold: the normalized-residual threshold used.
    """

    outliers: tuple[Outlier, ...]
    calibration: CameraCalibration
    sigma_px: float
    rounds: int
    threshold: float


def find_outliers(object_points: Sequence[npt.ArrayLike], image_points: Sequence[npt.ArrayLike],
                  image_size_px: Sequence[int], *, names: Sequence[str] | None = None, threshold: float = 4.0,
                  max_rounds: int = 5, refit: bool = True, fix: Collection[str] = ("skew",), model: str = "opencv5",
                  method: str = "nonlinear", initial: Camera | None = None) -> OutlierReport:
    """Points whose residual exceeds `threshold` sigma, found by fitting, flagging and refitting until stable.

    Each round calibrates on the current inliers, estimates sigma from their residuals, and flags every point
    (inliers and earlier outliers, the latter reprojected with their view's pose from this round) with
    |r| / sigma > threshold. The 2-D residual length of a clean point is Rayleigh distributed, so 4 sigma
    flags about 1 clean point in 3000.

    Args:
        object_points, image_points, image_size_px, names, fix, model, method, initial: as for `calibrate`.
        threshold: normalized residual above which a point is an outlier.
        max_rounds: most fit-and-flag rounds.
        refit: return the calibration without the outliers (otherwise the one on all points).
    """
    P, q, view_names = check_observations(object_points, image_points, names)
    keep = [np.ones(len(p), dtype=bool) for p in P]
    first: CameraCalibration | None = None
    cal: CameraCalibration | None = None
    found: list[Outlier] = []
    rounds = 0
    sigma = float("nan")
    for rounds in range(1, max_rounds + 1):  # noqa: B007 (rounds is reported)
        cal = calibrate([p[k] for p, k in zip(P, keep, strict=True)], [x[k] for x, k in zip(q, keep, strict=True)],
                        image_size_px, names=view_names, fix=fix, model=model, method=method, initial=initial)
        first = first or cal
        sigma = cal.sigma_px
        found = []
        new_keep = []
        for v, (Pv, qv) in enumerate(zip(P, q, strict=True)):
            r = qv - cal.camera.project_board(cal.Ts_camera_board[v], Pv)
            z = np.linalg.norm(r, axis=1) / sigma
            bad = z > threshold
            new_keep.append(~bad)
            found += [Outlier(v, view_names[v], int(i), (float(r[i, 0]), float(r[i, 1])), float(z[i]))
                      for i in np.flatnonzero(bad)]
        if all(np.array_equal(a, b) for a, b in zip(keep, new_keep, strict=True)):
            break
        keep = new_keep
    assert cal is not None and first is not None
    found.sort(key=lambda o: -o.normalized)
    log.info("outliers: %d point(s) beyond %.1f sigma (sigma %.3g px) after %d round(s)", len(found), threshold, sigma,
             rounds)
    return OutlierReport(tuple(found), cal if refit else first, sigma, rounds, threshold)


def heldout_rms_px(camera: Camera, object_points: Sequence[npt.ArrayLike], image_points: Sequence[npt.ArrayLike],
                   ) -> Array:
    """Per-view RMS reprojection error (px) of views the camera was not calibrated on, poses by PnP.

    Each view's pose is solved with the intrinsics held fixed (the bundle over the pose alone, started from
    OpenCV's solvePnP on the undistorted points), so the figure scores the intrinsics only.
    """
    P, q, _ = check_observations(object_points, image_points, None)
    param = parameterize(camera, tuple(camera.parameter_names))
    out = []
    for Pv, qv in zip(P, q, strict=True):
        xy = camera.normalize(qv)
        flag = cv2.SOLVEPNP_IPPE if plane_frame(Pv) is not None else cv2.SOLVEPNP_ITERATIVE
        ok, rvec, tvec = cv2.solvePnP(Pv, xy, np.eye(3), None, flags=flag)
        if not ok:
            raise DegenerateViewsError("solvePnP found no pose for a held-out view; check its points")
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rvec)[0]
        T[:3, 3] = np.asarray(tvec).ravel()
        sol = solve_bundle([Block(0, 0, Pv, qv)], [param], np.eye(4)[None], T[None])
        out.append(float(np.sqrt(np.mean(np.sum(sol.residuals[0] ** 2, axis=1)))))
    return np.array(out)

