"""The book's camera model and Tsai's RAC-based two-stage calibration (Zhuang & Roth 1996, ch. 2 §II-§III).

The camera model (book §II.A, §II.C, eq. 2.2.21): a pinhole with focal lengths ``fx, fy`` in x- and y-pixels
(``mu = fy / fx``, the ratio of scale factors), image centre ``(cx, cy)`` and one radial coefficient ``k``
that maps *measured (distorted)* centred pixels ``(X, Y)`` to ideal ones::

    X / (1 - k rho^2) = fx x / z,   Y / (1 - k rho^2) = fy y / z,   rho^2 = mu^2 X^2 + Y^2,

with ``(x, y, z) = R p_board + t`` in the camera frame (OpenCV's axes: x right, y down, z out of the lens;
pixels u right, v down, origin at the centre of the top-left pixel). ``k`` is per squared y-pixel; book
``k > 0`` is barrel distortion. In normalised coordinates ``kappa = k fy^2`` and the model is isotropic:
``x_u = x_d / (1 - kappa r_d^2)``. OpenCV's model goes the other way (ideal to distorted, a polynomial in the
*ideal* radius), so the book's model has no exact OpenCV form when ``k != 0``: :meth:`BookCamera.to_K_dist`
fits OpenCV's (k1, k2, k3) over the image and says how far off the fit is.

Tsai's method (§III) calibrates one view: stage 1 solves the radial alignment constraint (RAC, eq. 2.3.1)
linearly for R, tx, ty; stage 2 solves ``[-X, x, -x rho^2] [tz, fx, k fx]^T = X w`` (eq. 2.3.2, erratum E4
applied) linearly for tz, fx and k. The book gives one view per calibration; so does this module (several
views of one camera can then be refined jointly by a bundle adjustment started from these results).
The coplanar form (a planar board, ``z_board = 0``) needs mu and the image centre; the non-coplanar form
(3-D points) estimates mu too, as in Tsai's original paper. An optional Levenberg-Marquardt refinement of
all free parameters on the reprojection error follows (book §VI.B: the linear result is a starting point).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from calib.camera._model import CameraError, DegenerateViewsError

Array = npt.NDArray[np.float64]
logger = logging.getLogger(__name__)

#: Above this k rho^2 the book's linearisation X / (1 - k rho^2) (eq. 2.2.21) is stretched (notes §3.3).
MAX_K_RHO2 = 0.05

#: A view's corner noise is not taken below this (px per coordinate): noise-free data would claim exact results.
MIN_SIGMA_PX = 0.02
#: Above this condition number of the column-scaled depth stage (RAC stage 2, free focal length) the view does not
#: separate the focal length from the distance. Views tilted 17-40 deg give 15-105 (the OpenCV right-camera
#: photographs, rendered and book views); 2-3.5 deg from face-on give 230-720, and there the radial alignment's
#: tilt estimate is no guide: an image centre a few px off adds to sin^2(tilt) a term linear in the offset, so
#: boards 2-3.5 deg from face-on read as 5.6-7 deg and pass MIN_TILT_DEG (a 620 px lens, the centre 5.7 px off).
MAX_DEPTH_CONDITION = 200.0
#: A view whose focal length's std exceeds this fraction of it does not fix the camera.
MAX_FX_RELATIVE_STD = 0.1
#: Below this tilt of the board against the image plane, plain RAC's stage 2 is (nearly) singular (book §V).
MIN_TILT_DEG = 5.0


class CameraInputError(CameraError):
    """Observations handed to a camera calibration are malformed: wrong shapes, too few or non-finite points."""


class DegenerateViewError(DegenerateViewsError):
    """A view cannot determine the camera: collinear points, a board parallel to the image, and so on."""


@dataclass(frozen=True)
class OpenCVForm:
    """A book camera in OpenCV's terms, with how exact the conversion is.

    Attributes:
        K: (3, 3) OpenCV camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels.
        dist: (5,) OpenCV distortion (k1, k2, p1, p2, k3): exact when `exact`, else a least-squares fit of the
            book's radial model over the image.
        exact: True when the book's model equals OpenCV's with `dist` (k = 0).
        max_error_px: largest distance, over the image, between the book model's and the fitted model's
            distorted pixels (0 when exact).
        model: "opencv5" when exact, else "book": the model name to give camera-core's Camera to keep the
            book's exact form.
    """

    K: Array
    dist: Array
    exact: bool
    max_error_px: float
    model: Literal["opencv5", "book"]


@dataclass(frozen=True)
class BookCamera:
    """Intrinsics in the book's sensor model (§II): focal lengths in pixels, image centre, radial k.

    The metric focal length f and the pixel pitches are not separately identifiable (eq. 2.2.6-2.2.7):
    ``fx = f / dx`` and ``fy = f / dy`` for pixel pitches dx, dy (metres per pixel), so f follows from a known
    pitch (:meth:`focal_length_m`), and Tsai's ``sx`` is ``mu`` read the other way (``dy / dx``).

    Attributes:
        fx_px: focal length in x-pixels.
        fy_px: focal length in y-pixels (``mu * fx_px``).
        cx_px: image centre u, pixels (OpenCV's pixel-centre origin: nominally (W - 1) / 2).
        cy_px: image centre v, pixels.
        k_per_px2: radial coefficient of eq. 2.2.21, per squared y-pixel (book k > 0: barrel).
    """

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    k_per_px2: float = 0.0

    @property
    def mu(self) -> float:
        """Ratio of scale factors ``fy / fx`` (eq. 2.2.17)."""
        return self.fy_px / self.fx_px

    @property
    def kappa(self) -> float:
        """The radial coefficient in normalised coordinates, ``k fy^2`` (dimensionless)."""
        return self.k_per_px2 * self.fy_px**2

    @property
    def K(self) -> Array:
        """(3, 3) OpenCV camera matrix, zero skew."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    def focal_length_m(self, pixel_pitch_y_m: float) -> float:
        """The metric focal length f for a sensor whose pixels are `pixel_pitch_y_m` tall."""
        return self.fy_px * pixel_pitch_y_m

    def undistort_px(self, pixels: npt.ArrayLike) -> Array:
        """Ideal pixels (..., 2) from measured (distorted) pixels (..., 2), eq. 2.2.21."""
        uv = np.asarray(pixels, dtype=np.float64)
        X = uv[..., 0] - self.cx_px
        Y = uv[..., 1] - self.cy_px
        scale = 1.0 / (1.0 - self.k_per_px2 * ((self.mu * X) ** 2 + Y**2))
        return np.stack([self.cx_px + X * scale, self.cy_px + Y * scale], axis=-1)

    def distort_px(self, ideal_pixels: npt.ArrayLike) -> Array:
        """Measured (distorted) pixels (..., 2) from ideal pixels (..., 2): the inverse of :meth:`undistort_px`.

        The distorted point is ``sigma`` times the ideal one, with ``k rho_u^2 sigma^2 + sigma - 1 = 0``
        (notes §3.3), taken in its cancellation-free form ``sigma = 2 / (1 + sqrt(1 + 4 k rho_u^2))``.
        """
        uv = np.asarray(ideal_pixels, dtype=np.float64)
        X = uv[..., 0] - self.cx_px
        Y = uv[..., 1] - self.cy_px
        a = self.k_per_px2 * ((self.mu * X) ** 2 + Y**2)
        # Beyond 1 + 4a = 0 (strong pincushion far out) no distorted point maps there; clip to the fold.
        sigma = 2.0 / (1.0 + np.sqrt(np.maximum(1.0 + 4.0 * a, 0.0)))
        return np.stack([self.cx_px + X * sigma, self.cy_px + Y * sigma], axis=-1)

    def pinhole_px(self, T_camera_board: npt.ArrayLike, points_board: npt.ArrayLike) -> Array:
        """Ideal (undistorted) pixels (M, 2) of board points (M, 3) seen from pose `T_camera_board` (4, 4)."""
        T = np.asarray(T_camera_board, dtype=np.float64)
        p = np.asarray(points_board, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
        return np.stack([self.cx_px + self.fx_px * p[:, 0] / p[:, 2], self.cy_px + self.fy_px * p[:, 1] / p[:, 2]],
                        axis=-1)

    def project(self, T_camera_board: npt.ArrayLike, points_board: npt.ArrayLike) -> Array:
        """Measured pixels (M, 2) of board points (M, 3) seen from pose `T_camera_board` (4, 4), metres."""
        return self.distort_px(self.pinhole_px(T_camera_board, points_board))

    def to_K_dist(self, image_size_px: tuple[int, int]) -> OpenCVForm:
        """OpenCV's K and distortion for this camera, exact when k = 0, else fitted over the image.

        OpenCV maps the ideal normalised radius r_u to ``r_d = r_u (1 + k1 r_u^2 + k2 r_u^4 + k3 r_u^6)``; the book
        maps r_d to ``r_u = r_d / (1 - kappa r_d^2)``. The fit samples r_d from 0 to the farthest image corner.
        First order: ``k1 = -kappa = -k fy^2`` (notes §13).

        Args:
            image_size_px: (width, height) of the image in pixels.
        """
        K = self.K
        if self.k_per_px2 == 0.0:
            return OpenCVForm(K=K, dist=np.zeros(5), exact=True, max_error_px=0.0, model="opencv5")
        w, h = image_size_px
        corners = np.array([[0.0, 0.0], [w - 1.0, 0.0], [0.0, h - 1.0], [w - 1.0, h - 1.0]])
        r_max = np.hypot((corners[:, 0] - self.cx_px) / self.fx_px, (corners[:, 1] - self.cy_px) / self.fy_px).max()
        r_d = np.linspace(0.0, r_max, 400)[1:]
        denominator = 1.0 - self.kappa * r_d**2
        if np.any(denominator <= 0.0):
            raise CameraInputError(f"the radial coefficient k = {self.k_per_px2:.3g} per px^2 folds the image "
                                   "(1 - k rho^2 <= 0 inside it); the calibration is not usable, recalibrate")
        r_u = r_d / denominator
        A = np.stack([r_u**3, r_u**5, r_u**7], axis=1)
        k1, k2, k3 = np.linalg.lstsq(A, r_d - r_u, rcond=None)[0]
        max_error_px = float(np.abs(A @ [k1, k2, k3] + r_u - r_d).max() * max(self.fx_px, self.fy_px))
        return OpenCVForm(K=K, dist=np.array([k1, k2, 0.0, 0.0, k3]), exact=False, max_error_px=max_error_px,
                          model="book")


@dataclass(frozen=True)
class BookCalibration:
    """One view calibrated by a chapter-2 method: the book's intrinsics and the view's pose.

    Attributes:
        camera: the intrinsics.
        T_camera_board: (4, 4) pose of the board (or 3-D target) frame in the camera frame, metres.
        residuals_px: (M, 2) measured minus reprojected pixels, in the order of the input points.
        image_size_px: (width, height).
        method: "tsai", "tsai-noncoplanar", "fast-rac", "perpendicular" or "weng".
        refined: True when the linear result was refined by Levenberg-Marquardt on the reprojection error.
        tilt_rad: angle between the board's normal and the optical axis (NaN for 3-D targets).
        condition: condition number of the column-scaled linear system that fixes the depth (stage 2 of RAC);
            it grows without bound as the board turns parallel to the image plane.
        name: the view's name (image file name), if given.
        std: 1-sigma of the estimated intrinsics ("fx", "fy", "k", and "cx", "cy" when estimated), from the
            reprojection Jacobian over the pose and those intrinsics (`view_std`).
        sigma_px: the corner noise per coordinate that std assumes (from the residuals, at least MIN_SIGMA_PX).
    """

    camera: BookCamera
    T_camera_board: Array
    residuals_px: Array
    image_size_px: tuple[int, int]
    method: str
    refined: bool
    tilt_rad: float
    condition: float
    name: str | None = None
    std: dict[str, float] = field(default_factory=dict)
    sigma_px: float = float("nan")

    @property
    def rms_px(self) -> float:
        """Root-mean-square reprojection error over all coordinates, pixels."""
        return float(np.sqrt(np.mean(self.residuals_px**2)))

    def to_K_dist(self) -> OpenCVForm:
        """OpenCV's K and distortion for the calibrated camera (see :meth:`BookCamera.to_K_dist`)."""
        return self.camera.to_K_dist(self.image_size_px)


# ----------------------------------------------------------------------------------------------------------------
# Input checks and shared pieces (used by every chapter-2 module).


def check_view(object_points: npt.ArrayLike, image_points: npt.ArrayLike, *, min_points: int,
               method: str) -> tuple[Array, Array]:
    """Validate one view's observations: (M, 3) board points and the matching (M, 2) pixels, M >= `min_points`."""
    P = np.asarray(object_points, dtype=np.float64)
    uv = np.asarray(image_points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise CameraInputError(f"{method}: object points must be an (M, 3) array of board coordinates in metres, "
                               f"got shape {P.shape}")
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise CameraInputError(f"{method}: image points must be an (M, 2) array of pixels, got shape {uv.shape}")
    if len(P) != len(uv):
        raise CameraInputError(f"{method}: {len(P)} object points but {len(uv)} image points; give one pixel "
                               "per board point, in the same order")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(uv))):
        raise CameraInputError(f"{method}: the points contain NaN or infinity; drop the undetected points")
    if len(P) < min_points:
        raise CameraInputError(f"{method} needs at least {min_points} points in a view, got {len(P)}; "
                               "use a view where more of the board is detected")
    return P, uv


def point_layout(P: Array, *, method: str) -> Literal["coplanar", "noncoplanar"]:
    """Whether board points (M, 3) lie in the board's z = 0 plane or span 3-D; refuses collinear points."""
    centred = P - P.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] == 0.0 or s[1] < 1e-6 * s[0]:
        raise DegenerateViewError(f"{method}: the board points are collinear (or all equal), so they cannot fix "
                                  "the camera's rotation; use points spread over the board in both directions")
    if s[2] > 1e-6 * s[0]:
        return "noncoplanar"
    if np.abs(P[:, 2]).max() > 1e-6 * s[0]:
        raise CameraInputError(f"{method}: the points are coplanar but not in the board's z = 0 plane; give "
                               "planar board coordinates with z = 0 (DESIGN.md 4a)")
    return "coplanar"


