"""The simulation studies of Zhuang & Roth (1996) §X, Tables 2.10.1-2.10.8, reproduced (notes ch01-02 §11).

The book does not publish its simulated poses, so no table can be matched digit for digit; each test states
which of the book's numbers and conclusions it checks and within what tolerance, and why. The study functions
are shared with ``tests/bench/bench_camera_book.py``, which runs them with more Monte Carlo trials and prints
our numbers beside the book's.

Readings of the book that the tests depend on (notes §11):
- Delta C = 5.6, 11.3, 22.6 px are equal offsets of 4, 8, 16 px on both axes (sqrt(2) x 4, 8, 16).
- "k = 1e-8, 1e-4" are per mm^2 on the sensor (y pitch 6.6 / 492 mm): per px^2 1e-4 would fold the image
  (k rho^2 = 17), while per mm^2 the k = 0 and k = 1e-8 columns of Table 2.10.1 agree to 3 digits, as printed.
- The simulated mu is the sensor's pitch ratio 1.28627 (Table 2.10.3's noise-free-centre value 1.286300).
- "Image error" is uniform noise in [-a, a] px (§X.A), and the book's "about 1/5 px" dot accuracy of the
  experiments (§X.C) is read as uniform in [-0.1, 0.1] px, i.e. 0.2 px peak to peak.
"""

from __future__ import annotations

import time

import numpy as np
import numpy.typing as npt

from calib.camera._fast_rac import calibrate_fast_rac
from calib.camera._perpendicular import calibrate_perpendicular, rotation_zyx
from calib.camera._scale_ratio import estimate_mu
from calib.camera._tsai import BookCalibration, BookCamera, calibrate_tsai, make_pose, triangulate
from calib.se3 import zyx_euler_from_matrix
from tests.test_camera_tsai import TABLE_2_10_7, board_points, look_pose

Array = npt.NDArray[np.float64]
SIZE = (512, 480)
CENTRE = (255.5, 239.5)
FX = 1596.755
MU_SIM = 1.28627  # §X.A-B simulations (inferred)
MU_EXP = 1.2401506  # §X.C-D experiments
PITCH_Y_MM = 6.6 / 492
OFFSETS_PX = (0, 4, 8, 16)  # Delta C = 0, 5.6, 11.3, 22.6 px

BOOK_2_10_1 = {0.0: (4.95e-11, 3.13e-3, 6.07e-3, 1.14e-2), 1e-8: (4.95e-11, 3.13e-3, 6.07e-3, 1.14e-2),
               1e-4: (4.95e-11, 2.68e-3, 5.24e-3, 9.99e-3)}
BOOK_2_10_2 = {0.01: (1.29e-3, 3.22e-3, 5.59e-3, 1.01e-2), 0.1: (1.30e-2, 1.35e-2, 1.41e-2, 1.66e-2)}  # E21
BOOK_2_10_3 = {0.01: (1.286300, 1.286282, 1.286261, 1.286210), 0.1: (1.286093, 1.286074, 1.286051, 1.285999)}
BOOK_2_10_4 = {"tsai": (0.0045, 0.0043, 0.0094, 0.0109, 0.0094, 0.0225),
               "fast-rac": (0.0061, 0.0117, 0.0129, 0.0162, 0.0252, 0.0347)}
BOOK_2_10_5 = {"tsai": (0.0077, 0.0045, 0.0235, 0.0290, 0.0102, 0.0459),
               "fast-rac": (0.0520, 0.0245, 0.0530, 0.0661, 0.0504, 0.1019)}
BOOK_2_10_8 = [(0.2315, 0.1317, 0.3465, 0.4080), (0.3076, 0.2188, 0.4685, 0.3640), (0.2913, 0.1347, 0.5568, 0.2597),
               (0.2859, 0.1243, 0.6068, 0.3034), (0.3251, 0.1686, 0.5070, 0.3832)]


def k_per_px2(k_per_mm2: float) -> float:
    """The book's k read per mm^2 on the sensor, in the library's unit (per squared y-pixel)."""
    return k_per_mm2 * PITCH_Y_MM**2


