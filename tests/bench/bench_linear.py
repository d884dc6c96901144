"""The numerical studies of book chapter 6 section VI (issue 13), our numbers beside the book's statements.

The robot is the PUMA 560 of Table 6.6.2 (the "actual" CPC parameters), identified from measured poses of
its tool in the world frame; every error is measured against the true robot on 30 random verification
configurations within the joint limits: the mean (and sd) over them of the position deviation's norm and
of the orientation deviation's angle (the book's protocol, line 3933), then averaged over trials.

- Measurement noise (Table 6.6.3): uniform on the tool's Z-Y-Z Euler angles (level 1: +-0.01 deg, levels
  2 and 3: +-0.05 deg) and on each position component (levels 1 and 2: +-0.1 mm, level 3: +-0.5 mm).
- The linear method is the hybrid one (section 6.III, the one the book simulates) on the book's designs:
  4 or 5 moves of each joint in turn (25 or 31 rows: a start row and the moves; the book counts 24 and 30
  poses), and the 31 plus 10 or 20 random rows (40 and 50 in the book). The recursive method (section
  6.IV) is shown beside it on the 31 rows.
- The error-model method is our Levenberg-Marquardt from the nominal Table 6.6.1, BASE and TOOL placed
  from the data, 15 random rows, whitened by the noise's standard deviations (a / sqrt(3)).

Studies: A. static errors (a bias of the z position, 0.001 to 0.128 mm, and a post-multiplied Z-Y-Z
rotation of (v, v, v), v = 0.0001 to 0.0128 rad, no noise); B. random errors at the three levels;
C. error propagation along the recursive orientation stage (|b_i - b_i,true| per link, level 1, 5 moves
per joint); D. the error model against the linear method (B's table), and their robustness against the
nominal's distance (every axis tilted by 10 to 60 deg, the book: the error model often fails past 15 deg).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial.transform import Rotation

from calib import se3
from calib.identify import ConvergenceError, Identification, MeasurementNoise, Observations, identify, linear_identify
from calib.identify import release_configurations as release
from calib.identify._linear_cell import linear_solution, start_model
from calib.models import random_configurations, robots

TRUTH = robots.puma560_cpc_actual()
NOMINAL = robots.puma560_cpc_nominal()
#: Table 6.6.3: (orientation half-width deg, position half-width mm) per level.
LEVELS = {1: (0.01, 0.1), 2: (0.05, 0.1), 3: (0.05, 0.5)}
TRIALS = 20


def _measure(Ts: np.ndarray, level: int, rng: np.random.Generator) -> np.ndarray:
    """Poses with Table 6.6.3's uniform noise on the Z-Y-Z Euler angles and on the position components."""
    a_deg, b_mm = LEVELS[level]
    out = np.array(Ts)
    euler = Rotation.from_matrix(Ts[:, :3, :3]).as_euler("ZYZ")
    euler += np.radians(rng.uniform(-a_deg, a_deg, euler.shape))
    out[:, :3, :3] = Rotation.from_euler("ZYZ", euler).as_matrix()
    out[:, :3, 3] += rng.uniform(-b_mm, b_mm, (len(Ts), 3)) * 1e-3
    return out


def _errors(T_pred: np.ndarray, T_true: np.ndarray) -> tuple[float, float, float, float]:
    """Mean and sd of the position (m) and orientation (rad) deviation norms."""
    e = se3.pose_error(T_true, T_pred)
    p, r = np.linalg.norm(e[:, :3], axis=1), np.linalg.norm(e[:, 3:], axis=1)
    return float(p.mean()), float(p.std()), float(r.mean()), float(r.std())


def _linear(qs: np.ndarray, Ts: np.ndarray, method: str = "hybrid"):  # noqa: ANN202
    return linear_identify(TRUTH.joints, qs, Ts, method=method)  # type: ignore[arg-type]


def _error_model(qs: np.ndarray, Ts: np.ndarray, noise: MeasurementNoise):  # noqa: ANN202
    return identify(NOMINAL, Observations("pose", tuple(f"r{i}" for i in range(len(qs))), qs, T_meas=Ts), noise=noise)


def _predict(fit: object, qs: np.ndarray) -> np.ndarray:
    return fit.predict(qs) if isinstance(fit, Identification) else fit.model.fk(None, qs)  # type: ignore[attr-defined]


def _design(kind: str, rng: np.random.Generator) -> np.ndarray:
    moves = {"25 (4/joint)": 4, "31 (5/joint)": 5, "41 (31 + 10)": 5, "51 (31 + 20)": 5}[kind]
    qs = release(TRUTH.joints, moves, rng)
    extra = {"41 (31 + 10)": 10, "51 (31 + 20)": 20}.get(kind, 0)
    return np.vstack([qs, random_configurations(TRUTH, extra, rng)]) if extra else qs


