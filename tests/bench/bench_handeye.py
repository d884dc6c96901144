"""Hand/eye benchmarks (issue 12): the default method against OpenCV's on the same data under the book's
noise (Table 8.5.1 Types I-III) and per-axis camera noise, both setups, medians over 30 seeds; every
estimator against the Cramer-Rao bound of the same draws; the predicted std against the observed spread; the
book's chapter 8 section V study of the number of motions; the time per
solve for 20 poses against cv2.calibrateHandEye in the same run.
"""

from __future__ import annotations

import time

import numpy as np

OPENCV = ("tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li")
LEVELS = ("I", "II", "III", "0.2mm/0.5mrad", "1mm/2mrad")
SEEDS = 30
STATIONS = 10


def _noisy(sim, level: str, rng):  # noqa: ANN001, ANN202
    from calib.handeye._simulate import noisy_camera, noisy_table_8_5_1

    if level in ("I", "II", "III"):
        return noisy_table_8_5_1(sim.data, level, rng)
    return noisy_camera(sim.data, *_camera_noise(level), rng)


def _camera_noise(level: str) -> tuple[float, float]:
    position_mm, orientation_mrad = (0.2, 0.5) if level.startswith("0.2") else (1.0, 2.0)
    return position_mm * 1e-3, orientation_mrad * 1e-3


def _true_covariances(sim, level: str):  # noqa: ANN001, ANN202
    """(cov of T_base_flange or None, cov of T_camera_target): the noise _noisy draws, (N, 6, 6) each."""
    from calib.handeye._simulate import table_8_5_1_covariances

    if level in ("I", "II", "III"):
        return table_8_5_1_covariances(sim.data, level)
    p, r = _camera_noise(level)
    return None, np.tile(np.diag([p * p] * 3 + [r * r] * 3), (sim.data.n, 1, 1))


def _trial(sim, level: str, rng):  # noqa: ANN001, ANN202
    """One draw: every method's X error [dp; dtheta] (6,), the refinement's with the true noise covariances
    ("true-noise"), the refinement's predicted variance (6,) and the Cramer-Rao bound on X (6, 6)."""
    from calib import se3
    from calib.handeye import HandEyeData, calibrate_hand_eye
    from calib.handeye._axyb import cramer_rao_bound, refine_axyb
    from calib.handeye._data import ab_from_setup, covariances_of_b

    noisy = _noisy(sim, level, rng)
    r = calibrate_hand_eye(noisy, sim.setup, compare_all=True)
    errors = {a.method: se3.pose_error(a.X, sim.X) for a in r.methods if a.X is not None}
    cov_A, cov_C = _true_covariances(sim, level)
    true = HandEyeData(sim.data.ids, sim.data.Ts_base_flange, sim.data.Ts_camera_target, cov_C)
    A, B = ab_from_setup(true, sim.setup)
    bound = cramer_rao_bound(A, B, sim.X, sim.Y, cov_A, covariances_of_b(true, sim.setup))[:6, :6]
    measured = HandEyeData(noisy.ids, noisy.Ts_base_flange, noisy.Ts_camera_target, cov_C)
    A, B = ab_from_setup(measured, sim.setup)
    weighted = refine_axyb(A, B, r.X, r.Y, cov_A=cov_A, cov_B=covariances_of_b(measured, sim.setup), known=True,
                           b_inverts_camera=sim.setup == "eye-in-hand")
    errors["true-noise"] = se3.pose_error(weighted.X, sim.X)
    return errors, r.std[:6] ** 2, bound


def _norms(e: np.ndarray) -> np.ndarray:
    """(S, 2) position and rotation norms of (S, 6) errors."""
    return np.stack([np.linalg.norm(e[:, :3], axis=1), np.linalg.norm(e[:, 3:], axis=1)], axis=1)


