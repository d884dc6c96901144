"""A board's pose from its image points (book chapter 4, sections III.B and III.C), with its covariance.

One camera: PnP (OpenCV's IPPE for a planar board, EPnP otherwise) refined by Gauss-Newton on the
reprojection error, with the analytic Jacobian. A stereo pair: the board's points triangulated, the rigid fit
of the board to them (book section 4.5's note: skip the fixture frame, register the points), then the same
refinement over both images.

The covariance is of the pose perturbation the identification uses (`calib.se3.pose_error`): a pose
T_a_b = (R, p) is perturbed as p' = p + dp, R' = exp([dtheta]x) R, xi = [dp; dtheta] in frame a. With
independent corner noise sigma_px in u and v, cov(xi) = sigma^2 (J^T J)^-1 for J = d pixels / d xi.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from calib import se3
from calib.camera._model import Camera, CameraError
from calib.errors import CalibrationError

Array = npt.NDArray[np.float64]

#: Sub-pixel detectors do not locate corners better than this; a noise-free render would otherwise give a
#: zero covariance (an infinitely trusted pose) from its zero residuals.
MIN_SIGMA_PX = 0.02
#: A pose whose normal matrix is worse conditioned than this is not determined by the points (unit-scaled).
MAX_CONDITION = 1e12
_ITERATIONS = 20


class PoseEstimationError(CameraError):
    """The board's pose cannot be found from these image points."""


@dataclass(frozen=True)
class PoseEstimate:
    """The pose of a board (frame b) in a camera (frame a), or its inverse, with its uncertainty.

    Attributes:
        T: (4, 4) T_a_b.
        covariance: (6, 6) covariance of xi = [dp; dtheta] (m, rad) in frame a (module docstring).
        sigma_px: the corner noise (std per coordinate) the covariance assumes: given, or estimated from the
            residuals (dof-corrected, at least MIN_SIGMA_PX).
        rms_px: RMS reprojection error over all points and images.
        residuals_px: (M, 2) reprojection residuals, projected - detected (both cameras stacked for stereo).
    """

    T: Array
    covariance: Array
    sigma_px: float
    rms_px: float
    residuals_px: Array

    @property
    def position_std_m(self) -> Array:
        """(3,) standard deviation of each position component in frame a."""
        return np.sqrt(np.diag(self.covariance)[:3])

    @property
    def orientation_std_rad(self) -> Array:
        """(3,) standard deviation of each rotation-vector component in frame a."""
        return np.sqrt(np.diag(self.covariance)[3:])

    def inverse(self) -> PoseEstimate:
        """The same estimate as T_b_a, its covariance carried into frame b (first order)."""
        R, p = self.T[:3, :3], self.T[:3, 3]
        J = np.zeros((6, 6))
        J[:3, :3] = -R.T
        J[:3, 3:] = -R.T @ se3.skew(p)
        J[3:, 3:] = -R.T
        return PoseEstimate(se3.inverse(self.T), J @ self.covariance @ J.T, self.sigma_px, self.rms_px,
                            self.residuals_px)

    def seen_from(self, T_c_a: npt.ArrayLike) -> PoseEstimate:
        """The same estimate as T_c_b = T_c_a T_a_b for a known, exact T_c_a (such as a stereo rig's
        T_camera_camera2), its covariance rotated into frame c."""
        T_c_a = np.asarray(T_c_a, dtype=np.float64)
        J = np.kron(np.eye(2), T_c_a[:3, :3])  # dp and dtheta both rotate with the frame
        return PoseEstimate(T_c_a @ self.T, J @ self.covariance @ J.T, self.sigma_px, self.rms_px, self.residuals_px)


def board_pose(object_points: npt.ArrayLike, image_points: npt.ArrayLike, camera: Camera, *,
               sigma_px: float | None = None) -> PoseEstimate:
    """T_camera_board from one image.

    Args:
        object_points: (M, 3) board points in the board frame, m (M >= 4, not collinear).
        image_points: (M, 2) their detected pixels, same order.
        camera: the calibrated camera (any of calib.camera's models).
        sigma_px: corner noise per coordinate; None estimates it from the residuals.

    Raises:
        PoseEstimationError: too few or collinear points, mismatched arrays, a pose the points do not fix.
    """
    X, uv = _check_points(object_points, image_points)
    xy = _normalized(camera, uv)
    flag = cv2.SOLVEPNP_IPPE if np.ptp(X[:, 2]) < 1e-9 * max(1.0, float(np.ptp(X))) else cv2.SOLVEPNP_EPNP
    # the start from undistorted normalized coordinates, so that it holds for every camera model
    ok, rvec, tvec = cv2.solvePnP(X, xy, np.eye(3), None, flags=flag)
    if not ok:
        raise PoseEstimationError("OpenCV found no pose for these points; check that the board description matches "
                                  "the image and that the points are in the same order")
    T = se3.make_transform(cv2.Rodrigues(rvec)[0], np.asarray(tvec, dtype=np.float64).ravel())
    return _refine(X, [(uv, camera, np.eye(4))], T, sigma_px)