def default_centre(image_size_px: tuple[int, int]) -> tuple[float, float]:
    """The nominal image centre ((W - 1) / 2, (H - 1) / 2) in OpenCV's pixel-centre convention (notes §3.1)."""
    w, h = image_size_px
    return (w - 1) / 2.0, (h - 1) / 2.0


def orthonormalise(R: Array) -> Array:
    """The rotation nearest to a (3, 3) matrix in the Frobenius norm (SVD projection, det +1)."""
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def make_pose(R: Array, t: npt.ArrayLike) -> Array:
    """(4, 4) transform from a rotation (3, 3) and a translation (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def ty_from_rac(v1: float, v2: float, v4: float, v5: float) -> float:
    """|ty| from the RAC unknowns ``(r1, r2, r4, r5) / ty`` (book L726-736, erratum E5), cancellation-free.

    ``ty^2 = 2 / (S + sqrt(S^2 - 4 D^2))`` with ``S = v1^2 + v2^2 + v4^2 + v5^2`` and ``D = v1 v5 - v4 v2``; it
    covers the book's special case of a zero row or column (D = 0) and is clipped under noise.
    """
    S = v1 * v1 + v2 * v2 + v4 * v4 + v5 * v5
    D = v1 * v5 - v4 * v2
    return float(np.sqrt(2.0 / (S + np.sqrt(max(S * S - 4.0 * D * D, 0.0)))))


def rotation_from_rac(r1: float, r2: float, r4: float, r5: float, *, flip: bool) -> Array:
    """Complete R from its top-left 2x2 block (book L764-782), orthonormalised.

    The book's ``r3 = sqrt(1 - r1^2 - r2^2)`` and ``r6 = -sign(r1 r4 + r2 r5) sqrt(1 - r4^2 - r5^2)`` keep rows 1
    and 2 orthogonal. A square root near 0 turns a rounding error of 1e-16 into 1e-8, so only the larger of the
    two is taken by its root and the smaller from ``r3 r6 = -(r1 r4 + r2 r5)`` (same root, well conditioned).
    `flip` takes the other root (r3, r6 negated), which the book uses when stage 2 returns fx < 0.
    """
    a3 = max(1.0 - r1 * r1 - r2 * r2, 0.0)
    a6 = max(1.0 - r4 * r4 - r5 * r5, 0.0)
    product = -(r1 * r4 + r2 * r5)
    if a3 >= a6:
        r3 = np.sqrt(a3)
        r6 = product / r3 if r3 > 0 else 0.0
    else:
        r6 = np.copysign(np.sqrt(a6), product)
        r3 = product / r6
    if flip:
        r3, r6 = -r3, -r6
    row1 = np.array([r1, r2, r3])
    row2 = np.array([r4, r5, r6])
    return orthonormalise(np.stack([row1, row2, np.cross(row1, row2)]))


def far_point_index(X: Array, Y: Array, mu: float) -> int:
    """The point whose centred image is farthest from both image axes: the best world origin for the RAC.

    The RAC divides by ty (the image of the world origin must not lie on the row through the centre) and
    Tsai's sign test needs a point away from the centre (book L720, L740); moving the world origin to this
    point avoids both singular cases whatever the board's own origin.
    """
    return int(np.argmax(np.minimum(mu * np.abs(X), np.abs(Y))))


def scaled_lstsq(A: Array, b: Array) -> tuple[Array, float]:
    """Least-squares solution of A x = b with columns scaled to unit norm, and that system's condition number."""
    norms = np.linalg.norm(A, axis=0)
    norms[norms == 0.0] = 1.0
    x, _, _, s = np.linalg.lstsq(A / norms, b, rcond=None)
    condition = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    return x / norms, condition