def noise_table() -> bool:
    """The Must-show table (medians of 30 seeds), with the Cramer-Rao bound of the same draws: its median is that
    of errors drawn from N(0, bound) (200 per draw), the error an efficient estimator has."""
    from calib.handeye._simulate import random_hand_eye

    print(f"X error, median over {SEEDS} seeds of {STATIONS} stations (mm / mrad); ratio = default / best OpenCV "
          "method by median for that figure; bound = the median error at the Cramer-Rao bound; spread = observed "
          "RMS / predicted std (X position, X rotation)")
    print(f"{'setup':12s} {'noise':14s} {'default':>15s} {'best OpenCV pos':>22s} {'best OpenCV rot':>22s} "
          f"{'ratio pos':>9s} {'ratio rot':>9s} {'bound':>15s} {'default/bound':>13s} {'OpenCV/bound':>12s} "
          f"{'spread':>11s}")
    ok = True
    for setup in ("eye-in-hand", "eye-to-hand"):
        for level in LEVELS:
            rng = np.random.default_rng(2026)
            gen = np.random.default_rng(1)
            errs: dict[str, list[np.ndarray]] = {}
            var, at_bound = [], []
            for _ in range(SEEDS):
                errors, v, bound = _trial(random_hand_eye(rng, setup, STATIONS), level, rng)
                for k, e in errors.items():
                    errs.setdefault(k, []).append(e)
                var.append(v)
                at_bound.append(gen.multivariate_normal(np.zeros(6), bound, size=200))
            med = {k: np.median(_norms(np.array(v)), axis=0) for k, v in errs.items()}
            b = np.median(_norms(np.concatenate(at_bound)), axis=0)
            bp = min(OPENCV, key=lambda k: med[k][0])
            br = min(OPENCV, key=lambda k: med[k][1])
            rp, rr = med["refined"][0] / med[bp][0], med["refined"][1] / med[br][1]
            d, v = np.array(errs["refined"]), np.array(var)
            sp = np.sqrt(np.mean(d[:, :3] ** 2) / np.mean(v[:, :3]))
            sr = np.sqrt(np.mean(d[:, 3:] ** 2) / np.mean(v[:, 3:]))
            print(f"{setup:12s} {level:14s} {med['refined'][0] * 1e3:7.3f} / {med['refined'][1] * 1e3:5.3f} "
                  f"{bp:>10s} {med[bp][0] * 1e3:6.3f} mm {br:>11s} {med[br][1] * 1e3:6.3f} mrad "
                  f"{rp:9.2f} {rr:9.2f} {b[0] * 1e3:7.3f} / {b[1] * 1e3:5.3f} "
                  f"{med['refined'][0] / b[0]:6.2f} {med['refined'][1] / b[1]:6.2f} "
                  f"{med[bp][0] / b[0]:5.2f} {med[br][1] / b[1]:6.2f} {sp:5.2f} {sr:5.2f}")
            ok &= 0.7 < sp < 1.3 and 0.7 < sr < 1.3
    print(f"floor (predicted std within 30 % of the observed spread everywhere): {'met' if ok else 'NOT met'}; "
          "the 10 % margin over the best OpenCV method is reported, not asserted (ratio columns)")
    return ok


BOUND_SEEDS = 200


def bound_study() -> bool:
    """How close each estimator comes to the Cramer-Rao bound, on 200 draws per level: efficiency = RMS error /
    RMS error at the bound (sqrt(mean |e|^2 / mean tr(bound))), position and rotation of X; 1 is efficient, and no
    unbiased estimator is below 1 for Gaussian noise (the book's Types are uniform, for which the Gaussian bound
    of the same covariance is that of the best linear estimator). The best OpenCV method is chosen by its median
    on the first half of the draws and compared on the second (choosing on the same draws favours OpenCV by the
    luck of the best of seven)."""
    from calib.handeye._simulate import random_hand_eye

    print(f"Efficiency against the Cramer-Rao bound, {BOUND_SEEDS} draws of {STATIONS} stations per level "
          "(position / rotation of X; 1.00 = at the bound): the default, the refinement given the true noise "
          "covariances, and OpenCV's methods; held-out ratio = default / best OpenCV method, medians on the "
          "second half")
    print(f"{'setup':12s} {'noise':14s} {'default':>11s} {'true-noise':>11s} " +
          " ".join(f"{m:>11s}" for m in OPENCV) + f" {'held-out ratio (best OpenCV)':>38s}")
    half = BOUND_SEEDS // 2
    for setup in ("eye-in-hand", "eye-to-hand"):
        for level in LEVELS:
            rng = np.random.default_rng(77)
            errs: dict[str, list[np.ndarray]] = {}
            bound_trace = []
            for _ in range(BOUND_SEEDS):
                errors, _, bound = _trial(random_hand_eye(rng, setup, STATIONS), level, rng)
                for k, e in errors.items():
                    errs.setdefault(k, []).append(e)
                bound_trace.append([np.trace(bound[:3, :3]), np.trace(bound[3:, 3:])])
            tr = np.mean(bound_trace, axis=0)

            def eff(k: str, errs: dict[str, list[np.ndarray]] = errs, tr: np.ndarray = tr) -> str:
                e = np.array(errs[k])
                if len(e) < BOUND_SEEDS:
                    return f"{'(failed)':>11s}"
                return f"{np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1)) / tr[0]):5.2f}/" \
                       f"{np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1)) / tr[1]):<5.2f}"

            first = {k: np.median(_norms(np.array(v[:half])), axis=0) for k, v in errs.items() if k in OPENCV}
            second = {k: np.median(_norms(np.array(v[half:])), axis=0) for k, v in errs.items()}
            bp = min(first, key=lambda k: first[k][0])
            br = min(first, key=lambda k: first[k][1])
            held = (f"{second['refined'][0] / second[bp][0]:.2f} ({bp}) / "
                    f"{second['refined'][1] / second[br][1]:.2f} ({br})")
            print(f"{setup:12s} {level:14s} {eff('refined'):>11s} {eff('true-noise'):>11s} " +
                  " ".join(f"{eff(m):>11s}" for m in OPENCV) + f" {held:>38s}")
    return True


