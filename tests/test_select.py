"""Measurement configuration selection (issue 4; book chapter 12, notes ch12-13 section 1, tests T3 to T8).

Tolerances: the t x t path (J^T J, Cholesky, eigenvalues) must equal the SVD path to 1e-9 relative, its
error being about 1e-16 cond^2 for the cond <= 1e3 sets used here; schedule numbers to the 4 decimals
the notes print them with; the Metropolis frequency within 4 binomial standard deviations.
"""

from __future__ import annotations

import functools
import json
import math
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from calib.cli import main as cli_main
from calib.models import DHModel, Joint, robots, urdf_from_model
from calib.select import (
    MEASURES,
    AnnealSettings,
    CandidatePool,
    Feasibility,
    HandCamera,
    IncrementalDesign,
    PinholeCamera,
    SelectionError,
    SelfCollision,
    SwapLogDet,
    ViewLimits,
    anneal,
    apply_filters,
    chain_index,
    detmax,
    draw_proposals,
    estimate_initial_temperature,
    exhaustive_search,
    grid_pool,
    initial_temperature_from_acceptance,
    metropolis_accept,
    necessary_condition,
    pairwise_exchange,
    planning_problem,
    random_search,
    reference_configurations,
    state_space_size,
    subset_costs,
    svd_measures,
    temperature,
    visibility,
)
from calib.select._base import cost_delta, initial_set
from calib.select._collision import load_collision_urdf

DEG = np.pi / 180


def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-300)


@functools.cache
def puma_problem(kind: str = "pose", scaling: str = "unit", g: int = 300):
    m = robots.puma560_cpc_nominal()
    rng = np.random.default_rng(7)
    qs = rng.uniform(m.joint_limits[:, 0], m.joint_limits[:, 1], (g, 6))
    return planning_problem(m, qs, kind=kind, scaling=scaling)


@functools.cache
def arm_2r(n: int = 20, seed: int = 12):
    """The book's 2R study: unknowns l1 and l2 only, position rows (notes 1.10), n random candidates."""
    m = robots.planar_2r()
    rng = np.random.default_rng(seed)
    qs = rng.uniform(m.joint_limits[:, 0], m.joint_limits[:, 1], (n, 2))
    return planning_problem(m, qs, kind="position", subset=["link1.a", "tool.a"], scaling="none")


def cond_2r(theta2: np.ndarray) -> float:
    """The closed form Cond = sqrt((1 + |cbar|) / (1 - |cbar|)), cbar = mean cos theta2 (notes 1.10)."""
    c = abs(float(np.mean(np.cos(theta2))))
    return math.sqrt((1 + c) / (1 - c))


# ------------------------------------------------------------------------------------------------
# T3: the identities of the measures.


def test_t3_measure_identities() -> None:
    rng = np.random.default_rng(1)
    J = rng.standard_normal((30, 5))
    a, b = svd_measures(J, scaling="none"), svd_measures(3.7 * J, scaling="none")
    assert _rel(b.cond, a.cond) < 1e-12  # Cond(kJ) = Cond(J)
    assert _rel(b.O1, 3.7 * a.O1) < 1e-12  # O(kJ) = k O(J)
    assert svd_measures(np.eye(6), scaling="none").cond == pytest.approx(1.0, abs=1e-15)
    # The spectrum {1e2, 1e1, 1, 1e-1, 1e-2} has the O of a 5-column identity with as many rows.
    U, _ = np.linalg.qr(rng.standard_normal((8, 5)))
    V, _ = np.linalg.qr(rng.standard_normal((5, 5)))
    spread = U @ np.diag([1e2, 1e1, 1.0, 1e-1, 1e-2]) @ V.T
    assert _rel(svd_measures(spread, scaling="none").O1, svd_measures(U, scaling="none").O1) < 1e-12
    # kappa_2(J^T J) = Cond(J)^2 (the appendix's condition number of the normal matrix).
    assert _rel(float(np.linalg.cond(J.T @ J)), a.cond**2) < 1e-10
    # O by the log-sum form equals O by det(J^T J)^(1/(2t)) / sqrt(rows), and the Cholesky path's.
    t = J.shape[1]
    det_form = np.linalg.det(J.T @ J) ** (1 / (2 * t)) / math.sqrt(J.shape[0])
    assert _rel(a.O1, det_form) < 1e-12
    assert _rel(a.D, math.log(np.linalg.det(J.T @ J))) < 1e-12


