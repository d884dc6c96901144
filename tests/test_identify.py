"""Identification: analytic Jacobians, the book's error-model formulas, ranks, noise-free recovery,
statistical honesty of the covariance, outliers, verification and bad input (book chapters 5, 13)."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest

from calib import se3
from calib.cell import load_cell
from calib.cli import main
from calib.errors import CalibrationError
from calib.identify import (
    Cancelled,
    ConvergenceError,
    MeasurementNoise,
    Observations,
    calibrate_cell,
    cross_validate,
    error_versus_pose_count,
    identify,
    observability,
    observations_from_cell,
    pose_error_stats,
    pose_jacobian,
    pose_jacobian_central,
    residual_jacobian,
    spectrum_measures,
    verify,
)
from calib.models import KinematicModel, convert, cpc_from_model, model_from_dict, numerical_rank, robots
from calib.models._cpc import cpc_rotation
from calib.sim import noise_preset, simulate, write_simulated_cell
from tests.helpers import assert_close, random_dh_model, random_qs

ALL_CONVENTIONS = ("dh", "hayati", "cpc", "mcpc", "urdf")


@pytest.mark.parametrize("convention", ALL_CONVENTIONS)
@pytest.mark.parametrize("structure", ["RRRRRR", "RRPR"])
def test_analytic_jacobian_equals_central_differences(convention: str, structure: str) -> None:
    # Relative 1e-6: central differences with a 1e-6 step are accurate to about 1e-10 here; any formula
    # error shows at 1e-2 or worse. BASE and TOOL columns are included.
    rng = np.random.default_rng(len(structure) + ALL_CONVENTIONS.index(convention))
    model = convert(random_dh_model(structure, rng), convention)
    p = model.normalized(model.nominal + rng.normal(scale=0.02, size=model.n_params))
    qs = random_qs(model, 8, rng)
    Ja, Jf = pose_jacobian(model, p, qs), pose_jacobian_central(model, p, qs)
    scale = np.abs(Jf).max()
    assert np.abs(Ja - Jf).max() <= 1e-6 * scale


def test_residual_jacobian_is_exact_away_from_zero_residual() -> None:
    # The residual log(R_pred R_meas^T) needs the SO(3) left-Jacobian inverse when residuals are large.
    rng = np.random.default_rng(2)
    model = robots.puma560_cpc_nominal()
    qs = random_qs(model, 5, rng)
    T_meas = model.fk(model.normalized(model.nominal + rng.normal(scale=0.05, size=model.n_params)), qs)
    obs = Observations("pose", tuple("abcde"), qs, T_meas=T_meas)
    noise = MeasurementNoise(1e-3, 1e-2, True)
    from calib.identify import residuals

    J = residual_jacobian(model, model.nominal, obs, noise)
    h = 1e-6
    for k in (0, 10, 30, 45):
        dp = np.zeros(model.n_params)
        dp[k] = h
        fd = (residuals(model, model.nominal + dp, obs, noise)
              - residuals(model, model.nominal - dp, obs, noise)) / (2 * h)
        assert np.abs(J[:, :, k] - fd).max() <= 1e-6 * max(1.0, np.abs(fd).max())


def test_dh_link_twists_are_the_corrected_book_formulas() -> None:
    # Book eqs. 5.5.1-5.5.5 (corrected, notes ch05-06 A8): delta_i = k2 dtheta + k3 dalpha,
    # d_i = k1 dtheta + k2 dd + k3 da, with k1 = (0, a cos(alpha), -a sin(alpha)), k2 = (0, sin, cos), k3 = e_x.
    model = robots.puma560_dh()
    K = model.shape_twists(model.nominal)
    for i in range(1, 6):
        theta, d, a, alpha = model.nominal[6 + 4 * (i - 1): 10 + 4 * (i - 1)]
        k1 = np.array([0.0, a * np.cos(alpha), -a * np.sin(alpha)])
        k2 = np.array([0.0, np.sin(alpha), np.cos(alpha)])
        k3 = np.array([1.0, 0.0, 0.0])
        cols = K[i][:, 6 + 4 * (i - 1): 10 + 4 * (i - 1)]  # columns theta, d, a, alpha; rows [d; delta]
        assert_close(cols[:, 0], np.concatenate([k1, k2]), atol=1e-14)
        assert_close(cols[:, 1], np.concatenate([k2, np.zeros(3)]), atol=1e-14)
        assert_close(cols[:, 2], np.concatenate([k3, np.zeros(3)]), atol=1e-14)
        assert_close(cols[:, 3], np.concatenate([np.zeros(3), k3]), atol=1e-14)
        del theta, d


def test_cpc_link_twists_match_the_corrected_km_table() -> None:
    # Notes ch05-06 A9: with b_h eliminated (db_h = -(b_j db_j + b_k db_k)/b_h), the rotational error per
    # independent component is km_{j,h}; at beta = 0 the table's closed forms hold, including the
    # corrected y/x entry [-1, -by/bx, -(1 - bz)/bx] (the printed +by/bx is wrong).
    b = np.array([0.3, -0.2, 0.9])
    b /= np.linalg.norm(b)
    bx, by, bz = b
    w = 1 / (1 + bz)
    table = {("x", "z"): [-bx * by * w / bz, (1 - by * by * w) / bz, by * w],
             ("y", "z"): [-1 - by * by * w / bz, bx * by * w / bz, -bx * w],
             ("x", "y"): [bx / by, 1, (1 - bz) / by],
             ("z", "y"): [bz / by + by * w, -bx * w, bx * bz * w / by],
             ("y", "x"): [-1, -by / bx, -(1 - bz) / bx],
             ("z", "x"): [by * w, -bz / bx - bx * w, -by * bz * w / bx]}
    R = cpc_rotation(b)
    comps = {"x": 0, "y": 1, "z": 2}
    for (j, h), expected in table.items():
        # The constrained derivative, numerically: move b_j, let b_h follow to keep |b| = 1.
        eps = 1e-7
        bp = b.copy()
        bp[comps[j]] += eps
        bp[comps[h]] -= b[comps[j]] / b[comps[h]] * eps
        W = R.T @ (cpc_rotation(bp) - R) / eps
        km = np.array([W[2, 1], W[0, 2], W[1, 0]])
        assert_close(km, expected, atol=1e-6, what=f"km {j}/{h}")


def test_mcpc_link_twists_are_the_book_formulas() -> None:
    # Book eqs. 5.7.1-5.7.4: k_alpha = Ry(-beta) e_x, k_beta = e_y for links; d = delta x l + dl.
    model = robots.puma560_mcpc()
    p = model.nominal.copy()
    p[6:12] = [0.3, -0.2, 0.0, 0.1, 0.2, 0.0]
    K = model.shape_twists(p)[1]
    beta, l = p[7], p[9:12]
    k_alpha = se3.rot_y(-beta)[:3, :3] @ [1.0, 0, 0]
    assert_close(K[3:, 6], k_alpha, atol=1e-14)
    assert_close(K[:3, 6], np.cross(k_alpha, l), atol=1e-14)
    assert_close(K[3:, 7], [0, 1.0, 0], atol=1e-14)
    assert_close(K[:3, 7], np.cross([0, 1.0, 0], l), atol=1e-14)


def _rank(model: KinematicModel, names: list[str] | None, qs: np.ndarray, *, position_only: bool = False) -> int:
    J = pose_jacobian(model, model.nominal, qs)
    J = J[:, :3] if position_only else J
    cols = [model.index(n) for n in names] if names is not None else np.flatnonzero(model.independent_mask())
    return numerical_rank(J.reshape(-1, model.n_params)[:, cols])


def test_puma_ranks_of_the_notes() -> None:
    # Notes ch05-06 E2.7/E2.8: CPC full pose 30, position-only with the tool on axis 6: 25; the book's
    # 28-parameter D-H error model (4 per link, BASE and TOOL included, section 5.V) has rank 27 with its
    # null vector along dd_2 - dd_3, and 23 from positions.
    qs = random_qs(robots.puma560_cpc_nominal(), 25, np.random.default_rng(4))
    cpc = robots.puma560_cpc_nominal()
    assert _rank(cpc, None, qs) == 30
    assert _rank(cpc, None, qs, position_only=True) == 25
    dh = robots.puma560_dh()
    # The book's D-H BASE is a D-H factor from a world frame not along joint 1 (else base.theta and
    # link1.theta coincide): tilt it (beta = b = 0 keeps the six-parameter form a D-H factor).
    p = dh.nominal.copy()
    p[0:6] = [0.2, 0.1, 0.3, 0.0, 0.1, 0.0]
    dh = dh.with_nominal(p)
    four = ["base.theta", "base.d", "base.a", "base.alpha"]
    four += [f"link{i}.{f}" for i in range(1, 6) for f in ("theta", "d", "a", "alpha")]
    four += ["tool.theta", "tool.d", "tool.a", "tool.alpha"]
    assert len(four) == 28
    assert _rank(dh, four, qs) == 27
    assert _rank(dh, four, qs, position_only=True) == 23
    J = pose_jacobian(dh, dh.nominal, qs).reshape(-1, dh.n_params)[:, [dh.index(n) for n in four]]
    null = np.linalg.svd(J)[2][-1]
    top = sorted(np.argsort(-np.abs(null))[:2])
    assert [four[i] for i in top] == ["link2.d", "link3.d"]
    assert null[top[0]] == pytest.approx(-null[top[1]], rel=1e-6)


def test_intelledex_ranks() -> None:
    # Book section 13.4: with base + tool only, 11 parameters are identifiable: reproduced. For all
    # parameters the book reports 14 from its SVD, for a frame layout (Fig. 13.4.2) the text does not
    # contain and a bracketed set (Table 13.4.2) that names only 13; the complete MCPC model of Table
    # 13.4.1 has the full 4R + 2P + 6 = 16, which the rank test confirms (notes ch12-13, T2: a mismatch
    # here is a modelling difference, not a bug).
    model = robots.intelledex_scara()
    qs = random_qs(model, 30, np.random.default_rng(1))
    base_tool = [n for n in model.param_names if n.startswith(("base.", "tool."))]
    assert _rank(model, base_tool, qs) == 11
    assert _rank(model, None, qs) == 16


def _truth_chain_error(cell_truth: dict, result: object) -> float:
    """Max difference between the identified and the true robot as canonical CPC parameters, in the
    truth's world frame (canonical CPC is unique, so this compares any convention exactly)."""
    T_wc = np.asarray(cell_truth["T_world_cell"])
    T_tm = np.asarray(cell_truth["T_tool_marker"])
    model = result.model  # type: ignore[attr-defined]
    p = model.with_base_tool(result.params, se3.inverse(result.W @ T_wc), se3.inverse(T_tm))  # type: ignore[attr-defined]
    truth = model_from_dict(cell_truth["robot_model"])
    return float(np.abs(cpc_from_model(model, p).nominal - cpc_from_model(truth).nominal).max())


