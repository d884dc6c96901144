"""Configuration selection speed and quality (issue 4: measurement configuration selection).

(a) Speed. PUMA 560, CPC, full pose, t = 30 parameters, g = 2,000 random candidates, m = 20: moves per
    CPU second (this process's, so that other jobs on the machine do not skew it) of simulated annealing
    with the incremental t x t evaluation (rank-6 updates; batched, and one at a time) and with an SVD of
    the stacked Jacobian per move, in the same run (same seed, same settings: they take the same path,
    which is checked). The incremental one must be at least 20 times faster with restarts
    run in lockstep (8 restarts); the single-chain figures are printed beside it, for O1 and for cond.
(b) Quality. PUMA 560, CPC, full pose, 30 parameters, 500 candidates, m = 15, O1 of the whitened Jacobian
    (no column scaling: the D-optimal criterion of the parameter covariance): SA's O1 must be at least
    DETMAX's and that of the best of 1,000 random subsets; and identification from the SA selection must
    give a lower held-out position error than from random selections of the same size, median over 20
    seeds (the book's Fig. 12.4.6 claim). Measurements are simulated on the true robot (Table 6.6.2,
    `robots.puma560_cpc_actual`) with noise Type II (Table 13.3.4), identified with calib.identify from
    the nominal Table 6.6.1, and verified on 100 configurations drawn apart from the pool.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from calib.identify import MeasurementNoise, Observations, identify, verify
from calib.models import KinematicModel, robots
from calib.select import AnnealSettings, PlanningProblem, anneal, detmax, planning_problem, random_search
from calib.sim import noise_preset


def _pool(n: int, seed: int) -> np.ndarray:
    lim = robots.puma560_cpc_nominal().joint_limits
    return np.random.default_rng(seed).uniform(lim[:, 0], lim[:, 1], (n, 6))


def _pair(P: PlanningProblem, measure: str, settings: AnnealSettings, label: str) -> float:
    """Moves per second of the same run with batched, sequential (both incremental) and SVD evaluation."""
    runs, cpu = {}, {}
    for evaluation in ("batched", "sequential", "svd"):
        started = time.process_time()
        runs[evaluation] = anneal(P, 20, measure=measure, rng=np.random.default_rng(1),
                                  settings=dataclasses.replace(settings, evaluation=evaluation))
        cpu[evaluation] = time.process_time() - started
    # CPU seconds of this process: other jobs on a shared machine stretch wall time, not this.
    rate = {k: r.iterations / cpu[k] for k, r in runs.items()}
    same = all(r.members == runs["svd"].members and r.iterations == runs["svd"].iterations for r in runs.values())
    print(f"  {label}, {measure}: {runs['svd'].iterations} moves; incremental batched {rate['batched']:,.0f} moves/s "
          f"({cpu['batched']:.2f} s CPU), incremental sequential {rate['sequential']:,.0f} moves/s, "
          f"SVD per move {rate['svd']:,.0f} moves/s ({cpu['svd']:.2f} s CPU): ratio "
          f"{rate['batched'] / rate['svd']:.1f}x (sequential {rate['sequential'] / rate['svd']:.1f}x); "
          f"same path: {same}")
    if not same:
        print("  error: the evaluations took different paths")
        return 0.0
    return rate["batched"] / rate["svd"]


def speed() -> bool:
    P = planning_problem(robots.puma560_cpc_nominal(), _pool(2000, 0))
    P.gram_of([0])  # the per-candidate J^T J, computed once for both runs
    print(f"g = {P.g} candidates, m = 20, t = {P.t} parameters ({P.model.convention}, {P.kind}, {P.scaling} scaling)")
    lockstep = _pair(P, "O1", AnnealSettings(max_chains=10, restarts=8), "8 restarts in lockstep")
    _pair(P, "O1", AnnealSettings(max_chains=25), "1 chain")
    _pair(P, "cond", AnnealSettings(max_chains=10, restarts=8), "8 restarts in lockstep")
    _pair(P, "cond", AnnealSettings(max_chains=25), "1 chain")
    print(f"  floor: 20x for O1 with restarts in lockstep (got {lockstep:.1f}x)")
    return lockstep >= 20.0


def _held_out(nominal: KinematicModel, truth: KinematicModel, pool: np.ndarray, idx: list[int], seed: int,
              ver: tuple[Observations, Observations], noise: MeasurementNoise) -> tuple[float, float]:
    """Identify from the configurations idx, measured on the true robot with noise Type II; held-out position
    RMS (m) against the true poses and against noisy measurements of the verification configurations."""
    q = pool[idx]
    obs = Observations("pose", tuple(f"c{i}" for i in idx), q,
                       T_meas=noise_preset("II").apply_to_poses(truth.fk(None, q), np.random.default_rng(seed)))
    res = identify(nominal, obs, noise=noise)
    return (verify(res, ver[0]).summary()["position_rms_m"], verify(res, ver[1]).summary()["position_rms_m"])


def quality() -> bool:
    nominal, truth = robots.puma560_cpc_nominal(), robots.puma560_cpc_actual()
    pool = _pool(500, 2024)
    ver_q = _pool(100, 99)
    assert not (np.abs(ver_q[:, None, :] - pool[None]).max(axis=2) < 1e-9).any()  # apart from the pool
    II = noise_preset("II")
    noise = MeasurementNoise(II.position_std_m, II.orientation_std_rad, True)
    T_ver = truth.fk(None, ver_q)
    ids = tuple(f"v{i}" for i in range(len(ver_q)))
    ver = (Observations("pose", ids, ver_q, T_meas=T_ver),
           Observations("pose", ids, ver_q, T_meas=II.apply_to_poses(T_ver, np.random.default_rng(98))))
    P = planning_problem(nominal, pool, noise=noise, scaling="none")
    m = 15
    sa = anneal(P, m, measure="O1", rng=np.random.default_rng(0), settings=AnnealSettings(restarts=4))
    dm = detmax(P, m, measure="O1", rng=np.random.default_rng(0))
    rs = random_search(P, m, measure="O1", rng=np.random.default_rng(0), n_subsets=1000)
    print(f"g = {P.g}, m = {m}, t = {P.t}, O1 of the whitened Jacobian: SA {sa.value:.6g} ({sa.iterations} moves, "
          f"{sa.seconds:.1f} s), DETMAX {dm.value:.6g} ({dm.seconds:.1f} s), best of 1,000 random {rs.value:.6g}")
    ok = sa.value >= dm.value * (1 - 1e-9) and sa.value >= rs.value
    started = time.perf_counter()
    errors: dict[str, list[tuple[float, float]]] = {"SA": [], "random": []}
    for seed in range(20):
        chosen = anneal(P, m, measure="O1", rng=np.random.default_rng(100 + seed))
        picked = sorted(int(i) for i in np.random.default_rng(100 + seed).choice(P.g, size=m, replace=False))
        errors["SA"].append(_held_out(nominal, truth, pool, list(chosen.members), 1000 + seed, ver, noise))
        errors["random"].append(_held_out(nominal, truth, pool, picked, 1000 + seed, ver, noise))
    med = {k: np.median(np.array(v) * 1e3, axis=0) for k, v in errors.items()}
    wins = sum(a[0] < b[0] for a, b in zip(errors["SA"], errors["random"], strict=True))
    print(f"held-out position RMS over 100 verification configurations, median of 20 seeds "
          f"({time.perf_counter() - started:.0f} s):")
    print(f"  against the true poses:     SA {med['SA'][0]:.4f} mm, random {med['random'][0]:.4f} mm "
          f"(SA lower in {wins} of 20 seeds)")
    print(f"  against the noisy measures: SA {med['SA'][1]:.4f} mm, random {med['random'][1]:.4f} mm "
          f"(noise Type II alone is about {np.sqrt(3) * II.position_std_m * 1e3:.3f} mm RMS)")
    ok &= bool(med["SA"][0] < med["random"][0])
    print(f"  SA >= DETMAX and >= best random: {sa.value >= dm.value * (1 - 1e-9) and sa.value >= rs.value}; "
          f"SA's held-out error lower: {med['SA'][0] < med['random'][0]}")
    return ok


def run() -> bool:
    return speed() & quality()


if __name__ == "__main__":
    sys.exit(0 if run() else 1)