def static_errors() -> bool:
    print("A. static errors (no noise), hybrid on 31 rows and error model on 15: error against the true robot")
    print("   book: a position bias degrades position almost linearly and leaves orientation untouched; an")
    print("   orientation bias degrades both (L3943)")
    rng = np.random.default_rng(1)
    q_lin, q_em = _design("31 (5/joint)", rng), random_configurations(TRUTH, 15, rng)
    qv = random_configurations(TRUTH, 30, rng)
    Tv = TRUTH.fk(None, qv)
    noise = MeasurementNoise(5.77e-5, 1.0e-4, True)
    ok = True
    print("   bias                  | hybrid pos mm, ori rad | error model pos mm, ori rad")
    for v_mm in 0.001 * 2.0 ** np.arange(8):
        row = []
        for qs, fit in ((q_lin, _linear), (q_em, lambda q, T: _error_model(q, T, noise))):
            T = TRUTH.fk(None, qs)
            T[:, 2, 3] += v_mm * 1e-3
            sol = fit(qs, T)
            pred = _predict(sol, qv)
            p, _, r, _ = _errors(pred, Tv)
            row.append((p, r))
            ok &= abs(p - v_mm * 1e-3) < 1e-3 * v_mm * 1e-3 + 1e-11 and r < 1e-10
        print(f"   z position {v_mm:7.3f} mm | {row[0][0] * 1e3:.6f}, {row[0][1]:.1e}     | "
              f"{row[1][0] * 1e3:.6f}, {row[1][1]:.1e}")
    for v in 1e-4 * 2.0 ** np.arange(8):
        bias = se3.make_transform(Rotation.from_euler("ZYZ", [v, v, v]).as_matrix(), np.zeros(3))
        angle = float(np.linalg.norm(Rotation.from_euler("ZYZ", [v, v, v]).as_rotvec()))
        row = []
        for qs, fit in ((q_lin, _linear), (q_em, lambda q, T: _error_model(q, T, noise))):
            sol = fit(qs, TRUTH.fk(None, qs) @ bias)
            pred = _predict(sol, qv)
            p, _, r, _ = _errors(pred, Tv)
            row.append((p, r))
            ok &= abs(r - angle) < 1e-9 and p < 1e-9
        print(f"   ZYZ({v:.4f} x 3) rad    | {row[0][0] * 1e3:.1e}, {row[0][1]:.6f} | {row[1][0] * 1e3:.1e}, "
              f"{row[1][1]:.6f}  (|rotvec| {angle:.6f})")
    print("   ours: both methods absorb a constant bias exactly into BASE (position) or TOOL (orientation): the\n"
          "   position error equals the bias, and a post-multiplied rotation is a rigid TOOL change, so it costs\n"
          "   orientation only (its angle, 2.236 v) and no position; the book's 'both' is not reproduced (it may\n"
          "   have combined the bias with noise, or pre-multiplied it)")
    return ok


def random_errors() -> tuple[bool, dict[int, dict[str, tuple[float, float]]]]:
    print(f"B/D. random errors (Table 6.6.3), mean over {TRIALS} trials of the mean (sd) over 30 verification poses")
    print("   book: orientation error falls with the poses per joint and saturates (Fig. 6.6.4); adding random")
    print("   poses to the sequential set lowers the position error further (Fig. 6.6.5); with random errors only,")
    print("   the error-model method is consistently better than the linear one (Figs. 6.6.7-6.6.8, L3992)")
    designs = ["25 (4/joint)", "31 (5/joint)", "41 (31 + 10)", "51 (31 + 20)"]
    summary: dict[int, dict[str, tuple[float, float]]] = {}
    ok = True
    for level, (a_deg, b_mm) in LEVELS.items():
        rng = np.random.default_rng(10 + level)
        noise = MeasurementNoise(b_mm * 1e-3 / np.sqrt(3), np.radians(a_deg) / np.sqrt(3), True)
        results: dict[str, list[tuple[float, float, float, float]]] = {d: [] for d in
                                                                       [*designs, "recursive 31", "error model 15"]}
        for _ in range(TRIALS):
            qv = random_configurations(TRUTH, 30, rng)
            Tv = TRUTH.fk(None, qv)
            for d in designs:
                qs = _design(d, rng)
                results[d].append(_errors(_linear(qs, _measure(TRUTH.fk(None, qs), level, rng)).model.fk(None, qv), Tv))
            qs = _design("31 (5/joint)", rng)
            results["recursive 31"].append(_errors(_linear(qs, _measure(TRUTH.fk(None, qs), level, rng),
                                                           "recursive").model.fk(None, qv), Tv))
            qs = random_configurations(TRUTH, 15, rng)
            results["error model 15"].append(_errors(_error_model(qs, _measure(TRUTH.fk(None, qs), level, rng),
                                                                  noise).predict(qv), Tv))
        print(f"   level {level} (+-{a_deg} deg, +-{b_mm} mm):")
        summary[level] = {}
        for name, rows in results.items():
            m = np.mean(rows, axis=0)
            summary[level][name] = (float(m[0]), float(m[2]))
            print(f"     {name:15s} position {m[0] * 1e3:.4f} ({m[1] * 1e3:.4f}) mm, orientation {m[2]:.2e} "
                  f"({m[3]:.1e}) rad")
        s = summary[level]
        ok &= s["error model 15"][0] < s["31 (5/joint)"][0] and s["error model 15"][1] < s["31 (5/joint)"][1]
        ok &= s["51 (31 + 20)"][0] < s["31 (5/joint)"][0]
    print("   notes' own reproduction (hybrid 5/joint; error model 15): level 1 0.104 / 0.067 mm, 3.8e-4 / 1.04e-4")
    print("   rad; level 2 0.451 / 0.079 mm; level 3 0.525 / 0.356 mm")
    return ok, summary


