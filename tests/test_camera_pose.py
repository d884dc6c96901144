"""A board's pose from image points (calib.camera._pose, book chapter 4): exact on noise-free points, its
covariance matching the Monte Carlo spread (one camera and a stereo pair, and carried through the inverse),
refusals of points that do not fix a pose, and the real ViSP hand-camera images against OpenCV."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from calib import se3
from calib.camera import Camera
from calib.camera._pose import MIN_SIGMA_PX, PoseEstimationError, board_pose, stereo_board_pose

K = np.array([[820.0, 0.0, 640.5], [0.0, 818.0, 511.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.21, 0.09, 4e-4, -3e-4, -0.01])
K2 = np.array([[790.0, 0.0, 630.0], [0.0, 792.0, 505.0], [0.0, 0.0, 1.0]])
DIST2 = np.array([-0.18, 0.05, 0.0, 0.0, 0.0])
CAM = Camera(K, DIST, (1280, 1024))
CAM2 = Camera(K2, DIST2, (1280, 1024))
VISP = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "visp-eye-in-hand"


def _board(cols: int = 9, rows: int = 6, square: float = 0.03) -> np.ndarray:
    i, j = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.column_stack([i.ravel() * square, j.ravel() * square, np.zeros(cols * rows)])


def _pose(rng: np.random.Generator, distance: float = 0.6) -> np.ndarray:
    R = cv2.Rodrigues(rng.uniform(-0.5, 0.5, 3))[0]
    centre = _board().mean(axis=0)
    return se3.make_transform(R, np.array([0.02, -0.03, distance]) - R @ centre)


def _project(X: np.ndarray, T: np.ndarray, K_: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """cv2.projectPoints: the reference the camera model's own projection is checked against."""
    return np.asarray(cv2.projectPoints(X, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K_, dist)[0]).reshape(-1, 2)