def motions_study() -> bool:
    """Book ch. 8 section V (as the notes' protocol P2 reads it, with stations): error against the number of
    motions, Type I noise, the book's one-stage and two-stage methods and the default."""
    from calib.handeye import calibrate_hand_eye, transform_distance
    from calib.handeye._simulate import noisy_table_8_5_1, random_hand_eye

    print("Book ch. 8 section V: X error (mm / mrad, mean over 40 X) against the number of motions, Type I")
    rows = {}
    for motions in (3, 5, 8, 10, 15):
        rng = np.random.default_rng(8)
        acc: dict[str, list[tuple[float, float]]] = {}
        for _ in range(40):
            sim = random_hand_eye(rng, "eye-in-hand", motions + 1, max_angle_deg=80.0)
            r = calibrate_hand_eye(noisy_table_8_5_1(sim.data, "I", rng), "eye-in-hand", compare_all=True)
            for a in r.methods:
                if a.method in ("book-linear", "book-nonlinear", "refined", "park") and a.X is not None:
                    acc.setdefault(a.method, []).append(transform_distance(a.X, sim.X))
        rows[motions] = {k: np.mean(np.array(v), axis=0) for k, v in acc.items()}
        print(f"  {motions:2d} motions: " + "  ".join(f"{k} {v[0] * 1e3:.3f}/{v[1] * 1e3:.3f}"
                                                    for k, v in rows[motions].items()))
    r38 = rows[3]["book-nonlinear"][0] / rows[8]["book-nonlinear"][0]
    r815 = rows[8]["book-nonlinear"][0] / rows[15]["book-nonlinear"][0]
    print(f"  one-stage position error 3 -> 8 motions: /{r38:.2f}; 8 -> 15: /{r815:.2f} (diminishing returns "
          "after about 8 motions, book remark 6; notes: about 2.5 and 1.2-1.9)")
    return r38 > r815


#: Book eq. 10.4.1: the "actual" BASE and TOOL of chapter 10's simulation (mm; orthonormal to 1e-5 only, so
#: projected onto SO(3), notes P9).
BOOK_BASE = [[-0.99908, -0.03266, 0.02786, 164.226], [0.02737, 0.01553, 0.99950, 301.638],
             [-0.03308, 0.99935, -0.01462, -962.841]]
BOOK_TOOL = [[-0.97651, -0.09468, -0.19356, 9.190], [0.06362, -0.98493, 0.16082, 5.397],
             [-0.20587, 0.14473, 0.96782, 62.628]]
#: Table 10.4.2: uniform noise on the measured tool pose's Z-Y-Z Euler angles (deg) and position (mm).
TABLE_10_4_2 = {1: (0.01, 0.1), 2: (0.05, 0.1), 3: (0.05, 0.5)}


def _book_transform(rows: list[list[float]]) -> np.ndarray:
    from calib import se3
    from calib.handeye._axxb import project_rotation

    M = np.array(rows)
    return se3.make_transform(project_rotation(M[:, :3]), M[:, 3] * 1e-3)