def stereo_board_pose(object_points: npt.ArrayLike, image_points: npt.ArrayLike, image_points2: npt.ArrayLike,
                      camera: Camera, camera2: Camera, T_camera_camera2: npt.ArrayLike, *,
                      sigma_px: float | None = None) -> PoseEstimate:
    """T_camera_board from a calibrated stereo pair (the first camera's frame), by triangulation then the
    joint refinement over both images.

    Args:
        object_points: (M, 3) board points seen by both cameras (M >= 3, not collinear).
        image_points, image_points2: (M, 2) their pixels in the first and second camera, same order.
        camera, camera2: the two cameras.
        T_camera_camera2: (4, 4) the second camera's pose in the first camera's frame.
        sigma_px: corner noise per coordinate; None estimates it from the residuals.
    """
    X, uv = _check_points(object_points, image_points, minimum=3)
    _, uv2 = _check_points(object_points, image_points2, minimum=3)
    T_c2_c = se3.inverse(np.asarray(T_camera_camera2, dtype=np.float64))
    if np.linalg.norm(T_c2_c[:3, 3]) < 1e-9:
        raise PoseEstimationError("the stereo baseline is zero: T_camera_camera2 has no translation")
    n1, n2 = _normalized(camera, uv), _normalized(camera2, uv2)
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    H = cv2.triangulatePoints(P1, T_c2_c[:3], n1.T, n2.T)
    if np.any(np.abs(H[3]) < 1e-12):
        raise PoseEstimationError("a board point lies at infinity for this stereo pair (rays parallel); check "
                                  "T_camera_camera2 and the point order of the two images")
    points_camera = (H[:3] / H[3]).T
    from calib.identify import kabsch

    R, t = kabsch(X, points_camera)
    T = se3.make_transform(R, t)
    return _refine(X, [(uv, camera, np.eye(4)), (uv2, camera2, T_c2_c)], T, sigma_px)


def _normalized(camera: Camera, uv: Array) -> Array:
    try:
        return camera.normalize(uv)
    except CalibrationError as exc:
        raise PoseEstimationError(f"a detected point cannot be undistorted: {exc}") from None


def _check_points(object_points: npt.ArrayLike, image_points: npt.ArrayLike, minimum: int = 4) -> tuple[Array, Array]:
    X = np.asarray(object_points, dtype=np.float64)
    uv = np.asarray(image_points, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3 or uv.ndim != 2 or uv.shape[1] != 2 or len(X) != len(uv):
        raise PoseEstimationError(f"expected (M, 3) board points and (M, 2) image points of the same M, got "
                                  f"{X.shape} and {uv.shape}")
    if len(X) < minimum:
        raise PoseEstimationError(f"{len(X)} points are too few for a pose; at least {minimum} are needed")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(uv))):
        raise PoseEstimationError("the points contain NaN or infinite values")
    spread = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    if spread[1] <= 1e-9 * max(spread[0], 1e-300):
        raise PoseEstimationError("the board points are collinear (or all one point): they do not fix a pose")
    return X, uv


def _project(X: Array, T: Array, camera: Camera, T_cam_ref: Array) -> tuple[Array, Array]:
    """Pixels (M, 2) of X in a camera at T_cam_ref (the reference camera's frame to this camera's) with the
    board at T (reference camera frame), and d pixels / d xi (M, 2, 6)."""
    T_cam_board = T_cam_ref @ T
    points = X @ T_cam_board[:3, :3].T + T_cam_board[:3, 3]
    if np.any(points[:, 2] <= 0):
        raise PoseEstimationError("the pose puts board points behind the camera; check the point order")
    uv, _, d_uv_d_point = camera.jacobians(points)
    A = T_cam_ref[:3, :3]
    RX = X @ T[:3, :3].T  # board points rotated into the reference frame (before the translation)
    d_point_d_xi = np.zeros((len(X), 3, 6))
    d_point_d_xi[:, :, :3] = A
    d_point_d_xi[:, :, 3:] = -A @ se3.skew(RX)
    return uv, d_uv_d_point @ d_point_d_xi


def _refine(X: Array, views: list[tuple[Array, Camera, Array]], T: Array, sigma_px: float | None) -> PoseEstimate:
    """Gauss-Newton on the reprojection error of `views` (pixels, camera, T_cam_ref) from the start T."""
    def evaluate(T: Array) -> tuple[Array, Array]:
        parts = [_project(X, T, camera, T_cam_ref) for _, camera, T_cam_ref in views]
        r = np.concatenate([uv - view[0] for (uv, _), view in zip(parts, views, strict=True)])
        return r, np.concatenate([J for _, J in parts])

    r, J = evaluate(T)
    cost = float(np.sum(r**2))
    for _ in range(_ITERATIONS):
        step = np.linalg.lstsq(J.reshape(-1, 6), -r.ravel(), rcond=None)[0]
        trial = se3.make_transform(Rotation.from_rotvec(step[3:]).as_matrix() @ T[:3, :3], T[:3, 3] + step[:3])
        r_new, J_new = evaluate(trial)
        new_cost = float(np.sum(r_new**2))
        if new_cost > cost:
            break
        T, r, J, converged = trial, r_new, J_new, cost - new_cost <= 1e-14 * max(cost, 1e-300)
        cost = new_cost
        if converged or np.linalg.norm(step) < 1e-15:
            break
    Jf = J.reshape(-1, 6)
    scale = np.linalg.norm(Jf, axis=0)
    if np.any(scale == 0) or np.linalg.cond(Jf / scale) ** 2 > MAX_CONDITION:
        raise PoseEstimationError("the points do not fix the board's pose (the view is degenerate: the board seen "
                                  "edge-on, or the points nearly collinear in the image)")
    dof = r.size - 6
    rms = float(np.sqrt(np.mean(np.sum(r**2, axis=1))))
    if sigma_px is None:
        sigma = float(np.sqrt(cost / dof)) if dof > 0 else MIN_SIGMA_PX
        sigma = max(sigma, MIN_SIGMA_PX)
    elif not sigma_px > 0:
        raise PoseEstimationError(f"the corner noise sigma_px must be positive, got {sigma_px}")
    else:
        sigma = float(sigma_px)
    cov = sigma**2 * np.linalg.inv(Jf.T @ Jf)
    return PoseEstimate(T, 0.5 * (cov + cov.T), sigma, rms, r)
