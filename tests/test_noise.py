"""Noise from the data (variance components), the test of declared noise, the prior on deviations from
nominal (MAP fit), the correlation summary and the wrong-model message (issue 9)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calib.identify import MeasurementNoise, Observations, Prior, identify, residual_jacobian, residuals
from calib.identify._prior import parameter_kinds
from calib.models import robots
from calib.sim import NoiseModel
from tests.helpers import random_qs

# Gaussian noise whose orientation-to-position ratio (0.5 mrad per mm) is twenty times below the
# default start (1 mrad per 0.1 mm): the estimate has to find it.
NOISE = NoiseModel(0.2e-3, 0.1e-3, "gaussian")


def _poses(n: int, rng: np.random.Generator, truth: object = None) -> tuple[object, Observations, np.ndarray]:
    model = robots.puma560_cpc_nominal()
    truth_model = truth or robots.puma560_cpc_actual()
    qs = random_qs(model, n, rng)
    T = truth_model.fk(None, qs)  # type: ignore[attr-defined]
    return model, Observations("pose", tuple(f"r{i}" for i in range(n)), qs, T_meas=NOISE.apply_to_poses(T, rng)), qs


def test_estimated_noise_keeps_the_covariance_honest_monte_carlo() -> None:
    # 120 seeded trials, 30 poses, the 30 CPC parameters of the PUMA, noise not given: each trial
    # estimates the two variance components from its own residuals and whitens with them. The mean NEES
    # e^T C^-1 e must be within 10 % of 30 (its standard error over 120 trials is about 2.4 %; whitening
    # with the default ratio and scaling by the variance factor, as before issue 9, gives about 50). The
    # estimated sigmas must
    # average to the truth within 3 standard errors, and their reported std must match their spread
    # within 25 % (the spread of 120 samples is known to about 7 %).
    # About 4 s on an idle core (120 fits of 3-6 rounds each).
    rng = np.random.default_rng(909)
    truth = robots.puma560_cpc_actual()
    model = robots.puma560_cpc_nominal()
    qs = random_qs(model, 30, rng)
    T_true = truth.fk(None, qs)
    ids = tuple(f"r{i}" for i in range(30))
    nees, sig, sig_std = [], [], []
    free_truth = None
    for _ in range(120):
        obs = Observations("pose", ids, qs, T_meas=NOISE.apply_to_poses(T_true, rng))
        res = identify(model, obs, start=truth.nominal + 1e-4 * model.independent_mask())
        if free_truth is None:
            free_truth = truth.nominal[res.selection.free]
        e = res.params[res.selection.free] - free_truth
        nees.append(float(e @ np.linalg.solve(res.covariance, e)))
        est = res.noise_estimate
        assert est is not None and est.source == "estimated" and est.converged
        sig.append([c.sigma for c in est.components])
        sig_std.append([c.sigma_std for c in est.components])
    assert res.selection.n_free == 30
    assert abs(np.mean(nees) / 30 - 1.0) < 0.10, np.mean(nees)
    sig, sig_std = np.array(sig), np.array(sig_std)
    true_sigma = np.array([NOISE.position_std_m, NOISE.orientation_std_rad])
    assert np.all(np.abs(sig.mean(axis=0) - true_sigma) < 3 * sig.std(axis=0) / np.sqrt(len(sig)))
    assert np.all(np.abs(sig_std.mean(axis=0) / sig.std(axis=0) - 1) < 0.25)


def test_declared_noise_is_tested_against_the_residuals() -> None:
    model, obs, _ = _poses(30, np.random.default_rng(5))
    right = identify(model, obs, noise=MeasurementNoise(NOISE.position_std_m, NOISE.orientation_std_rad, True))
    est = right.noise_estimate
    assert est is not None and est.source == "declared" and est.test is not None
    assert est.test.passed and not est.warnings
    assert est.test.dof == pytest.approx(30 * 6 - 30, rel=1e-9)
    # Position declared 4 times too small, orientation right: one warning, naming the position component
    # and the factor the residuals show.
    wrong = identify(model, obs, noise=MeasurementNoise(NOISE.position_std_m / 4, NOISE.orientation_std_rad, True))
    est = wrong.noise_estimate
    assert est is not None and est.test is not None and not est.test.passed
    pos, ori = est.components
    assert pos.test is not None and not pos.test.passed and ori.test is not None and ori.test.passed
    assert np.sqrt(pos.variance_factor) == pytest.approx(4.0, rel=0.2)
    assert len(est.warnings) == 1 and "position noise is" in est.warnings[0] and "times smaller" in est.warnings[0]
    assert est.warnings[0] in wrong.warnings
    # The declared noise is used as declared: the covariance is not rescaled.
    assert wrong.noise.position_m == NOISE.position_std_m / 4


def test_position_rows_have_one_component_and_noise_free_data_do_not_break_the_estimate() -> None:
    model = robots.puma560_cpc_nominal()
    truth = robots.puma560_cpc_actual()
    rng = np.random.default_rng(8)
    qs = random_qs(model, 20, rng)
    p = NOISE.apply_to_points(truth.fk(None, qs)[:, :3, 3], rng)
    # Started at the truth: from the closed-form start this position-only PUMA fit stops in a local minimum.
    res = identify(model, Observations("position", tuple(f"r{i}" for i in range(20)), qs, p_meas=p),
                   start=truth.nominal)
    assert res.noise_estimate is not None and [c.name for c in res.noise_estimate.components] == ["position"]
    assert res.noise.position_m == pytest.approx(NOISE.position_std_m, rel=0.3)
    # Three pose rows for the 12 BASE and TOOL parameters: too little redundancy to estimate the position
    # component alone, so one factor scales the default ratio (10 mrad per mm), and it says so.
    T3 = NOISE.apply_to_poses(truth.fk(None, qs[:3]), rng)
    few = identify(model, Observations("pose", ("a", "b", "c"), qs[:3], T_meas=T3), subset="base-tool")
    assert few.noise_estimate is not None and few.noise_estimate.source == "pooled"
    assert few.noise.orientation_rad / few.noise.position_m == pytest.approx(10.0, rel=1e-9)
    # Noise-free: the residuals are round-off; the estimate bottoms out at its floor and the truth is recovered.
    T = truth.fk(None, qs)
    exact = identify(model, Observations("pose", tuple(f"r{i}" for i in range(20)), qs, T_meas=T))
    assert np.abs(exact.predict(qs) - T).max() < 1e-9


def test_the_map_fit_is_the_optimum_of_the_augmented_problem() -> None:
    # Not a fixed-point artefact: at the solution the gradient of
    #   |r(p)|^2 + |(p - p_nominal) / sigma_prior|^2
    # vanishes, and the covariance is the inverse of the augmented normal matrix (the posterior).
    model, obs, _ = _poses(12, np.random.default_rng(3))
    noise = MeasurementNoise(NOISE.position_std_m, NOISE.orientation_std_rad, True)
    prior = Prior(1.0)
    res = identify(model, obs, noise=noise, prior=prior)
    free = res.selection.free
    sigma = prior.sigma(model)[free]
    has = np.isfinite(sigma)
    kinds = [parameter_kinds(model)[n] for n in np.array(model.param_names)[free]]
    assert has.any() and [k == "base-tool" for k in kinds] == list(~has)
    aligned = obs.rotated(res.W)
    r = residuals(model, res.params, aligned, noise).reshape(-1)
    J = residual_jacobian(model, res.params, aligned, noise, columns=np.flatnonzero(free)).reshape(r.size, -1)
    dev = (res.params[free] - model.nominal[free])[has] / sigma[has]
    grad = J.T @ r
    grad[has] += dev / sigma[has]
    P = np.diag(np.where(has, 1 / np.where(has, sigma, 1.0) ** 2, 0.0))
    assert np.allclose(res.covariance, np.linalg.inv(J.T @ J + P), rtol=1e-6, atol=0)
    # A Gauss-Newton step from the solution moves no parameter by more than 1e-3 of its std (what is left
    # is the solver's tolerance and CPC's unit-vector normalisation, 2e-4 here).
    step = res.covariance @ grad
    assert np.all(np.abs(step) <= 1e-3 * np.sqrt(np.diag(res.covariance)))
    # A prior this strong holds the robot at nominal: the fit is then the fit of the parameters without one.
    held = identify(model, obs, noise=noise, prior=Prior(1e-7))
    unpriored = [n for n, k in zip(np.array(model.param_names)[free], kinds, strict=True) if k == "base-tool"]
    plain = identify(model, obs, noise=noise, subset=unpriored)
    assert np.abs(held.predict(obs.qs) - plain.predict(obs.qs)).max() < 1e-8


def test_the_posterior_covariance_is_honest_when_the_truth_follows_the_prior() -> None:
    # Truth = nominal + a deviation drawn from the prior (the tolerances), 8 poses only: the MAP estimate's
    # NEES against the posterior covariance averages to the number of parameters (within 10 %, 150 trials).
    rng = np.random.default_rng(77)
    model = robots.puma560_cpc_nominal()
    prior = Prior(1.0)
    sigma = prior.sigma(model)
    qs = random_qs(model, 8, rng)
    ids = tuple(f"r{i}" for i in range(8))
    noise = MeasurementNoise(NOISE.position_std_m, NOISE.orientation_std_rad, True)
    nees = []
    for _ in range(150):
        dev = np.where(np.isfinite(sigma), rng.normal(size=model.n_params) * np.where(np.isfinite(sigma), sigma, 0),
                       rng.normal(scale=0.01, size=model.n_params)) * model.independent_mask()
        p_true = model.normalized(model.nominal + dev)
        obs = Observations("pose", ids, qs, T_meas=NOISE.apply_to_poses(model.fk(p_true, qs), rng))
        res = identify(model, obs, noise=noise, prior=prior, start=p_true)
        e = res.params[res.selection.free] - p_true[res.selection.free]
        nees.append(float(e @ np.linalg.solve(res.covariance, e)))
    t = res.selection.n_free
    assert abs(np.mean(nees) / t - 1.0) < 0.10, (np.mean(nees), t)


def test_correlated_parameters_make_one_summary_line_with_the_groups() -> None:
    # Positions only, 20 rows: many strongly correlated pairs, one warning line, and groups that are
    # exactly the connected components of the |r| > 0.9 pairs.
    rng = np.random.default_rng(8)
    model, truth = robots.puma560_cpc_nominal(), robots.puma560_cpc_actual()
    qs = random_qs(model, 20, rng)
    obs = Observations("position", tuple(f"r{i}" for i in range(20)), qs,
                       p_meas=NOISE.apply_to_points(truth.fk(None, qs)[:, :3, 3], rng))
    res = identify(model, obs, start=truth.nominal)
    lines = [w for w in res.warnings if "strongly correlated" in w]
    assert len(lines) == 1 and len(res.correlation_groups) >= 2
    names = res.free_names
    strong = {(names[a], names[b]) for a in range(len(names)) for b in range(a + 1, len(names))
              if abs(res.correlation[a, b]) > 0.9}
    listed = {(a, b) for g in res.correlation_groups for a, b, _ in g.pairs}
    assert listed == strong
    members = [set(g.parameters) for g in res.correlation_groups]
    assert sum(map(len, members)) == len(set().union(*members))  # disjoint
    for g in res.correlation_groups:
        assert g.hold in g.parameters and f"holding {g.hold}" in lines[0]
        assert "orientation measurements" in g.advice()  # position rows: orientations would separate them


def test_most_rows_flagged_mean_a_wrong_model_in_one_message() -> None:
    # The measurements come from a robot whose link 2 is 20 mm longer, but only BASE and TOOL are
    # identified, with the (right) declared noise: every row disagrees. One message blames the model.
    rng = np.random.default_rng(4)
    model = robots.puma560_cpc_nominal()
    p = model.nominal.copy()
    p[model.index("link2.lx")] += 0.02
    qs = random_qs(model, 15, rng)
    obs = Observations("pose", tuple(f"r{i}" for i in range(15)), qs,
                       T_meas=NOISE.apply_to_poses(model.fk(p, qs), rng))
    res = identify(model, obs, subset="base-tool", noise=MeasurementNoise(NOISE.position_std_m,
                                                                          NOISE.orientation_std_rad, True))
    assert res.outliers == [] and len(res.flagged_rows) > 15 // 2
    assert sum("the model, not the data" in w for w in res.warnings) == 1
    # One blunder among good rows is still reported by row.
    T = model.fk(None, qs)
    T[3, :3, 3] += 0.01
    one = identify(model, Observations("pose", obs.ids, qs, T_meas=NOISE.apply_to_poses(T, rng)), subset="base-tool",
                   noise=MeasurementNoise(NOISE.position_std_m, NOISE.orientation_std_rad, True))
    assert [o.id for o in one.outliers] == ["r3"] and not any("the model, not" in w for w in one.warnings)
    # With the noise estimated, the blunder is still found, and the warning says it inflated the estimate.
    est = identify(model, Observations("pose", obs.ids, qs, T_meas=NOISE.apply_to_poses(T, rng)), subset="base-tool")
    assert [o.id for o in est.outliers] == ["r3"]
    assert sum("outlier row(s) in, which inflate it" in w for w in est.warnings) == 1


def test_calibrate_cell_auto_fits_the_recommended_candidate_and_reports_it(tmp_path: Path) -> None:
    from calib.cell import load_cell
    from calib.identify import calibrate_cell, run_to_json
    from calib.sim import noise_preset, simulate, write_simulated_cell

    sim = simulate("puma560", n_calibration=16, n_verification=4, n_candidates=0, noise=noise_preset("II"),
                   rng=np.random.default_rng(6))
    write_simulated_cell(sim, tmp_path / "c")
    cell = load_cell(tmp_path / "c")
    run = calibrate_cell(cell, subset="auto", folds=4, prior_strengths=(None, 1.0))
    rec = run.recommendation
    assert rec is not None
    assert [cv.label for cv in run.cross_validation] == ["base-tool", "offsets-lengths", "offsets-lengths, prior x1",
                                                         "complete", "complete, prior x1"]
    assert (run.after.selection.subset, run.after.prior and run.after.prior.strength) == \
        (rec["recommended"], rec["recommended_prior_strength"])
    r = run_to_json(run)
    assert r["subset"] == rec["recommended"] and r["cross_validation"]["recommended_label"] == rec["recommended_label"]
    assert all(c["label"] in r["cross_validation"]["note"] for c in r["cross_validation"]["results"])
    # The simulated cell declares its noise: it is used, tested, and passes.
    assert r["noise"]["source"] == "declared" and r["noise"]["test"]["passed"]
    assert {c["name"] for c in r["noise"]["components"]} == {"position", "orientation"}
    with_prior = [p for p in r["parameters"] if "prior_std" in p]
    assert (r["prior"] is None) == (not with_prior)
