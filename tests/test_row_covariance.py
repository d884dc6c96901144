"""Identification whitened by each row's own covariance (a pose cell measured from images gives every pose
its PnP covariance): the parameter covariance stays honest (NEES), the fit beats one shared noise level on
heteroscedastic, correlated noise, and a cell's cov_ columns reach the observations."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from calib import se3
from calib.identify import MeasurementNoise, Observations, identify, observations_from_cell
from calib.identify._observations import covariance_whitening, noise_from_cell
from calib.models import robots
from tests.helpers import random_qs


def _row_covariances(rng: np.random.Generator, n: int) -> np.ndarray:
    """Correlated pose covariances whose size varies 30x between rows (near and far views of a board)."""
    out = np.empty((n, 6, 6))
    for i in range(n):
        scale = np.exp(rng.uniform(np.log(0.03), np.log(1.0)))
        A = np.diag([2e-4, 2e-4, 6e-4, 4e-4, 4e-4, 1.5e-4]) * scale
        Q = Rotation.random(rng=rng).as_matrix()
        B = np.kron(np.eye(2), Q) @ A
        B[:3, 3:] += 0.5 * A[:3, :3] @ rng.normal(size=(3, 3)) * 0.3  # position-rotation correlation
        out[i] = B @ B.T + 1e-14 * np.eye(6)
    return out


def _measure(T: np.ndarray, C: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Poses with noise n ~ N(0, C): p + n_p, exp(n_theta) R (the identification's convention)."""
    n = np.einsum("nij,nj->ni", np.linalg.cholesky(C), rng.normal(size=(len(T), 6)))
    out = np.array(T)
    out[:, :3, 3] += n[:, :3]
    out[:, :3, :3] = Rotation.from_rotvec(n[:, 3:]).as_matrix() @ T[:, :3, :3]
    return out


def test_row_whitening_keeps_the_covariance_honest_and_beats_one_noise_level() -> None:
    rng = np.random.default_rng(17)
    truth, model = robots.puma560_cpc_actual(), robots.puma560_cpc_nominal()
    qs = random_qs(model, 40, rng)
    T_true = truth.fk(None, qs)
    ids = tuple(f"r{i}" for i in range(len(qs)))
    C = _row_covariances(rng, len(qs))
    reference = MeasurementNoise(float(np.sqrt(np.mean(np.trace(C[:, :3, :3], axis1=1, axis2=2)) / 3)),
                                 float(np.sqrt(np.mean(np.trace(C[:, 3:, 3:], axis1=1, axis2=2)) / 3)), given=True)
    W = covariance_whitening(C, reference)
    start = truth.nominal + 1e-4 * model.independent_mask()
    nees, err_white, err_shared, n_free = [], [], [], 0
    for _ in range(40):
        T_meas = _measure(T_true, C, rng)
        white = identify(model, Observations("pose", ids, qs, T_meas=T_meas, whitening=W), noise=reference,
                         start=start)
        shared = identify(model, Observations("pose", ids, qs, T_meas=T_meas), noise=reference, start=start)
        free, n_free = white.selection.free, white.selection.n_free
        e = white.params[free] - truth.nominal[free]
        nees.append(float(e @ np.linalg.solve(white.covariance, e)))
        err_white.append(float(e @ e))
        e2 = shared.params[free] - truth.nominal[free]
        err_shared.append(float(e2 @ e2))
    assert abs(np.mean(nees) / n_free - 1.0) < 0.2, (np.mean(nees), n_free)
    assert np.mean(err_white) < 0.6 * np.mean(err_shared), (np.mean(err_white), np.mean(err_shared))


def test_the_whitening_follows_a_rotation_of_the_frame() -> None:
    rng = np.random.default_rng(3)
    C = _row_covariances(rng, 5)
    W = covariance_whitening(C, MeasurementNoise(1e-4, 1e-3))
    qs = random_qs(robots.puma560_cpc_nominal(), 5, rng)
    T = robots.puma560_cpc_nominal().fk(None, qs)
    obs = Observations("pose", tuple("abcde"), qs, T_meas=T, whitening=W)
    R = se3.make_transform(Rotation.random(rng=np.random.default_rng(4)).as_matrix(), np.zeros(3))
    rotated = obs.rotated(R)
    e = rng.normal(size=(5, 6))
    B = np.kron(np.eye(2), R[:3, :3])
    assert rotated.whitening is not None
    np.testing.assert_allclose(np.einsum("nij,nj->ni", rotated.whitening, e @ B.T),
                               np.einsum("nij,nj->ni", W, e), atol=1e-12)
    # the whitening makes each row's error unit-covariance at the reference noise
    D0inv = np.diag([1e4] * 3 + [1e3] * 3)
    np.testing.assert_allclose(D0inv @ W[0] @ C[0] @ W[0].T @ D0inv, np.eye(6), atol=1e-9)


def test_a_cells_covariances_reach_its_observations(tmp_path: Path) -> None:
    from calib.cell import load_cell

    cell = load_cell(Path(__file__).resolve().parents[1] / "datasets" / "puma560-sim")
    rng = np.random.default_rng(5)
    C = np.full((len(cell), 6, 6), np.nan)
    C[cell.measured] = _row_covariances(rng, int(cell.measured.sum()))
    cell = dataclasses.replace(cell, covariances=C)
    noise = noise_from_cell(cell)
    assert noise.given and 0 < noise.position_m < 1e-3
    obs = observations_from_cell(cell, "calibration")
    rows = cell.indices("calibration")
    assert obs.whitening is not None
    np.testing.assert_allclose(obs.whitening, covariance_whitening(C[rows], noise))
