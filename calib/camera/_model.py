"""Camera models: pinhole with OpenCV's distortion (5 or 8 coefficients) or the book's radial model.

Conventions (DESIGN.md 3 and the camera section of issue 11): pixels (u, v) with u right, v down and the
origin at the centre of the top-left pixel; camera frame z along the optical axis, x right, y down (OpenCV's).
K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]].

A point p = (X, Y, Z) in the camera frame goes to normalized undistorted coordinates (x, y) = (X/Z, Y/Z),
then through the distortion to normalized distorted coordinates (x_d, y_d), then to pixels
u = fx x_d + s y_d + cx, v = fy y_d + cy.

- "opencv5": dist = (k1, k2, p1, p2, k3), "opencv8": (k1, k2, p1, p2, k3, k4, k5, k6), OpenCV's rational
  model (cv2.projectPoints): with r^2 = x^2 + y^2 and g = (1 + k1 r^2 + k2 r^4 + k3 r^6)/(1 + k4 r^2 + k5 r^4
  + k6 r^6), x_d = x g + 2 p1 x y + p2 (r^2 + 2 x^2), y_d = y g + p1 (r^2 + 2 y^2) + 2 p2 x y.
- "book": dist = (k,), Tsai's radial coefficient in the book's units, 1/(y-pixel)^2 (Zhuang & Roth (1996)
  eq. 2.2.21, notes ch01-02 section 3.3). The book maps *measured* (distorted) pixels to ideal ones:
  X_u = X_d / (1 - k rho^2), rho^2 = mu^2 X_d^2 + Y_d^2, with X = u - cx, Y = v - cy and mu = fy/fx. Since
  X_d = fx x_d and Y_d = fy y_d, rho^2 = fy^2 (x_d^2 + y_d^2): in normalized coordinates the book's model is the
  division model x = x_d / (1 - lam r_d^2) with lam = k fy^2. Projection inverts it in closed form
  (notes section 3.3): x_d = sigma x with sigma = 2 / (1 + sqrt(1 + 4 lam r^2)). Book k > 0 is barrel
  distortion, the opposite sign of OpenCV's k1 (to first order k1 = -k fy^2, notes section 13). The book's
  model has no skew.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, cast

import numpy as np
import numpy.typing as npt
import scipy.optimize

from calib.errors import CalibrationError

Array = npt.NDArray[np.float64]
ModelName = Literal["opencv5", "opencv8", "book"]

MODELS: tuple[str, ...] = ("opencv5", "opencv8", "book")
DIST_NAMES: dict[str, tuple[str, ...]] = {
    "opencv5": ("k1", "k2", "p1", "p2", "k3"),
    "opencv8": ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
    "book": ("k",),
}
K_NAMES: tuple[str, ...] = ("fx", "fy", "cx", "cy", "skew")
# Normalized coordinates converge to this (absolute; they are O(1) inside any real field of view).
NORMALIZE_TOL = 1e-12
# Radial samples per point for the fold test of OpenCV's models (the distorted radius must grow with r).
_FOLD_SAMPLES = 64

log = logging.getLogger(__name__)


class CameraError(CalibrationError, ValueError):
    """A camera model, its input points or its calibration data are unusable.

    The base of calib.camera's errors: DegenerateViewsError (and the book methods' DegenerateViewError for one
    view), CameraInputError, DetectionError, PoseEstimationError and MeasurementError. (BoardError, a bad
    board.json, is a CellError: a file error with the file and key.)
    """


class DegenerateViewsError(CameraError):
    """The views do not determine the camera (all boards parallel, too few views or points, collinear points)."""


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated (or nominal) camera: intrinsics, distortion and image size.

    Attributes:
        K: (3, 3) camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]], pixels.
        dist: distortion coefficients of `model` in OpenCV's order (see the module docstring):
            5 for "opencv5", 8 for "opencv8", 1 (k, 1/px^2) for "book".
        image_size_px: (width, height) in pixels.
        model: "opencv5", "opencv8" or "book".
    """

    K: Array
    dist: Array
    image_size_px: tuple[int, int]
    model: str = "opencv5"

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise CameraError(f"unknown camera model {self.model!r}; use one of {', '.join(MODELS)}")
        K = np.array(self.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise CameraError(f"K must be a finite 3x3 matrix, got shape {K.shape}")
        if np.abs(K[2] - [0, 0, 1]).max() > 0 or K[1, 0] != 0:
            raise CameraError("K must read [[fx, s, cx], [0, fy, cy], [0, 0, 1]]; check its last two rows")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CameraError(f"focal lengths must be positive, got fx={K[0, 0]:g}, fy={K[1, 1]:g} px")
        n = len(DIST_NAMES[self.model])
        dist = np.zeros(n) if np.size(self.dist) == 0 else np.array(self.dist, dtype=np.float64).ravel()
        if dist.shape != (n,) or not np.all(np.isfinite(dist)):
            raise CameraError(f"model {self.model} takes {n} finite distortion coefficients "
                              f"({', '.join(DIST_NAMES[self.model])}), got {np.size(self.dist)}")
        if self.model == "book" and K[0, 1] != 0:
            raise CameraError("the book's camera model has no skew; set K[0][1] to 0")
        w, h = (int(round(float(x))) for x in self.image_size_px)
        if w <= 0 or h <= 0:
            raise CameraError(f"image size must be positive, got {self.image_size_px}")
        K.setflags(write=False)
        dist.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "image_size_px", (w, h))

    # --- parameters as one vector ------------------------------------------------------------------------

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of :meth:`intrinsics`: fx, fy, cx, cy, skew, then the model's distortion coefficients."""
        return K_NAMES + DIST_NAMES[self.model]

    def intrinsics(self) -> Array:
        """(5 + n_dist,) vector fx, fy, cx, cy, skew, dist... (px, and dist in its model's units)."""
        K = self.K
        return np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]], self.dist])

    def with_intrinsics(self, theta: npt.ArrayLike) -> Camera:
        """This camera with the vector `theta` (as :meth:`intrinsics`) in place of K and dist."""
        fx, fy, cx, cy, s, *dist = np.asarray(theta, dtype=np.float64)
        return dataclasses.replace(self, K=np.array([[fx, s, cx], [0, fy, cy], [0, 0, 1.0]]), dist=np.array(dist))

    # --- projection --------------------------------------------------------------------------------------

    def project(self, points_camera: npt.ArrayLike) -> Array:
        """Pixels (N, 2) of points (N, 3) given in the camera frame (metres); cv2.projectPoints' maths.

        Raises:
            CameraError: a point is not in front of the camera (z <= 0).
        """
        p = _points3(points_camera, "points_camera")
        if np.any(p[:, 2] <= 0):
            raise CameraError(f"{int(np.sum(p[:, 2] <= 0))} point(s) are behind the camera (z <= 0) and cannot be "
                              "projected; check the pose (T_camera_board) and the points' frame")
        if self.model == "book" and self.dist[0] < 0:
            r2 = (p[:, 0] ** 2 + p[:, 1] ** 2) / p[:, 2] ** 2
            if np.any(1.0 + 4.0 * self.dist[0] * self.K[1, 1] ** 2 * r2 < 0):
                raise CameraError("a point lies outside the book model's valid region (1 + 4 k fy^2 r^2 < 0: the "
                                  "pincushion distortion has no image for so wide a ray); use points inside the "
                                  "field of view")
        return self._pixels(*self._distort(p[:, 0] / p[:, 2], p[:, 1] / p[:, 2])[:2])

    def project_board(self, T_camera_board: npt.ArrayLike, object_points: npt.ArrayLike) -> Array:
        """Pixels (N, 2) of board points (N, 3) in the board frame, seen from pose T_camera_board (4, 4)."""
        T = np.asarray(T_camera_board, dtype=np.float64)
        p = _points3(object_points, "object_points")
        return self.project(p @ T[:3, :3].T + T[:3, 3])

    def normalize(self, pixels: npt.ArrayLike) -> Array:
        """Undistorted normalized coordinates (N, 2) (x/z, y/z) of pixels (N, 2): the inverse of projection.

        The book's model inverts in closed form (its own direction, eq. 2.2.21); OpenCV's by Newton's method
        on the analytic 2x2 Jacobian, converged to 1e-12 (cv2.undistortPoints stops after a few fixed-point
        iterations instead).

        Raises:
            CameraError: a pixel lies outside the model's valid region (beyond the radius where the
                distortion folds over, or where the book's 1 - k rho^2 reaches 0), or did not converge.
        """
        q = _points2(pixels, "pixels")
        K = self.K
        yd = (q[:, 1] - K[1, 2]) / K[1, 1]
        xd = (q[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        if self.model == "book":
            den = 1.0 - self.dist[0] * K[1, 1] ** 2 * (xd**2 + yd**2)
            bad = den <= 0
            if np.any(bad):
                raise _outside(q[bad], "1 - k rho^2 <= 0 (eq. 2.2.21)")
            return np.stack([xd / den, yd / den], axis=1)
        return self._newton_undistort(q, xd, yd)

    def backproject(self, pixels: npt.ArrayLike) -> Array:
        """Unit rays (N, 3) in the camera frame through pixels (N, 2) (z > 0)."""
        xy = self.normalize(pixels)
        rays = np.column_stack([xy, np.ones(len(xy))])
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    # --- Jacobians ---------------------------------------------------------------------------------------

    def jacobians(self, points_camera: npt.ArrayLike) -> tuple[Array, Array, Array]:
        """Pixels and their analytic Jacobians at points (N, 3) in the camera frame.

        Returns:
            pixels (N, 2); d pixels / d intrinsics (N, 2, 5 + n_dist), columns as :attr:`parameter_names`;
            d pixels / d point (N, 2, 3), per metre in the camera frame.
        """
        p = _points3(points_camera, "points_camera")
        X, Y, Z = p[:, 0], p[:, 1], p[:, 2]
        x, y = X / Z, Y / Z
        xd, yd, J_xy, J_dist = self._distort(x, y, jacobians=True)
        K = self.K
        fx, s, fy = K[0, 0], K[0, 1], K[1, 1]
        n = len(p)
        J_theta = np.zeros((n, 2, 5 + len(self.dist)))
        J_theta[:, 0, 0] = xd
        J_theta[:, 1, 1] = yd
        J_theta[:, 0, 2] = 1.0
        J_theta[:, 1, 3] = 1.0
        J_theta[:, 0, 4] = yd
        A = np.array([[fx, s], [0.0, fy]])
        J_theta[:, :, 5:] = A @ J_dist
        if self.model == "book":
            # dist = k with lam = k fy^2: fy also moves the distortion, d lam / d fy = 2 k fy.
            J_theta[:, :, 1] += J_theta[:, :, 5] * (2.0 * self.dist[0] / fy)
        J_norm = np.zeros((n, 2, 3))
        J_norm[:, 0, 0] = 1.0 / Z
        J_norm[:, 0, 2] = -x / Z
        J_norm[:, 1, 1] = 1.0 / Z
        J_norm[:, 1, 2] = -y / Z
        J_point = A @ J_xy @ J_norm
        return self._pixels(xd, yd), J_theta, J_point

    # --- internals ---------------------------------------------------------------------------------------

    def _pixels(self, xd: Array, yd: Array) -> Array:
        K = self.K
        return np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)

    def _distort(self, x: Array, y: Array, *, jacobians: bool = False) -> tuple[Array, Array, Array, Array]:
        """Distorted normalized coordinates of (x, y) and, with `jacobians`, d(xd, yd)/d(x, y) (N, 2, 2) and
        d(xd, yd)/d dist (N, 2, n_dist) (empty arrays otherwise)."""
        r2 = x * x + y * y
        n = len(x)
        if self.model == "book":
            lam = self.dist[0] * self.K[1, 1] ** 2
            root = np.sqrt(np.maximum(1.0 + 4.0 * lam * r2, 0.0))
            g = 2.0 / (1.0 + root)  # sigma of notes section 3.3, the stable root of lam r2 s^2 + s - 1 = 0
            xd, yd = g * x, g * y
            if not jacobians:
                return xd, yd, np.empty(0), np.empty(0)
            # Implicit derivatives of lam r2 s^2 + s - 1 = 0, where 1 + 2 lam r2 s = root.
            dg_dr2 = -lam * g * g / root
            dg_dlam = -r2 * g * g / root
            J_dist = np.stack([x * dg_dlam, y * dg_dlam], axis=1)[:, :, None] * self.K[1, 1] ** 2
            J_xy = _radial_xy_jacobian(x, y, g, dg_dr2)
            return xd, yd, J_xy, J_dist
        d = np.zeros(8)
        d[: len(self.dist)] = self.dist
        k1, k2, p1, p2, k3, k4, k5, k6 = d
        a = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        b = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
        g = a / b
        xy = x * y
        xd = x * g + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x)
        yd = y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy
        if not jacobians:
            return xd, yd, np.empty(0), np.empty(0)
        da = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3)
        db = k4 + r2 * (2.0 * k5 + 3.0 * r2 * k6)
        dg_dr2 = (da * b - a * db) / (b * b)
        J_xy = _radial_xy_jacobian(x, y, g, dg_dr2)
        J_xy[:, 0, 0] += 2.0 * p1 * y + 6.0 * p2 * x
        J_xy[:, 0, 1] += 2.0 * p1 * x + 2.0 * p2 * y
        J_xy[:, 1, 0] += 2.0 * p1 * x + 2.0 * p2 * y
        J_xy[:, 1, 1] += 6.0 * p1 * y + 2.0 * p2 * x
        dg = np.stack([r2 / b, r2**2 / b, r2**3 / b, -g * r2 / b, -g * r2**2 / b, -g * r2**3 / b], axis=1)
        J = np.zeros((n, 2, 8))
        J[:, 0, [0, 1, 4, 5, 6, 7]] = x[:, None] * dg
        J[:, 1, [0, 1, 4, 5, 6, 7]] = y[:, None] * dg
        J[:, 0, 2] = 2.0 * xy
        J[:, 0, 3] = r2 + 2.0 * x * x
        J[:, 1, 2] = r2 + 2.0 * y * y
        J[:, 1, 3] = 2.0 * xy
        return xd, yd, J_xy, J[:, :, : len(self.dist)]

    def _newton_undistort(self, q: Array, xd: Array, yd: Array, *, check: bool = True) -> Array:
        xy, ok = self._undistort_opencv(xd, yd)
        if check and not ok.all():
            raise _outside(q[~ok], "the distortion folds over there (the distorted radius stops growing with the "
                           "ray's angle), or the inverse did not converge")
        return xy

    def _undistort_opencv(self, xd: Array, yd: Array) -> tuple[Array, npt.NDArray[np.bool_]]:
        """Newton's method on OpenCV's distortion: undistorted (N, 2) and where it converged inside the valid region."""
        target = np.stack([xd, yd], axis=1)
        xy = target.copy()
        done = converged = np.zeros(len(xd), dtype=bool)
        for _ in range(60):
            fx_, fy_, J, _ = self._distort(xy[:, 0], xy[:, 1], jacobians=True)
            r = np.stack([fx_, fy_], axis=1) - target
            converged = np.abs(r).max(axis=1) <= NORMALIZE_TOL
            if done.all():
                break
            done = converged  # one more Newton step after convergence: quadratic, to rounding level
            det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
            det = np.where(np.abs(det) < 1e-300, 1e-300, det)
            step = np.stack([J[:, 1, 1] * r[:, 0] - J[:, 0, 1] * r[:, 1],
                             -J[:, 1, 0] * r[:, 0] + J[:, 0, 0] * r[:, 1]], axis=1) / det[:, None]
            # Damp steps that would more than double the radius: Newton overshoots near a fold.
            rad = np.linalg.norm(xy, axis=1, keepdims=True) + 1e-3
            scale = np.minimum(1.0, rad / np.maximum(np.linalg.norm(step, axis=1, keepdims=True), 1e-300))
            xy = xy - step * scale
        ok = converged & np.all(np.isfinite(xy), axis=1)
        ok[ok] &= self._unfolded(xy[ok])
        return xy, ok

    def _unfolded(self, xy: Array) -> npt.NDArray[np.bool_]:
        """True where the radial map r -> r_d grows monotonically from the centre out to the point."""
        if len(xy) == 0:
            return np.zeros(0, dtype=bool)
        t = np.linspace(0.0, 1.0, _FOLD_SAMPLES)[1:]
        pts = (xy[:, None, :] * t[None, :, None]).reshape(-1, 2)
        _, _, J, _ = self._distort(pts[:, 0], pts[:, 1], jacobians=True)
        det = (J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]).reshape(len(xy), -1)
        return np.all(det > 0, axis=1)

    def valid_pixels(self, pixels: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """(N,) True where `pixels` (N, 2) lie inside the model's valid region (:meth:`normalize` succeeds)."""
        q = _points2(pixels, "pixels")
        K = self.K
        yd = (q[:, 1] - K[1, 2]) / K[1, 1]
        xd = (q[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        if self.model == "book":
            return 1.0 - self.dist[0] * K[1, 1] ** 2 * (xd**2 + yd**2) > 0
        return self._undistort_opencv(xd, yd)[1]


def _radial_xy_jacobian(x: Array, y: Array, g: Array, dg_dr2: Array) -> Array:
    """d (x g(r2), y g(r2)) / d (x, y), (N, 2, 2)."""
    J = np.empty((len(x), 2, 2))
    J[:, 0, 0] = g + 2.0 * x * x * dg_dr2
    J[:, 0, 1] = 2.0 * x * y * dg_dr2
    J[:, 1, 0] = J[:, 0, 1]
    J[:, 1, 1] = g + 2.0 * y * y * dg_dr2
    return J


def _outside(q: Array, why: str) -> CameraError:
    return CameraError(f"{len(q)} pixel(s) lie outside the camera model's valid region ({why}), the first at "
                       f"({q[0, 0]:.1f}, {q[0, 1]:.1f}) px; use pixels inside the calibrated image area, or a "
                       "model with fewer distortion coefficients")


def _points3(p: npt.ArrayLike, name: str) -> Array:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or not np.all(np.isfinite(a)):
        raise CameraError(f"{name}: expected a finite (N, 3) array, got shape {a.shape}")
    return a


def _points2(p: npt.ArrayLike, name: str) -> Array:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or not np.all(np.isfinite(a)):
        raise CameraError(f"{name}: expected a finite (N, 2) array, got shape {a.shape}")
    return a


def pixel_grid(image_size_px: Sequence[int], *, cols: int = 32, rows: int | None = None) -> Array:
    """(rows, cols, 2) pixel centres of a regular grid covering the whole image, corners included.

    Args:
        image_size_px: (width, height).
        cols: grid columns; rows default to keep the grid square in pixels.
    """
    w, h = image_size_px
    rows = rows if rows is not None else max(2, int(round(cols * h / w)))
    u = np.linspace(0.0, w - 1.0, cols)
    v = np.linspace(0.0, h - 1.0, rows)
    return np.stack(np.meshgrid(u, v), axis=-1)


@dataclass(frozen=True, eq=False)
class ConvertedCamera:
    """A camera converted to another model by least squares over the image.

    Attributes:
        camera: the converted camera.
        max_px: largest pixel difference between the two models over the grid.
        rms_px: RMS pixel difference over the grid.
    """

    camera: Camera
    max_px: float
    rms_px: float


def convert(camera: Camera, *, model: str, grid_cols: int = 40, fix_skew: bool = True) -> ConvertedCamera:
    """`camera` in another distortion model, fitted so that both project every ray of the image alike.

    A grid of pixels over the whole image is back-projected by `camera`; the new model's K and distortion
    minimise the pixel distance between those pixels and the new model's projection of the same rays (scipy
    least squares, analytic Jacobian), started from K and the first-order coefficient k1 = -k fy^2
    (notes ch01-02 section 13) or k = -k1 / fy^2.

    Args:
        camera: the camera to convert.
        model: the target model, "opencv5", "opencv8" or "book".
        grid_cols: columns of the pixel grid the fit and the error are taken over.
        fix_skew: keep the skew at 0 (the book's model has none).

    Returns:
        the converted camera and the conversion error (max and RMS over the grid, px).

    Raises:
        CameraError: the grid leaves `camera`'s valid region (its distortion folds over inside the image).
    """
    if model not in MODELS:
        raise CameraError(f"unknown camera model {model!r}; use one of {', '.join(MODELS)}")
    q = pixel_grid(camera.image_size_px, cols=grid_cols).reshape(-1, 2)
    xy = camera.normalize(q)
    rays = np.column_stack([xy, np.ones(len(xy))])
    fy = camera.K[1, 1]
    k1 = camera.dist[0] if camera.model != "book" else -camera.dist[0] * fy**2
    dist0 = np.zeros(len(DIST_NAMES[model]))
    dist0[0] = -k1 / fy**2 if model == "book" else k1
    start = Camera(camera.K if model != "book" else _zero_skew(camera.K), dist0, camera.image_size_px, model)
    free = np.ones(len(start.parameter_names), dtype=bool)
    if fix_skew or model == "book":
        free[4] = False
    theta0 = start.intrinsics()

    def residual(z: Array) -> Array:
        theta = theta0.copy()
        theta[free] = z
        return (start.with_intrinsics(theta)._pixels(*start.with_intrinsics(theta)._distort(xy[:, 0], xy[:, 1])[:2])
                - q).ravel()

    def jac(z: Array) -> Array:
        theta = theta0.copy()
        theta[free] = z
        return start.with_intrinsics(theta).jacobians(rays)[1][:, :, free].reshape(-1, int(free.sum()))

    sol = scipy.optimize.least_squares(residual, theta0[free], jac=cast(Any, jac), method="lm", xtol=1e-15, ftol=1e-15,
                                       gtol=1e-15, x_scale="jac")
    theta = theta0.copy()
    theta[free] = sol.x
    out = start.with_intrinsics(theta)
    err = np.linalg.norm(sol.fun.reshape(-1, 2), axis=1)
    log.debug("converted %s to %s: max %.3g px, rms %.3g px", camera.model, model, err.max(), np.sqrt(np.mean(err**2)))
    return ConvertedCamera(out, float(err.max()), float(np.sqrt(np.mean(err**2))))


def _zero_skew(K: Array) -> Array:
    K = np.array(K)
    K[0, 1] = 0.0
    return K