@pytest.fixture(scope="module")
def puma_book_cell(tmp_path_factory: pytest.TempPathFactory) -> Path:
    sim = simulate("puma560", n_calibration=15, n_verification=5, n_candidates=0, noise=noise_preset("none"),
                   rng=np.random.default_rng(3), errors="book")
    out = tmp_path_factory.mktemp("puma") / "cell"
    write_simulated_cell(sim, out)
    return out


def test_puma_cpc_table_6_6_1_to_6_6_2_noise_free(puma_book_cell: Path) -> None:
    # The book reports convergence in 3-4 iterations (line 6341); here at most 5 Jacobian evaluations
    # (the last confirms the step is below tolerance), and the parameters of Table 6.6.2 to 1e-9.
    cell = load_cell(puma_book_cell)
    model = convert(cell.robot_model(), "cpc")
    res = identify(model, observations_from_cell(cell, "calibration"), noise=MeasurementNoise(1e-6, 1e-6, True))
    assert res.convergence.iterations <= 5
    assert res.selection.n_free == 30
    assert _truth_chain_error(cell.truth, res) < 1e-9
    # Directly in CPC: mapped to the truth's world frame and canonicalised, the vector is Table 6.6.2.
    v = verify(res, observations_from_cell(cell, "verification")).summary()
    assert v["position_max_m"] < 1e-9 and v["orientation_max_rad"] < 1e-9


