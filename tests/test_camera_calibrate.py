"""Camera calibration (calib/camera: _zhang, _bundle, _opencv, _uncertainty, _stereo) on simulated and real views.

Tolerances: noise-free recovery to 1e-8 (relative for intrinsics, metres/radians for poses): the bundle converges
to rounding, limited by the conditioning of k2/k3 (the 1e-8 leaves three orders of margin). Under noise the
comparison is with OpenCV on the same detections (RMS within 1 %) and with the predicted covariance.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from calib import se3
from calib.camera._bundle import Block, BundleProblem, calibrate, parameterize, pose_matrix
from calib.camera._io import CameraFile, camera_file_from_json, camera_json
from calib.camera._model import Camera, CameraError, DegenerateViewsError, pixel_grid
from calib.camera._opencv import opencv_std
from calib.camera._stereo import stereo_calibrate
from calib.camera._uncertainty import (
    covered,
    cross_validate,
    find_outliers,
    heldout_rms_px,
    projection_difference,
    projection_uncertainty,
)
from tests.helpers import assert_close, assert_poses_close

DATASETS = Path(__file__).resolve().parents[2] / "shared" / "datasets"
SIZE = (640, 480)
TRUTH = Camera(np.array([[600.0, 0.0, 322.0], [0.0, 590.0, 241.0], [0.0, 0.0, 1.0]]),
               [-0.25, 0.1, 0.001, -0.0015, -0.02], SIZE)


def board_points(cols: int = 9, rows: int = 6, square: float = 0.025) -> np.ndarray:
    """(cols*rows, 3) chessboard corners in the board frame, point k = j*cols + i at (i, j) squares."""
    i, j = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.column_stack([i.ravel() * square, j.ravel() * square, np.zeros(cols * rows)])


def simulated_views(camera: Camera, n: int, rng: np.random.Generator, *, tilt_deg: tuple[float, float] = (20, 45),
                    points: np.ndarray | None = None) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """`n` views of a board, tilted `tilt_deg` about a random in-plane axis, 0.3-0.55 m away, fully in the image.

    Returns:
        per view the board points (M, 3), the exact pixels (M, 2), and the poses T_camera_board (n, 4, 4).
    """
    P = board_points() if points is None else points
    centre = P.mean(axis=0)
    Ts, qs = [], []
    while len(Ts) < n:
        azimuth = rng.uniform(0, 2 * np.pi)
        w = np.radians(rng.uniform(*tilt_deg)) * np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
        T = pose_matrix(np.concatenate([w + [0, 0, rng.uniform(-0.5, 0.5)], np.zeros(3)]))
        z = rng.uniform(0.3, 0.55)
        T[:3, 3] = np.array([*(rng.uniform(-0.3, 0.3, 2) * z), z]) - T[:3, :3] @ centre
        q = camera.project_board(T, P)
        if q.min() < 0 or q[:, 0].max() > camera.image_size_px[0] - 1 or q[:, 1].max() > camera.image_size_px[1] - 1:
            continue
        Ts.append(T)
        qs.append(q)
    return [P] * n, qs, np.array(Ts)


def _noisy(qs: list[np.ndarray], noise_px: float, rng: np.random.Generator) -> list[np.ndarray]:
    return [q + rng.normal(0.0, noise_px, q.shape) for q in qs]


# --- noise-free recovery ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["opencv5", "book"])
def test_noise_free_views_recover_the_camera_and_every_pose(model: str) -> None:
    truth = TRUTH if model == "opencv5" else Camera(TRUTH.K, [5e-8], SIZE, "book")
    P, q, Ts = simulated_views(truth, 10, np.random.default_rng(1))
    cal = calibrate(P, q, SIZE, model=model, names=[f"img{i}.png" for i in range(10)])
    theta, true = cal.camera.intrinsics(), truth.intrinsics()
    assert_close(theta[:4] / true[:4], np.ones(4), atol=1e-8, what="fx fy cx cy (relative)")
    assert_close(theta[5:] / true[5:], np.ones(len(true) - 5), atol=1e-8, what="distortion (relative)")
    assert_poses_close(cal.Ts_camera_board, Ts, position_m=1e-8, rotation_rad=1e-8)
    assert cal.rms_px < 1e-8 and cal.names[3] == "img3.png" and cal.method == "nonlinear"
    assert cal.fixed == ("skew",)


def test_noise_free_rational_model_reproduces_the_projection() -> None:
    # The rational model's k1..k6 are nearly dependent (numerator and denominator trade), so its parameters
    # are checked through the projection they give, over the whole image.
    truth = Camera(TRUTH.K, [0.2, -0.1, 0.001, -0.002, 0.01, 0.5, -0.05, 0.02], SIZE, "opencv8")
    P, q, Ts = simulated_views(truth, 10, np.random.default_rng(2))
    cal = calibrate(P, q, SIZE, model="opencv8")
    assert cal.rms_px < 1e-6
    # Over the image area the boards covered (outside it the rational model extrapolates freely).
    seen = np.concatenate(q)
    rays = np.column_stack([cal.camera.normalize(seen), np.ones(len(seen))])
    assert np.abs(truth.project(rays) - seen).max() < 1e-6
    assert_poses_close(cal.Ts_camera_board, Ts, position_m=1e-8, rotation_rad=1e-7)


def test_non_planar_points_start_from_the_dlt() -> None:
    # A two-plane rig (a board and a second board 5 cm in front of it): the DLT start, then the bundle.
    P0 = board_points()
    rig = np.vstack([P0, P0 + [0.0, 0.0, -0.05]])
    P, q, Ts = simulated_views(TRUTH, 4, np.random.default_rng(3), points=rig)
    cal = calibrate(P, q, SIZE)
    assert_close(cal.camera.intrinsics()[:4] / TRUTH.intrinsics()[:4], np.ones(4), atol=1e-8)
    assert_poses_close(cal.Ts_camera_board, Ts, position_m=1e-8, rotation_rad=1e-8)


def test_fixed_parameters_stay_fixed() -> None:
    truth = Camera(TRUTH.K, [-0.25, 0.1, 0.0, 0.0, 0.0], SIZE)
    P, q, _ = simulated_views(truth, 8, np.random.default_rng(4))
    cal = calibrate(P, _noisy(q, 0.2, np.random.default_rng(5)), SIZE, fix=("skew", "k3", "tangential", "aspect"))
    d = cal.camera.dist
    assert d[2] == d[3] == d[4] == 0.0
    assert cal.camera.K[1, 1] / cal.camera.K[0, 0] == pytest.approx(1.0, abs=1e-15)  # a held aspect starts at 1
    assert cal.std["k3"] == cal.std["p1"] == 0.0 and cal.std["fx"] > 0
    assert cal.std["fy"] == pytest.approx(cal.std["fx"], rel=1e-12)  # fy follows fx
    assert cal.correlation[0, 1] == pytest.approx(1.0, abs=1e-9)
    assert cal.fixed == ("skew", "p1", "p2", "k3", "aspect")
    ocv = calibrate(P, _noisy(q, 0.2, np.random.default_rng(5)), SIZE, method="opencv",
                    fix=("skew", "k3", "tangential", "aspect"))
    assert cal.rms_px == pytest.approx(ocv.rms_px, rel=1e-6)
    with pytest.raises(CameraError, match="cannot fix 'k7'"):
        calibrate(P, q, SIZE, fix=("k7",))
    with pytest.raises(CameraError, match="OpenCV cannot fix 'p1' alone"):
        calibrate(P, q, SIZE, fix=("skew", "p1"), method="opencv")


# --- with noise, against OpenCV ------------------------------------------------------------------------------


@pytest.mark.parametrize("noise_px", [0.05, 0.5])
def test_noisy_views_match_opencv(noise_px: float) -> None:
    rng = np.random.default_rng(6)
    P, q, _ = simulated_views(TRUTH, 12, rng)
    qn = _noisy(q, noise_px, rng)
    ours = calibrate(P, qn, SIZE)
    ocv = calibrate(P, qn, SIZE, method="opencv")
    assert abs(ours.rms_px / ocv.rms_px - 1) < 0.01
    # OpenCV's own cv2.calibrateCamera figures: the same RMS and per-view errors.
    out = cv2.calibrateCameraExtended([p.astype(np.float32) for p in P], [x.astype(np.float32) for x in qn], SIZE,
                                      np.eye(3), np.zeros(5))
    assert ocv.rms_px == pytest.approx(out[0], rel=1e-4)
    assert_close(ocv.view_rms_px, np.asarray(out[7]).ravel(), rtol=1e-3, atol=0)
    # True projection error: pixels back-projected by the estimate and re-projected by the truth.
    ours_err = projection_difference(ours.camera, TRUTH).rms_px
    ocv_err = projection_difference(ocv.camera, TRUTH).rms_px
    assert ours_err <= ocv_err * 1.001
    # The covariance from the analytic Jacobian is OpenCV's (stdDeviationsIntrinsics, same sigma^2 / dof).
    std = opencv_std(P, qn, SIZE)
    for name, value in std.items():
        assert ours.std[name] == pytest.approx(value, rel=0.05), name
    assert ours.sigma_px == pytest.approx(noise_px, rel=0.1)
    corr = ours.correlation
    assert_close(np.diag(corr), np.ones(len(corr)), atol=1e-12)
    assert np.abs(corr).max() <= 1 + 1e-12


def test_predicted_projection_uncertainty_matches_monte_carlo() -> None:
    """Small Monte Carlo (the bench runs the large one): the observed RMS projection error over 12 trials lies
    within 30 % of the predicted 1-sigma map, pooled over the image region the boards cover, both with the
    camera frame held fixed and after the compensating rotation fitted over that region; the rotation removes
    most of the fixed frame's error (the arbitrary turn of the frame against the boards)."""
    rng = np.random.default_rng(7)
    P, q, _ = simulated_views(TRUTH, 8, rng)
    seen = covered(q, pixel_grid(SIZE, cols=16))
    assert 0.3 < seen.mean() < 1.0
    errors: dict[bool, list[np.ndarray]] = {True: [], False: []}
    predicted: dict[bool, list[np.ndarray]] = {True: [], False: []}
    for _ in range(12):
        cal = calibrate(P, _noisy(q, 0.3, rng), SIZE)
        for align in (True, False):
            errors[align].append(projection_difference(cal.camera, TRUTH, grid_cols=16, align=align,
                                                       region=seen).values_px[seen])
            predicted[align].append(projection_uncertainty(cal, grid_cols=16, align=align,
                                                           region=seen).values_px[seen])
    rms = {align: float(np.sqrt(np.mean(np.square(errors[align])))) for align in (True, False)}
    for align in (True, False):
        ratio = rms[align] / np.sqrt(np.mean(np.square(predicted[align])))
        assert 0.7 < ratio < 1.3, (align, ratio)
    assert rms[True] < 0.5 * rms[False], rms


