"""The book's chapter-2 calibration methods on synthetic views: noise-free truth, noise, degenerate input.

The rig is the notes' "book rig" (§14): a 10x10 dot board with 10 mm pitch, fx = 1596.755 px,
mu = 1.2401506, a 512x480 image, camera 110-150 mm from the board and tilted about 30 deg.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from calib.camera._dot_bias import (
    book_centroid_offsets_px,
    correct_dot_centroids,
    corrected_centre_1d,
    dot_centroid_offsets_px,
    eccentricities,
    eccentricity_1d,
    world_bias,
)
from calib.camera._fast_rac import calibrate_fast_rac
from calib.camera._image_centre import estimate_image_centre
from calib.camera._perpendicular import calibrate_perpendicular, rotation_zyx
from calib.camera._scale_ratio import estimate_mu
from calib.camera._tsai import (
    BookCamera,
    CameraInputError,
    DegenerateViewError,
    calibrate_tsai,
    make_pose,
    triangulate,
)
from calib.camera._weng import calibrate_weng
from calib.errors import CalibrationError
from calib.se3 import axis_angle_rotation, rotation_log, zyx_euler_from_matrix

Array = npt.NDArray[np.float64]
IMAGE_SIZE = (512, 480)
FX, MU = 1596.755, 1.2401506
CENTRE = (250.0, 236.0)  # off the nominal (255.5, 239.5), as real frame grabbers are (book L559)


def book_camera(k: float = 7e-8, centre: tuple[float, float] = CENTRE) -> BookCamera:
    return BookCamera(FX, MU * FX, centre[0], centre[1], k)


def board_points(n: int = 10, pitch_m: float = 0.01) -> Array:
    """An n x n planar grid (board frame, z = 0), point 0 at the origin, rows along x."""
    j, i = np.mgrid[0:n, 0:n]
    return np.stack([i.ravel() * pitch_m, j.ravel() * pitch_m, np.zeros(n * n)], axis=1)


def look_pose(tilt_rad: float, axis: npt.ArrayLike, distance_m: float, target_m: npt.ArrayLike,
              *, offset_m: tuple[float, float] = (0.0, 0.0), spin_rad: float = 0.0) -> Array:
    """T_camera_board: the board turned by `spin_rad` about its normal and tilted by `tilt_rad` about `axis`
    (camera frame), with its point `target_m` at (offset, distance) in the camera frame."""
    a = np.asarray(axis, dtype=np.float64)
    R = axis_angle_rotation(a / np.linalg.norm(a), tilt_rad)[:3, :3] @ axis_angle_rotation([0, 0, 1], spin_rad)[:3, :3]
    t = np.array([offset_m[0], offset_m[1], distance_m]) - R @ np.asarray(target_m, dtype=np.float64)
    return make_pose(R, t)


def in_image(camera: BookCamera, T: Array, P: Array) -> tuple[Array, Array]:
    """The board points that image inside the frame, and their pixels."""
    uv = camera.project(T, P)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] <= IMAGE_SIZE[0] - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= IMAGE_SIZE[1] - 1)
    return P[ok], uv[ok]


def uniform_noise(rng: np.random.Generator, shape: tuple[int, ...], amplitude_px: float) -> Array:
    """The book's uniform image noise in [-a, a] px (§X.A)."""
    return rng.uniform(-amplitude_px, amplitude_px, size=shape)


def pose_errors(T: Array, T_true: Array) -> tuple[float, float]:
    """Translation error (m) and rotation error (rad) of a pose."""
    angle = float(np.linalg.norm(rotation_log(T[:3, :3] @ T_true[:3, :3].T)))
    return float(np.linalg.norm(T[:3, 3] - T_true[:3, 3])), angle


# Board centre 45 mm from point 0; poses put the board in different image quadrants and tilt it both ways so
# that both of Tsai's sign branches (ty < 0 after the first guess; r3 < 0, i.e. fx < 0 at the first root) run.
TSAI_POSES = [
    look_pose(0.5, [0, 1, 0], 0.15, [0.045, 0.045, 0]),
    look_pose(-0.5, [0, 1, 0], 0.15, [0.045, 0.045, 0], offset_m=(0.004, -0.003)),
    look_pose(0.55, [1, 0.4, 0], 0.13, [0.02, 0.07, 0], spin_rad=2.0),
    look_pose(-0.45, [1, -1, 0], 0.14, [0.06, 0.03, 0], offset_m=(-0.005, 0.004), spin_rad=-2.5),
]


@pytest.mark.parametrize("refine", [False, True])
@pytest.mark.parametrize("pose_index", range(len(TSAI_POSES)))
def test_tsai_coplanar_recovers_the_truth_noise_free(pose_index: int, refine: bool) -> None:
    camera = book_camera()
    T_true = TSAI_POSES[pose_index]
    P, uv = in_image(camera, T_true, board_points())
    assert len(P) >= 12
    result = calibrate_tsai(P, uv, IMAGE_SIZE, mu=MU, centre_px=CENTRE, refine=refine)
    c = result.camera
    assert abs(c.fx_px / FX - 1) < 1e-9 and abs(c.fy_px / (MU * FX) - 1) < 1e-9
    assert abs(c.k_per_px2 / 7e-8 - 1) < 1e-8
    dt, dr = pose_errors(result.T_camera_board, T_true)
    assert dt < 1e-10 and dr < 1e-10
    assert result.rms_px < 1e-8 and result.method == "tsai" and result.refined is refine
    assert abs(np.degrees(result.tilt_rad) - np.degrees(np.arccos(abs(T_true[2, 2])))) < 1e-6