def depth_stage(R: Array, t_xy: Array, P: Array, X: Array, Y: Array, mu: float,
                fx_known: float | None = None) -> tuple[float, float, float, float]:
    """RAC stage 2: tz, fx, k and the system's condition number from known R, tx, ty (eq. 2.3.2, erratum E4).

    Each point gives ``[-X, x, -x rho^2] [tz, fx, k fx]^T = X w`` from eq. 2.2.21, with ``x = R1 p + tx`` and
    ``w = R3 p``; the y rows ``[-Y, mu y, -mu y rho^2] [...] = Y w`` are stacked too (the notes' suggestion: twice
    the equations for the same unknowns). With a known focal length (the book's simulations, §X.A) the fx
    column moves to the right-hand side.
    """
    x = P @ R[0] + t_xy[0]
    y = P @ R[1] + t_xy[1]
    w = P @ R[2]
    rho2 = (mu * X) ** 2 + Y**2
    A = np.concatenate([np.stack([-X, x, -x * rho2], axis=1), np.stack([-Y, mu * y, -mu * y * rho2], axis=1)])
    b = np.concatenate([X * w, Y * w])
    if fx_known is not None:
        (tz, kfx), condition = scaled_lstsq(A[:, [0, 2]], b - fx_known * A[:, 1])
        return float(tz), float(fx_known), float(kfx / fx_known), condition
    (tz, fx, kfx), condition = scaled_lstsq(A, b)
    return float(tz), float(fx), float(kfx / fx), condition