def test_the_compensating_rotation_removes_a_turn_of_the_camera_frame() -> None:
    """A camera whose principal point is off by (3, -2) px images the rays of the truth turned by about
    (2, 3) mrad: held fixed, the frames differ by those pixels; aligned, by the little a rotation cannot absorb
    (the distortion's centre moves with the principal point). The same camera aligns to zero."""
    K = np.array(TRUTH.K)
    K[0, 2] += 3.0
    K[1, 2] -= 2.0
    shifted = Camera(K, TRUTH.dist, TRUTH.image_size_px)
    fixed = projection_difference(shifted, TRUTH, align=False)
    aligned = projection_difference(shifted, TRUTH)
    assert fixed.rms_px == pytest.approx(np.hypot(3.0, 2.0), rel=0.2)
    assert aligned.rms_px < 0.1 * fixed.rms_px
    assert projection_difference(TRUTH, TRUTH).max_px < 1e-9


def test_cross_validation_and_outliers() -> None:
    rng = np.random.default_rng(8)
    P, q, _ = simulated_views(TRUTH, 12, rng)
    qn = _noisy(q, 0.2, rng)
    cv = cross_validate(P, qn, SIZE, fix=("skew", "k3"))
    assert cv.views_a == (0, 2, 4, 6, 8, 10) and cv.views_b == (1, 3, 5, 7, 9, 11)
    assert 0.5 < cv.ratio < 1.5, cv.ratio  # the same camera: the difference is what the covariances predict
    # A wrong model (distortion ignored) shows as a difference far beyond the prediction (2.2 here, 3.6 and 9.9
    # for seeds 9 and 10, against 0.6-1.3 for the right model: the compensating rotation takes the part of the
    # wrong model's difference that a turn of the frame explains; held fixed, the frames gave 4.9).
    wrong = cross_validate(P, qn, SIZE, fix=("skew", "distortion"))
    assert wrong.ratio > 2, wrong.ratio
    bad = [x.copy() for x in qn]
    bad[3][5] += [3.0, -2.0]
    bad[7][20] += [0.0, 2.5]
    names = [f"img{i}.png" for i in range(12)]
    report = find_outliers(P, bad, SIZE, names=names)
    assert [(o.name, o.index) for o in report.outliers] == [("img3.png", 5), ("img7.png", 20)]
    assert report.outliers[0].normalized > 4
    assert report.calibration.rms_px < 0.2 * np.sqrt(2) * 1.1  # the clean noise level (0.2 px per coordinate)
    assert sum(len(r) for r in report.calibration.residuals_px) == 12 * 54 - 2


