"""Hand/eye (book ch. 8), base + tool (ch. 10): every method on noise-free data, the book's equations, the
weighted refinement under noise against its predicted covariance and OpenCV, degenerate and inverted poses
refused, the pose-list CSV and the CLI."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from calib import se3
from calib.errors import CellError
from calib.handeye import (
    METHODS,
    SETUPS,
    DegenerateMotionError,
    HandEyeData,
    Noise,
    ab_from_setup,
    book_linear_axyb,
    calibrate_hand_eye,
    check_poses,
    opencv_hand_eye,
    pair_by_id,
    read_pose_csv,
    relative_motions,
    result_to_json,
    solve_method,
    transform_distance,
    write_pose_csv,
)
from calib.handeye._axxb import rotation_from_gibbs
from calib.handeye._axyb import cramer_rao_bound, refine_axyb, residual_jacobian
from calib.handeye._data import covariances_of_b
from calib.handeye._simulate import noisy_camera, noisy_table_8_5_1, random_hand_eye, table_8_5_1_covariances

ALL_SETUPS = list(SETUPS)


def _sim(setup: str, n: int = 10, seed: int = 0, **kw):  # noqa: ANN202
    return random_hand_eye(np.random.default_rng(seed), setup, n, **kw)


@pytest.mark.parametrize("setup", ALL_SETUPS)
def test_noise_free_every_method_recovers_both_unknowns(setup: str) -> None:
    # Exact data: every method must be exact to rounding (1e-9 m and rad leaves room for conditioning).
    for seed in range(3):
        sim = _sim(setup, n=6 + 2 * seed, seed=seed)
        result = calibrate_hand_eye(sim.data, setup, compare_all=True)
        assert {a.method for a in result.methods} == set(METHODS)
        for a in result.methods:
            assert a.X is not None and a.Y is not None, a.error
            assert np.abs(a.X - sim.X).max() < 1e-9, a.method
            assert np.abs(a.Y - sim.Y).max() < 1e-9, a.method
        assert np.abs(result.residuals).max() < 1e-9


def test_opencv_conventions_differ_by_setup() -> None:
    # The one conversion: eye-to-hand passes base2gripper. Passing gripper2base there is OpenCV's classic
    # silent mistake: a well-defined, wrong answer.
    sim = _sim("eye-to-hand", seed=4)
    X, Y = opencv_hand_eye(sim.data, "eye-to-hand", "park")
    assert np.abs(Y - sim.Y).max() < 1e-9 and np.abs(X - sim.X).max() < 1e-9
    R_g = [T[:3, :3] for T in sim.data.Ts_base_flange]
    t_g = [T[:3, 3:4] for T in sim.data.Ts_base_flange]
    R_c = [T[:3, :3] for T in sim.data.Ts_camera_target]
    t_c = [T[:3, 3:4] for T in sim.data.Ts_camera_target]
    R, t = cv2.calibrateHandEye(R_g, t_g, R_c, t_c, method=cv2.CALIB_HAND_EYE_PARK)
    assert np.linalg.norm(t.ravel() - sim.Y[:3, 3]) > 0.05 or np.abs(R - sim.Y[:3, :3]).max() > 0.05


def test_book_equations_at_the_truth() -> None:
    rng = np.random.default_rng(1)
    sim = _sim("eye-in-hand", seed=1)
    m = relative_motions(*ab_from_setup(sim.data, "eye-in-hand"))
    R_X = sim.X[:3, :3]
    k, omega = se3.rotation_log(R_X) / np.linalg.norm(se3.rotation_log(R_X)), np.linalg.norm(se3.rotation_log(R_X))
    z = np.tan(omega / 2) * k
    # (8.3.12): Omega(k_A + k_B) z = k_B - k_A, and the Gibbs vector gives R_X back (8.3.19-20).
    assert np.abs(se3.skew(m.axis_a + m.axis_b) @ z - (m.axis_b - m.axis_a)).max() < 1e-12
    assert np.abs(rotation_from_gibbs(z) - R_X).max() < 1e-12
    # Lemma 8.3.2: A and B = X^-1 A X turn by the same angle.
    assert np.abs(m.angle_a - m.angle_b).max() < 1e-12
    # E8-3 / E6: det(I - Omega(g)) = 1 + |g|^2, not 1 + g3^2.
    g = rng.normal(size=3)
    assert np.linalg.det(np.eye(3) - se3.skew(g)) == pytest.approx(1 + g @ g, rel=1e-12)


def test_axyb_jacobian_matches_finite_differences() -> None:
    sim = _sim("eye-to-hand", seed=2)
    A, B = ab_from_setup(noisy_camera(sim.data, 1e-3, 5e-3, np.random.default_rng(0)), "eye-to-hand")
    X, Y = sim.X, sim.Y
    _, J = residual_jacobian(A, B, X, Y)
    h = 1e-7

    def moved(k: int, s: float) -> np.ndarray:
        xi = np.zeros(12)
        xi[k] = s
        T = [X, Y][k // 6]
        d = xi[6 * (k // 6):6 * (k // 6) + 6]
        Tn = se3.make_transform(se3.axis_angle_rotation(d[3:] / max(np.linalg.norm(d[3:]), 1e-300),
                                                        np.linalg.norm(d[3:]))[:3, :3] @ T[:3, :3], T[:3, 3] + d[:3])
        Xn, Yn = (Tn, Y) if k < 6 else (X, Tn)
        return se3.pose_error(A @ Xn, Yn @ B)

    numeric = np.stack([(moved(k, h) - moved(k, -h)) / (2 * h) for k in range(12)], axis=-1)
    assert np.abs(numeric - J).max() < 1e-6


def test_base_turned_near_pi_and_large_relative_rotations() -> None:
    # Y at 179 deg puts the book's y0 near 0 (notes P3): the pre-rotation keeps the linear solution exact.
    # Flange rotations of up to 150 deg give quaternions of every sign pattern (notes P1).
    rng = np.random.default_rng(7)
    sim = _sim("eye-to-hand", seed=7, max_angle_deg=150.0)
    Y = se3.axis_angle_rotation(np.array([0.0, 0.6, 0.8]), np.deg2rad(179.0)) @ se3.translation([1.0, 0.2, 0.5])
    C = se3.inverse(Y) @ sim.data.Ts_base_flange @ sim.X
    A, B = ab_from_setup(HandEyeData(sim.data.ids, sim.data.Ts_base_flange, C), "eye-to-hand")
    X_est, Y_est = book_linear_axyb(A, B)
    assert np.abs(X_est - sim.X).max() < 1e-9 and np.abs(Y_est - Y).max() < 1e-9
    del rng


# --- degenerate and inverted poses ---------------------------------------------------------------------


def test_too_few_poses_refused() -> None:
    sim = _sim("eye-in-hand", n=2)
    with pytest.raises(DegenerateMotionError, match="too few poses: 2 given"):
        calibrate_hand_eye(sim.data, "eye-in-hand")


def test_small_rotations_refused_where_tsai_is_silently_wrong() -> None:
    sim = _sim("eye-in-hand", n=6, seed=5, max_angle_deg=0.4)
    R_g = [T[:3, :3] for T in sim.data.Ts_base_flange]
    t_g = [T[:3, 3:4] for T in sim.data.Ts_base_flange]
    R_c = [T[:3, :3] for T in sim.data.Ts_camera_target]
    t_c = [T[:3, 3:4] for T in sim.data.Ts_camera_target]
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        R, t = cv2.calibrateHandEye(R_g, t_g, R_c, t_c, method=cv2.CALIB_HAND_EYE_TSAI)
    finally:
        cv2.utils.logging.setLogLevel(level)
    # OpenCV raises nothing and answers the identity, far from the truth.
    assert transform_distance(se3.make_transform(R, t.ravel()), sim.X)[1] > 0.1
    with pytest.raises(DegenerateMotionError, match="rotation angles too small"):
        calibrate_hand_eye(sim.data, "eye-in-hand")


def test_parallel_axes_refused_naming_what_cannot_be_found() -> None:
    # A SCARA: every flange rotation is about the base z axis.
    rng = np.random.default_rng(3)
    sim = _sim("eye-in-hand", seed=3)
    F = np.array([se3.rot_z(rng.uniform(-1.5, 1.5)) @ se3.translation(rng.uniform(-0.3, 0.3, 3)) @ se3.rot_x(np.pi)
                  for _ in range(8)])
    data = HandEyeData(sim.data.ids[:8], F, se3.inverse(F @ sim.X) @ sim.Y)
    with pytest.raises(DegenerateMotionError, match="axes \\(nearly\\) parallel.*SCARA.*rotation of "
                                                    "T_flange_camera about that axis and its translation along it "
                                                    "cannot be found"):
        calibrate_hand_eye(data, "eye-in-hand")


def test_motion_near_180_degrees_refused_or_left_out() -> None:
    sim = _sim("eye-to-hand", n=6, seed=6)
    F = sim.data.Ts_base_flange.copy()
    F[1] = F[0] @ se3.axis_angle_rotation(np.array([0.0, 0.0, 1.0]), np.deg2rad(179.5))
    data = HandEyeData(sim.data.ids, F, se3.inverse(sim.Y) @ F @ sim.X)
    with pytest.raises(DegenerateMotionError, match="differ by a rotation of 179.5 deg.*leave one of them out"):
        calibrate_hand_eye(data.subset([0, 1, 2]), "eye-to-hand")
    # Among more poses the pair is left out of the motion-based rotation equations: still exact, and said.
    result = calibrate_hand_eye(data, "eye-to-hand", "book-linear")
    assert np.abs(result.X - sim.X).max() < 1e-9
    assert any("179.5 deg" in w and "left out" in w for w in result.degeneracy.warnings)


def test_unpaired_rows_refused() -> None:
    sim = _sim("eye-in-hand", seed=8)
    C = sim.data.Ts_camera_target[[1, 0, *range(2, 10)]]  # two stations' camera poses swapped
    with pytest.raises(DegenerateMotionError, match="do not pair"):
        calibrate_hand_eye(HandEyeData(sim.data.ids, sim.data.Ts_base_flange, C), "eye-in-hand")


def test_zero_camera_translation_refuses_the_position_only_method() -> None:
    # The camera turns about its own centre: p_B = 0 for every motion (Theorem 8.4.2).
    rng = np.random.default_rng(9)
    sim = _sim("eye-in-hand", seed=9)
    axes = rng.normal(size=(8, 3))
    Bs = se3.make_transform(np.array([se3.axis_angle_rotation(k / np.linalg.norm(k), rng.uniform(0.3, 1))[:3, :3]
                                      for k in axes]), np.array([0.1, 0.0, 0.5]))  # T_target_camera
    F = sim.Y @ Bs @ se3.inverse(sim.X)
    data = HandEyeData(sim.data.ids[:8], F, se3.inverse(Bs))
    assert "does not translate" in (check_poses(data, "eye-in-hand").position_only_reason or "")
    with pytest.raises(DegenerateMotionError, match="position-only"):
        calibrate_hand_eye(data, "eye-in-hand", "book-position")
    assert np.abs(calibrate_hand_eye(data, "eye-in-hand").X - sim.X).max() < 1e-9


@pytest.mark.parametrize("setup", ALL_SETUPS)
def test_inverted_poses_detected(setup: str) -> None:
    sim = _sim(setup, seed=10)
    d = noisy_camera(sim.data, 0.2e-3, 0.5e-3, np.random.default_rng(1))
    # Inverting either list is consistent with inverting the other (X and Y swap roles): the message names
    # both and puts first the one whose hand-side unknown lies nearer the flange.
    with pytest.raises(DegenerateMotionError, match="inverted.*likelier: the camera poses"):
        calibrate_hand_eye(HandEyeData(d.ids, d.Ts_base_flange, se3.inverse(d.Ts_camera_target)), setup)
    with pytest.raises(DegenerateMotionError, match="inverted.*likelier: the flange poses"):
        calibrate_hand_eye(HandEyeData(d.ids, se3.inverse(d.Ts_base_flange), d.Ts_camera_target), setup)


def test_wrong_target_size_detected_from_the_translation_scale() -> None:
    sim = _sim("eye-in-hand", seed=17)
    d = noisy_camera(sim.data, 0.2e-3, 0.5e-3, np.random.default_rng(5))
    ok = calibrate_hand_eye(d, "eye-in-hand").degeneracy
    assert ok.camera_translation_scale == pytest.approx(1.0, abs=5 * (ok.camera_translation_scale_std or 0))
    assert not any("target size" in w for w in ok.warnings)
    C = d.Ts_camera_target.copy()
    C[:, :3, 3] *= 25.0 / 23.6  # poses computed with a 25 mm square for a 23.6 mm board
    bad = calibrate_hand_eye(HandEyeData(d.ids, d.Ts_base_flange, C), "eye-in-hand").degeneracy
    assert bad.camera_translation_scale == pytest.approx(25.0 / 23.6, abs=0.01)
    assert any("translations are 1.05" in w and "target size" in w for w in bad.warnings)


# --- noise ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("setup", ALL_SETUPS)
def test_noise_predicted_std_and_the_best_opencv_method(setup: str) -> None:
    # Camera noise 0.2 mm / 0.5 mrad per axis, 16 seeds of 10 stations. The predicted std (noise estimated from
    # the residuals) must match the observed spread within 30 % for the position and rotation of X and of Y.
    # Eye-in-hand the default's median rotation error of X must be 10 % below the best OpenCV method's (the
    # bench measures 0.66 over 30 seeds); eye-to-hand its margin is about 10 % (0.83-0.91 over 30-64 seeds),
    # too close for 16 seeds: the bench (tests/bench/bench_handeye.py) has every level and setup.
    rng = np.random.default_rng(11)
    errors, predicted, opencv = [], [], {}
    for _ in range(16):
        sim = random_hand_eye(rng, setup, 10)
        d = noisy_camera(sim.data, 0.2e-3, 0.5e-3, rng)
        r = calibrate_hand_eye(d, setup, compare_all=True)
        errors.append(np.concatenate([se3.pose_error(r.X, sim.X), se3.pose_error(r.Y, sim.Y)]))
        predicted.append(r.std ** 2)
        for a in r.methods:
            if a.method in ("tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li") and a.X is not None:
                opencv.setdefault(a.method, []).append(transform_distance(a.X, sim.X)[1])
    e, p = np.array(errors), np.array(predicted)
    for block in range(4):
        cols = slice(3 * block, 3 * block + 3)
        ratio = np.sqrt(np.mean(e[:, cols] ** 2) / np.mean(p[:, cols]))
        assert 0.7 < ratio < 1.3, (block, ratio)
    if setup == "eye-in-hand":
        ours = np.median(np.linalg.norm(e[:, 3:6], axis=1))
        best = min(np.median(v) for v in opencv.values())
        assert ours < 0.9 * best, (ours, best)


def test_known_noise_is_not_rescaled() -> None:
    sim = _sim("eye-in-hand", seed=12)
    d = noisy_camera(sim.data, 0.2e-3, 0.5e-3, np.random.default_rng(2))
    known = calibrate_hand_eye(d, "eye-in-hand", noise=Noise(camera_position_m=0.2e-3, camera_orientation_rad=0.5e-3,
                                                            known=True))
    assert known.refined.noise_source == "covariances"
    assert 0.5 < known.refined.sigma0 < 1.5  # the data fit the noise they were made with
    assert np.abs(known.X - sim.X).max() < 5e-3


@pytest.mark.parametrize("kind", ["I", "III"])
def test_table_8_5_1_noise_has_the_stated_covariances(kind: str) -> None:
    # The bench's Cramer-Rao bound and its true-noise refinement rest on these: the empirical covariance of the
    # drawn perturbations [dp; dtheta] of 4000 copies of two poses must match the stated one (sampling error of
    # a variance from 4000 draws: about 2 %; 6 % of the largest entry leaves room).
    sim = _sim("eye-in-hand", n=2, seed=5)
    idx = np.repeat([0, 1], 4000)
    data = sim.data.subset(idx)
    noisy = noisy_table_8_5_1(data, kind, np.random.default_rng(3))
    cov_A, cov_C = table_8_5_1_covariances(data, kind)
    for Ts, Ts0, cov in ((noisy.Ts_base_flange, data.Ts_base_flange, cov_A),
                         (noisy.Ts_camera_target, data.Ts_camera_target, cov_C)):
        xi = se3.pose_error(Ts, Ts0)
        for pose in (0, 1):
            rows = idx == pose
            emp = np.cov(xi[rows].T)
            stated = cov[np.flatnonzero(rows)[0]]
            assert np.abs(emp - stated).max() < 0.06 * np.abs(stated).max(), (kind, pose)


@pytest.mark.parametrize("setup", ALL_SETUPS)
def test_the_refinement_given_the_true_noise_reaches_the_cramer_rao_bound(setup: str) -> None:
    # Gaussian camera and robot noise of known covariance on one geometry, 150 draws: the refinement's errors
    # in the metric of the bound are chi-square with 12 degrees of freedom, so their mean is 12 (its sampling
    # std over 150 draws is 0.4; 1.6 either side is four of those).
    sim = _sim(setup, seed=21)
    rng = np.random.default_rng(4)
    n = sim.data.n
    cov_A = np.tile(np.diag([0.1e-3 ** 2] * 3 + [0.3e-3 ** 2] * 3), (n, 1, 1))
    data = HandEyeData(sim.data.ids, sim.data.Ts_base_flange, sim.data.Ts_camera_target,
                       np.tile(np.diag([0.2e-3 ** 2] * 3 + [0.5e-3 ** 2] * 3), (n, 1, 1)))
    A, B = ab_from_setup(data, setup)
    cov_B = covariances_of_b(data, setup)
    assert cov_B is not None
    bound = cramer_rao_bound(A, B, sim.X, sim.Y, cov_A, cov_B)
    info = np.linalg.inv(bound)
    nees = []
    for _ in range(150):
        xa = np.einsum("nij,nj->ni", np.linalg.cholesky(cov_A), rng.normal(size=(n, 6)))
        xb = np.einsum("nij,nj->ni", np.linalg.cholesky(cov_B), rng.normal(size=(n, 6)))
        An = np.array([_perturbed(T, x) for T, x in zip(A, xa, strict=True)])
        Bn = np.array([_perturbed(T, x) for T, x in zip(B, xb, strict=True)])
        r = refine_axyb(An, Bn, sim.X, sim.Y, cov_A=cov_A, cov_B=cov_B, known=True,
                        b_inverts_camera=setup == "eye-in-hand")
        e = np.concatenate([se3.pose_error(r.X, sim.X), se3.pose_error(r.Y, sim.Y)])
        nees.append(e @ info @ e)
    assert 10.4 < np.mean(nees) < 13.6, np.mean(nees)


def _perturbed(T: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """T perturbed as p' = p + dp, R' = exp(dtheta) R (the convention of the covariances)."""
    from scipy.spatial.transform import Rotation

    return se3.make_transform(Rotation.from_rotvec(xi[3:]).as_matrix() @ T[:3, :3], T[:3, 3] + xi[:3])


# --- files and the command line --------------------------------------------------------------------------


def test_pose_csv_round_trip_and_errors(tmp_path) -> None:  # noqa: ANN001
    sim = _sim("eye-in-hand", seed=13)
    path = tmp_path / "poses.csv"
    write_pose_csv(path, sim.data)
    back = read_pose_csv(path)
    assert back.ids == sim.data.ids
    assert np.abs(back.Ts_base_flange - sim.data.Ts_base_flange).max() < 1e-15
    assert np.abs(back.Ts_camera_target - sim.data.Ts_camera_target).max() < 1e-15
    lines = path.read_text().splitlines()
    (tmp_path / "missing.csv").write_text("\n".join(line.rsplit(",", 1)[0] for line in lines) + "\n")
    with pytest.raises(CellError, match="missing.csv, row 0: missing column\\(s\\) cam_qz"):
        read_pose_csv(tmp_path / "missing.csv")
    (tmp_path / "dup.csv").write_text("\n".join([*lines, lines[1]]) + "\n")
    with pytest.raises(CellError, match="row 11, column 'id': id 'p000' appears twice"):
        read_pose_csv(tmp_path / "dup.csv")
    fields = lines[2].split(",")
    fields[9] = "abc"
    (tmp_path / "bad.csv").write_text("\n".join([lines[0], lines[1], ",".join(fields)]) + "\n")
    with pytest.raises(CellError, match="row 2, column 'cam_y': value 'abc' is not a number"):
        read_pose_csv(tmp_path / "bad.csv")
    fields = lines[1].split(",")
    fields[4] = "2"
    (tmp_path / "quat.csv").write_text("\n".join([lines[0], ",".join(fields)]) + "\n")
    with pytest.raises(CellError, match="row 1, column 'qw': quaternion norm"):
        read_pose_csv(tmp_path / "quat.csv")


def test_pairing_is_by_id_not_by_order() -> None:
    sim = _sim("eye-to-hand", seed=14)
    ids = sim.data.ids
    flange = {i: T for i, T in zip(ids, sim.data.Ts_base_flange, strict=True)}
    camera = {i: T for i, T in reversed(list(zip(ids, sim.data.Ts_camera_target, strict=True)))}
    data = pair_by_id(flange, camera)
    assert np.abs(calibrate_hand_eye(data, "eye-to-hand").X - sim.X).max() < 1e-9
    del camera[ids[3]]
    with pytest.raises(Exception, match="do not pair by id: flange only \\['p003'\\]"):
        pair_by_id(flange, camera)


def test_handeye_json_layout() -> None:
    sim = _sim("eye-to-hand", n=8, seed=15)
    d = noisy_camera(sim.data, 0.2e-3, 0.5e-3, np.random.default_rng(3))
    r = calibrate_hand_eye(d, "eye-to-hand", compare_all=True)
    doc = json.loads(json.dumps(result_to_json(r, d)))
    assert doc["setup"] == "eye-to-hand" and doc["method"] == "refined"
    assert np.array(doc["T_base_camera"]).shape == (4, 4) and np.array(doc["T_flange_target"]).shape == (4, 4)
    assert len(doc["residuals"]["per_pose"]) == 8
    assert len(doc["uncertainty"]["T_base_camera"]["position_std_m"]) == 3
    assert doc["degeneracy"]["ok"] is True
    assert set(doc["methods"]) == set(METHODS)
    assert doc["methods"]["refined"]["distance"]["max_sigma"] == 0.0
    mp = doc["more_poses"]
    assert mp["twice_the_poses_same_spread"]["T_flange_target.position_m"] == pytest.approx(
        mp["now"]["T_flange_target.position_m"] / np.sqrt(2))


def test_cli(tmp_path, capsys) -> None:  # noqa: ANN001
    from calib.cli import main

    sim = _sim("eye-in-hand", n=8, seed=16, max_angle_deg=20.0)
    write_pose_csv(tmp_path / "poses.csv", noisy_camera(sim.data, 0.2e-3, 0.5e-3, np.random.default_rng(4)))
    out = tmp_path / "handeye.json"
    assert main(["handeye", str(tmp_path / "poses.csv"), "--setup", "eye-in-hand", "--method", "all",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "T_flange_camera: t = (" in text and "well posed: 8 poses" in text and "more poses:" in text
    assert "tsai" in text and "shah" in text
    doc = json.loads(out.read_text())
    assert transform_distance(np.array(doc["T_flange_camera"]), sim.X)[0] < 5e-3
    write_pose_csv(tmp_path / "few.csv", sim.data.subset([0, 1]))
    assert main(["handeye", str(tmp_path / "few.csv"), "--setup", "eye-in-hand", "--out", str(out)]) == 2
    assert "too few poses" in capsys.readouterr().err


def test_book_chapter_8_diminishing_returns() -> None:
    # Book ch. 8 section V, remark 6, with the notes' bands (T23): the one-stage error falls about 2.5 times
    # from 3 to 8 motions and only 1.2-1.9 times from 8 to 15 (Type I noise, mean over 30 X; the full study
    # with every method is in the bench).
    from calib.handeye._simulate import noisy_table_8_5_1

    mean = {}
    for motions in (3, 8, 15):
        rng = np.random.default_rng(8)
        errs = []
        for _ in range(30):
            sim = random_hand_eye(rng, "eye-in-hand", motions + 1, max_angle_deg=80.0)
            X, _ = solve_method(noisy_table_8_5_1(sim.data, "I", rng), "eye-in-hand", "book-nonlinear")
            errs.append(transform_distance(X, sim.X)[0])
        mean[motions] = np.mean(errs)
    assert 1.8 < mean[3] / mean[8] < 3.5
    assert 1.2 < mean[8] / mean[15] < 1.9