# ------------------------------------------------------------------------------------------------
# T4: the closed-form 2R case.


def test_t4_closed_form_2r_condition_number() -> None:
    P = arm_2r()
    rng = np.random.default_rng(2)
    for _ in range(20):
        S = rng.choice(P.g, size=int(rng.integers(2, 7)), replace=False)
        assert _rel(P.measures(S).cond, cond_2r(P.qs[S, 1])) < 1e-10
    # cbar = 1/sqrt(5): Cond = sqrt((1 + 1/sqrt 5) / (1 - 1/sqrt 5)) = (1 + sqrt 5) / 2 = 1.6180, whose square,
    # kappa_2(J^T J) = (3 + sqrt 5) / 2 = 2.6180, is the book's printed "optimum" for m = 4. (The notes' T4 says
    # cbar = 1/sqrt(5) gives Cond 2.6180: that is Cond^2; Cond = 2.6180 needs cbar = sqrt(5)/3.)
    t2 = math.acos(1 / math.sqrt(5))
    two = planning_problem(robots.planar_2r(), [[50 * DEG, t2], [100 * DEG, t2]], kind="position",
                           subset=["link1.a", "tool.a"], scaling="none")
    assert two.measures([0, 1]).cond == pytest.approx((1 + math.sqrt(5)) / 2, rel=1e-12)
    assert two.measures([0, 1]).cond ** 2 == pytest.approx(2.6180, abs=5e-5)
    t2 = math.acos(math.sqrt(5) / 3)
    two = planning_problem(robots.planar_2r(), [[50 * DEG, t2], [100 * DEG, t2]], kind="position",
                           subset=["link1.a", "tool.a"], scaling="none")
    assert two.measures([0, 1]).cond == pytest.approx((3 + math.sqrt(5)) / 2, rel=1e-12)


def test_t4_searches_never_beat_the_analytic_minimum_on_the_grid() -> None:
    m = robots.planar_2r()
    pool = grid_pool(m, 15 * DEG)  # 7 x 7 over 45..135 degrees; theta2 = 90 degrees gives cbar = 0, Cond = 1
    P = planning_problem(m, pool.qs, kind="position", subset=["link1.a", "tool.a"], scaling="none")
    results = [anneal(P, 4, measure="cond", rng=np.random.default_rng(0), settings=AnnealSettings(G=0.5,
                                                                                                  max_chains=10)),
               pairwise_exchange(P, 4, measure="cond", rng=np.random.default_rng(0)),
               pairwise_exchange(P, 4, measure="cond", rng=np.random.default_rng(0), variant=2),
               random_search(P, 4, measure="cond", rng=np.random.default_rng(0), n_subsets=200)]
    for r in results:
        assert r.value >= 1.0 - 1e-12, r.method
        assert _rel(r.value, cond_2r(P.qs[list(r.members), 1])) < 1e-10
    assert results[0].value == pytest.approx(1.0, abs=1e-9)  # SA reaches it


# ------------------------------------------------------------------------------------------------
# T6, T7, T8: state space, schedule arithmetic, Metropolis.


def test_t6_state_space_of_the_book_example() -> None:
    pool = grid_pool(robots.planar_2r(), 5 * DEG)  # 45..135 degrees in 5-degree steps: 19 values per joint
    assert len(pool) == 19**2
    assert np.allclose(np.unique(pool.qs[:, 0]) / DEG, np.arange(45, 136, 5))
    assert state_space_size(len(pool), 2) == 19**4 == 130321
    assert state_space_size(20, 6, ordered=False) == 38760  # C(20, 6): exhaustive enumeration is feasible


