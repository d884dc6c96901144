"""Identification speed and memory (issue: identification and verification).

- A 6-DOF robot (PUMA 560, CPC, 30 parameters), 50 poses with Type II noise: the same Levenberg-
  Marquardt solve with the analytic Jacobian and with scipy's finite differences, timed in the same
  run (best of 5); the analytic one must be at least 10 times faster.
- 5,000 poses: the peak memory the identification allocates (tracemalloc) and the process's peak RSS,
  which must stay under 200 MB.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import tracemalloc

import numpy as np

from calib.identify import MeasurementNoise, Observations, identify
from calib.models import robots
from calib.sim import noise_preset
from tests.bench import best_time


def _problem(n_poses: int, seed: int) -> tuple[object, Observations, MeasurementNoise]:
    rng = np.random.default_rng(seed)
    model, truth = robots.puma560_cpc_nominal(), robots.puma560_cpc_actual()
    lim = model.joint_limits
    qs = rng.uniform(lim[:, 0], lim[:, 1], size=(n_poses, 6))
    noise = noise_preset("II")
    obs = Observations("pose", tuple(f"r{i}" for i in range(n_poses)), qs,
                       T_meas=noise.apply_to_poses(truth.fk(None, qs), rng))
    return model, obs, MeasurementNoise(noise.position_std_m, noise.orientation_std_rad, True)


def speed() -> bool:
    """The solver alone (same start point, same Levenberg-Marquardt), and the whole call for context."""
    model, obs, noise = _problem(50, 1)
    runs: dict[str, list[object]] = {"analytic": [], "fd": []}
    for _ in range(5):
        for mode, results in runs.items():
            results.append(identify(model, obs, noise=noise, jacobian=mode))  # type: ignore[arg-type]
    solve = {m: min(r.convergence.solve_seconds for r in rs) for m, rs in runs.items()}  # type: ignore[attr-defined]
    t_a = best_time(lambda: identify(model, obs, noise=noise))  # type: ignore[arg-type]
    t_f = best_time(lambda: identify(model, obs, noise=noise, jacobian="fd"))  # type: ignore[arg-type]
    a, f = runs["analytic"][0], runs["fd"][0]
    same = np.abs(a.params - f.params).max()  # type: ignore[attr-defined]
    ratio = solve["fd"] / solve["analytic"]
    print(f"50 poses, 30 parameters, Levenberg-Marquardt solve: analytic Jacobian {solve['analytic'] * 1e3:.2f} ms "
          f"({a.convergence.iterations} iterations), finite differences {solve['fd'] * 1e3:.2f} ms; "  # type: ignore[attr-defined]
          f"ratio {ratio:.1f}x (floor 10x); solutions differ by {same:.1e}")
    print(f"  whole identify call (closed-form start, selection, covariance): analytic {t_a * 1e3:.1f} ms, "
          f"finite differences {t_f * 1e3:.1f} ms, ratio {t_f / t_a:.1f}x")
    return ratio >= 10.0


def memory_child() -> None:
    model, obs, noise = _problem(5000, 2)
    tracemalloc.start()
    res = identify(model, obs, noise=noise)  # type: ignore[arg-type]
    _, peak = tracemalloc.get_traced_memory()
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{peak / 2**20:.1f} {rss_mb:.1f} {res.convergence.iterations}")


def memory() -> bool:
    out = subprocess.run([sys.executable, "-c", "from tests.bench.bench_identify import memory_child; memory_child()"],
                         capture_output=True, text=True, check=True).stdout.split()
    peak, rss, iters = float(out[0]), float(out[1]), int(out[2])
    print(f"5,000 poses: identification allocates at most {peak:.1f} MB (tracemalloc peak), process peak RSS "
          f"{rss:.1f} MB including numpy/scipy (floor 200 MB); {iters} iterations")
    return rss < 200.0


def run() -> bool:
    return speed() & memory()


if __name__ == "__main__":
    sys.exit(0 if run() else 1)