# --- degenerate sets are refused -----------------------------------------------------------------------------


def _parallel_views(R: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    P = board_points()
    qs = []
    for i in range(6):
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = [-0.1 + 0.02 * i, -0.06 + 0.01 * i, 0.5 + 0.03 * i]
        qs.append(TRUTH.project_board(T, P))
    return [P] * 6, qs


@pytest.mark.parametrize("R", [np.eye(3), se3.rot_x(0.5)[:3, :3]], ids=["fronto-parallel", "tilted-parallel"])
def test_parallel_views_are_refused(R: np.ndarray) -> None:
    P, q = _parallel_views(R)
    for noise in (0.0, 0.2):
        qn = _noisy(q, noise, np.random.default_rng(9))
        for method in ("nonlinear", "opencv"):
            with pytest.raises(DegenerateViewsError, match="parallel"):
                calibrate(P, qn, SIZE, method=method)


def test_too_few_views_or_points_are_refused() -> None:
    P, q, _ = simulated_views(TRUTH, 4, np.random.default_rng(10))
    with pytest.raises(DegenerateViewsError, match="2 view"):
        calibrate(P[:2], q[:2], SIZE)
    with pytest.raises(DegenerateViewsError, match="'b' has 3 point"):
        calibrate([p[:3] for p in P], [x[:3] for x in q], SIZE, names=["b", "c", "d", "e"])
    with pytest.raises(DegenerateViewsError, match="collinear"):
        calibrate([p[:9] for p in P], [x[:9] for x in q], SIZE)
    corners = [0, 8, 45, 53]
    with pytest.raises(DegenerateViewsError, match="16 points cannot determine"):
        calibrate([p[corners] for p in P], [x[corners] for x in q], SIZE)
    with pytest.raises(CameraError, match="expected \\(M, 3\\) board points"):
        calibrate(P, [x[:-1] for x in q], SIZE)
    with pytest.raises(CameraError, match=r"'view0': point \(.*\) px lies outside the 320x240 image"):
        calibrate(P, q, (320, 240))
    with pytest.raises(CameraError, match="unknown calibration method"):
        calibrate(P, q, SIZE, method="magic")


# --- real photographs ----------------------------------------------------------------------------------------


def _chessboard_views() -> tuple[list[np.ndarray], list[np.ndarray], list[str], tuple[int, int]]:
    folder = DATASETS / "opencv-chessboard-right"
    if not folder.is_dir():
        pytest.skip(f"{folder} not present")
    P0 = board_points(9, 6, 0.025)
    P, q, names = [], [], []
    size = (0, 0)
    for f in sorted(folder.glob("*.jpg")):
        gray = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        found, corners = cv2.findChessboardCorners(gray, (9, 6))
        assert found, f.name
        corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.001))
        P.append(P0)
        q.append(corners.reshape(-1, 2).astype(np.float64))
        names.append(f.name)
        size = (gray.shape[1], gray.shape[0])
    return P, q, names, size