def test_t7_schedule_arithmetic() -> None:
    expected = {0: 0.7213, 1: 0.4551, 2: 0.3607, 3: 0.3107, 5: 0.2569, 10: 0.2012}
    for l, T in expected.items():
        assert temperature(l, 0.5, 1.0) == pytest.approx(T, abs=5e-5)
    assert initial_temperature_from_acceptance(1.0, 0.9) == pytest.approx(4.4814, abs=5e-5)
    assert initial_temperature_from_acceptance(1.0, 0.9) * math.log(2) == pytest.approx(3.1063, abs=5e-5)
    for chi, ratio in ((0.6, 0.6213), (0.8, 1.9576), (0.95, 9.4912), (0.99, 49.4983)):
        assert initial_temperature_from_acceptance(1.0, chi) == pytest.approx(ratio, abs=5e-5)
    for bad in (0.5, 0.3, 1.0):
        with pytest.raises(SelectionError, match=r"chi0 = .* outside \(0.5, 1\)"):
            initial_temperature_from_acceptance(1.0, bad)
    # The general form with measured m1, m2 equals the book's when m1 = m2 and is valid below 0.5 otherwise.
    assert initial_temperature_from_acceptance(1.0, 0.9, m1=50, m2=50) == pytest.approx(4.4814, abs=5e-5)
    assert initial_temperature_from_acceptance(1.0, 0.4, m1=10, m2=90) > 0
    with pytest.raises(SelectionError, match="must lie in"):
        initial_temperature_from_acceptance(1.0, 0.5, m1=60, m2=40)
    L = 16
    ls = [chain_index(k, L) for k in range(5 * L)]
    assert [k for k in range(1, 5 * L) if ls[k] != ls[k - 1]] == [L, 2 * L, 3 * L, 4 * L]


def test_t7_annealing_follows_the_staged_schedule() -> None:
    P = arm_2r()
    r = anneal(P, 4, measure="cond", rng=np.random.default_rng(3), settings=AnnealSettings(G=0.5, max_chains=12))
    chains = [p for p in r.trace if p.stage == "anneal"]
    assert len(chains) == 12
    for l, p in enumerate(chains):
        assert p.temperature == pytest.approx(0.5 / math.log(l + 2))
        assert p.iteration == 16 * (l + 1)  # L = m^2 proposals per temperature
    assert all(p.temperature == 0.0 for p in r.trace if p.stage == "greedy")
    fast = anneal(P, 4, measure="cond", rng=np.random.default_rng(3), settings=AnnealSettings(G=0.5, k_s=50,
                                                                                              max_chains=12))
    slow_T = [p.temperature for p in chains]
    fast_T = [p.temperature for p in fast.trace if p.stage == "anneal"]
    assert all(f <= s for f, s in zip(fast_T[1:], slow_T[1:], strict=False))  # larger k_s cools faster


def test_t7_automatic_initial_temperature_hits_its_acceptance_ratio() -> None:
    P = puma_problem()
    t0 = estimate_initial_temperature(P, 12, measure="O1", rng=np.random.default_rng(4), chi0=0.9, trials=400)
    assert t0.T0 > 0 and pytest.approx(t0.T0 * math.log(2)) == t0.G
    assert t0.m1 + t0.m2 <= 400 and t0.dF_ave > 0
    r = anneal(P, 12, measure="O1", rng=np.random.default_rng(4),
               settings=AnnealSettings(max_chains=1, greedy_patience=1))
    assert r.initial_temperature is not None
    # From random states the first chain accepts roughly chi0 of its proposals (m1 ~ m2 here).
    assert 0.75 < r.trace[0].acceptance <= 1.0


def test_t8_metropolis_rule_is_the_correct_one() -> None:
    rng = np.random.default_rng(5)
    xi = rng.random(200_000)
    for dF, T in ((0.3, 0.5), (1.0, 0.4), (0.05, 0.01)):
        p = math.exp(-dF / T)
        freq = float(np.mean(metropolis_accept(np.full(xi.size, dF), T, xi)))
        assert abs(freq - p) < 4 * math.sqrt(p * (1 - p) / xi.size)  # not 1 - p: the printed rule is inverted
    assert metropolis_accept([-1.0, 0.0], 0.5, [0.999, 0.999]).all()  # downhill and ties pass at T > 0
    assert list(metropolis_accept([-1e-3, 0.0, 1e-3], 0.0, [0.0, 0.0, 0.0])) == [True, False, False]  # T = 0