@pytest.mark.parametrize("convention", ["mcpc", "hayati", "urdf"])
@pytest.mark.parametrize("robot_key", ["puma560", "ur10"])
def test_noise_free_recovery_in_other_conventions(robot_key: str, convention: str, tmp_path: Path) -> None:
    sim = simulate(robot_key, n_calibration=15, n_verification=5, n_candidates=0, noise=noise_preset("none"),
                   rng=np.random.default_rng(11), seed=11)
    write_simulated_cell(sim, tmp_path / "c")
    cell = load_cell(tmp_path / "c")
    model = convert(cell.robot_model(), convention)
    res = identify(model, observations_from_cell(cell, "calibration"), noise=MeasurementNoise(1e-6, 1e-6, True))
    assert res.convergence.iterations <= 8
    assert _truth_chain_error(cell.truth, res) < 1e-9
    v = verify(res, observations_from_cell(cell, "verification")).summary()
    assert v["position_max_m"] < 1e-9 and v["orientation_max_rad"] < 1e-9


def test_position_only_and_points_recover_the_truth(tmp_path: Path) -> None:
    sim = simulate("puma560", n_calibration=20, n_verification=4, n_candidates=0, noise=noise_preset("none"),
                   rng=np.random.default_rng(5), kind="position")
    write_simulated_cell(sim, tmp_path / "p")
    cell = load_cell(tmp_path / "p")
    model = convert(cell.robot_model(), "cpc")
    res = identify(model, observations_from_cell(cell, "calibration"), noise=MeasurementNoise(1e-6, 1e-6, True))
    # Theorem 5.4.3: without orientation the tool's 3 rotation parameters are unobservable (27 remain).
    assert res.selection.n_free == 27
    v = verify(res, observations_from_cell(cell, "verification")).summary()
    assert v["position_max_m"] < 1e-9
    # Three known points on the tool per pose: the full pose is observable again.
    truth = model_from_dict(cell.truth["model"])
    pts = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.04, 0.02]])
    rows = cell.indices("calibration")
    T = truth.fk(None, cell.q[rows])
    meas = np.einsum("nij,kj->nki", T[:, :3, :3], pts) + T[:, None, :3, 3]
    obs = Observations("points", tuple(cell.ids[i] for i in rows), cell.q[rows], points_tool=pts, points_meas=meas)
    res = identify(model, obs, noise=MeasurementNoise(1e-6, 1e-6, True))
    assert res.selection.n_free == 30
    qv = cell.q[cell.indices("verification")]
    assert np.abs(res.predict(qv) - truth.fk(None, qv)).max() < 1e-9