def _xi(T_est: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    """The perturbation of the module's convention: dp = p_est - p_true, dtheta = log(R_est R_true^T)."""
    return se3.pose_error(T_est, T_true)


@pytest.mark.parametrize("planar", [True, False])
def test_noise_free_points_give_the_exact_pose(planar: bool) -> None:
    rng = np.random.default_rng(1)
    X = _board()
    if not planar:
        X = X + np.column_stack([np.zeros((len(X), 2)), rng.uniform(-0.02, 0.02, len(X))])
    T = _pose(rng)
    est = board_pose(X, _project(X, T, K, DIST), CAM)
    assert np.max(np.abs(_xi(est.T, T))) < 1e-10
    assert est.rms_px < 1e-8 and est.sigma_px == MIN_SIGMA_PX


def test_the_covariance_matches_the_monte_carlo_spread_and_survives_the_inverse() -> None:
    rng = np.random.default_rng(2)
    X, T = _board(), _pose(rng)
    uv = _project(X, T, K, DIST)
    sigma = 0.3
    trials = [board_pose(X, uv + rng.normal(0, sigma, uv.shape), CAM, sigma_px=sigma) for _ in range(400)]
    xi = np.array([_xi(t.T, T) for t in trials])
    predicted = trials[0].covariance
    observed_std, predicted_std = xi.std(axis=0), np.sqrt(np.diag(predicted))
    assert np.allclose(observed_std, predicted_std, rtol=0.15), (observed_std, predicted_std)
    nees = np.mean([x @ np.linalg.solve(t.covariance, x) for x, t in zip(xi, trials, strict=True)])
    assert 6 * 0.85 < nees < 6 * 1.15, nees  # chi-square with 6 degrees of freedom on average

    inverse = np.array([_xi(t.inverse().T, se3.inverse(T)) for t in trials])
    predicted_inv = trials[0].inverse().covariance
    assert np.allclose(inverse.std(axis=0), np.sqrt(np.diag(predicted_inv)), rtol=0.15)
    # the sigma estimated from the residuals (dof-corrected) is the noise put in
    estimated = [board_pose(X, uv + rng.normal(0, sigma, uv.shape), CAM).sigma_px for _ in range(50)]
    assert np.mean(estimated) == pytest.approx(sigma, rel=0.05)


def test_a_stereo_pair_is_exact_without_noise_and_better_in_depth_with_it() -> None:
    rng = np.random.default_rng(3)
    X, T = _board(), _pose(rng)
    T_c_c2 = se3.make_transform(cv2.Rodrigues(np.array([0.0, -0.35, 0.0]))[0], np.array([0.25, 0.0, 0.05]))
    T2 = se3.inverse(T_c_c2) @ T
    uv, uv2 = _project(X, T, K, DIST), _project(X, T2, K2, DIST2)
    est = stereo_board_pose(X, uv, uv2, CAM, CAM2, T_c_c2)
    assert np.max(np.abs(_xi(est.T, T))) < 1e-10

    sigma = 0.3
    trials = [stereo_board_pose(X, uv + rng.normal(0, sigma, uv.shape), uv2 + rng.normal(0, sigma, uv.shape),
                                CAM, CAM2, T_c_c2, sigma_px=sigma) for _ in range(300)]
    xi = np.array([_xi(t.T, T) for t in trials])
    assert np.allclose(xi.std(axis=0), np.sqrt(np.diag(trials[0].covariance)), rtol=0.15)
    mono = board_pose(X, uv, CAM, sigma_px=sigma)
    assert trials[0].position_std_m[2] < 0.7 * mono.position_std_m[2]  # depth is what the second view adds


def test_points_that_do_not_fix_a_pose_are_refused() -> None:
    X = _board()
    T = _pose(np.random.default_rng(4))
    uv = _project(X, T, K, DIST)
    with pytest.raises(PoseEstimationError, match="too few"):
        board_pose(X[:3], uv[:3], CAM)
    with pytest.raises(PoseEstimationError, match="collinear"):
        board_pose(X[:9], uv[:9], CAM)  # one row of the board
    with pytest.raises(PoseEstimationError, match="same M"):
        board_pose(X, uv[:-1], CAM)
    with pytest.raises(PoseEstimationError, match="NaN"):
        board_pose(X, np.where(np.arange(len(uv))[:, None] == 3, np.nan, uv), CAM)
    with pytest.raises(PoseEstimationError, match="positive"):
        board_pose(X, uv, CAM, sigma_px=0.0)
    with pytest.raises(PoseEstimationError, match="baseline"):
        stereo_board_pose(X, uv, uv, CAM, CAM, np.eye(4))


def test_the_books_camera_model_measures_poses_too() -> None:
    """Tsai's radial model (distorted to ideal pixels) has no OpenCV form: the pose uses the model itself."""
    book = Camera(K, np.array([2e-7]), (1280, 1024), model="book")
    X = _board()
    T = _pose(np.random.default_rng(6))
    uv = book.project_board(T, X)
    assert np.max(np.abs(uv - _project(X, T, K, np.zeros(5)))) > 1.0  # the distortion matters
    est = board_pose(X, uv, book)
    assert np.max(np.abs(_xi(est.T, T))) < 1e-10


@pytest.mark.realdata
@pytest.mark.skipif(not (VISP / "franka_image-1.png").exists(), reason="shared ViSP data set not present")
def test_the_visp_hand_camera_images_agree_with_opencv() -> None:
    """ViSP's 8 chessboard views with the factory intrinsics: reprojection 0.29-0.57 px by OpenCV (datasets
    README); our refined pose is OpenCV's iterative PnP to well below the pose's own uncertainty."""
    K_visp = np.array([[607.5931396484375, 0, 323.46282958984375], [0, 607.574951171875, 243.25529479980469],
                       [0, 0, 1]])
    X = _board(9, 6, 0.0236)
    for k in range(1, 9):
        grey = cv2.imread(str(VISP / f"franka_image-{k}.png"), cv2.IMREAD_GRAYSCALE)
        assert grey is not None, k
        found, corners = cv2.findChessboardCorners(grey, (9, 6))
        assert found, k
        corners = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)).reshape(-1, 2)
        est = board_pose(X, corners, Camera(K_visp, np.zeros(5), (640, 480)))
        assert 0.2 < est.rms_px < 0.65, (k, est.rms_px)
        _, rvec, tvec = cv2.solvePnP(X, corners, K_visp, None, flags=cv2.SOLVEPNP_ITERATIVE)
        T_cv = se3.make_transform(cv2.Rodrigues(rvec)[0], tvec.ravel())
        xi = _xi(T_cv, est.T)
        assert np.all(np.abs(xi) < 0.05 * np.sqrt(np.diag(est.covariance))), (k, xi)
        assert est.T[2, 3] > 0 and np.all(est.position_std_m < 2e-3)