def _pairwise_by_hand(P, m: int, rng: np.random.Generator,  # noqa: ANN001
                      patience: int) -> tuple[list[int], list[tuple[int, float, float]]]:
    """Pairwise exchange variant 1 written out, one proposal at a time (book 12.III.B): keep a random swap
    only when the cost falls, until `patience` in a row fail; proposals drawn in blocks of m^2 as SA does.
    Returns the members and (iterations, cost, acceptance) after each block."""
    state = IncrementalDesign(P, initial_set(rng, P.g, m), "O1")
    trace, done, rejections = [], 0, 0
    while rejections < patience:
        pos, rank, _ = draw_proposals(rng, m, P.g - m, m * m)
        accepted = tried = 0
        for p, r in zip(pos, rank, strict=True):
            c, A = state.swap_costs([p], [r])
            done, tried = done + 1, tried + 1
            if cost_delta(c[0], state.cost) < 0:
                state.apply_swap(int(p), int(r), A_new=A[0], cost=float(c[0]))
                accepted, rejections = accepted + 1, 0
            else:
                rejections += 1
                if rejections >= patience:
                    break
        trace.append((done, state.cost, accepted / tried))
        state.refresh()
    return state.members, trace


def test_t8_zero_temperature_annealing_is_pairwise_exchange_variant_1() -> None:
    P = puma_problem(g=120)
    members, by_hand = _pairwise_by_hand(P, 8, np.random.default_rng(6), 300)
    pw = pairwise_exchange(P, 8, measure="O1", rng=np.random.default_rng(6), patience=300)
    assert pw.members == tuple(sorted(members)) and pw.method == "pairwise"
    assert [p.iteration for p in pw.trace] == [d for d, _, _ in by_hand]
    for a, (_, cost, acceptance) in zip(pw.trace, by_hand, strict=True):
        assert a.temperature == 0.0 and _rel(a.current, cost) < 1e-9 and a.acceptance == acceptance
    assert pw.stop_reason == "300 proposals in a row without improvement"
    assert all(later.current <= earlier.current + 1e-12 for earlier, later in zip(pw.trace, pw.trace[1:], strict=False))


# ------------------------------------------------------------------------------------------------
# T5: the Table 12.4.1 study.


def test_t5_table_12_4_1_study() -> None:
    P = arm_2r()
    settings = AnnealSettings(G=0.5, max_chains=10)  # the book's G = 0.5, L = m^2, k_s = 1
    for m in (4, 5, 6):
        optimum = exhaustive_search(P, m, measure="cond")
        assert optimum.evaluations == math.comb(20, m)
        sa = [anneal(P, m, measure="cond", rng=np.random.default_rng(s), settings=settings).value for s in range(50)]
        rnd = [random_search(P, m, measure="cond", rng=np.random.default_rng(s), n_subsets=1).value for s in range(50)]
        assert min(sa) >= optimum.value * (1 - 1e-12)  # never better than the exact optimum
        assert np.median(sa) <= 1.02 * optimum.value, (m, np.median(sa), optimum.value)
        assert np.median(sa) < np.median(rnd), (m, np.median(sa), np.median(rnd))


# ------------------------------------------------------------------------------------------------
# The fast path equals the slow one.


@pytest.mark.parametrize("kind", ["pose", "position"])
@pytest.mark.parametrize("scaling", ["none", "unit", "expected"])
def test_incremental_measures_equal_the_svd_path(kind: str, scaling: str) -> None:
    P = puma_problem(kind, scaling)
    rng = np.random.default_rng(8)
    m = 15 if kind == "pose" else 25
    for measure in MEASURES:
        state = IncrementalDesign(P, rng.choice(P.g, size=m, replace=False), measure)
        for _ in range(40):  # rank-6 (rank-3) updates, never recomputed in between
            state.apply_swap(int(rng.integers(m)), int(rng.integers(P.g - m)))
        fast, slow = state.measures(), P.measures(state.members)
        assert slow.cond < 1e3
        for name in MEASURES:
            assert _rel(fast.value(name), slow.value(name)) < 1e-9, (measure, name)
        assert _rel(state.cost, slow.cost(measure)) < 1e-9
        S = np.array([rng.choice(P.g, size=m, replace=False) for _ in range(6)])
        batch = subset_costs(P, measure, S)
        assert all(_rel(c, P.measures(s).cost(measure)) < 1e-9 for c, s in zip(batch, S, strict=True))


