"""Accuracy compensation, book chapter 11 (issue 14): the manipulator Jacobian, Newton-Raphson, DLS and
LQR, the weights, pose redefinition, and Tables 11.4.4-11.4.7 reproduced in trend (notes ch09-11 T11.1-
T11.10; ch12-13 T14).

The book's perturbation draw is unknown, so its tables are compared in trend and order of magnitude,
as the notes did: a U[-1, 1] pattern on every D-H link parameter of Table 11.4.1, scaled by Table
11.4.3's bounds (one draw scaled x1, x5, x25), y in world coordinates, one step with the nominal
Jacobian, Q = diag(|p|^-2 I3, I3), gamma = 1e-4 unless stated.
"""

from __future__ import annotations

import numpy as np
import pytest

from calib import se3
from calib.compensate import (
    SolverOptions,
    dls_step,
    flop_counts,
    joint_damping,
    lqr_step,
    manipulator_jacobian,
    newton_step,
    pose_weights,
    redefined_pose,
    smallest_singular_value,
    solve_joints,
)
from calib.errors import CalibrationError
from calib.models import robots
from tests.helpers import assert_close, random_dh_model, random_qs

DEG = np.pi / 180.0
PUMA = robots.puma560_dh()  # Table 10.4.1 = Table 11.4.1
TP1 = np.array([90.0, -90.0, 45.0, -45.0, 45.0, 0.0]) * DEG  # Table 11.4.2
TP2 = np.array([90.0, -90.0, 45.0, 45.0, -0.1, 0.0]) * DEG
#: The D-H link parameters (every row of Table 11.4.1, the flange row included) the book perturbs.
LINK = np.array([n.startswith("link") or n in ("tool.theta", "tool.d", "tool.a", "tool.alpha")
                 for n in PUMA.param_names])


def _model(pattern: np.ndarray, scale: float) -> np.ndarray:
    """Table 11.4.3 model 1 (0.1 deg, 0.4 mm) times `scale` (5: model 2, 25: model 3)."""
    bound = np.where(np.array(PUMA.param_units) == "m", 0.4e-3, 0.1 * DEG) * scale
    return PUMA.nominal + pattern * LINK * bound


def _pattern(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, PUMA.n_params)