def test_covariance_is_honest_monte_carlo() -> None:
    # 200 seeded trials, Type II noise, 30 poses, the 30 CPC parameters of the PUMA: the normalised
    # estimation error squared e^T C^-1 e must average within 15% of 30 (its standard error over 200
    # trials is about 1.8%, so a correct covariance passes with a wide margin and a wrong one fails).
    rng = np.random.default_rng(2026)
    truth = robots.puma560_cpc_actual()
    model = robots.puma560_cpc_nominal()
    noise_model = noise_preset("II")
    noise = MeasurementNoise(noise_model.position_std_m, noise_model.orientation_std_rad, True)
    qs = random_qs(model, 30, rng)
    T_true = truth.fk(None, qs)
    ids = tuple(f"r{i}" for i in range(30))
    free_truth = None
    nees = []
    for _ in range(200):
        obs = Observations("pose", ids, qs, T_meas=noise_model.apply_to_poses(T_true, rng))
        # Start near the truth, in a fixed parameterisation (held parameters at the canonical zeros).
        res = identify(model, obs, noise=noise, start=truth.nominal + 1e-4 * model.independent_mask())
        if free_truth is None:
            free_truth = truth.nominal[res.selection.free]
        e = res.params[res.selection.free] - free_truth
        nees.append(float(e @ np.linalg.solve(res.covariance, e)))
    assert res.selection.n_free == 30
    assert abs(np.mean(nees) / 30 - 1.0) < 0.15, np.mean(nees)