@pytest.mark.parametrize("kind", ["pose", "position"])
@pytest.mark.parametrize("scaling", ["none", "unit", "expected"])
def test_determinant_lemma_equals_the_direct_log_det(kind: str, scaling: str) -> None:
    P = puma_problem(kind, scaling)
    rng = np.random.default_rng(11)
    m = 15 if kind == "pose" else 25
    members = rng.choice(P.g, size=m, replace=False).tolist()
    outside = [i for i in range(P.g) if i not in members]
    A = P.gram_of(members).sum(axis=0)
    lemma = SwapLogDet(P, members, A)
    positions = rng.integers(m, size=64)
    incoming = [outside[k] for k in rng.integers(len(outside), size=64)]
    gc = P.gram_cost("D")
    ld, diag = lemma.log_dets(positions, incoming)
    fast = gc.log_det_from_unscaled(ld, diag)
    A_new = A - P.gram_of([members[p] for p in positions]) + P.gram_of(incoming)
    direct = gc.log_det(A_new)
    # Both are log det of the same matrix by different factorisations: round-off of order 1e-16 cond(A).
    assert np.abs(fast - direct).max() < 1e-11
    assert np.allclose(diag, np.diagonal(A_new, axis1=1, axis2=2), rtol=1e-14, atol=0)


def test_determinant_lemma_refuses_a_set_whose_members_are_each_indispensable() -> None:
    P = puma_problem()
    members = list(range(5))  # 5 poses, 30 equations, 30 parameters: removing any member loses rank
    with pytest.raises(np.linalg.LinAlgError, match="direction"):
        SwapLogDet(P, members, P.gram_of(members).sum(axis=0))