def base_tool_study() -> bool:
    """Book ch. 10 section IV: PUMA 560 (Table 10.4.1 D-H), the book's BASE and TOOL (10.4.1), Table 10.4.2
    noise on the measured tool pose; errors of the predicted tool pose on 30 verification poses (median
    over 30 trials). Test A: number of poses at noise level 1; test B: the noise levels at 7 poses."""
    from scipy.spatial.transform import Rotation

    from calib import se3
    from calib.handeye import DegenerateMotionError, HandEyeData, calibrate_hand_eye
    from calib.models.robots import robot

    model = robot("puma560-dh").nominal()
    lim = model.joint_limits
    BASE, TOOL = _book_transform(BOOK_BASE), _book_transform(BOOK_TOOL)

    def trial(rng: np.random.Generator, m: int, level: int) -> dict[str, tuple[float, float]] | None:
        qs = rng.uniform(0.8 * lim[:, 0], 0.8 * lim[:, 1], (m + 30, len(lim)))
        F = model.fk(None, qs)  # T_base_flange
        measured = BASE @ F @ TOOL  # T_world_tool: the "camera" is the world, the "target" the tool
        deg, mm = TABLE_10_4_2[level]
        noisy = measured[:m].copy()
        for i in range(m):
            zyz = Rotation.from_matrix(noisy[i, :3, :3]).as_euler("ZYZ") + np.deg2rad(rng.uniform(-deg, deg, 3))
            noisy[i, :3, :3] = Rotation.from_euler("ZYZ", zyz).as_matrix()
            noisy[i, :3, 3] += rng.uniform(-mm, mm, 3) * 1e-3
        data = HandEyeData(tuple(f"p{i}" for i in range(m)), F[:m], noisy)
        try:
            r = calibrate_hand_eye(data, "eye-to-hand", compare_all=True)
        except DegenerateMotionError:
            return None
        out = {}
        for a in r.methods:
            if a.method in ("refined", "book-axyb", "shah", "li") and a.X is not None and a.Y is not None:
                # T_base_camera = BASE^-1, T_flange_target = TOOL: predict the held-out tool poses.
                pred = se3.inverse(a.Y) @ F[m:] @ a.X
                e = se3.pose_error(pred, measured[m:])
                out[a.method] = (float(np.mean(np.linalg.norm(e[:, :3], axis=1))),
                                 float(np.mean(np.linalg.norm(e[:, 3:], axis=1))))
        return out

    def study(m: int, level: int) -> tuple[dict[str, np.ndarray], int]:
        rng = np.random.default_rng(10 * m + level)
        acc: dict[str, list[tuple[float, float]]] = {}
        refused = 0
        while sum(1 for _ in acc.get("refined", [])) < 30:
            res = trial(rng, m, level)
            if res is None:
                refused += 1
                continue
            for k, v in res.items():
                acc.setdefault(k, []).append(v)
        return {k: np.median(np.array(v), axis=0) for k, v in acc.items()}, refused

    def line(label: str, med: dict[str, np.ndarray], refused: int) -> None:
        print(f"  {label}: " + "  ".join(f"{k} {v[0] * 1e3:.3f} mm / {np.rad2deg(v[1]):.4f} deg"
                                         for k, v in med.items()) + (f"  ({refused} draws refused)" if refused else ""))

    print("Book ch. 10 section IV (PUMA 560, book BASE/TOOL): held-out tool pose error, median of 30 trials")
    print(" test A, noise level 1, poses:")
    trend = {}
    for m in (3, 4, 6, 8, 12, 20):
        med, refused = study(m, 1)
        trend[m] = med["refined"][0]
        line(f"{m:2d} poses", med, refused)
    print(" test B, 7 poses, noise levels:")
    levels = {}
    for level in (1, 2, 3):
        med, refused = study(7, level)
        levels[level] = med["refined"]
        line(f"level {level}", med, refused)
    # Diminishing returns: the error falls, and each pose beyond 6 gains under a quarter of what each gained
    # from 3 to 6.
    ok = trend[3] > trend[6] > trend[20] and (trend[6] - trend[20]) / 14 < 0.25 * (trend[3] - trend[6]) / 3
    ok &= levels[1][0] < levels[2][0] < levels[3][0] and levels[1][1] < levels[2][1]
    print(f"  trend (the gain per pose beyond 6 under a quarter of that from 3 to 6; error grows with the noise): "
          f"{'met' if ok else 'NOT met'}")
    return ok