def _heldout(P: list[np.ndarray], q: list[np.ndarray], size: tuple[int, int], **kwargs: object) -> tuple[float, float]:
    """Held-out RMS (px) of ours and OpenCV's: calibrate on the even images, PnP-score the odd ones."""
    even, odd = slice(0, None, 2), slice(1, None, 2)
    out = []
    for method in ("nonlinear", "opencv"):
        cal = calibrate(P[even], q[even], size, method=method, **kwargs)  # type: ignore[arg-type]
        out.append(float(np.sqrt(np.mean(heldout_rms_px(cal.camera, P[odd], q[odd]) ** 2))))
    return out[0], out[1]


@pytest.mark.realdata
def test_opencv_chessboard_right_beside_opencv() -> None:
    P, q, names, size = _chessboard_views()
    ours = calibrate(P, q, size, names=names)
    ocv = calibrate(P, q, size, names=names, method="opencv")
    # The datasets README: RMS 0.459 px, fx 542.36, fy 541.62, cx 328.32, cy 246.95 (OpenCV 5.1).
    assert ours.rms_px == pytest.approx(0.459, abs=0.001)
    assert abs(ours.rms_px / ocv.rms_px - 1) < 0.01
    K = ours.camera.K
    assert_close([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], [542.36, 541.62, 328.32, 246.95], atol=0.01)
    ours_held, ocv_held = _heldout(P, q, size)
    assert ours_held <= ocv_held * 1.01 and ours_held < 1.0
    worst = names[int(np.argmax(ours.view_rms_px))]
    assert worst == "right02.jpg"  # a blurred view: the outlier search names its corners first
    assert find_outliers(P, q, size, names=names, max_rounds=1).outliers[0].name == worst