# --- §X.A: a simulated stereo pair, 30 points, 150 mm, tilted, focal length known ----------------------------

_J, _I = np.mgrid[0:5, 0:6]
STEREO_POINTS = np.c_[_I.ravel() * 0.006, _J.ravel() * 0.006, np.zeros(30)]
STEREO_TEST = np.arange(30) % 3 == 1  # 10 test points among the 30, the other 20 calibrate
STEREO_POSES = [look_pose(np.radians(a), [0, 1, 0], 0.15, STEREO_POINTS.mean(axis=0), offset_m=(0.001, 0.001))
                for a in (30, -30)]


def stereo_3d_error_mm(k_per_mm2: float, offset_px: float, noise_px: float, trials: int,
                       rng: np.random.Generator) -> float:
    """Mean 3-D error (mm) of the 10 test points triangulated by two Tsai calibrations at an offset centre."""
    camera = BookCamera(FX, MU_SIM * FX, *CENTRE, k_per_px2(k_per_mm2))
    centre = (CENTRE[0] + offset_px, CENTRE[1] + offset_px)
    errors = []
    for _ in range(trials):
        views: list[BookCalibration] = []
        pixels = []
        for T in STEREO_POSES:
            uv = camera.project(T, STEREO_POINTS) + rng.uniform(-noise_px, noise_px, (30, 2))
            views.append(calibrate_tsai(STEREO_POINTS[~STEREO_TEST], uv[~STEREO_TEST], SIZE, mu=MU_SIM,
                                        centre_px=centre, fx_px=FX, refine=False))
            pixels.append(uv[STEREO_TEST])
        errors.append(np.linalg.norm(triangulate(views, pixels) - STEREO_POINTS[STEREO_TEST], axis=1).mean())
    return float(np.mean(errors) * 1e3)


def table_2_10_1() -> dict[float, list[float]]:
    rng = np.random.default_rng(0)
    return {k: [stereo_3d_error_mm(k, d, 0.0, 1, rng) for d in OFFSETS_PX] for k in BOOK_2_10_1}


def table_2_10_2(trials: int) -> dict[float, list[float]]:
    rng = np.random.default_rng(1)
    return {a: [stereo_3d_error_mm(1e-4, d, a, trials, rng) for d in OFFSETS_PX] for a in BOOK_2_10_2}


def test_table_2_10_1_centre_offset_error_without_noise() -> None:
    """Table 2.10.1: exact at the true centre, then growing linearly with the offset, less with k = 1e-4.

    Checked: below 1e-8 mm at Delta C = 0 (book 4.95e-11, machine precision); each offset's error within a
    factor 2 of the book's (the poses differ); linear growth (22.6 px gives 4x the 5.6 px error, within 20 %);
    k = 0 and 1e-8 equal to 3 digits; k = 1e-4 5-25 % below k = 0 (book: 14 %).
    """
    ours = table_2_10_1()
    for k, book in BOOK_2_10_1.items():
        assert ours[k][0] < 1e-8
        for mine, theirs in zip(ours[k][1:], book[1:], strict=True):
            assert 0.5 < mine / theirs < 2.0, (k, ours[k], book)
        assert 3.2 < ours[k][3] / ours[k][1] < 4.8
    np.testing.assert_allclose(ours[1e-8][1:], ours[0.0][1:], rtol=1e-3)
    assert all(0.75 < a / b < 0.95 for a, b in zip(ours[1e-4][1:], ours[0.0][1:], strict=True))