@pytest.mark.parametrize("measure", ["O1", "cond"])
def test_batched_sequential_and_svd_annealing_take_the_same_path(measure: str,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    lemma_calls = []
    log_dets = SwapLogDet.log_dets
    monkeypatch.setattr(SwapLogDet, "log_dets", lambda self, p, i: lemma_calls.append(len(i)) or log_dets(self, p, i))
    P = puma_problem(g=150)
    runs = {ev: anneal(P, 10, measure=measure, rng=np.random.default_rng(9),
                       settings=AnnealSettings(max_chains=4, greedy_patience=150, restarts=3, evaluation=ev))
            for ev in ("batched", "sequential", "svd")}
    ref = runs["svd"]
    for r in runs.values():
        assert r.members == ref.members
        assert r.iterations == ref.iterations
        assert [(p.restart, p.iteration, p.stage) for p in r.trace] == [(p.restart, p.iteration, p.stage)
                                                                        for p in ref.trace]
        assert all(_rel(a.current, b.current) < 1e-9 for a, b in zip(r.trace, ref.trace, strict=True))
    # Restarts are independent of their interleaving: restart 0 alone is the same run.
    alone = anneal(P, 10, measure=measure, rng=np.random.default_rng(9),
                   settings=AnnealSettings(max_chains=4, greedy_patience=150))
    assert [p.current for p in alone.trace] == pytest.approx([p.current for p in ref.trace if p.restart == 0],
                                                             rel=1e-9)
    # The batched runs judged some proposals by the determinant lemma (O1: rare acceptance late on).
    assert (sum(lemma_calls) > 0) == (measure == "O1")


# ------------------------------------------------------------------------------------------------
# The other searches.


def test_systematic_exchange_ends_at_a_one_swap_local_optimum() -> None:
    P = puma_problem(g=60)
    r = pairwise_exchange(P, 8, measure="D", rng=np.random.default_rng(10), variant=2)
    members = list(r.members)
    outside = [i for i in range(P.g) if i not in members]
    swaps = np.array([[*members[:k], c, *members[k + 1:]] for k in range(8) for c in outside])
    assert subset_costs(P, "D", swaps).min() >= r.cost - 1e-9 * abs(r.cost)
    assert "no improving swap" in r.stop_reason


def test_detmax_and_random_search() -> None:
    P = puma_problem()
    rng = np.random.default_rng(11)
    d = detmax(P, 12, measure="D", rng=rng)
    assert "converged" in d.stop_reason
    rs = random_search(P, 12, measure="D", rng=np.random.default_rng(11), n_subsets=300)
    assert d.value > rs.value  # the exchange beats 300 random draws on its own criterion
    again = random_search(P, 12, measure="D", rng=np.random.default_rng(11), n_subsets=300)
    assert again.members == rs.members  # seeded


def test_exhaustive_is_the_brute_force_optimum() -> None:
    P = arm_2r(n=9)
    r = exhaustive_search(P, 3, measure="O1")
    import itertools

    best = max(itertools.combinations(range(9), 3), key=lambda S: P.measures(list(S)).O1)
    assert r.members == best
    with pytest.raises(SelectionError, match="too many to enumerate"):
        exhaustive_search(puma_problem(), 12, measure="O1")


def test_progress_and_cancellation() -> None:
    P = puma_problem(g=100)
    seen = []
    stop = threading.Event()

    def progress(point: object) -> None:
        seen.append(point)
        if len(seen) == 2:
            stop.set()

    r = anneal(P, 10, measure="O1", rng=np.random.default_rng(12), progress=progress, cancel=stop)
    assert r.cancelled and r.stop_reason == "cancelled" and len(seen) == 2
    assert {"iteration", "temperature", "current", "best", "acceptance"} <= set(vars(seen[0]))
    assert np.isfinite(r.value)
    r2 = random_search(P, 10, rng=np.random.default_rng(12), n_subsets=10_000, batch=100, cancel=lambda: True)
    assert r2.cancelled and r2.iterations == 100


# ------------------------------------------------------------------------------------------------
# Bad input.


def test_bad_input_m_and_the_necessary_condition() -> None:
    P = puma_problem(g=40)
    with pytest.raises(SelectionError, match="from a pool of 40"):
        anneal(P, 41, rng=np.random.default_rng(0))
    with pytest.raises(SelectionError, match=r"6m > t, so at least 6 configurations"):
        anneal(P, 5, rng=np.random.default_rng(0))  # 30 equations for 30 parameters
    with pytest.raises(SelectionError, match=r"3m > t"):
        necessary_condition(10, 3, 30)
    with pytest.raises(SelectionError, match="unknown measure"):
        random_search(P, 10, measure="O7", rng=np.random.default_rng(0))
    with pytest.raises(SelectionError, match="chi0"):
        anneal(P, 10, rng=np.random.default_rng(0), settings=AnnealSettings(chi0=0.5))


def test_bad_input_pool_that_never_observes_some_parameters() -> None:
    m = robots.puma560_cpc_nominal()
    rng = np.random.default_rng(13)
    qs = rng.uniform(m.joint_limits[:, 0], m.joint_limits[:, 1], (100, 6))
    qs[:, 5] = 0.3  # joint 6 never moves: the tool cannot be told from link 5
    with pytest.raises(SelectionError, match=r"no set of configurations from this pool can observe tool\.") as err:
        planning_problem(m, qs)
    assert "q6" in str(err.value) and "widen the pool" in str(err.value)
    with pytest.raises(SelectionError, match="leave them out"):  # a named list the measurement kind cannot see
        planning_problem(m, rng.uniform(m.joint_limits[:, 0], m.joint_limits[:, 1], (50, 6)), kind="position",
                         subset=["tool.beta", "link2.lx"])


def test_bad_input_pool_emptied_by_the_filters() -> None:
    m = robots.planar_2r()
    pool = grid_pool(m, 15 * DEG)
    cam = PinholeCamera.from_fov((60, 45), 640, 480)
    away = np.eye(4)
    away[:3, 3] = [0, 0, -5.0]  # the board behind every camera pose
    check = HandCamera(np.eye(4), cam, away, (0.2, 0.2), ViewLimits(margin_px=10))
    with pytest.raises(SelectionError, match=r"removed all 49 candidates: hand camera removed 49 of 49 \(") as err:
        apply_filters(pool, m, m.nominal, Feasibility(hand_camera=check))
    assert "behind the camera" in str(err.value) or "outside the image" in str(err.value)
    outside = CandidatePool(("a", "b"), np.array([[0.0, 0.0], [3.0, 3.0]]), "cell")  # both beyond 45..135 degrees
    with pytest.raises(SelectionError, match="joint limits removed 2 of 2"):
        apply_filters(outside, m, m.nominal, Feasibility())


# ------------------------------------------------------------------------------------------------
# Feasibility filters.


def test_visibility_reasons() -> None:
    cam = PinholeCamera.from_fov((60, 45), 640, 480)
    limits = ViewLimits(margin_px=5, max_obliquity_rad=60 * DEG, distance_m=(0.2, 2.0))

    def board(x: float, z: float, tilt_deg: float) -> np.ndarray:
        c, s = math.cos(tilt_deg * DEG), math.sin(tilt_deg * DEG)
        T = np.eye(4)
        T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        T[:3, 3] = [x - 0.05, -0.05, z]
        return T

    boards = np.array([board(0, 1, 0), board(0, 1, 75), board(3, 1, 0), board(0, -1, 0), board(0, 5, 0)])
    masks = visibility(np.broadcast_to(np.eye(4), boards.shape), boards, (0.1, 0.1), cam, limits)
    assert list(masks["visible"]) == [True, False, False, False, False]
    assert masks["too oblique"][1] and masks["outside the image"][2] and masks["behind the camera"][3]
    assert masks["out of the distance range"][4]


def test_self_collision_on_urdf_collision_geometry() -> None:
    joints = tuple(Joint(f"q{i + 1}", "revolute", -2.9, 2.9) for i in range(4))
    arm = DHModel(joints=joints, nominal=np.array([0.0] * 6 + [0, 0, 0.4, 0] * 3 + [0, 0, 0, 0, 0.1, 0]))
    check = SelfCollision.from_urdf(load_collision_urdf(urdf_from_model(arm, name="fold")), arm.joint_names,
                                    reference_qs=reference_configurations(arm))
    assert check is not None and check.pairs == (("link1", "link3"),)
    assert check.skipped["link1-link2"] == "joined by a joint"
    hit, per_pair = check.colliding([[0, 0, 0, 0], [0, 2.8, 2.8, 0], [0, 1.0, 0, 0]])
    assert list(hit) == [False, True, False] and per_pair == {"link1-link3": 1}
    pool = CandidatePool(tuple("abc"), np.array([[0, 0, 0, 0], [0, 2.8, 2.8, 0], [0, 1.0, 0, 0.0]]), "cell")
    kept = apply_filters(pool, arm, arm.nominal, Feasibility(collision=check))
    assert kept.ids == ("a", "c") and kept.steps[-1].removed == 1 and kept.steps[-1].reasons == {"link1-link3": 1}


# ------------------------------------------------------------------------------------------------
# The command line on a simulated cell.


def _simulated(tmp_path: Path, candidates: int = 80) -> Path:
    cell = tmp_path / "cell"
    assert cli_main(["simulate", "--robot", "puma560", "--poses", "0", "--verify", "0", "--candidates",
                     str(candidates), "--seed", "2", "--out", str(cell)]) == 0
    return cell


def test_cli_select_on_a_candidate_only_cell(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from calib.cell import load_cell

    cell = _simulated(tmp_path)
    out, plan = tmp_path / "selection.json", tmp_path / "plan.csv"
    assert cli_main(["select", str(cell), "--measure", "O1", "--method", "sa", "--m", "10", "--verify", "4",
                     "--seed", "3", "--chains", "5", "--out", str(out), "--write-cell", "--plan-csv", str(plan)]) == 0
    text = capsys.readouterr().out
    assert "chosen (10):" in text and "O1 before (a random set of 10)" in text and "after:" in text
    data = json.loads(out.read_text())
    for key in ("method", "measure", "settings", "seed", "chosen_ids", "verification_ids", "before", "after",
                "trace", "filters", "initial_temperature"):
        assert key in data, key
    assert data["after"]["value"] >= data["before"]["value"]
    assert set(data["after"]["measures"]) >= {"O1", "cond", "O3", "O4", "O5", "D"}
    assert not set(data["chosen_ids"]) & set(data["verification_ids"])
    assert {"iteration", "temperature", "current", "best", "acceptance"} <= set(data["trace"][0])
    assert data["trace"][-1]["best"] == pytest.approx(data["after"]["value"], rel=1e-9)
    assert [f["name"] for f in data["filters"]] == ["joint limits", "self-collision", "fixed camera"]
    # The cell reloads; nothing measured was there to move, so the picks are planned in note_plan.
    saved = load_cell(cell)
    plan_col = dict(zip(saved.ids, saved.extra_columns["note_plan"], strict=True))
    assert sorted(i for i, v in plan_col.items() if v == "calibration") == sorted(data["chosen_ids"])
    assert sorted(i for i, v in plan_col.items() if v == "verification") == sorted(data["verification_ids"])
    assert saved.config["latest_selection"] == "selection.json" and (cell / "selection.json").is_file()
    rows = plan.read_text().splitlines()
    assert rows[0] == "order,id,role,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad" and len(rows) == 15
    assert cli_main(["select", str(cell), "--m", "90", "--out", str(out)]) == 2
    assert "cannot choose 90 configurations" in capsys.readouterr().err


def test_write_cell_turns_measured_picks_into_rows_and_keeps_data(tmp_path: Path) -> None:
    import dataclasses

    from calib.cell import load_cell, save_cell
    from calib.select import select_for_cell, write_selection_to_cell

    cell_dir = _simulated(tmp_path, 40)
    cell = load_cell(cell_dir)
    truth = cell.robot_model()  # "measure" every candidate with the nominal robot: the values must survive
    T = truth.fk(None, cell.q)
    from calib import se3

    measured = dataclasses.replace(cell, positions=T[:, :3, 3], quaternions=se3.quat_from_matrix(T))
    cell = save_cell(measured, cell_dir)
    sel = select_for_cell(cell, m=8, n_verify=3, method="detmax", rng=np.random.default_rng(0))
    saved, counts = write_selection_to_cell(cell, sel)
    assert counts == {"calibration": 8, "verification": 3, "planned_calibration": 0, "planned_verification": 0}
    again = load_cell(cell_dir)
    assert sorted(again.ids[i] for i in again.indices("calibration")) == sorted(sel.result.ids)
    assert sorted(again.ids[i] for i in again.indices("verification")) == sorted(sel.verification.ids)
    assert again.quaternions is not None and cell.quaternions is not None
    assert np.array_equal(again.positions, cell.positions) and np.array_equal(again.quaternions, cell.quaternions)
    assert len(again.indices("candidate")) == 40 - 11


def test_cell_planning_inputs_and_the_fixed_camera_filter(tmp_path: Path) -> None:
    from calib.cell import load_cell, save_cell
    from calib.select import planning_inputs, select_for_cell

    cell_dir = _simulated(tmp_path, 60)
    cell = load_cell(cell_dir)
    T_world_camera = np.eye(4)
    T_world_camera[:3, :3] = [[0, 0, -1], [1, 0, 0], [0, -1, 0]]  # looking along -x, image y down
    T_world_camera[:3, 3] = [3.0, 0.0, 0.5]
    planning = {"fixed_camera": {"T_world_camera": T_world_camera.tolist(), "fov_deg": [20, 15],
                                 "image_size_px": [640, 480], "margin_px": 10}}
    cell = save_cell(dataclasses_replace(cell, config={**cell.config, "planning": planning}), cell_dir)
    inputs = planning_inputs(cell, cell.robot_model())
    assert inputs.feasibility.fixed_camera is not None and inputs.feasibility.hand_camera is None
    sel = select_for_cell(cell, m=8, method="random", rng=np.random.default_rng(0), n_subsets=50)
    step = next(s for s in sel.pool.steps if s.name == "fixed camera")
    assert 0 < step.removed < step.before and step.reasons.get("outside the image") == step.removed
    assert len(sel.pool) == 60 - sum(s.removed for s in sel.pool.steps)
    with pytest.raises(SelectionError, match="needs a 'board'"):
        bad = dataclasses_replace(cell, config={**cell.config, "planning": {"hand_camera": {
            "T_tool_camera": np.eye(4).tolist(), "fov_deg": [60, 45]}}})
        planning_inputs(bad, bad.robot_model())
    with pytest.raises(SelectionError, match=r"planning\.fixed_camera\.T_world_camera: not a rigid transform"):
        skew = np.eye(4)
        skew[0, 1] = 0.5
        bad = dataclasses_replace(cell, config={**cell.config, "planning": {"fixed_camera": {
            "T_world_camera": skew.tolist(), "fov_deg": [60, 45]}}})
        planning_inputs(bad, bad.robot_model())


def dataclasses_replace(obj: Any, **changes: Any) -> Any:
    """dataclasses.replace, for the tests above."""
    import dataclasses

    return dataclasses.replace(obj, **changes)