def test_outliers_are_reported_by_id_and_robust_loss_resists_them(tmp_path: Path) -> None:
    sim = simulate("puma560", n_calibration=30, n_verification=5, n_candidates=0, noise=noise_preset("II"),
                   rng=np.random.default_rng(8))
    write_simulated_cell(sim, tmp_path / "c")
    cell = load_cell(tmp_path / "c")
    model = convert(cell.robot_model(), "cpc")
    from calib.identify import noise_from_cell

    noise = noise_from_cell(cell)
    obs = observations_from_cell(cell, "calibration")
    T = obs.T_meas.copy()
    T[7, :3, 3] += [0.004, -0.003, 0.002]  # a 5 mm blunder in one row
    bad = Observations("pose", obs.ids, obs.qs, T_meas=T)
    res = identify(model, bad, noise=noise)
    assert [o.id for o in res.outliers] == [obs.ids[7]]
    ver = observations_from_cell(cell, "verification")
    plain = verify(res, ver).summary()["position_rms_m"]
    robust = verify(identify(model, bad, noise=noise, loss="soft_l1"), ver).summary()["position_rms_m"]
    clean = verify(identify(model, obs, noise=noise), ver).summary()["position_rms_m"]
    assert robust < plain and robust < 1.5 * clean


def test_observability_measures() -> None:
    # Notes ch12-13 T3: cond(kJ) = cond(J), O1(kJ) = k O1(J), cond(I) = 1, and the spectrum
    # {1e2, 1e1, 1, 1e-1, 1e-2} has the O1 of the identity with the same rows.
    rng = np.random.default_rng(0)
    J = rng.normal(size=(40, 6))
    a, b = observability(J, list("abcdef"), scaling="none"), observability(3 * J, list("abcdef"), scaling="none")
    assert b.cond == pytest.approx(a.cond) and pytest.approx(3 * a.O1) == b.O1
    assert observability(np.eye(5), list("abcde"), scaling="none").cond == pytest.approx(1.0)
    m = spectrum_measures([1e2, 1e1, 1.0, 1e-1, 1e-2], 5)
    assert m["O1"] == pytest.approx(spectrum_measures([1.0] * 5, 5)["O1"])
    assert m["O2"] == pytest.approx(1e-4) and m["O3"] == pytest.approx(1e-2) and m["O4"] == pytest.approx(1e-6)
    assert m["O5"] == pytest.approx(1 / (1e-2 + 1e-1 + 1 + 10 + 100))
    assert np.linalg.cond(J.T @ J) == pytest.approx(np.linalg.cond(J) ** 2, rel=1e-6)
    deficient = observability(np.column_stack([J[:, :3], J[:, 0] - J[:, 1]]), ["p", "q", "r", "s"], scaling="unit")
    assert deficient.rank == 3 and deficient.cond == float("inf") and deficient.O1 == 0.0
    assert deficient.unobservable == ["s - 0.577 p + 0.577 q"] or "s" in deficient.unobservable[0]