def base_points_study() -> bool:
    """Book ch. 9 Table 9.5.1's trend: base from m positions of a PUMA whose kinematics are off nominal
    (0.5 mm, 0.05 deg), measured to 0.01 mm; held-out mean/max/std error on 50 positions, median of 30."""
    from calib.handeye._base import base_from_points
    from calib.models.robots import robot
    from calib.sim._simulate import perturb_parameters

    model = robot("puma560-dh").nominal()
    lim = model.joint_limits
    rng = np.random.default_rng(95)
    T_world_base = _book_transform(BOOK_BASE)
    print("Book ch. 9 Table 9.5.1 trend (synthetic PUMA, kinematics 0.5 mm / 0.05 deg off nominal): held-out "
          "position error, median of 30 (mm): m, mean, max, std; the book: 0.932 at m = 3 to 0.675 at 10")
    means = {}
    for m in (3, 4, 5, 6, 8, 10):
        rows = []
        for _ in range(30):
            true = perturb_parameters(model, rng, length_m=0.0005, angle_rad=np.deg2rad(0.05))
            qs = rng.uniform(0.8 * lim[:, 0], 0.8 * lim[:, 1], (m + 50, len(lim)))
            v = (T_world_base @ model.fk(true, qs))[:, :3, 3] + rng.normal(0, 1e-5, (m + 50, 3))
            u = model.fk(None, qs)[:, :3, 3]
            fit = base_from_points(u[:m], v[:m])
            e = np.linalg.norm(v[m:] - (u[m:] @ fit.T[:3, :3].T + fit.T[:3, 3]), axis=1)
            rows.append((e.mean(), e.max(), e.std()))
        med = np.median(np.array(rows), axis=0) * 1e3
        means[m] = med[0]
        print(f"  {m:2d}  {med[0]:.3f}  {med[1]:.3f}  {med[2]:.3f}")
    ok = means[3] > means[6] and abs(means[10] - means[6]) < 0.2 * means[6]
    print(f"  trend (falls to about 6, then flat well above the 0.01 mm noise): {'met' if ok else 'NOT met'}")
    return ok


def timing() -> bool:
    import cv2

    from calib.handeye import calibrate_hand_eye, solve_method
    from calib.handeye._simulate import noisy_camera, random_hand_eye

    sim = random_hand_eye(np.random.default_rng(3), "eye-in-hand", 20)
    d = noisy_camera(sim.data, 0.2e-3, 0.5e-3, np.random.default_rng(4))
    R_g = [T[:3, :3] for T in d.Ts_base_flange]
    t_g = [T[:3, 3:4] for T in d.Ts_base_flange]
    R_c = [T[:3, :3] for T in d.Ts_camera_target]
    t_c = [T[:3, 3:4] for T in d.Ts_camera_target]

    def per_call(f, repeat: int) -> float:  # noqa: ANN001
        f()
        t = time.perf_counter()
        for _ in range(repeat):
            f()
        return (time.perf_counter() - t) / repeat

    base = per_call(lambda: cv2.calibrateHandEye(R_g, t_g, R_c, t_c, method=cv2.CALIB_HAND_EYE_PARK), 50)
    print(f"time per solve, 20 poses (190 motions); baseline cv2.calibrateHandEye PARK {base * 1e3:.2f} ms:")
    for method in ("book-linear", "book-nonlinear", "book-axyb", "park", "shah"):
        s = per_call(lambda m=method: solve_method(d, "eye-in-hand", m), 10)
        print(f"  {method:15s} {s * 1e3:8.2f} ms  ({s / base:6.1f} x)")
    s = per_call(lambda: calibrate_hand_eye(d, "eye-in-hand"), 3)
    print(f"  {'default':15s} {s * 1e3:8.2f} ms  ({s / base:6.1f} x; checks, 9 closed forms, the weighted "
          "refinement with its noise components)")
    return True


def run() -> bool:
    ok = noise_table()
    ok &= bound_study()
    ok &= motions_study()
    ok &= base_tool_study()
    ok &= base_points_study()
    ok &= timing()
    return ok


if __name__ == "__main__":
    import sys

    sys.exit(0 if run() else 1)
