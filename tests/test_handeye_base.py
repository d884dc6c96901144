"""Book chapter 9: the base from measured positions (Gibbs, Horn, SVD), the errata guards, degenerate points,
and `robocal base` on a simulated cell."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib import se3
from calib.handeye import HandEyeError
from calib.handeye._base import BASE_METHODS, base_from_points


def _pairs(seed: int, angle: float = 2.0, m: int = 10):  # noqa: ANN202
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    R = se3.axis_angle_rotation(axis / np.linalg.norm(axis), angle)[:3, :3]
    t = rng.uniform(-1, 1, 3)
    u = rng.uniform(-0.8, 0.8, (m, 3))
    return u, u @ R.T + t, R, t, rng.uniform(0.2, 3.0, m)


@pytest.mark.parametrize("method", BASE_METHODS)
def test_noise_free_recovery_with_weights(method: str) -> None:
    # Weights summing to other than m guard erratum E4 (divide by the weight sum); K's order guards E3 (R^T).
    for seed in range(3):
        u, v, R, t, w = _pairs(seed)
        fit = base_from_points(u, v, w, method=method)
        assert np.abs(fit.T[:3, :3] - R).max() < 1e-12 and np.abs(fit.T[:3, 3] - t).max() < 1e-12
    u, v, R, t, _ = _pairs(5, m=3)
    assert np.abs(base_from_points(u, v, method=method).T[:3, :3] - R).max() < 1e-10  # 3 points suffice


def test_noise_matches_the_predicted_covariance() -> None:
    rng = np.random.default_rng(4)
    u, v0, R, t, _ = _pairs(4, m=20)
    errors, covs = [], []
    for _ in range(200):
        fit = base_from_points(u, v0 + rng.normal(0, 1e-4, v0.shape))
        errors.append(se3.pose_error(fit.T, se3.make_transform(R, t)))
        covs.append(fit.covariance)
    e, c = np.array(errors), np.array(covs)
    # The 6-D spread against the mean predicted covariance: NEES near 6 (within 15 % for 200 runs).
    nees = np.mean([x @ np.linalg.solve(C, x) for x, C in zip(e, c, strict=True)])
    assert 6 * 0.85 < nees < 6 * 1.15


def test_degenerate_points_refused() -> None:
    u, v, *_ = _pairs(6)
    with pytest.raises(HandEyeError, match="2 measured points are too few"):
        base_from_points(u[:2], v[:2])
    line = np.outer(np.linspace(0, 1, 6), [1.0, 2.0, 0.5])
    with pytest.raises(HandEyeError, match="lie on one line"):
        base_from_points(line, line + 1.0)
    u, v, *_ = _pairs(7, angle=np.deg2rad(179.0))
    with pytest.raises(HandEyeError, match="Gibbs vector"):
        base_from_points(u, v, method="gibbs")
    assert np.abs(base_from_points(u, v, method="svd").residuals).max() < 1e-12  # the SVD has no such limit


def test_base_cli_on_a_simulated_cell(tmp_path) -> None:  # noqa: ANN001
    from calib.cli import main
    from calib.sim import simulate, write_simulated_cell
    from calib.sim._noise import NoiseModel

    # A perfect robot (no kinematic errors) measured with 0.01 mm noise: the base found from 10 rows predicts
    # the 10 held-out rows to the noise, with the tool point known (chapter 9's assumption).
    sim = simulate("puma560", n_calibration=10, n_verification=10, n_candidates=0, noise=NoiseModel(1e-5, 1e-5),
                   rng=np.random.default_rng(0), kind="position", length_m=0.0, angle_rad=0.0)
    write_simulated_cell(sim, tmp_path / "cell")
    out = tmp_path / "base.json"
    assert main(["base", str(tmp_path / "cell"), "--method", "all", "--tool-xyz",
                 *map(str, sim.T_tool_marker[:3, 3]), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert set(doc["methods"]) == set(BASE_METHODS)
    for entry in doc["methods"].values():
        assert entry["verification"]["max_m"] < 5e-5
    # Without the tool point the fit absorbs what it can and says so in its residuals.
    assert main(["base", str(tmp_path / "cell"), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["methods"]["svd"]["calibration"]["rms_m"] > 1e-3


def test_table_9_5_1_trend() -> None:
    # Book Table 9.5.1's shape on a synthetic PUMA whose kinematics are 0.5 mm / 0.05 deg off nominal and whose
    # positions are measured to 0.01 mm: the held-out mean error falls from 3 to 6 measurements, then stays
    # flat far above the measurement noise (the robot's own errors, not the base, remain; notes T9.7).
    from calib.models.robots import robot
    from calib.sim._simulate import perturb_parameters

    model = robot("puma560-dh").nominal()
    lim = model.joint_limits
    rng = np.random.default_rng(95)
    means = {}
    for m in (3, 6, 10):
        rows = []
        for _ in range(20):
            true = perturb_parameters(model, rng, length_m=0.0005, angle_rad=np.deg2rad(0.05))
            qs = rng.uniform(0.8 * lim[:, 0], 0.8 * lim[:, 1], (m + 50, len(lim)))
            v = model.fk(true, qs)[:, :3, 3] + rng.normal(0, 1e-5, (m + 50, 3))
            u = model.fk(None, qs)[:, :3, 3]
            fit = base_from_points(u[:m], v[:m])
            rows.append(np.linalg.norm(v[m:] - (u[m:] @ fit.T[:3, :3].T + fit.T[:3, 3]), axis=1).mean())
        means[m] = np.median(rows)
    assert means[3] > 1.1 * means[6]
    assert abs(means[10] - means[6]) < 0.2 * means[6] and means[10] > 50 * 1e-5