def test_table_2_10_2_centre_offset_error_with_noise() -> None:
    """Table 2.10.2 (k = 1e-4): image noise adds error even at the true centre (the book's conclusion 4).

    Checked, 30 Monte Carlo trials: each entry within a factor 2 of the book's; at Delta C = 0 the error is
    linear in the noise (0.1 px gives 7-13x the 0.01 px error), which confirms erratum E21 (the printed
    1.30e-11 at 0.1 px is 1.30e-2); at 0.01 px the centre offset dominates from 11.3 px on (within 30 % of the
    noise-free error of Table 2.10.1).
    """
    ours = table_2_10_2(30)
    for a, book in BOOK_2_10_2.items():
        for mine, theirs in zip(ours[a], book, strict=True):
            assert 0.5 < mine / theirs < 2.0, (a, ours[a], book)
    assert 7 < ours[0.1][0] / ours[0.01][0] < 13
    noise_free = table_2_10_1()[1e-4]
    assert all(abs(ours[0.01][i] / noise_free[i] - 1) < 0.3 for i in (2, 3))


# --- §X.B: mu from rail moves ---------------------------------------------------------------------------------

RAIL = np.array([np.sin(np.radians(10)), 0.0, np.cos(np.radians(10))])
MU_POINTS = board_points(10, 0.005)
MU_POSES = [look_pose(np.radians(30), axis, 0.15, MU_POINTS.mean(axis=0))
            for axis in ([0, 1, 0], [1, 0.2, 0], [1, 1, 0])]


def mu_estimate(offset_px: float, noise_px: float, trials: int, rng: np.random.Generator) -> float:
    """Mean mu by the single-camera rail method (3 placements, s = 20 mm) at an offset image centre."""
    camera = BookCamera(FX, MU_SIM * FX, *CENTRE, k_per_px2(1e-4))
    centre = (CENTRE[0] + offset_px, CENTRE[1] + offset_px)
    mus = []
    for _ in range(trials):
        pairs = []
        for T in MU_POSES:
            a, b = camera.project(T, MU_POINTS), camera.project(T, MU_POINTS + 0.02 * RAIL)
            seen = np.all((a >= 0) & (a < SIZE), axis=1) & np.all((b >= 0) & (b < SIZE), axis=1)
            pairs.append((MU_POINTS[seen], a[seen] + rng.uniform(-noise_px, noise_px, a[seen].shape),
                          b[seen] + rng.uniform(-noise_px, noise_px, b[seen].shape)))
        mus.append(estimate_mu(pairs, 0.02, centres_px=[centre]).mu[0])
    return float(np.mean(mus))


def table_2_10_3(trials: int) -> dict[float, list[float]]:
    rng = np.random.default_rng(2)
    return {a: [mu_estimate(d, a, trials, rng) for d in OFFSETS_PX] for a in BOOK_2_10_3}


def test_table_2_10_3_mu_is_stable_to_three_decimals() -> None:
    """Table 2.10.3: mu insensitive to centre offsets up to 22.6 px and to 0.01-0.1 px noise (3 decimals).

    Checked, 8 trials per entry: every mean within 1e-3 of the true mu (the book's entries lie within 3e-4 of
    1.28627), and the noise-free estimate at the true centre exact.
    """
    assert abs(mu_estimate(0, 0.0, 1, np.random.default_rng(0)) - MU_SIM) < 1e-10
    for row in table_2_10_3(8).values():
        assert all(abs(m - MU_SIM) < 1e-3 for m in row), row


# --- §X.C: Tsai and fast RAC, one camera at two placements -----------------------------------------------------

_J2, _I2 = np.mgrid[0:4, 0:6]
RAC_POINTS = np.c_[_I2.ravel() * 0.01, _J2.ravel() * 0.01, np.zeros(24)]  # the 10 mm dot grid in a 40x50 FOV
RAC_TEST = np.zeros(24, dtype=bool)
RAC_TEST[[0, 4, 5, 12, 17, 19, 20, 23]] = True  # 8 test points off the fast method's axes; 16 calibrate
RAC_POSES = [look_pose(np.radians(a), [0, 1, 0], 0.15, RAC_POINTS.mean(axis=0)) for a in (30, -30)]