def check_depth_conditioning(condition: float, tilt_rad: float, method: str) -> None:
    """Refuse a view whose depth stage cannot tell the focal length from the distance (MAX_DEPTH_CONDITION)."""
    if not condition <= MAX_DEPTH_CONDITION:
        raise DegenerateViewError(
            f"{method}: the view does not separate the focal length from the distance (the depth stage's condition "
            f"number is {condition:.0f}, above {MAX_DEPTH_CONDITION:g}; boards tilted 20-40 deg give 15-100): the "
            f"board is nearly parallel to the image, whatever the {np.degrees(tilt_rad):.1f} deg the radial "
            "alignment reads (near face-on an image centre a few px off inflates that reading); tilt the board "
            "20-45 deg, or with a known focal length use --method perpendicular")


def tilt_of(R: Array) -> float:
    """Angle (rad) between a planar board's normal (its z axis) and the optical axis: ``acos |r9|``."""
    return float(np.arccos(min(abs(R[2, 2]), 1.0)))


def check_tilt(R: Array, min_tilt_deg: float, method: str) -> None:
    """Refuse a board (nearly) parallel to the image plane, where stage 2 cannot separate fx from tz."""
    tilt_deg = np.degrees(tilt_of(R))
    if tilt_deg < min_tilt_deg:
        raise DegenerateViewError(
            f"{method}: the board is only {tilt_deg:.1f} deg from parallel to the image plane (RAC needs about "
            f"{min_tilt_deg:g} deg or more; the book uses 30), so the focal length and the distance cannot be "
            "told apart; tilt the board, or with a known focal length use --method perpendicular")