def propagation() -> bool:
    print("C. error propagation along the recursive orientation stage: mean |b_i - b_i,true| over "
          f"{TRIALS} trials, level 1, 5 moves per joint")
    print("   book: insignificant, since each C_i is a relative rotation (Fig. 6.6.6, L3977)")
    rng = np.random.default_rng(30)
    true_b = TRUTH.nominal.reshape(-1, 7)[:, :3]
    errors = []
    for _ in range(TRIALS):
        qs = _design("31 (5/joint)", rng)
        b = _linear(qs, _measure(TRUTH.fk(None, qs), 1, rng)).model.nominal.reshape(-1, 7)[:, :3]
        errors.append(np.linalg.norm(b - true_b, axis=1))
    profile = np.mean(errors, axis=0)
    print("   b_0 .. b_6: " + ", ".join(f"{e:.2e}" for e in profile))
    # b_0 .. b_5 come from the recursion's steps 1 to 6; b_6 (the tool's z) from the absolute orientations.
    steps = profile[:6]
    ratio = float(steps.max() / steps.min())
    print(f"   steps 1-6 (b_0 .. b_5): largest / smallest {ratio:.2f}; no growth from the first step to the last: "
          f"{'yes' if steps[-1] < 2 * steps[0] else 'no'}")
    return ratio < 4.0 and bool(steps[-1] < 2 * steps[0])


def _held_out(fit: Identification, qs: np.ndarray, T_true: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((fit.predict(qs)[:, :3, 3] - T_true[:, :3, 3]) ** 2, axis=1))))


def robustness() -> bool:
    print("D. robustness against the nominal's distance: every CPC axis of Table 6.6.1 tilted by the angle in a")
    print("   random direction, Table 6.6.3 level 1 noise, 13 rows releasing the joints and 20 random rows; a fit")
    print("   succeeds when its held-out position RMS is within 1.5 times the true robot's own error")
    print("   book: the linear method does not depend on the deviations' size; the error model often fails past 15 deg")
    noise = MeasurementNoise(0.1e-3 / np.sqrt(3), np.radians(0.01) / np.sqrt(3), True)
    ok = True
    seeds = range(8)
    for deg in (10, 20, 30, 45, 60):
        em_ok = lin_ok = 0
        modes = []
        for seed in seeds:
            rng = np.random.default_rng(100 + seed)
            p = NOMINAL.nominal.reshape(-1, 7).copy()
            for row in p:
                w = np.cross(row[:3], rng.normal(size=3))
                row[:3] = se3.axis_angle_rotation(w / np.linalg.norm(w), np.radians(deg))[:3, :3] @ row[:3]
            true = NOMINAL.with_nominal(p.reshape(-1))
            qs = np.vstack([release(NOMINAL.joints, 2, rng), random_configurations(NOMINAL, 20, rng)])
            qv = random_configurations(NOMINAL, 50, rng)
            obs = Observations("pose", tuple(f"r{i}" for i in range(len(qs))), qs,
                               T_meas=_measure(true.fk(None, qs), 1, rng))
            Tv = true.fk(None, qv)
            floor = np.sqrt(np.mean(np.sum((_measure(Tv, 1, rng)[:, :3, 3] - Tv[:, :3, 3]) ** 2, axis=1)))

            try:
                good = _held_out(identify(NOMINAL, obs, noise=noise), qv, Tv) < 1.5 * floor
                modes.append("ok" if good else "wrong minimum")
            except ConvergenceError:
                good = False
                modes.append("no convergence")
            em_ok += good
            start, _ = start_model(NOMINAL, linear_solution(NOMINAL, obs))
            lin_ok += _held_out(identify(start, obs, noise=noise), qv, Tv) < 1.5 * floor
        failures = {m: modes.count(m) for m in ("wrong minimum", "no convergence") if m in modes}
        print(f"   {deg:2d} deg: error model from nominal {em_ok}/{len(seeds)} ({failures or 'no failure'}), linear + "
              f"error model {lin_ok}/{len(seeds)}")
        ok &= lin_ok == len(seeds)
    return ok


def run() -> bool:
    t = time.perf_counter()
    ok = static_errors()
    ok_b, _ = random_errors()
    ok = ok & ok_b & propagation() & robustness()
    print(f"chapter 6 studies: {time.perf_counter() - t:.1f} s, {'all checks hold' if ok else 'A CHECK FAILED'}")
    return ok


if __name__ == "__main__":
    import sys

    sys.exit(0 if run() else 1)
