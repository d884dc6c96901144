"""Hand/eye benchmarks (issue 12): the default method against OpenCV's on the same data under the book's
noise (Table 8.5.1 Types I-III) and per-axis camera noise, both setups, medians over 30 seeds; the predicted
std against the observed spread; the book's chapter 8 section V study of the number of motions; the time per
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
    position_mm, orientation_mrad = (0.2, 0.5) if level.startswith("0.2") else (1.0, 2.0)
    return noisy_camera(sim.data, position_mm * 1e-3, orientation_mrad * 1e-3, rng)


def noise_table() -> bool:
    from calib import se3
    from calib.handeye import calibrate_hand_eye, transform_distance
    from calib.handeye._simulate import random_hand_eye

    print(f"X error, median over {SEEDS} seeds of {STATIONS} stations (mm / mrad); ratio = default / best OpenCV "
          "method for that figure; spread = observed RMS / predicted std (X position, X rotation)")
    print(f"{'setup':12s} {'noise':14s} {'default':>15s} {'best OpenCV pos':>22s} {'best OpenCV rot':>22s} "
          f"{'ratio pos':>9s} {'ratio rot':>9s} {'spread':>11s}")
    ok = True
    for setup in ("eye-in-hand", "eye-to-hand"):
        for level in LEVELS:
            rng = np.random.default_rng(2026)
            errs: dict[str, list[tuple[float, float]]] = {}
            delta, var = [], []
            for _ in range(SEEDS):
                sim = random_hand_eye(rng, setup, STATIONS)
                r = calibrate_hand_eye(_noisy(sim, level, rng), setup, compare_all=True)
                for a in r.methods:
                    if a.X is not None:
                        errs.setdefault(a.method, []).append(transform_distance(a.X, sim.X))
                delta.append(se3.pose_error(r.X, sim.X))
                var.append(r.std[:6] ** 2)
            med = {k: np.median(np.array(v), axis=0) for k, v in errs.items()}
            bp = min(OPENCV, key=lambda k: med[k][0])
            br = min(OPENCV, key=lambda k: med[k][1])
            rp, rr = med["refined"][0] / med[bp][0], med["refined"][1] / med[br][1]
            d, v = np.array(delta), np.array(var)
            sp = np.sqrt(np.mean(d[:, :3] ** 2) / np.mean(v[:, :3]))
            sr = np.sqrt(np.mean(d[:, 3:] ** 2) / np.mean(v[:, 3:]))
            print(f"{setup:12s} {level:14s} {med['refined'][0] * 1e3:7.3f} / {med['refined'][1] * 1e3:5.3f} "
                  f"{bp:>10s} {med[bp][0] * 1e3:6.3f} mm {br:>11s} {med[br][1] * 1e3:6.3f} mrad "
                  f"{rp:9.2f} {rr:9.2f} {sp:5.2f} {sr:5.2f}")
            ok &= 0.7 < sp < 1.3 and 0.7 < sr < 1.3
    print(f"floor (predicted std within 30 % of the observed spread everywhere): {'met' if ok else 'NOT met'}; "
          "the 10 % margin over the best OpenCV method is reported, not asserted (ratio columns)")
    return ok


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
    ok &= motions_study()
    ok &= timing()
    return ok


if __name__ == "__main__":
    import sys

    sys.exit(0 if run() else 1)