def test_tsai_with_a_known_focal_length_and_two_view_triangulation() -> None:
    camera = book_camera()
    P = board_points()
    views, pixels = [], []
    for T in TSAI_POSES[:2]:  # r3 > 0 and r3 < 0: the root choice must not depend on a free fx
        Pv, uv = in_image(camera, T, P)
        fixed = calibrate_tsai(Pv, uv, IMAGE_SIZE, mu=MU, centre_px=CENTRE, fx_px=FX, refine=False)
        assert fixed.camera.fx_px == FX and abs(fixed.camera.k_per_px2 / 7e-8 - 1) < 1e-9
        dt, dr = pose_errors(fixed.T_camera_board, T)
        assert dt < 1e-10 and dr < 1e-10
        views.append(fixed)
        pixels.append(camera.project(T, P))
    # The book's 3-D score: test points seen by both views, triangulated back onto the board.
    np.testing.assert_allclose(triangulate(views, pixels), P, atol=1e-12)
    with pytest.raises(CameraInputError, match="two or more views"):
        triangulate(views[:1], pixels[:1])


def test_tsai_takes_the_other_root_of_r_when_stage_2_gives_a_negative_focal_length(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # Book L764-782: the first root r3 > 0 is wrong when the true r3 < 0 (a board turned the other way), and
    # stage 2 then returns fx < 0. TSAI_POSES[1] is such a pose; the result must still be exact.
    import calib.camera._tsai as tsai

    flips = []
    original = tsai.rotation_from_rac

    def recording(*args: float, flip: bool) -> Array:
        flips.append(flip)
        return original(*args, flip=flip)

    monkeypatch.setattr(tsai, "rotation_from_rac", recording)
    camera = book_camera()
    for T, expect_flip in ((TSAI_POSES[0], False), (TSAI_POSES[1], True)):
        flips.clear()
        P, uv = in_image(camera, T, board_points())
        result = calibrate_tsai(P, uv, IMAGE_SIZE, mu=MU, centre_px=CENTRE, refine=False)
        assert (True in flips) is expect_flip
        assert bool(T[0, 2] < 0) is expect_flip
        assert pose_errors(result.T_camera_board, T)[1] < 1e-10


def test_tsai_noncoplanar_estimates_mu_noise_free() -> None:
    camera = book_camera()
    T_true = TSAI_POSES[0]
    P = np.concatenate([board_points(), board_points() + [0, 0, -0.02]])  # the board moved 20 mm along its normal
    P, uv = in_image(camera, T_true, P)
    for mu in (None, MU):
        result = calibrate_tsai(P, uv, IMAGE_SIZE, mu=mu, centre_px=CENTRE)
        assert result.method == "tsai-noncoplanar"
        assert abs(result.camera.mu / MU - 1) < 1e-10 and abs(result.camera.fx_px / FX - 1) < 1e-10
        dt, dr = pose_errors(result.T_camera_board, T_true)
        assert dt < 1e-10 and dr < 1e-10


def test_tsai_under_noise_scales_with_the_noise_and_refinement_fits_to_the_noise() -> None:
    rng = np.random.default_rng(11)
    camera = book_camera()
    errors = {}
    for amplitude in (0.01, 0.1):
        fx_err, rms = [], []
        for T in TSAI_POSES:
            P, uv = in_image(camera, T, board_points())
            noisy = uv + uniform_noise(rng, uv.shape, amplitude)
            linear = calibrate_tsai(P, noisy, IMAGE_SIZE, mu=MU, centre_px=CENTRE, refine=False)
            refined = calibrate_tsai(P, noisy, IMAGE_SIZE, mu=MU, centre_px=CENTRE)
            fx_err.append(abs(linear.camera.fx_px - FX))
            # Refinement minimises the reprojection error, so it cannot end above the linear start.
            assert refined.rms_px <= linear.rms_px + 1e-12
            dof = 2 * len(P) - 8
            rms.append(refined.rms_px / (amplitude / np.sqrt(3) * np.sqrt(dof / (2 * len(P)))))
        errors[amplitude] = np.mean(fx_err)
        # Uniform noise in [-a, a] has std a / sqrt(3): the refined fit's residuals match it (chi-square scatter).
        assert 0.8 < np.mean(rms) < 1.2
    assert 4 < errors[0.1] / errors[0.01] < 25  # linear in the noise, as the notes expect


def test_tsai_parameter_std_matches_monte_carlo() -> None:
    """The std of a view's refined fx, fy and k (BookCalibration.std, from the reprojection Jacobian) against
    their spread over 150 noisy copies of the view (Gaussian 0.1 px), within 30 %; the noise it assumes is the
    residuals' own."""
    rng = np.random.default_rng(12)
    P, uv = in_image(book_camera(), TSAI_POSES[2], board_points())
    runs = [calibrate_tsai(P, uv + rng.normal(0.0, 0.1, uv.shape), IMAGE_SIZE, mu=MU, centre_px=CENTRE)
            for _ in range(150)]
    for name, value in (("fx", lambda c: c.fx_px), ("fy", lambda c: c.fy_px), ("k", lambda c: c.k_per_px2)):
        observed = np.std([value(r.camera) for r in runs], ddof=1)
        predicted = np.sqrt(np.mean([r.std[name] ** 2 for r in runs]))
        assert 0.7 < observed / predicted < 1.3, (name, observed, predicted)
    assert np.median([r.sigma_px for r in runs]) == pytest.approx(0.1, rel=0.1)


def test_tsai_board_origin_at_the_image_centre_is_not_singular() -> None:
    # Book L720: tx = ty = 0 is singular for the RAC; moving the world origin to a far point avoids it.
    camera = book_camera()
    T = look_pose(0.5, [0, 1, 0], 0.15, [0.0, 0.0, 0.0])
    P = board_points() - [0.045, 0.045, 0]
    P, uv = in_image(camera, T, P)
    assert np.abs(camera.project(T, np.zeros((1, 3))) - CENTRE).max() < 1e-9
    result = calibrate_tsai(P, uv, IMAGE_SIZE, mu=MU, centre_px=CENTRE, refine=False)
    dt, dr = pose_errors(result.T_camera_board, T)
    assert dt < 1e-10 and dr < 1e-10


def test_tsai_refuses_degenerate_views() -> None:
    camera = book_camera()
    P, uv = in_image(camera, TSAI_POSES[0], board_points())
    with pytest.raises(CameraInputError, match="at least 5 points"):
        calibrate_tsai(P[:4], uv[:4], IMAGE_SIZE, mu=MU)
    with pytest.raises(CameraInputError, match="same order"):
        calibrate_tsai(P, uv[:-1], IMAGE_SIZE, mu=MU)
    bad = uv.copy()
    bad[3, 0] = np.nan
    with pytest.raises(CameraInputError, match="NaN"):
        calibrate_tsai(P, bad, IMAGE_SIZE, mu=MU)
    row = board_points()[:10]
    with pytest.raises(DegenerateViewError, match="collinear"):
        calibrate_tsai(row, camera.project(TSAI_POSES[0], row), IMAGE_SIZE, mu=MU)
    with pytest.raises(CameraInputError, match="z = 0"):
        calibrate_tsai(P + [0, 0, 0.01], uv, IMAGE_SIZE, mu=MU)
    for tilt in (0.0, np.radians(2.0)):
        T = look_pose(tilt, [1, 1, 0], 0.12, [0.045, 0.045, 0], offset_m=(0.01, 0.008))
        Pp, uvp = in_image(camera, T, board_points())
        with pytest.raises(DegenerateViewError, match="--method perpendicular") as info:
            calibrate_tsai(Pp, uvp, IMAGE_SIZE, mu=MU, centre_px=CENTRE)
        assert isinstance(info.value, CalibrationError)


def test_book_model_round_trip_and_opencv_form() -> None:
    camera = book_camera(k=7e-8)
    rng = np.random.default_rng(3)
    ideal = rng.uniform([0, 0], IMAGE_SIZE, size=(200, 2))
    assert np.abs(camera.undistort_px(camera.distort_px(ideal)) - ideal).max() < 1e-10
    # k > 0 is barrel: distorted points lie closer to the centre than ideal ones.
    assert np.all(np.linalg.norm(camera.distort_px(ideal) - CENTRE, axis=1)
                  <= np.linalg.norm(ideal - CENTRE, axis=1) + 1e-12)
    form = camera.to_K_dist(IMAGE_SIZE)
    assert not form.exact and form.model == "book"
    assert abs(form.dist[0] + camera.kappa) < 0.05 * camera.kappa  # first order k1 = -k fy^2 (notes §13)
    T = TSAI_POSES[2]
    P, uv = in_image(camera, T, board_points())
    rvec = cv2.Rodrigues(T[:3, :3])[0]
    uv_cv = cv2.projectPoints(P, rvec, T[:3, 3], form.K, form.dist)[0].reshape(-1, 2)
    gap = np.abs(uv_cv - uv).max()
    assert gap <= form.max_error_px + 1e-9 and form.max_error_px < 1e-3
    exact = book_camera(k=0.0).to_K_dist(IMAGE_SIZE)
    assert exact.exact and exact.model == "opencv5" and not exact.dist.any()
    np.testing.assert_allclose(exact.K, [[FX, 0, CENTRE[0]], [0, MU * FX, CENTRE[1]], [0, 0, 1]])


# --- fast RAC (§IV) -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("pose_index", range(len(TSAI_POSES)))
def test_fast_rac_is_exact_noise_free_like_tsai(pose_index: int) -> None:
    camera = book_camera()
    T_true = TSAI_POSES[pose_index]
    P, uv = in_image(camera, T_true, board_points())
    result = calibrate_fast_rac(P, uv, IMAGE_SIZE, mu=MU, centre_px=CENTRE)
    assert result.method == "fast-rac" and not result.refined
    assert abs(result.camera.fx_px / FX - 1) < 1e-10 and abs(result.camera.k_per_px2 / 7e-8 - 1) < 1e-9
    dt, dr = pose_errors(result.T_camera_board, T_true)
    assert dt < 1e-10 and dr < 1e-10


def test_fast_rac_under_noise_is_less_accurate_than_tsai() -> None:
    # Book Tables 2.10.4-2.10.5: stage 1 sees only the axis dots, so the fast method's errors are larger.
    rng = np.random.default_rng(5)
    camera = book_camera()
    P_all = board_points(20, 0.004)  # a denser grid, as in-view dot counts like the book's
    err_tsai, err_fast = [], []
    for _ in range(10):
        for T in TSAI_POSES[:2]:
            P, uv = in_image(camera, T, P_all)
            noisy = uv + uniform_noise(rng, uv.shape, 0.2)
            tsai = calibrate_tsai(P, noisy, IMAGE_SIZE, mu=MU, centre_px=CENTRE, refine=False)
            fast = calibrate_fast_rac(P, noisy, IMAGE_SIZE, mu=MU, centre_px=CENTRE)
            err_tsai.append(pose_errors(tsai.T_camera_board, T)[0])
            err_fast.append(pose_errors(fast.T_camera_board, T)[0])
    assert np.mean(err_fast) > 1.5 * np.mean(err_tsai)
    assert np.mean(err_tsai) < 1e-3  # below 1 mm of position error at 150 mm with 0.2 px noise


def test_fast_rac_refuses_an_origin_on_the_image_axes_and_too_few_axis_dots() -> None:
    camera = book_camera()
    T = TSAI_POSES[0]
    P, uv = in_image(camera, T, board_points())
    origin = 7
    on_its_row = (CENTRE[0], uv[origin, 1])  # an image centre whose row passes through the origin dot: Y0 = 0
    with pytest.raises(DegenerateViewError, match="origin dot"):
        calibrate_fast_rac(P, uv, IMAGE_SIZE, mu=MU, centre_px=on_its_row, origin_index=origin)
    scattered = np.random.default_rng(0).uniform(0, 0.09, size=(30, 3)) * [1, 1, 0]
    with pytest.raises(DegenerateViewError, match="each board axis"):
        calibrate_fast_rac(scattered, camera.project(T, scattered), IMAGE_SIZE, mu=MU, centre_px=CENTRE)


# --- optical axis perpendicular to the board (§V) ---------------------------------------------------------

# Table 2.10.7: alpha, beta, gamma (rad), t (mm), k (1e-8): the book's five near-parallel poses.
TABLE_2_10_7 = [
    (0.1175, 0.0459, 0.0092, -15.4438, -12.1306, 110.6165, 6.7998),
    (0.0643, 0.0319, 0.0153, -14.8638, -8.9083, 111.3940, 8.6977),
    (0.0145, 0.0483, 0.0164, -16.9317, -10.5072, 111.1975, 7.9975),
    (0.0506, 0.0469, 0.0170, -15.9187, -11.9978, 110.6429, 8.8992),
    (0.0207, 0.0444, 0.0215, -14.4890, -9.6100, 111.0682, 5.2833),
]
NOMINAL_CENTRE = (255.5, 239.5)


def table_2_10_7_view(row: tuple[float, ...], pitch_m: float = 0.004) -> tuple[BookCamera, Array, Array, Array]:
    """Camera, T_camera_board, board points and pixels for one row of Table 2.10.7 (units read as mm)."""
    a, b, g, tx, ty, tz, k = row
    camera = BookCamera(FX, MU * FX, *NOMINAL_CENTRE, k * 1e-8)
    T = make_pose(rotation_zyx(a, b, g), np.array([tx, ty, tz]) * 1e-3)
    P, uv = in_image(camera, T, board_points(10, pitch_m))
    return camera, T, P, uv


def test_perpendicular_is_exact_at_zero_tilt_and_after_refinement() -> None:
    a, _, _, tx, ty, tz, k = TABLE_2_10_7[0]
    camera, T, P, uv = table_2_10_7_view((a, 0.0, 0.0, tx, ty, tz, k))
    flat = calibrate_perpendicular(P, uv, IMAGE_SIZE, fx_px=FX, fy_px=MU * FX, centre_px=NOMINAL_CENTRE,
                                   refine=False)
    dt, dr = pose_errors(flat.T_camera_board, T)
    assert dt < 1e-12 and dr < 1e-12 and abs(flat.camera.k_per_px2 / camera.k_per_px2 - 1) < 1e-9
    # Plain RAC refuses this very view and points here.
    with pytest.raises(DegenerateViewError, match="perpendicular"):
        calibrate_tsai(P, uv, IMAGE_SIZE, mu=MU, centre_px=NOMINAL_CENTRE)
    for row in TABLE_2_10_7:
        camera, T, P, uv = table_2_10_7_view(row)
        refined = calibrate_perpendicular(P, uv, IMAGE_SIZE, fx_px=FX, fy_px=MU * FX, centre_px=NOMINAL_CENTRE)
        dt, dr = pose_errors(refined.T_camera_board, T)
        assert dt < 1e-10 and dr < 1e-10 and abs(refined.camera.k_per_px2 / camera.k_per_px2 - 1) < 1e-8


def test_perpendicular_small_angle_bias_is_second_order() -> None:
    # Notes §6: the closed form neglects the beta*gamma and 1 - cos terms: a bias of a few percent in beta at the
    # book's 2-3 deg tilts, shrinking quadratically with the tilt.
    for row in TABLE_2_10_7:
        _, T, P, uv = table_2_10_7_view(row)
        linear = calibrate_perpendicular(P, uv, IMAGE_SIZE, fx_px=FX, fy_px=MU * FX, centre_px=NOMINAL_CENTRE,
                                         refine=False)
        alpha, beta, gamma = zyx_euler_from_matrix(linear.T_camera_board[:3, :3])
        assert abs(alpha - row[0]) < 2e-3 and abs(beta - row[1]) < 0.08 * row[1]
        assert abs(gamma - row[2]) < 3e-3 and abs(linear.T_camera_board[2, 3] * 1e3 - row[5]) < 0.1
    halved = list(TABLE_2_10_7[0])
    biases = []
    for scale in (1.0, 0.5):
        halved[1], halved[2] = TABLE_2_10_7[0][1] * scale, TABLE_2_10_7[0][2] * scale
        _, T, P, uv = table_2_10_7_view(tuple(halved))
        linear = calibrate_perpendicular(P, uv, IMAGE_SIZE, fx_px=FX, fy_px=MU * FX, centre_px=NOMINAL_CENTRE,
                                         refine=False)
        biases.append(pose_errors(linear.T_camera_board, T)[1])
    assert 2.5 < biases[0] / biases[1] < 6  # about 4: second order in the tilt


def test_perpendicular_under_noise_and_refusal_of_a_tilted_board() -> None:
    rng = np.random.default_rng(8)
    _, T, P, uv = table_2_10_7_view(TABLE_2_10_7[1])
    noisy = uv + rng.normal(0.0, 0.1, size=uv.shape)
    result = calibrate_perpendicular(P, noisy, IMAGE_SIZE, fx_px=FX, fy_px=MU * FX, centre_px=NOMINAL_CENTRE)
    assert 0.07 < result.rms_px < 0.12 and len(P) > 20
    dt, dr = pose_errors(result.T_camera_board, T)
    assert dt < 2e-4 and dr < 5e-3
    tilted = TSAI_POSES[0]
    Pt, uvt = in_image(book_camera(), tilted, board_points())
    with pytest.raises(DegenerateViewError, match="--method tsai"):
        calibrate_perpendicular(Pt, uvt, IMAGE_SIZE, fx_px=FX, fy_px=MU * FX, centre_px=CENTRE)


# --- Weng: linear, then nonlinear (§VI) ---------------------------------------------------------------------


def two_height_target() -> Array:
    """The board at two heights 20 mm apart along its normal (the rail of §VII): a 3-D target."""
    return np.concatenate([board_points(), board_points() + [0, 0, -0.02]])


def test_weng_linear_is_exact_without_distortion_and_nonlinear_with_it() -> None:
    T = TSAI_POSES[0]
    P, uv = in_image(book_camera(k=0.0), T, two_height_target())
    linear = calibrate_weng(P, uv, IMAGE_SIZE, refine_nonlinear=False)
    c = linear.camera
    assert abs(c.fx_px / FX - 1) < 1e-10 and abs(c.mu / MU - 1) < 1e-10
    assert abs(c.cx_px - CENTRE[0]) < 1e-8 and abs(c.cy_px - CENTRE[1]) < 1e-8
    camera = book_camera(k=7e-8)
    P, uv = in_image(camera, T, two_height_target())
    biased = calibrate_weng(P, uv, IMAGE_SIZE, refine_nonlinear=False)
    assert biased.rms_px > 0.05  # the linear phase ignores k
    for residual in ("book", "reprojection"):
        result = calibrate_weng(P, uv, IMAGE_SIZE, residual=residual)
        c = result.camera
        assert abs(c.fx_px / FX - 1) < 1e-9 and abs(c.mu / MU - 1) < 1e-9 and abs(c.k_per_px2 / 7e-8 - 1) < 1e-8
        assert abs(c.cx_px - CENTRE[0]) < 1e-7 and abs(c.cy_px - CENTRE[1]) < 1e-7
        dt, dr = pose_errors(result.T_camera_board, T)
        assert dt < 1e-10 and dr < 1e-10


def test_weng_under_noise_beats_its_linear_start_and_refuses_a_planar_board() -> None:
    rng = np.random.default_rng(2)
    camera = book_camera()
    T = TSAI_POSES[0]
    P, uv = in_image(camera, T, two_height_target())
    noisy = uv + rng.normal(0.0, 0.1, size=uv.shape)
    linear = calibrate_weng(P, noisy, IMAGE_SIZE, refine_nonlinear=False)
    result = calibrate_weng(P, noisy, IMAGE_SIZE, residual="reprojection")
    assert result.rms_px < linear.rms_px and 0.06 < result.rms_px < 0.11
    Pp, uvp = in_image(camera, T, board_points())
    with pytest.raises(DegenerateViewError, match="one plane"):
        calibrate_weng(Pp, uvp, IMAGE_SIZE)
    with pytest.raises(CameraInputError, match="at least 6"):
        calibrate_weng(P[:5], uv[:5], IMAGE_SIZE)


# --- mu from rail moves (§VII) --------------------------------------------------------------------------------

RAIL_STEP_M = 0.02
# The rail 10 deg off the board normal (notes §8.1: undamped Gauss-Newton fails here, damped LM must not).
RAIL = np.array([np.sin(np.radians(10)), 0.05, np.cos(np.radians(10))]) / np.linalg.norm(
    [np.sin(np.radians(10)), 0.05, np.cos(np.radians(10))])
RAIL_POSES = [
    look_pose(0.5, [0, 1, 0], 0.15, [0.045, 0.045, 0]),
    look_pose(-0.5, [1, 0.3, 0], 0.15, [0.045, 0.045, 0]),
    look_pose(0.45, [1, -1, 0], 0.14, [0.045, 0.045, 0], spin_rad=0.5),
    look_pose(0.5, [1, 1, 0], 0.15, [0.045, 0.045, 0]),
]


def rail_pairs(camera: BookCamera, poses: list[Array], rng: np.random.Generator | None = None,
               noise_px: float = 0.0) -> list[tuple[Array, Array, Array]]:
    """Per camera placement: board points seen at both rail positions and their pixels before and after."""
    P = board_points(20, 0.005)
    pairs = []
    for T in poses:
        uv0, uv1 = camera.project(T, P), camera.project(T, P + RAIL_STEP_M * RAIL)
        ok = np.all((uv0 >= 0) & (uv0 < IMAGE_SIZE), axis=1) & np.all((uv1 >= 0) & (uv1 < IMAGE_SIZE), axis=1)
        if rng is not None:
            uv0, uv1 = (uv + uniform_noise(rng, uv.shape, noise_px) for uv in (uv0, uv1))
        pairs.append((P[ok], uv0[ok], uv1[ok]))
    return pairs


def test_mu_single_camera_and_stereo_noise_free() -> None:
    camera = book_camera()
    single = estimate_mu(rail_pairs(camera, RAIL_POSES[:3]), RAIL_STEP_M, centres_px=[CENTRE])
    assert abs(single.mu[0] / MU - 1) < 1e-10 and single.residual < 1e-12
    np.testing.assert_allclose(single.rail_direction, RAIL, atol=1e-9)
    assert abs(single.mu_initial[0] / MU - 1) > 1e-3  # the n = (0, 0, 1) start is off; LM did the work
    second = BookCamera(1500.0, 1650.0, 260.0, 230.0, 5e-8)
    pairs = rail_pairs(camera, RAIL_POSES[:2]) + rail_pairs(second, RAIL_POSES[2:])
    stereo = estimate_mu(pairs, RAIL_STEP_M, centres_px=[CENTRE, (260.0, 230.0)], camera_ids=[0, 0, 1, 1])
    assert abs(stereo.mu[0] / MU - 1) < 1e-10 and abs(stereo.mu[1] / 1.1 - 1) < 1e-10
    np.testing.assert_allclose(stereo.rail_direction, RAIL, atol=1e-9)


def test_mu_under_noise_and_refusals() -> None:
    rng = np.random.default_rng(4)
    camera = book_camera()
    mus = [estimate_mu(rail_pairs(camera, RAIL_POSES[:3], rng, 0.1), RAIL_STEP_M, centres_px=[CENTRE]).mu[0]
           for _ in range(5)]
    assert abs(np.mean(mus) - MU) < 2e-3  # the book: stable to about 3 decimals at 0.1 px (Table 2.10.3)
    pairs = rail_pairs(camera, RAIL_POSES[:3])
    with pytest.raises(CameraInputError, match="at least 3 camera placements"):
        estimate_mu(pairs[:2], RAIL_STEP_M, centres_px=[CENTRE])
    with pytest.raises(CameraInputError, match="at least 4"):
        estimate_mu(pairs, RAIL_STEP_M, centres_px=[CENTRE, CENTRE], camera_ids=[0, 0, 1])
    still = [(P, a, a) for P, a, _ in pairs]
    with pytest.raises(DegenerateViewError, match="did not move"):
        estimate_mu(still, RAIL_STEP_M, centres_px=[CENTRE])


# --- image centre by polytope search (§VIII) ------------------------------------------------------------------


def test_image_centre_found_with_distortion_flagged_without() -> None:
    camera = book_camera(k=3e-7)
    P, uv = in_image(camera, TSAI_POSES[0], board_points(20, 0.005))
    start = (CENTRE[0] + 16, CENTRE[1] + 16)  # the book's (16, 16) offset, Delta C = 22.6 px
    found = estimate_image_centre([P], [uv], IMAGE_SIZE, mu=MU, start_px=start)
    assert found.reliable and np.abs(np.subtract(found.centre_px, CENTRE)).max() < 1e-5
    rng = np.random.default_rng(1)
    noisy = estimate_image_centre([P], [uv + uniform_noise(rng, uv.shape, 0.1)], IMAGE_SIZE, mu=MU, start_px=start)
    assert noisy.reliable and np.all(np.abs(np.subtract(noisy.centre_px, CENTRE)) < 3 * noisy.std_px)
    # No distortion: the cost is flat along a valley (book L1401); 0.3 px noise: no convergence (L1403).
    P0, uv0 = in_image(book_camera(k=0.0), TSAI_POSES[0], board_points(20, 0.005))
    flat = estimate_image_centre([P0], [uv0], IMAGE_SIZE, mu=MU, start_px=start)
    assert not flat.reliable and "do not determine" in flat.message
    loud = estimate_image_centre([P], [uv + uniform_noise(rng, uv.shape, 0.3)], IMAGE_SIZE, mu=MU, start_px=start)
    assert not loud.reliable
    with pytest.raises(CameraInputError, match="at least 5"):
        estimate_image_centre([P[:3]], [uv[:3]], IMAGE_SIZE, mu=MU)


def test_image_centre_predicted_std_matches_monte_carlo() -> None:
    camera = book_camera(k=3e-7)
    P, uv = in_image(camera, TSAI_POSES[0], board_points(20, 0.005))
    rng = np.random.default_rng(6)
    runs = [estimate_image_centre([P], [uv + rng.normal(0.0, 0.05, uv.shape)], IMAGE_SIZE, mu=MU, noise_px=0.0)
            for _ in range(20)]
    observed = np.std([r.centre_px for r in runs], axis=0)
    predicted = np.mean([r.std_px for r in runs], axis=0)
    ratio = observed / predicted
    assert np.all((ratio > 0.6) & (ratio < 1.6)), (observed, predicted)


# --- perspective bias of dot centroids (§IX) ------------------------------------------------------------------


def polygon_centroid(points: Array) -> Array:
    """Area centroid of a closed polygon (n, 2) by the shoelace formula: an independent oracle for the conic."""
    x, y = points[:, 0], points[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2
    return np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6 * area)


def imaged_disc_centroid(K: Array, T: Array, centre: tuple[float, float], radius_m: float) -> Array:
    """Centroid of the imaged dot, from its boundary sampled at 20000 points and projected."""
    angle = np.linspace(0, 2 * np.pi, 20001)[:-1]
    boundary = np.c_[centre[0] + radius_m * np.cos(angle), centre[1] + radius_m * np.sin(angle), 0 * angle]
    p = boundary @ T[:3, :3].T + T[:3, 3]
    h = p @ K.T
    return polygon_centroid(h[:, :2] / h[:, 2:])


BOOK_K = np.array([[FX, 0, 255.5], [0, MU * FX, 239.5], [0, 0, 1]])


def test_dot_bias_one_dimensional_case_matches_the_exact_centroid() -> None:
    # Book Examples 1 and 2: tz = 150 mm, r = 1 mm, theta = -30 deg, dots at x = 0 and 40 mm; the notes'
    # recomputed E_w (0.00333 and 0.00294 mm, erratum E17: the book prints twice these).
    theta, tz, r = np.radians(-30), 0.15, 0.001
    T = make_pose(axis_angle_rotation([0, 1, 0], theta)[:3, :3], [0, 0, tz])
    for xc, e_w in ((0.0, 3.333e-6), (0.04, 2.941e-6)):
        gamma = eccentricity_1d(theta, tz, xc - r, xc + r)
        assert abs(world_bias(r, gamma) - e_w) < 1e-9
        H = BOOK_K @ np.c_[T[:3, 0], T[:3, 1], T[:3, 3]]
        Xa, Xb, Xc = (((H @ [x, 0, 1])[0] / (H @ [x, 0, 1])[2]) for x in (xc - r, xc + r, xc))
        assert abs((Xc - Xa) / (Xb - Xc) - gamma) < 1e-12  # eq. 2.9.4 equals the depth ratio 2.9.5
        assert abs(corrected_centre_1d(Xa, Xb, gamma) - Xc) < 1e-10  # eq. 2.9.6
        exact = dot_centroid_offsets_px(BOOK_K, T, [(xc, 0.0)], r)[0]
        oracle = imaged_disc_centroid(BOOK_K, T, (xc, 0.0), r) - (Xc, (H @ [xc, 0, 1])[1] / (H @ [xc, 0, 1])[2])
        np.testing.assert_allclose(exact, oracle, atol=1e-8)
        # The centroid sits at the chord's midpoint, so the image bias is E_I = (X_b - X_a)/2 |gamma-1|/(gamma+1).
        assert abs(abs(exact[0]) - (Xb - Xa) / 2 * abs((gamma - 1) / (gamma + 1))) < 1e-10


def test_dot_bias_general_case_and_pose_correction() -> None:
    # General case (§IX.B): gamma_x, gamma_y by eq. 2.9.11-2.9.12 are depth ratios; the exact conic offsets match
    # sampled centroids; the book's large-dot example (r = 25 mm at 500 mm, 30 deg) biases a PnP pose by about a
    # millimetre, and the corrected centroids remove that bias.
    theta, phi, tz = np.radians(-30), np.radians(10), 0.5
    R = axis_angle_rotation([0, 1, 0], theta)[:3, :3] @ axis_angle_rotation([1, 0, 0], phi)[:3, :3]
    T = make_pose(R, [0.0, 0.0, tz])
    gx, gy = eccentricities(theta, phi, tz, (0.05, -0.04), 0.025)
    depth = [(T[:3, :3] @ [x, y, 0] + T[:3, 3])[2] for x, y in ((0.075, -0.04), (0.025, -0.04), (0.05, -0.015),
                                                                (0.05, -0.065))]
    assert abs(gx - depth[0] / depth[1]) < 1e-12 and abs(gy - depth[2] / depth[3]) < 1e-12
    K = np.array([[1000.0, 0, 639.5], [0, 1000.0, 511.5], [0, 0, 1]])
    j, i = np.mgrid[0:5, 0:5]
    C = np.c_[i.ravel() * 0.1, j.ravel() * 0.1, np.zeros(25)]
    R = axis_angle_rotation(np.array([0.3, 1, 0]) / np.hypot(0.3, 1), np.radians(-30))[:3, :3]
    T = make_pose(R, np.array([0, 0, 0.5]) - R @ [0.2, 0.2, 0])
    radius = 0.025
    offsets = dot_centroid_offsets_px(K, T, C, radius)
    for k in (0, 12, 24):
        projected = (K @ (T[:3, :3] @ C[k] + T[:3, 3]))
        np.testing.assert_allclose(offsets[k], imaged_disc_centroid(K, T, tuple(C[k, :2]), radius)
                                   - projected[:2] / projected[2], atol=1e-7)
    measured = cv2.projectPoints(C, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K, None)[0].reshape(-1, 2) + offsets
    assert np.abs(offsets).max() > 2.0  # px: far above detection noise

    def pnp(uv: Array) -> Array:
        _, rvec, tvec = cv2.solvePnP(C, uv, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        return make_pose(cv2.Rodrigues(rvec)[0], tvec.ravel())

    raw = pnp(measured)
    corrected = raw
    for _ in range(2):  # correct with the current pose, re-estimate (book L1363)
        corrected = pnp(correct_dot_centroids(measured, K, corrected, C, radius))
    raw_dt, raw_dr = pose_errors(raw, T)
    dt, dr = pose_errors(corrected, T)
    assert raw_dt > 5e-4 and raw_dr > 3e-4  # 0.73 mm and 0.47 mrad
    assert dt < 1e-7 and dr < 1e-7 and dt < raw_dt / 1000
    # The book's four-point circle scheme removes most but not all of the centroid bias here.
    book = book_centroid_offsets_px(K, T, C, radius)
    assert np.abs(book - offsets).max() < 0.3 * np.abs(offsets).max()
    with pytest.raises(CameraInputError, match="one"):
        correct_dot_centroids(measured[:3], K, T, C, radius)
    # With 0.1 px detection noise on top, the corrected centroids still give the better pose on average.
    rng = np.random.default_rng(9)
    raw_errors, corrected_errors = [], []
    for _ in range(20):
        noisy = measured + rng.normal(0.0, 0.1, measured.shape)
        first = pnp(noisy)
        raw_errors.append(pose_errors(first, T)[0])
        corrected_errors.append(pose_errors(pnp(correct_dot_centroids(noisy, K, first, C, radius)), T)[0])
    assert np.mean(corrected_errors) < 0.5 * np.mean(raw_errors)


# --- real photographs ---------------------------------------------------------------------------------------

CHESSBOARD = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "opencv-chessboard-right"


@pytest.mark.realdata
def test_tsai_and_the_centre_search_on_opencvs_chessboard_photographs(caplog: pytest.LogCaptureFixture) -> None:
    """OpenCV's right-camera samples (13 views, 9x6 corners, 25 mm squares as ViSP's configuration says).

    OpenCV's calibrateCamera on all 13 (datasets README): fx 542.36, fy 541.62, centre (328.32, 246.95), k1 -0.28.
    Tsai calibrates each view alone with square pixels and the nominal centre, so its fx scatters view to view;
    the median must agree with OpenCV's within 3 %, and the polytope search over all views must find the centre
    within 4 px (about 3 of its predicted std; OpenCV's five-coefficient model is not the book's one k).
    """
    if not CHESSBOARD.is_dir():
        pytest.skip(f"{CHESSBOARD} is absent")
    board = np.array([[i * 0.025, j * 0.025, 0.0] for j in range(6) for i in range(9)])
    views = []
    for path in sorted(CHESSBOARD.glob("right*.jpg")):
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        found, corners = cv2.findChessboardCorners(gray, (9, 6))
        assert found, path.name
        corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3))
        views.append(corners.reshape(-1, 2).astype(np.float64))
    size = (640, 480)
    with caplog.at_level(logging.WARNING):
        results = [calibrate_tsai(board, uv, size, mu=1.0, name=f"view {i}") for i, uv in enumerate(views)]
    assert "k rho^2" in caplog.text  # this lens distorts beyond the book's linear range, and we say so
    assert abs(np.median([r.camera.fx_px for r in results]) / 542.36 - 1) < 0.03
    assert abs(np.median([r.to_K_dist().dist[0] for r in results]) + 0.28) < 0.05
    assert np.median([r.rms_px for r in results]) < 0.3
    centre = estimate_image_centre([board] * len(views), views, size, mu=1.0)
    assert centre.reliable and np.hypot(centre.centre_px[0] - 328.32, centre.centre_px[1] - 246.95) < 4.0