def two_view_errors_mm(method: str, plane_offset_m: float, trials: int,
                       rng: np.random.Generator) -> tuple[float, ...]:
    """Mean and max |error| per axis (x, y, z; mm) of the test points, each view calibrated on its own.

    The test points lie on the calibration plane or on the board moved `plane_offset_m` along its normal.
    """
    camera = BookCamera(FX, MU_EXP * FX, *CENTRE, 7e-8)
    test = RAC_POINTS[RAC_TEST] + [0, 0, plane_offset_m]
    errors = []
    for _ in range(trials):
        views: list[BookCalibration] = []
        pixels = []
        for T in RAC_POSES:
            uv = camera.project(T, RAC_POINTS) + rng.uniform(-0.1, 0.1, (24, 2))
            P, q = RAC_POINTS[~RAC_TEST], uv[~RAC_TEST]
            views.append(calibrate_tsai(P, q, SIZE, mu=MU_EXP, centre_px=CENTRE, refine=False) if method == "tsai"
                         else calibrate_fast_rac(P, q, SIZE, mu=MU_EXP, centre_px=CENTRE))
            pixels.append(camera.project(T, test) + rng.uniform(-0.1, 0.1, (len(test), 2)))
        errors.append(np.abs(triangulate(views, pixels) - test))
    e = np.concatenate(errors) * 1e3
    return (*e.mean(axis=0), *np.max(e.reshape(trials, len(test), 3), axis=1).mean(axis=0))


def test_tables_2_10_4_and_2_10_5_tsai_and_fast_rac() -> None:
    """Tables 2.10.4-2.10.5 come from real images (CCD1200 cameras, a CMM rail); we reproduce the setup in
    simulation: 16 calibration and 8 test points of the 10 mm grid, two placements at +-30 deg, 150 mm, 0.2 px
    peak-to-peak noise, and test points on the calibration plane and on a plane 20 mm behind it.

    Checked (the book's conclusions, L1475-1479): Tsai's in-plane mean x and y errors within a factor 2 of the
    book's (about 1/10000 of the 40-50 mm field of view); z the worst axis; fast RAC worse than Tsai in every mean;
    the off-plane errors above the in-plane ones. Max columns are the mean over trials of the per-trial max.
    """
    rng = np.random.default_rng(3)
    in_plane = {m: two_view_errors_mm(m, 0.0, 40, rng) for m in BOOK_2_10_4}
    off_plane = {m: two_view_errors_mm(m, 0.02, 40, rng) for m in BOOK_2_10_5}
    tsai = in_plane["tsai"]
    for axis in (0, 1):
        assert 0.5 < tsai[axis] / BOOK_2_10_4["tsai"][axis] < 2.0, tsai
        assert tsai[axis] < 45.0 / 5000
    for errors in (*in_plane.values(), *off_plane.values()):
        assert errors[2] > max(errors[0], errors[1])
    for table in (in_plane, off_plane):
        assert all(f > t for f, t in zip(table["fast-rac"][:3], table["tsai"][:3], strict=True))
    assert all(o > i for o, i in zip(off_plane["tsai"][:3], in_plane["tsai"][:3], strict=True))


def calibration_times_s(n_points: int, repeats: int) -> tuple[float, float]:
    """Median time (s) of one Tsai and one fast-RAC calibration (closed forms, no refinement) of n points."""
    camera = BookCamera(FX, MU_EXP * FX, *CENTRE, 7e-8)
    side = int(np.ceil(np.sqrt(n_points)))
    P = board_points(side, 0.05 / side)[:n_points]
    uv = camera.project(look_pose(np.radians(30), [0, 1, 0], 0.15, P.mean(axis=0)), P)
    times = {}
    for method in ("tsai", "fast-rac"):
        samples = []
        for _ in range(repeats):
            start = time.perf_counter()
            if method == "tsai":
                calibrate_tsai(P, uv, SIZE, mu=MU_EXP, centre_px=CENTRE, refine=False)
            else:
                calibrate_fast_rac(P, uv, SIZE, mu=MU_EXP, centre_px=CENTRE)
            samples.append(time.perf_counter() - start)
        times[method] = float(np.median(samples))
    return times["tsai"], times["fast-rac"]