def test_dh_identification_names_the_dependent_pair(tmp_path: Path) -> None:
    sim = simulate("puma560-dh", n_calibration=15, n_verification=0, n_candidates=0, noise=noise_preset("I"),
                   rng=np.random.default_rng(1))
    write_simulated_cell(sim, tmp_path / "c")
    cell = load_cell(tmp_path / "c")
    res = identify(convert(cell.robot_model(), "dh"), observations_from_cell(cell, "calibration"))
    held = res.selection.removed
    assert "link3.d" in held and "parallel" in held["link3.d"] and "link2.d" in held["link3.d"]


def test_bad_input_gives_clear_errors() -> None:
    model = robots.puma560_cpc_nominal()
    rng = np.random.default_rng(0)
    qs = random_qs(model, 4, rng)
    T = model.fk(None, qs)
    with pytest.raises(CalibrationError, match=r"too few measurements: 4 rows give 24 equations for 30 parameters"):
        identify(model, Observations("pose", tuple("abcd"), qs, T_meas=T))
    qs9 = random_qs(model, 9, rng)
    with pytest.raises(CalibrationError, match=r"27 equations for 30 parameters \(3m > t needs m >= 11\)"):
        identify(model, Observations("position", tuple("abcdefghi"), qs9, p_meas=model.fk(None, qs9)[:, :3, 3]))
    same = np.repeat(qs[:1], 12, axis=0)
    with pytest.raises(CalibrationError, match="identical"):
        identify(model, Observations("pose", tuple(map(str, range(12))), same, T_meas=model.fk(None, same)))
    nan = T.copy()
    nan[1, 0, 3] = np.nan
    with pytest.raises(CalibrationError, match="rows b contain NaN"):
        Observations("pose", tuple("abcd"), qs, T_meas=nan)
    far = qs.copy()
    far[2, 1] = 4.0
    with pytest.raises(CalibrationError, match=r"row c: joint q2 = 4 rad is outside its limits"):
        identify(model, Observations("pose", tuple("abcd"), far, T_meas=T))
    with pytest.raises(CalibrationError, match="unknown parameters"):
        identify(model, Observations("pose", tuple(map(str, range(12))), random_qs(model, 12, rng),
                                     T_meas=np.tile(np.eye(4), (12, 1, 1))), subset="link9.zz")


def test_non_convergence_and_cancellation_are_errors(puma_book_cell: Path) -> None:
    cell = load_cell(puma_book_cell)
    model = convert(cell.robot_model(), "cpc")
    obs = observations_from_cell(cell, "calibration")
    with pytest.raises(ConvergenceError, match="did not converge in 1 iterations.*smaller parameter subset"):
        identify(model, obs, max_iterations=1)
    stop = threading.Event()
    stop.set()
    with pytest.raises(Cancelled):
        identify(model, obs, cancel=stop)
    seen = []
    identify(model, obs, progress=seen.append)
    assert [p.iteration for p in seen] == list(range(1, len(seen) + 1)) and seen[-1].cost < seen[0].cost


def test_cross_validation_and_pose_count_study(tmp_path: Path) -> None:
    sim = simulate("puma560", n_calibration=16, n_verification=6, n_candidates=0, noise=noise_preset("II"),
                   rng=np.random.default_rng(4))
    write_simulated_cell(sim, tmp_path / "c")
    cell = load_cell(tmp_path / "c")
    model = convert(cell.robot_model(), "cpc")
    cal = observations_from_cell(cell, "calibration")
    cv = cross_validate(model, cal, subset="complete", rng=np.random.default_rng(0), folds=4)
    assert cv.folds == 4 and cv.held_out.n == 16 and cv.n_parameters == 30
    # Held-out error exceeds in-sample error: the fit has seen its own rows.
    assert cv.held_out.summary()["position_rms_m"] > cv.in_sample_position_rms_m
    rows = error_versus_pose_count(model, cal, observations_from_cell(cell, "verification"), counts=[6, 10, 16],
                                   repeats=3, rng=np.random.default_rng(1))
    assert [r["n_poses"] for r in rows] == [6, 10, 16]
    assert rows[-1]["position_mean_m"] < rows[0]["position_mean_m"]