@pytest.mark.realdata
def test_visp_circles_beside_opencv() -> None:
    folder = DATASETS / "visp-circles"
    if not folder.is_dir():
        pytest.skip(f"{folder} not present")
    P0 = board_points(6, 6, 0.034)
    P, q = [], []
    size = (0, 0)
    for f in sorted(folder.glob("*.jpg")):
        gray = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        found, centres = cv2.findCirclesGrid(gray, (6, 6), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
        assert found, f.name
        P.append(P0)
        q.append(centres.reshape(-1, 2).astype(np.float64))
        size = (gray.shape[1], gray.shape[0])
    fix = ("skew", "k3", "tangential")
    ours = calibrate(P, q, size, fix=fix)
    ocv = calibrate(P, q, size, fix=fix, method="opencv")
    # README: with k3 and tangential terms fixed, RMS 0.295 px, fx 270.55, fy 266.91, cx 163.13, cy 112.81.
    assert ours.rms_px == pytest.approx(0.295, abs=0.001)
    assert abs(ours.rms_px / ocv.rms_px - 1) < 0.01
    K = ours.camera.K
    assert_close([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], [270.55, 266.91, 163.13, 112.81], atol=0.01)
    # 5 images: calibrate on 3, score the other 2.
    ours_held, ocv_held = _heldout(P, q, size, fix=fix)
    assert ours_held <= ocv_held * 1.01 and ours_held < 1.0


# --- stereo --------------------------------------------------------------------------------------------------

CAMERA2 = Camera(np.array([[610.0, 0.0, 318.0], [0.0, 605.0, 236.0], [0.0, 0.0, 1.0]]),
                 [-0.2, 0.05, 0.0005, 0.001, 0.0], SIZE)
T_CAMERA_CAMERA2 = pose_matrix(np.array([0.02, -0.15, 0.01, 0.12, 0.005, 0.01]))


def _stereo_views(n: int, rng: np.random.Generator) -> tuple[list, list, list, np.ndarray]:
    P, q1, q2, Ts = [], [], [], []
    while len(Ts) < n:
        Pv, qv, Tv = simulated_views(TRUTH, 1, rng)
        q = CAMERA2.project_board(np.linalg.inv(T_CAMERA_CAMERA2) @ Tv[0], Pv[0])
        if q.min() < 0 or q[:, 0].max() > SIZE[0] - 1 or q[:, 1].max() > SIZE[1] - 1:
            continue
        P.append(Pv[0])
        q1.append(qv[0])
        q2.append(q)
        Ts.append(Tv[0])
    return P, q1, q2, np.array(Ts)


def test_stereo_rig_recovered_and_matches_opencv() -> None:
    rng = np.random.default_rng(11)
    P, q1, q2, Ts = _stereo_views(8, rng)
    rig = stereo_calibrate(P, q1, q2, SIZE)
    assert_poses_close(rig.T_camera_camera2, T_CAMERA_CAMERA2, position_m=1e-8, rotation_rad=1e-8)
    assert_close(rig.camera2.camera.intrinsics()[:4] / CAMERA2.intrinsics()[:4], np.ones(4), atol=1e-8)
    assert_poses_close(rig.camera.Ts_camera_board, Ts, position_m=1e-8, rotation_rad=1e-8)
    assert_poses_close(rig.camera2.Ts_camera_board, np.linalg.inv(T_CAMERA_CAMERA2) @ Ts, position_m=1e-8,
                       rotation_rad=1e-8)
    n1, n2 = _noisy(q1, 0.3, rng), _noisy(q2, 0.3, rng)
    ours = stereo_calibrate(P, n1, n2, SIZE)
    ocv = stereo_calibrate(P, n1, n2, SIZE, method="opencv")
    assert abs(ours.rms_px / ocv.rms_px - 1) < 0.01
    # Both land within 3 sigma of the true rig, and agree with each other far inside one sigma.
    err = se3.pose_error(ours.T_camera_camera2, T_CAMERA_CAMERA2)
    assert np.all(np.abs(err) < 3 * ours.T_std), (err, ours.T_std)
    assert np.all(np.abs(se3.pose_error(ours.T_camera_camera2, ocv.T_camera_camera2)) < 0.1 * ours.T_std)
    back = camera_file_from_json(camera_json(CameraFile.from_stereo(ours)))
    assert back.camera2 is not None and back.T_camera_camera2 is not None
    assert_close(back.T_camera_camera2, ours.T_camera_camera2, atol=0)
    assert set(back.std2) == {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"}


@pytest.mark.parametrize("model", ["opencv5", "opencv8", "book"])
def test_bundle_jacobian_matches_central_differences(model: str) -> None:
    """The analytic sparse Jacobian of a two-camera bundle (intrinsics, rig, view poses) against differences."""
    rng = np.random.default_rng(12)
    P, q1, q2, Ts = _stereo_views(3, rng)
    dist = {"opencv5": TRUTH.dist, "opencv8": [0.2, -0.1, 0.001, -0.002, 0.01, 0.5, -0.05, 0.02], "book": [5e-8]}
    cams = [Camera(TRUTH.K, dist[model], SIZE, model), Camera(CAMERA2.K, dist[model], SIZE, model)]
    params = [parameterize(c, ("skew", "aspect") if i else ()) for i, c in enumerate(cams)]
    blocks = [Block(c, v, P[v], (q1, q2)[c][v]) for v in range(3) for c in (0, 1)]
    problem = BundleProblem(blocks, params, np.array([np.eye(4), np.linalg.inv(T_CAMERA_CAMERA2)]), Ts)
    x = problem.x0 + rng.normal(0, 1e-3, problem.n_x) * np.maximum(np.abs(problem.x0), 1e-3)
    J = problem.jacobian(x).toarray()
    assert problem.jacobian(x).nnz < 0.6 * J.size  # sparse: view columns touch only their own rows
    for i in range(problem.n_x):
        h = 1e-4 / max(np.abs(J[:, i]).max(), 1e-12)  # moves the pixels by ~1e-4 px
        e = np.zeros(problem.n_x)
        e[i] = h
        num = (problem.residuals(x + e) - problem.residuals(x - e)) / (2 * h)
        scale = max(np.abs(num).max(), 1e-12)
        assert_close(J[:, i] / scale, num / scale, atol=1e-6, what=f"column {i}")