def reprojection_residuals(camera: BookCamera, T_camera_board: Array, P: Array, uv: Array) -> Array:
    """Measured minus reprojected pixels (M, 2)."""
    return uv - camera.project(T_camera_board, P)


def book_residuals(camera: BookCamera, T_camera_board: Array, P: Array, uv: Array) -> Array:
    """The residuals (M, 2) of eq. 2.6.4: undistorted measured pixels minus the pinhole projection."""
    return camera.undistort_px(uv) - camera.pinhole_px(T_camera_board, P)


IntrinsicName = Literal["fx", "mu", "cx", "cy", "k"]


@dataclass(frozen=True, eq=False)
class _ViewProblem:
    """One view's pose and `free` intrinsics as a vector x = [rotation vector, t, free intrinsics], with
    kappa = k fy^2 in place of k (order 0.1, not 1e-8, so that finite differences and LM scaling behave)."""

    start: dict[str, float]
    names: tuple[str, ...]
    P: Array
    uv: Array
    residual: Literal["reprojection", "book"]

    @classmethod
    def of(cls, camera: BookCamera, P: Array, uv: Array, free: Collection[IntrinsicName],
           residual: Literal["reprojection", "book"]) -> _ViewProblem:
        return cls({"fx": camera.fx_px, "mu": camera.mu, "cx": camera.cx_px, "cy": camera.cy_px, "k": camera.kappa},
                   tuple(n for n in ("fx", "mu", "cx", "cy", "k") if n in free), P, uv, residual)

    def pack(self, T_camera_board: Array) -> Array:
        return np.concatenate([Rotation.from_matrix(T_camera_board[:3, :3]).as_rotvec(), T_camera_board[:3, 3],
                               [self.start[n] for n in self.names]])

    def unpack(self, x: Array) -> tuple[BookCamera, Array]:
        values = dict(self.start)
        values.update(zip(self.names, x[6:], strict=True))
        fy = values["fx"] * values["mu"]
        cam = BookCamera(float(values["fx"]), float(fy), float(values["cx"]), float(values["cy"]),
                         float(values["k"] / fy**2))
        return cam, make_pose(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:6])

    def residuals(self, x: Array) -> Array:
        cam, T = self.unpack(x)
        return (reprojection_residuals if self.residual == "reprojection" else book_residuals)(cam, T, self.P,
                                                                                               self.uv).ravel()

    def intrinsics(self, x: Array) -> Array:
        """(5,) fx, fy, cx, cy, k of x."""
        c = self.unpack(x)[0]
        return np.array([c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.k_per_px2])


def _central_jacobian(f: Callable[[Array], Array], x: Array) -> Array:
    """d f / d x by central differences, steps relative to each |x| (the pose's metres and radians, fx's pixels)."""
    h = 1e-6 * np.maximum(np.abs(x), 1e-3)
    columns = []
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h[i]
        columns.append((f(x + e) - f(x - e)) / (2 * h[i]))
    return np.stack(columns, axis=-1)