def test_identify_cli_writes_the_result_and_records_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cell_dir = tmp_path / "cell"
    assert main(["simulate", "--robot", "puma560", "--poses", "20", "--verify", "6", "--candidates", "0",
                 "--seed", "3", "--out", str(cell_dir)]) == 0
    out = tmp_path / "result.json"
    urdf = tmp_path / "calibrated.urdf"
    rc = main(["identify", str(cell_dir), "--model", "cpc", "--params", "complete", "--out", str(out),
               "--export-urdf", str(urdf), "--cross-validation", "never"])
    assert rc == 0
    r = json.loads(out.read_text())
    for key in ("model", "converged", "iterations", "observability", "parameters", "calibration", "verification"):
        assert key in r
    assert {"rank", "n_parameters", "cond", "O1"} <= set(r["observability"])
    assert {"name", "unit", "nominal", "identified", "std"} <= set(r["parameters"][0])
    for side in ("before", "after"):
        assert {"position_rms_m", "position_max_m", "orientation_rms_rad", "orientation_max_rad"} <= \
            set(r["verification"][side])
    assert r["verification"]["after"]["position_rms_m"] < r["verification"]["before"]["position_rms_m"]
    assert json.loads((cell_dir / "cell.json").read_text())["latest_identification"] == "identification.json"
    assert json.loads((cell_dir / "identification.json").read_text())["iterations"] == r["iterations"]
    load_cell(cell_dir)  # the recorded cell still loads
    # The exported URDF reproduces the identified model in yourdfpy.
    import yourdfpy

    u = yourdfpy.URDF.load(str(urdf), load_meshes=False)
    cell = load_cell(cell_dir)
    run = calibrate_cell(cell, convention="cpc", cross_validation="never")
    q = cell.q[cell.indices("verification")][0]
    u.update_cfg(dict(zip(cell.joint_names, q, strict=True)))
    assert np.abs(u.get_transform("tool0", "world") - run.after.predict(q[None])[0]).max() < 1e-9
    assert "verification after" in capsys.readouterr().out
    assert main(["identify", str(tmp_path / "nope"), "--out", str(out)]) == 2