# Table 2.10.6 (CPU seconds on an IBM-AT) is not asserted here: timings on a shared two-core test machine are
# not reliable, and with numpy both closed forms are dominated by per-call overhead rather than the solves whose
# count the book compares. The bench prints our ratio beside the book's (0.18-0.22).


# --- §X.D: near-parallel configuration, Tables 2.10.7-2.10.8 ---------------------------------------------------

_J3, _I3 = np.mgrid[0:3, 0:4]
NEAR_POINTS = np.c_[_I3.ravel() * 0.01, _J3.ravel() * 0.01, np.zeros(12)]  # 8 identification + 4 verification
NEAR_VERIFY = np.isin(np.arange(12), [1, 4, 7, 10])


def near_parallel_study(row: tuple[float, ...], noise_px: float, trials: int,
                        rng: np.random.Generator) -> tuple[Array, Array]:
    """The §V closed form (no refinement, as the book) on one Table 2.10.7 pose with 8 points.

    Returns:
        (trials, 7) estimates (alpha, beta, gamma, tx, ty, tz in mm, k in 1e-8) and (4,) verification residuals
        (mean |x|, mean |y|, mean per-trial max |x|, max |y|) in pixels.
    """
    a, b, g, tx, ty, tz, k = row
    camera = BookCamera(FX, MU_EXP * FX, *CENTRE, k * 1e-8)
    T = make_pose(rotation_zyx(a, b, g), np.array([tx, ty, tz]) * 1e-3)
    estimates, residuals = [], []
    for _ in range(trials):
        uv = camera.project(T, NEAR_POINTS) + rng.uniform(-noise_px, noise_px, (12, 2))
        fit = calibrate_perpendicular(NEAR_POINTS[~NEAR_VERIFY], uv[~NEAR_VERIFY], SIZE, fx_px=FX,
                                      fy_px=MU_EXP * FX, centre_px=CENTRE, refine=False)
        estimates.append([*zyx_euler_from_matrix(fit.T_camera_board[:3, :3]), *(fit.T_camera_board[:3, 3] * 1e3),
                          fit.camera.k_per_px2 * 1e8])
        residuals.append(np.abs(uv[NEAR_VERIFY] - fit.camera.project(fit.T_camera_board, NEAR_POINTS[NEAR_VERIFY])))
    r = np.array(residuals)
    return np.array(estimates), np.array([*r.mean(axis=(0, 1)), *r.max(axis=1).mean(axis=0)])


def test_tables_2_10_7_and_2_10_8_near_parallel() -> None:
    """Tables 2.10.7-2.10.8 are the §V method on real images; we take Table 2.10.7's five poses as the truth
    and simulate the experiment (8 identification and 4 verification dots, 10 mm pitch, 110 mm) with the
    book's 0.2 px centroid accuracy, here uniform in [-0.2, 0.2] px (the video synchronisation error of up to
    0.5 px cannot be modelled from the text).

    Checked: the closed form's bias (no noise) is small beside Table 2.10.7's precision (alpha, gamma within
    3 mrad, beta within 10 %, tz within 0.1 mm); its noise-free verification residual stays under 0.2 px mean,
    so the book's 0.12-0.33 px means are mostly image noise; with the noise our mean residuals fall in
    0.08-0.35 px, the book's range widened by the unknown synchronisation error.
    """
    rng = np.random.default_rng(7)
    for row, book in zip(TABLE_2_10_7, BOOK_2_10_8, strict=True):
        estimate, clean = near_parallel_study(row, 0.0, 1, rng)
        e = estimate[0]
        assert abs(e[0] - row[0]) < 3e-3 and abs(e[1] - row[1]) < 0.1 * row[1] and abs(e[2] - row[2]) < 3e-3
        assert abs(e[5] - row[5]) < 0.1
        assert clean[0] < 0.2 and clean[1] < 0.2
        _, noisy = near_parallel_study(row, 0.2, 30, rng)
        assert 0.08 < noisy[0] < 0.35 and 0.08 < noisy[1] < 0.35, (noisy, book)