def refine_view(camera: BookCamera, T_camera_board: Array, P: Array, uv: Array, *,
                free: Collection[IntrinsicName], residual: Literal["reprojection", "book"] = "reprojection",
                ) -> tuple[BookCamera, Array]:
    """Levenberg-Marquardt refinement of the pose and the `free` intrinsics of one view (book §VI.B).

    Args:
        camera: the starting intrinsics.
        T_camera_board: (4, 4) starting pose.
        P: (M, 3) board points, metres.
        uv: (M, 2) measured pixels.
        free: which of fx, mu, cx, cy, k are estimated; the others stay as in `camera`. The pose is always free.
        residual: "reprojection" (measured minus projected pixels, the statistically right cost) or "book" (eq.
            2.6.4: undistorted measured pixels minus the pinhole projection, as Weng and the book use).

    Returns:
        The refined camera and pose.
    """
    problem = _ViewProblem.of(camera, P, uv, free, residual)
    x0 = problem.pack(T_camera_board)
    if 2 * len(P) < len(x0):
        raise CameraInputError(f"refinement of {len(x0)} parameters needs at least {(len(x0) + 1) // 2} points, "
                               f"got {len(P)}")
    sol = least_squares(problem.residuals, x0, method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return problem.unpack(sol.x)


def view_std(camera: BookCamera, T_camera_board: Array, P: Array, uv: Array, *, free: Collection[IntrinsicName],
             min_sigma_px: float = MIN_SIGMA_PX) -> tuple[dict[str, float], float]:
    """1-sigma of the free intrinsics of one view's result, and the noise it assumes, from the reprojection
    Jacobian over the pose and the `free` intrinsics: cov = sigma^2 (J^T J)^-1 with sigma^2 = sum r^2 / (2M - n),
    at least `min_sigma_px` (an exact view's zero residuals would claim an exact camera). The std is that of the
    least-squares optimum at this point; for a linear result that is not refined it is the std the refinement
    would have (the linear solution's own spread is larger).

    Returns:
        ({"fx": ..., "fy": ..., "k": ..., and "cx", "cy" when free}, sigma_px); inf where the view does not fix
        the parameter at all (a singular Jacobian).
    """
    problem = _ViewProblem.of(camera, P, uv, free, "reprojection")
    x = problem.pack(T_camera_board)
    r = problem.residuals(x)
    dof = r.size - len(x)
    sigma = max(float(np.sqrt(r @ r / dof)) if dof > 0 else 0.0, min_sigma_px)
    J = _central_jacobian(problem.residuals, x)
    scale = np.linalg.norm(J, axis=0)
    scale[scale == 0] = 1.0
    Js = J / scale
    s = np.linalg.svd(Js, compute_uv=False)
    G = _central_jacobian(problem.intrinsics, x)  # d (fx, fy, cx, cy, k) / d x
    estimated = {*free, "fy"} if {"fx", "mu"} & set(free) else set(free)  # fy = mu fx moves with either
    wanted = [(i, n) for i, n in enumerate(("fx", "fy", "cx", "cy", "k")) if n in estimated]
    if s[-1] <= 1e-12 * s[0]:
        return {n: float("inf") for _, n in wanted}, sigma
    cov = G @ (sigma**2 * np.linalg.inv(Js.T @ Js) / np.outer(scale, scale)) @ G.T
    return {n: float(np.sqrt(max(cov[i, i], 0.0))) for i, n in wanted}, sigma


def finish(camera: BookCamera, T: Array, P: Array, uv: Array, image_size_px: tuple[int, int], *, method: str,
           free: Collection[IntrinsicName], do_refine: bool, tilt_rad: float, condition: float,
           name: str | None, residual: Literal["reprojection", "book"] = "reprojection") -> BookCalibration:
    """Optionally refine (see :func:`refine_view`), then package a one-view result with its reprojection residuals
    and the std of its free intrinsics (:func:`view_std`)."""
    if do_refine:
        camera, T = refine_view(camera, T, P, uv, free=free, residual=residual)
    residuals = reprojection_residuals(camera, T, P, uv)
    if not np.all(np.isfinite(residuals)):
        raise DegenerateViewError(f"{method}: the calibrated camera does not reproject the points (a point lies "
                                  "behind the camera or at its centre); check the point correspondences")
    X, Y = uv[:, 0] - camera.cx_px, uv[:, 1] - camera.cy_px
    k_rho2 = float(np.abs(camera.k_per_px2 * ((camera.mu * X) ** 2 + Y**2)).max())
    if k_rho2 > MAX_K_RHO2:
        # The linear stages assume k rho^2 << 1 (notes §3.3); the result may still fit, but the linearisation
        # behind it is stretched, so say so rather than stay silent.
        logger.warning("%s: the radial distortion reaches k rho^2 = %.3f at the image points (the book's linear "
                       "model assumes it small, below %.2f); prefer --method nonlinear for this lens",
                       method, k_rho2, MAX_K_RHO2)
    std, sigma = view_std(camera, T, P, uv, free=free)
    if "fx" in std and not std["fx"] <= MAX_FX_RELATIVE_STD * camera.fx_px:
        raise DegenerateViewError(f"{method}: the view does not fix the focal length (fx {camera.fx_px:.4g} +- "
                                  f"{std['fx']:.3g} px, more than {MAX_FX_RELATIVE_STD:.0%}); tilt the board 20-45 deg "
                                  "and fill more of the image with it, or use --method nonlinear over several views")
    return BookCalibration(camera=camera, T_camera_board=T, residuals_px=residuals,
                           image_size_px=(int(image_size_px[0]), int(image_size_px[1])), method=method,
                           refined=do_refine, tilt_rad=tilt_rad, condition=condition, name=name, std=std,
                           sigma_px=sigma)


# ----------------------------------------------------------------------------------------------------------------
# Tsai's two-stage method.


def calibrate_tsai(object_points: npt.ArrayLike, image_points: npt.ArrayLike, image_size_px: tuple[int, int], *,
                   mu: float | None = None, centre_px: tuple[float, float] | None = None,
                   fx_px: float | None = None, refine: bool = True, min_tilt_deg: float = MIN_TILT_DEG,
                   name: str | None = None) -> BookCalibration:
    """Calibrate one view by Tsai's RAC two-stage method (book §III), coplanar or non-coplanar points.

    Coplanar (all ``z_board = 0``, at least 5 points): R, tx, ty from the RAC (eq. 2.3.1), |ty| by the corrected
    formula (erratum E5), the sign of ty by the sign test over all points, R completed and orthonormalised, then
    tz, fx, k by eq. 2.3.2 (erratum E4); if fx < 0 the other root of R is taken. mu and the image centre are
    inputs (estimate them with :mod:`calib.camera._scale_ratio` and :mod:`calib.camera._image_centre`).

    Non-coplanar (3-D points, at least 7 not in one plane): the RAC with 7 unknowns
    ``(R1 / (mu ty), tx / (mu ty), R2 / ty)``, which also yields mu (Tsai's ``sx``) unless `mu` is given.

    The world origin is moved internally to the point farthest from the image axes, so a board whose origin
    images onto the image centre (book L720) is not singular; the returned pose is for the board's own frame.

    Args:
        object_points: (M, 3) board points in the board frame, metres.
        image_points: (M, 2) measured pixels, same order.
        image_size_px: (width, height).
        mu: ratio of scale factors fy / fx; coplanar default 1 (square pixels); non-coplanar default: estimated.
        centre_px: image centre (cx, cy); default the nominal ((W - 1) / 2, (H - 1) / 2).
        fx_px: a known focal length in x-pixels, held fixed (as in the book's simulations, §X.A); default
            estimated.
        refine: refine the linear result by Levenberg-Marquardt on the reprojection error (pose, fx, k, and mu
            when it was estimated); noise-free data give the same answer either way.
        min_tilt_deg: a planar board closer than this to parallel with the image plane is refused.
        name: the view's name, kept in the result.

    Returns:
        The intrinsics, the pose `T_camera_board` and the reprojection residuals.

    Raises:
        CameraInputError: malformed input or too few points.
        DegenerateViewError: collinear points, a board nearly parallel to the image plane (use
            `calibrate_perpendicular`), or points that do not determine the RAC.
    """
    P, uv = check_view(object_points, image_points, min_points=5, method="Tsai's RAC")
    layout = point_layout(P, method="Tsai's RAC")
    cx, cy = default_centre(image_size_px) if centre_px is None else centre_px
    X = uv[:, 0] - cx
    Y = uv[:, 1] - cy
    if layout == "coplanar":
        mu_c = 1.0 if mu is None else float(mu)
        i0 = far_point_index(X, Y, mu_c)
        origin = P[i0]
        Q = P - origin
        R, t_xy = _rac_coplanar(Q, X, Y, mu_c)
        check_tilt(R, min_tilt_deg, "Tsai's RAC")
        tz, fx, k, condition = depth_stage(R, t_xy, Q, X, Y, mu_c)
        if fx < 0:  # the other root of R; a known fx cannot tell, so the free-fx solve picks the root first
            R = rotation_from_rac(R[0, 0], R[0, 1], R[1, 0], R[1, 1], flip=True)
            tz, fx, k, condition = depth_stage(R, t_xy, Q, X, Y, mu_c)
        if fx_px is None:
            check_depth_conditioning(condition, tilt_of(R), "Tsai's RAC")
        else:
            tz, fx, k, condition = depth_stage(R, t_xy, Q, X, Y, mu_c, fx_px)
        method, tilt = "tsai", tilt_of(R)
        free: tuple[IntrinsicName, ...] = ("fx", "k") if fx_px is None else ("k",)
    else:
        if len(P) < 7:
            raise CameraInputError(f"Tsai's RAC on 3-D points needs at least 7 points, got {len(P)}")
        i0 = far_point_index(X, Y, 1.0 if mu is None else float(mu))
        origin = P[i0]
        Q = P - origin
        R, t_xy, mu_c = _rac_noncoplanar(Q, X, Y, mu)
        tz, fx, k, condition = depth_stage(R, t_xy, Q, X, Y, mu_c, fx_px)
        method, tilt = "tsai-noncoplanar", float("nan")
        free = tuple(n for n in ("fx", "mu", "k") if (n != "fx" or fx_px is None) and (n != "mu" or mu is None))
    if not fx > 0 or not tz + Q[i0] @ R[2] > 0:
        raise DegenerateViewError("Tsai's RAC: stage 2 gave a negative focal length or depth; the points do not "
                                  "determine the camera (check the correspondences and the image centre)")
    camera = BookCamera(fx, mu_c * fx, cx, cy, k)
    t = np.array([t_xy[0], t_xy[1], tz]) - R @ origin
    return finish(camera, make_pose(R, t), P, uv, image_size_px, method=method, free=free, do_refine=refine,
                  tilt_rad=tilt, condition=condition, name=name)


def _rac_coplanar(Q: Array, X: Array, Y: Array, mu: float) -> tuple[Array, Array]:
    """Stage 1 on a planar board: R and (tx, ty) from ``[xw Y, yw Y, Y, -mu xw X, -mu yw X] v = mu X``."""
    xw, yw = Q[:, 0], Q[:, 1]
    A = np.stack([xw * Y, yw * Y, Y, -mu * xw * X, -mu * yw * X], axis=1)
    v, condition = scaled_lstsq(A, mu * X)
    if not np.isfinite(condition) or condition > 1e10:
        raise DegenerateViewError("Tsai's RAC: the radial alignment system is singular (the image points lie on "
                                  "a line through the image centre, or the board is seen edge-on)")
    ty = ty_from_rac(v[0], v[1], v[3], v[4])
    r1, r2, tx, r4, r5 = v * ty
    if np.sum((r1 * Q[:, 0] + r2 * Q[:, 1] + tx) * X + (r4 * Q[:, 0] + r5 * Q[:, 1] + ty) * Y) < 0:
        r1, r2, tx, r4, r5, ty = -r1, -r2, -tx, -r4, -r5, -ty
    return rotation_from_rac(r1, r2, r4, r5, flip=False), np.array([tx, ty])


def _rac_noncoplanar(Q: Array, X: Array, Y: Array, mu: float | None) -> tuple[Array, Array, float]:
    """Stage 1 on 3-D points: R, (tx, ty) and mu from the 7-unknown RAC ``[Y p, Y, -m X p] v = m X``.

    With m = mu when mu is known, ``v = (R1, tx, R2) / ty``; with m = 1 when it is not,
    ``v = (R1 / (mu ty), tx / (mu ty), R2 / ty)`` and mu is the ratio of the two row norms (Tsai's sx).
    """
    m = 1.0 if mu is None else float(mu)
    A = np.concatenate([Q * Y[:, None], Y[:, None], -(m * X)[:, None] * Q], axis=1)
    v, condition = scaled_lstsq(A, m * X)
    if not np.isfinite(condition) or condition > 1e10:
        raise DegenerateViewError("Tsai's RAC: the radial alignment system on the 3-D points is singular; the "
                                  "points must not lie in one plane or on a line through the image centre")
    ty = 1.0 / np.linalg.norm(v[4:7])
    mu_c = m if mu is not None else float(np.linalg.norm(v[4:7]) / np.linalg.norm(v[0:3]))
    R1, tx, R2 = v[0:3] * ty * mu_c / m, v[3] * ty * mu_c / m, v[4:7] * ty
    if np.sum((Q @ R1 + tx) * X + (Q @ R2 + ty) * Y) < 0:
        R1, tx, R2, ty = -R1, -tx, -R2, -ty
    R = orthonormalise(np.stack([R1, R2, np.cross(R1, R2)]))
    return R, np.array([tx, ty], dtype=np.float64), mu_c


def triangulate(calibrations: Sequence[BookCalibration], image_points: Sequence[npt.ArrayLike]) -> Array:
    """Board-frame points (N, 3) seen by two or more calibrated views: the book's 3-D stereo measurement.

    The measured pixels are undistorted with each view's camera, then each view gives two linear rows
    ``[a11 - a31 X, a12 - a32 X, a13 - a33 X] p = X - a14`` (and likewise in Y) of its projection matrix
    ``K [R | t]`` (book L591-595), solved by least squares. This is how the book scores a calibration (§X).

    Args:
        calibrations: the views, each with its own camera and `T_camera_board` (a common board frame).
        image_points: per view, (N, 2) measured pixels of the same N points.
    """
    if len(calibrations) < 2 or len(calibrations) != len(image_points):
        raise CameraInputError(f"triangulation needs two or more views and one pixel array per view, got "
                               f"{len(calibrations)} views and {len(image_points)} arrays")
    rows, rhs = [], []
    for cal, uv in zip(calibrations, image_points, strict=True):
        ideal = cal.camera.undistort_px(np.asarray(uv, dtype=np.float64))
        M = cal.camera.K @ cal.T_camera_board[:3]
        for axis in (0, 1):
            rows.append(M[axis, :3][None, :] - ideal[:, axis:axis + 1] * M[2, :3][None, :])
            rhs.append(ideal[:, axis] * M[2, 3] - M[axis, 3])
    A = np.stack(rows, axis=1)  # (N, 2 * views, 3)
    b = np.stack(rhs, axis=1)
    return np.stack([np.linalg.lstsq(A[i], b[i], rcond=None)[0] for i in range(len(A))])
