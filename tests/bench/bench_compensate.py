"""Compensation speed (issue 14): 10,000 targets of a simulated PUMA 560 cell, time per target for each
method, with taught start joints (a controller program's) and, for 1,000 of them, without (the nearest of
the cell's and 5,000 random configurations, several starts). The baseline measured in the same run is the
calibrated robot's forward kinematics of the same targets; the figures are the ratios to it."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from calib.compensate import METHODS, Targets, compensate, setup_from_result
from calib.identify import calibrate_cell, run_to_json
from calib.sim import noise_preset, simulate, write_simulated_cell

N_TARGETS = 10_000


def run() -> bool:
    with tempfile.TemporaryDirectory() as tmp:
        sim = simulate("puma560", n_calibration=40, n_verification=20, n_candidates=0, noise=noise_preset("II"),
                       rng=np.random.default_rng(1), camera="none")
        cell = write_simulated_cell(sim, Path(tmp) / "cell")
        setup = setup_from_result(cell, run_to_json(calibrate_cell(cell, cross_validation="never")))
    rng = np.random.default_rng(2)
    lim = cell.joint_limits
    q = rng.uniform(0.7 * lim[:, 0], 0.7 * lim[:, 1], (N_TARGETS, 6))
    t0 = time.perf_counter()
    T = setup.identified.fk(None, q)
    fk_us = (time.perf_counter() - t0) / N_TARGETS * 1e6
    ids = tuple(f"t{i}" for i in range(N_TARGETS))
    taught = Targets(ids, T, np.zeros(N_TARGETS, bool), q + rng.normal(0.0, 0.01, q.shape))
    print(f"{N_TARGETS} targets, PUMA 560 (CPC), start joints 0.01 rad off; baseline: forward kinematics "
          f"{fk_us:.2f} us per target")
    ok = True
    for method in (m for m in METHODS if m != "map"):  # a map needs measured errors: not a timing subject
        t0 = time.perf_counter()
        comp = compensate(setup, taught, method=method)
        us = (time.perf_counter() - t0) / N_TARGETS * 1e6
        reached = float(np.mean(comp.status == "ok"))
        print(f"  {method:9s} {us:9.1f} us per target ({us / fk_us:7.0f}x forward kinematics), {reached:.1%} reached, "
              f"{comp.iterations.mean():.1f} iterations on average")
        ok &= reached > 0.95
    n = 1000
    untaught = Targets(ids[:n], T[:n], np.zeros(n, bool))
    t0 = time.perf_counter()
    comp = compensate(setup, untaught)
    us = (time.perf_counter() - t0) / n * 1e6
    print(f"  dls without start joints: {us:.1f} us per target ({us / fk_us:.0f}x), "
          f"{np.mean(comp.status == 'ok'):.1%} reached")
    return ok