@pytest.mark.parametrize("tilt_deg", [2.0, 3.0, 3.5])
def test_rac_refuses_a_near_face_on_view_whatever_its_tilt_reads(tilt_deg: float) -> None:
    """A 9x6 chessboard 2-3.5 deg from face-on, 0.4 m from a 620 px camera whose centre is (4.5, -3.5) px off the
    nominal one the methods assume (tests/test_camera_cli.py's rendered views), 0.05 px noise: the radial
    alignment reads the tilt as 6.6-7.4 deg, past MIN_TILT_DEG, and without the depth stage's conditioning check
    Tsai returned fx 1951, 1268 and 1106, fast RAC 2457, 2090 and 1690 (true 620; their own std 7-12 %, so the
    std alone does not refuse them). Both RAC methods refuse, pointing at the perpendicular method. The same
    centre error on a board tilted 30 deg is no refusal."""
    rng = np.random.default_rng(int(tilt_deg * 10))
    camera = BookCamera(620.0, 616.0, 324.0, 236.0, 3e-7)
    size = (640, 480)
    j, i = np.mgrid[0:6, 0:9]
    P = np.stack([i.ravel() * 0.025, j.ravel() * 0.025, np.zeros(54)], axis=1)
    centre = [0.1, 0.0625, 0.0]
    for tilt, fine in ((np.radians(tilt_deg), False), (np.radians(30.0), True)):
        T = look_pose(tilt, [1, 0.6, 0], 0.4, centre, offset_m=(0.01, -0.008), spin_rad=0.3)
        uv = camera.project(T, P) + rng.normal(0.0, 0.05, (54, 2))
        for method in (calibrate_tsai, calibrate_fast_rac):
            if fine:
                assert abs(method(P, uv, size).camera.fx_px / 620.0 - 1) < 0.05
            else:
                with pytest.raises(DegenerateViewError, match="does not separate the focal length.*perpendicular"):
                    method(P, uv, size)