def _one_step(p_true: np.ndarray, q0: np.ndarray, *, k_p: float = 1.0, k_o: float = 1.0,
              gammas: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The book's compensation at one task point: y before, y after one LQR step, dq."""
    T0 = PUMA.fk(None, q0)
    y = se3.pose_error(PUMA.fk(p_true, q0), T0)
    J, _ = manipulator_jacobian(PUMA, None, q0)
    Q = pose_weights(np.linalg.norm(T0[:3, 3]), k_p=k_p, k_o=k_o)
    dq = lqr_step(J, y, Q, np.full(6, 1e-4) if gammas is None else gammas)[0]
    return y, se3.pose_error(PUMA.fk(p_true, q0 + dq), T0), dq


def _norms(y: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(y[:3])), float(np.linalg.norm(y[3:]))


# --------------------------------------------------------------------------------------------------
# T11.1 Jacobian, T11.2 LQR = DLS, T11.3 Newton-Raphson, T11.9 weights, T11.10 flops


@pytest.mark.parametrize("name", ["puma-dh", "puma-cpc", "ur10", "scara", "rrp", "random-7R"])
def test_jacobian_matches_central_differences(name: str) -> None:
    """T11.1: the analytic world-frame J (11.4.10-13, every convention's motion axes) equals central
    differences of the pose error; step 1e-6 leaves a truncation error of ~1e-12, so 1e-8."""
    rng = np.random.default_rng(3)
    model = {"puma-dh": PUMA, "puma-cpc": robots.puma560_cpc_nominal(), "ur10": robots.ur10(),
             "scara": robots.intelledex_scara(), "rrp": robots.rrp_arm(),
             "random-7R": random_dh_model("RRRRRRR", rng)}[name]
    qs = random_qs(model, 5, rng)
    if name == "puma-dh":
        qs = np.vstack([qs, TP1, TP2])
    J, T = manipulator_jacobian(model, None, qs)
    assert_close(T, model.fk(None, qs), atol=1e-14, what="tool poses")
    h = 1e-6
    for i in range(model.n_joints):
        e = np.zeros(model.n_joints)
        e[i] = h
        fd = se3.pose_error(model.fk(None, qs + e), model.fk(None, qs - e)) / (2 * h)
        assert_close(J[..., i], fd, atol=1e-8, what=f"{name} column {i}")


@pytest.mark.parametrize("n", [6, 10])
def test_lqr_equals_dls(n: int) -> None:
    """T11.2: the Riccati recursion's u equals the DLS dq with G = diag(gamma) (round-off: 1e-12), and its
    cost y^T P y equals the evaluated cost; a frozen joint (gamma = inf) gets dq = 0 in both."""
    rng = np.random.default_rng(n)
    J, y = rng.normal(size=(4, 6, n)), rng.normal(size=(4, 6))
    Q, G = rng.uniform(0.1, 2.0, (4, 6)), rng.uniform(1e-3, 1.0, (4, n))
    dq = dls_step(J, y, Q, G)
    u, cost = lqr_step(J, y, Q, G)
    assert_close(u, dq, atol=1e-12)
    r = y + np.einsum("bij,bj->bi", J, dq)
    assert_close(cost, np.sum(r * Q * r, axis=1) + np.sum(dq * G * dq, axis=1), atol=1e-12)
    G[:, 2] = np.inf
    dq, (u, _) = dls_step(J, y, Q, G), lqr_step(J, y, Q, G)
    assert np.all(dq[:, 2] == 0.0) and np.all(u[:, 2] == 0.0)
    assert_close(u, dq, atol=1e-12)


def test_dls_tends_to_newton_and_newton_sees_tp2_singular() -> None:
    """T11.3: as G -> 0 with a nonsingular J, DLS -> -J^-1 y; at TP2 (theta5 = -0.1 deg) the weighted
    sigma_min is below the singular threshold (the book's Newton-Raphson breaks down there), at TP1 not."""
    J, T = manipulator_jacobian(PUMA, None, TP1)
    y = np.array([1e-3, -2e-3, 5e-4, 1e-3, 2e-3, -1e-3])
    Q = pose_weights(np.linalg.norm(T[:3, 3]))
    exact = -np.linalg.solve(J, y)
    assert_close(newton_step(J, y), exact, atol=1e-12)
    for g, tol in ((1e-8, 1e-8), (1e-12, 1e-12)):
        assert_close(dls_step(J, y, Q, np.full(6, g)), exact, atol=tol * 10)
    threshold = SolverOptions().singular_sigma
    assert smallest_singular_value(J, Q) > 100 * threshold
    J2, T2 = manipulator_jacobian(PUMA, None, TP2)
    assert smallest_singular_value(J2, pose_weights(np.linalg.norm(T2[:3, 3]))) < threshold
    sol = solve_joints(PUMA, None, PUMA.fk(_model(_pattern(11), 5), TP2), TP2, method="newton")
    assert sol.status[0] == "singular"


def test_weights_put_position_first_and_normalise_joint_travel() -> None:
    """T11.9: Q = diag(k_p/|p|^2 I3, k_o I3) in the order of y = [d; delta] (erratum E22); gamma_k =
    delta_k gamma / travel_k^2 for mixed revolute/prismatic joints; delta_k = inf freezes joint k."""
    assert_close(pose_weights(2.0, k_p=3.0, k_o=0.5), [0.75, 0.75, 0.75, 0.5, 0.5, 0.5])
    travel = np.array([2 * np.pi, 0.2])  # a revolute and a prismatic joint
    assert_close(joint_damping(0.01, travel, [1.0, 4.0]), [0.01 / (2 * np.pi) ** 2, 4 * 0.01 / 0.04])
    J = np.random.default_rng(1).normal(size=(6, 6))
    dq = dls_step(J, np.ones(6), np.ones(6), joint_damping(1e-4, np.full(6, 2.0), [1, 1, np.inf, 1, 1, 1]))
    assert dq[2] == 0.0 and np.abs(dq).max() > 0
    with pytest.raises(CalibrationError, match="k_p"):
        SolverOptions(k_p=0.0, k_o=0.0)


def test_flop_counts() -> None:
    """T11.10: DLS 0.33 n^3 + 0.5 m n^2 and LQR 7 m^2 n flops: about 179 and 1512 for n = m = 6."""
    dls, lqr = flop_counts(6)
    assert round(dls) == 179 and lqr == 1512


# --------------------------------------------------------------------------------------------------
# Tables 11.4.4 - 11.4.7 in trend (T11.4 - T11.6)

#: Our draw (seed 11); its numbers beside the book's, for the closing note.
BOOK_TABLE_11_4_4 = {1: (1.00603, 0.0042093, 0.00056, 0.0000087), 5: (5.02269, 0.0210319, 0.13772, 0.0001994),
                     25: (24.97189, 0.1044624, 3.35304, 0.0049828)}


def test_table_11_4_4_ratios_fall_with_the_model_error() -> None:
    """T11.4: at TP1 every error falls, and the improvement ratio falls with the model size. Book ratios
    (orientation) 483 / 106 / 21, (position) 1796 / 36 / 7.4; ours (seed 11) 1646 / 338 / 70 and 456 / 114
    / 23. Acceptance (the notes'): orientation ratio > 100, > 30, > 5 and strictly decreasing; the before
    errors of the book's order (model 1: 0.3-3 mm, 1-10 mrad, scaling x5 and x25)."""
    pattern = _pattern(11)
    ratios = []
    before1 = None
    for scale, floor in ((1, 100.0), (5, 30.0), (25, 5.0)):
        y, after, _ = _one_step(_model(pattern, scale), TP1)
        (bp, bo), (ap, ao) = _norms(y), _norms(after)
        before1 = before1 or (bp, bo)
        assert bp / before1[0] == pytest.approx(scale, rel=0.01) and bo / before1[1] == pytest.approx(scale, rel=0.01)
        assert ap < bp and ao < bo
        assert bo / ao > floor, (scale, bo / ao)
        ratios.append((bp / ap, bo / ao))
    assert 0.3e-3 < before1[0] < 3e-3 and 1e-3 < before1[1] < 1e-2
    assert ratios[0][1] > ratios[1][1] > ratios[2][1] and ratios[0][0] > ratios[1][0] > ratios[2][0]


def test_table_11_4_5_dropping_a_weight_leaves_that_error_uncompensated() -> None:
    """T11.5 at TP1, model 2, over 20 draws: (k_p, k_o) = (1, 1) improves both; (0, 1) leaves the position
    error of the order of its before value (book 5.00 -> 9.69 mm; ours: after/before median about 1,
    above 1 in a third of the draws) and at least 10 times the (1, 1) one; (1, 0) does the same to the
    orientation (book 0.0210 -> 0.0320 rad). The book's single draw had both grow; the robust trend is
    that the dropped component is not compensated at all."""
    keep = []
    for seed in range(20):
        p = _model(_pattern(seed), 5)
        y, a11, _ = _one_step(p, TP1)
        _, a01, _ = _one_step(p, TP1, k_p=0.0)
        _, a10, _ = _one_step(p, TP1, k_o=0.0)
        (bp, bo), (p11, o11), (p01, _), (_, o10) = _norms(y), _norms(a11), _norms(a01), _norms(a10)
        assert p11 < bp / 10 and o11 < bo / 10
        assert p01 > 10 * p11 and o10 > 10 * o11
        keep.append((p01 / bp, o10 / bo))
    median = np.median(keep, axis=0)
    assert np.all((median > 0.3) & (median < 3.0)), median


def test_tables_11_4_6_and_7_damping_at_the_singular_test_point() -> None:
    """T11.6 at TP2 (theta5 = -0.1 deg), model 2: no damping (case 3) gives |dtheta4|, |dtheta6| of tens of
    degrees, "out of range" (ours 129 deg); the case-1 coefficients with the large r5 = 47.023 keep
    |dtheta5| far below 0.01 deg (book -0.00313, ours 0.0006); a constant 1e-4 (case 2) keeps every
    correction within a few degrees (book 1.02, ours 0.67)."""
    p = _model(_pattern(11), 5)
    case1 = np.array([0.00026, 0.00019, 0.00028, 0.00019, 47.023, 0.00002])
    dq1 = _one_step(p, TP2, gammas=case1)[2] / DEG
    dq2 = _one_step(p, TP2, gammas=np.full(6, 1e-4))[2] / DEG
    dq3 = _one_step(p, TP2, gammas=np.zeros(6))[2] / DEG
    assert abs(dq3[3]) > 20 and abs(dq3[5]) > 20
    assert abs(dq1[4]) < 0.01 and np.abs(dq1).max() < 5
    assert np.abs(dq2).max() < 5


# --------------------------------------------------------------------------------------------------
# Pose redefinition (T11.8, T14)


def _redefine_iterations(p_true: np.ndarray, q0: np.ndarray, steps: int, form: str) -> list[float]:
    """Position error of the robot on the redefined targets, step by step (nominal IK by DLS)."""
    T0 = PUMA.fk(None, q0)[None]
    q, T_cmd = q0[None].copy(), T0.copy()
    out = [float(np.linalg.norm(se3.pose_error(PUMA.fk(p_true, q), T0)[0, :3]))]
    for _ in range(steps):
        E = se3.inverse(T0) @ PUMA.fk(p_true, q)
        T_cmd = redefined_pose(T_cmd, E, form=form)  # type: ignore[arg-type]
        assert_close(se3.check_transform(T_cmd)[0, :3, :3] @ T_cmd[0, :3, :3].T, np.eye(3), atol=1e-12)
        q = solve_joints(PUMA, None, T_cmd, q).q
        out.append(float(np.linalg.norm(se3.pose_error(PUMA.fk(p_true, q), T0)[0, :3])))
    return out


@pytest.mark.parametrize("form", ["exact", "first-order"])
def test_pose_redefinition_iterates_to_the_target(form: str) -> None:
    """T11.8: at TP1 with a model-2 error, iterating reduces the error monotonically and fast (notes: 4.44 mm
    -> 0.080 / 0.0007 / 0.0000 mm; ours from 6.28 mm: exact 0.028 / 0.0005 / 2e-6 mm, first-order 0.109 /
    0.0011 / 6e-6 mm), each step at least 30 times, and reaches the target to 1e-9 m in four."""
    errors = _redefine_iterations(_model(_pattern(11), 5), TP1, 4, form)
    assert errors[0] > 3e-3
    assert errors[1] < errors[0] / 30 and errors[2] < errors[1] / 30 and errors[4] < 1e-9
    assert all(b < a for a, b in zip(errors[:3], errors[1:4], strict=True))


def test_pose_redefinition_residual_is_second_order() -> None:
    """T14: one redefinition step leaves a residual of second order in the parameter error: halving the
    error quarters it (ratio 4 within 5 %)."""
    pattern = _pattern(11)
    for form in ("exact", "first-order"):
        res = [_redefine_iterations(_model(pattern, s), TP1, 1, form)[1] for s in (1.0, 0.5, 0.25)]
        assert res[0] / res[1] == pytest.approx(4.0, rel=0.05) and res[1] / res[2] == pytest.approx(4.0, rel=0.05)


# --------------------------------------------------------------------------------------------------
# The iterated solvers


@pytest.mark.parametrize("method", ["newton", "dls", "lqr"])
def test_solvers_reach_the_exact_inverse_kinematics(method: str) -> None:
    """Noise-free ground truth: from seeds 0.05 rad off, every method recovers the joints that made the
    targets to 1e-8 (the 1e-12 m pose tolerance through the Jacobian's conditioning), for a 6-axis arm
    and, as a minimum-error solution, a redundant 7-axis one (its pose error to 1e-12)."""
    rng = np.random.default_rng(4)
    model = robots.puma560_cpc_nominal()
    lim = model.joint_limits
    q = rng.uniform(0.8 * lim[:, 0], 0.8 * lim[:, 1], (30, 6))
    J, T = manipulator_jacobian(model, None, q)
    q = q[smallest_singular_value(J, pose_weights(np.linalg.norm(T[:, :3, 3], axis=1))) > 1e-2]  # clear of singularity
    assert len(q) > 20
    sol = solve_joints(model, None, model.fk(None, q), q + rng.uniform(-0.05, 0.05, q.shape),
                       method=method)  # type: ignore[arg-type]
    assert np.all(sol.status == "ok")
    assert_close(sol.q, q, atol=1e-8)
    arm7 = random_dh_model("RRRRRRR", rng)
    q7 = random_qs(arm7, 10, rng) * 0.5
    sol7 = solve_joints(arm7, None, arm7.fk(None, q7), q7 + 0.05, method=method)  # type: ignore[arg-type]
    assert np.all(sol7.status == "ok") and sol7.position_error_m.max() < 1e-11


def test_position_only_targets_ignore_the_orientation() -> None:
    """A position-only target is reached whatever orientation its matrix carries; its orientation error is
    reported as 0."""
    model = robots.puma560_cpc_nominal()
    q = np.array([[0.3, -0.5, 0.8, 0.2, 0.6, -0.4]])
    T = model.fk(None, q)
    T[:, :3, :3] = np.eye(3)
    for method in ("newton", "dls", "lqr"):
        sol = solve_joints(model, None, T, q + 0.1, method=method, position_only=[True])  # type: ignore[arg-type]
        assert sol.status[0] == "ok" and sol.position_error_m[0] < 1e-11 and sol.orientation_error_rad[0] == 0.0