def test_identify_cli_refuses_a_missing_base_link_and_runs_the_pose_study(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cell_dir = tmp_path / "cell"
    assert main(["simulate", "--robot", "puma560", "--poses", "14", "--verify", "4", "--candidates", "0",
                 "--seed", "2", "--noise", "II", "--out", str(cell_dir)]) == 0
    out = tmp_path / "r.json"
    assert main(["identify", str(cell_dir), "--out", str(out), "--cross-validation", "never", "--pose-study",
                 "--no-record"]) == 0
    study = json.loads(out.read_text())["pose_study"]
    assert study[0]["n_poses"] == 6 and study[-1]["n_poses"] == 14
    assert study[-1]["position_mean_m"] < study[0]["position_mean_m"]
    config = json.loads((cell_dir / "cell.json").read_text())
    config["robot"]["base_link"] = "no_such_link"
    (cell_dir / "cell.json").write_text(json.dumps(config))
    capsys.readouterr()
    assert main(["identify", str(cell_dir), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no_such_link" in err and "Traceback" not in err


def test_points_cells_round_trip_and_identify(tmp_path: Path) -> None:
    # A cell of kind "points": three known points per pose, each measured; noise-free, the truth is recovered.
    sim = simulate("puma560", n_calibration=12, n_verification=4, n_candidates=2, noise=noise_preset("none"),
                   rng=np.random.default_rng(21), kind="points")
    write_simulated_cell(sim, tmp_path / "c", length_unit="mm")
    cell = load_cell(tmp_path / "c")
    assert cell.kind == "points" and cell.points is not None and cell.points.shape == (18, 3, 3)
    assert_close(cell.points[:16], sim.points_measured[:16], atol=1e-12)
    assert np.isnan(cell.points[16:]).all()
    res = identify(convert(cell.robot_model(), "cpc"), observations_from_cell(cell, "calibration"),
                   noise=MeasurementNoise(1e-6, 1e-6, True))
    assert res.selection.n_free == 30
    assert _truth_chain_error(cell.truth, res) < 1e-9
    config = json.loads((tmp_path / "c" / "cell.json").read_text())
    del config["measurement"]["points"]
    (tmp_path / "c" / "cell.json").write_text(json.dumps(config))
    with pytest.raises(CalibrationError, match=r"cell.json: a points cell needs .*measurement.*points"):
        load_cell(tmp_path / "c")


def test_frames_from_points_recover_the_measured_frames() -> None:
    """A points measurement of three or more points off one line fixes the measured frame exactly."""
    from calib.identify import frames_from_points
    from calib.sim import DEFAULT_TOOL_POINTS

    sim = simulate("puma560", n_calibration=6, n_verification=0, n_candidates=2, noise=noise_preset("none"),
                   rng=np.random.default_rng(4), kind="points")
    assert sim.points_measured is not None
    frames = frames_from_points(DEFAULT_TOOL_POINTS, sim.points_measured)
    assert frames is not None
    T_true = sim.T_world_cell @ sim.model.fk(sim.true_params, sim.q[:6]) @ sim.T_tool_marker
    assert np.abs(frames[:6] - T_true).max() < 1e-12  # noise-free: the fit is exact up to round-off
    assert np.isnan(frames[6:]).all()  # candidates have no points
    line = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.3, 0, 0]])
    assert frames_from_points(line, sim.points_measured[:, :3]) is None
    assert frames_from_points(DEFAULT_TOOL_POINTS[:2], sim.points_measured[:, :2]) is None


def test_in_sample_and_held_out_errors_measure_the_same_thing_on_points_cells() -> None:
    """A points cell's in-sample RMS is the error verification reports (per-row error of the points'
    centroid), so that in-sample and held-out figures compare: verifying on the calibration rows
    themselves reproduces the in-sample figure."""
    sim = simulate("puma560", n_calibration=30, n_verification=0, n_candidates=0, noise=noise_preset("III"),
                   rng=np.random.default_rng(22), kind="points")
    assert sim.points_measured is not None and sim.tool_points is not None
    obs = Observations("points", sim.ids, sim.q, points_tool=sim.tool_points, points_meas=sim.points_measured)
    res = identify(robots.puma560_cpc_nominal(), obs, noise=MeasurementNoise(1e-4, 1e-6, True))
    stats = pose_error_stats(obs, res.predict(obs.qs))
    assert res.calibration_rms[0] == pytest.approx(stats.summary()["position_rms_m"], rel=1e-12)
    assert np.isnan(res.calibration_rms[1])


def test_whitened_jacobian_before_measuring_is_the_pose_jacobian_over_the_noise() -> None:
    """At zero residual the rotation correction is the identity: the planning Jacobian is the pose Jacobian
    with position rows over the position noise and rotation rows over the orientation noise."""
    from calib.identify import pose_jacobian, whitened_jacobian

    model = robots.puma560_cpc_nominal()
    qs = random_qs(model, 7, np.random.default_rng(3))
    noise = MeasurementNoise(2e-4, 5e-4, True)
    J = pose_jacobian(model, model.nominal, qs)
    W = whitened_jacobian(model, model.nominal, qs, "pose", noise)
    assert_close(W[:, :3], J[:, :3] / 2e-4, rtol=1e-12, atol=1e-9)
    assert_close(W[:, 3:], J[:, 3:] / 5e-4, rtol=1e-12, atol=1e-9)
    assert_close(whitened_jacobian(model, model.nominal, qs, "position", noise), W[:, :3], rtol=1e-12, atol=1e-9)
    with pytest.raises(CalibrationError, match="points"):
        whitened_jacobian(model, model.nominal, qs, "image", noise)
