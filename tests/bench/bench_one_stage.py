"""One-stage robot + camera calibration (issue 13, book chapter 7 and chapter 13 section III.C), three studies:

1. Timing: one-stage of 50 poses x 54 image points against two-stage (per-pose PnP, then pose-based
   identification) in the same run, as a ratio.
2. One-stage against two-stage over seeds, on the same 0.1 px image points, measured against the truth on fresh
   configurations: with an imperfect prior camera (focal lengths 0.5 % off, image centre 3 px off) and with the
   perfect one, the camera mode chosen as --refine-camera auto chooses it on a cell (cross-validation). Floors:
   the ratio two-stage / one-stage at least 5 with the imperfect prior, at least 1/1.1 with the perfect one
   (mean over seeds).
3. The PUMA monocular study of section III.C (Tables 13.3.3, 13.3.4) on the digital twin: MCPC, true robot =
   nominal + U[+-2 mm, +-5 mrad], 52 configurations (39 calibration, 13 held out), 5 image points per
   configuration, image noise set so that the camera's ED error (a pixel's error carried to the board at its
   depth) is about 0.05 mm; iterations (book: at most 5), held-out true position error (book: about 0.2 mm),
   one-stage against two-stage, both from a prior camera as a good calibration leaves it (focal lengths 0.1 %
   off, centre 1 px off; the camera mode chosen by cross-validation), and with against without modelling the
   lens distortion (book: markedly better with it).

    python -m tests.bench.bench_one_stage [SEEDS]
"""

from __future__ import annotations

import sys
import time

import numpy as np

#: The PUMA study's prior camera: as a good camera calibration leaves it (focal lengths 0.1 % off, centre 1 px).
PRIOR_FOCAL = 0.001
PRIOR_CENTRE_PX = 1.0


def _timing() -> bool:
    from calib.identify import one_stage, two_stage
    from tests.test_one_stage import imperfect, scene

    s = scene("hand", n_cal=50, n_ver=1, noise_px=0.1, seed=7)
    prior = imperfect(s.camera)
    two_s, one_s = [], []
    for _ in range(3):
        t = time.perf_counter()
        two = two_stage(s.model, s.calibration, prior)
        two_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        fit = one_stage(s.model, s.calibration, prior, start=two.params, W=two.W)
        one_s.append(time.perf_counter() - t)
    print(f"timing: {len(s.calibration)} poses x {s.calibration.n_points // len(s.calibration)} image points, "
          f"{fit.observability.n_parameters} parameters (camera {fit.camera_mode}): two-stage {min(two_s):.3f} s, "
          f"one-stage {min(one_s):.3f} s after it ({fit.iterations} iterations): one-stage / two-stage "
          f"{min(one_s) / min(two_s):.2f}, one-stage with its start {(min(one_s) + min(two_s)) / min(two_s):.2f}x "
          "two-stage")
    return True


def _comparison(seeds: int) -> bool:
    from calib.identify import one_stage, two_stage
    from calib.identify._one_stage_cell import camera_cross_validation
    from tests.test_one_stage import imperfect, scene, true_position_rms_m

    ratios: dict[str, list[float]] = {"imperfect": [], "perfect": []}
    for seed in range(seeds):
        s = scene("hand", noise_px=0.1, seed=100 + seed)
        for label, prior in (("imperfect", imperfect(s.camera)), ("perfect", s.camera)):
            two = two_stage(s.model, s.calibration, prior)
            mode = camera_cross_validation(s.model, s.calibration, prior, two, level="complete",
                                           rng=np.random.default_rng(seed))["recommended"]
            fit = one_stage(s.model, s.calibration, prior, start=two.params, W=two.W, refine_camera=mode)
            e2, e1 = true_position_rms_m(two, s), true_position_rms_m(fit, s)
            ratios[label].append(e2 / e1)
            print(f"seed {seed}, {label} prior: true position RMS on fresh configurations two-stage {e2 * 1e3:.4f} mm, "
                  f"one-stage {e1 * 1e3:.4f} mm (camera {fit.camera_mode}), ratio {e2 / e1:.2f}")
    imp, per = float(np.mean(ratios["imperfect"])), float(np.mean(ratios["perfect"]))
    ok = imp >= 5.0 and per >= 1 / 1.1
    print(f"one-stage against two-stage over {seeds} seeds: ratio {imp:.2f} with the imperfect prior (floor 5), "
          f"{per:.2f} with the perfect prior (floor 0.91): {'met' if ok else 'NOT met'}")
    return ok


def _puma_study(seeds: int) -> bool:
    from calib.camera import Camera
    from calib.identify import one_stage, two_stage
    from calib.identify._one_stage_cell import camera_cross_validation
    from tests.test_one_stage import imperfect, scene, true_position_rms_m

    five = [0, 8, 22, 45, 53]  # the board's four corners and a point near its centre
    ed_target_m = 0.05e-3
    rows = []
    for seed in range(seeds):
        probe = scene("hand", n_cal=39, n_ver=13, seed=200 + seed, convention="mcpc", point_ids=five)
        # the camera's ED error: a pixel's error at the board's depth; noise chosen so that it is about 0.05 mm
        depth_m = float(np.linalg.norm(probe.true_model.fk(None, probe.calibration.qs)[:, :3, 3], axis=1).mean())
        noise_px = ed_target_m * probe.camera.K[0, 0] / depth_m
        s = scene("hand", n_cal=39, n_ver=13, seed=200 + seed, convention="mcpc", point_ids=five, noise_px=noise_px)
        s = type(s)(s.camera, s.model, s.true_model, s.calibration, s.verification, s.verification.qs)
        prior = imperfect(s.camera, focal=PRIOR_FOCAL, centre_px=PRIOR_CENTRE_PX)
        no_dist = Camera(prior.K, np.zeros_like(prior.dist), prior.image_size_px)
        two = two_stage(s.model, s.calibration, prior)
        mode = camera_cross_validation(s.model, s.calibration, prior, two, level="complete",
                                       rng=np.random.default_rng(seed))["recommended"]
        fit = one_stage(s.model, s.calibration, prior, start=two.params, W=two.W, refine_camera=mode)
        two_nd = two_stage(s.model, s.calibration, no_dist)
        fit_nd = one_stage(s.model, s.calibration, no_dist, start=two_nd.params, W=two_nd.W,
                           refine_camera="intrinsics")
        rows.append((noise_px, fit.iterations, true_position_rms_m(fit, s), true_position_rms_m(two, s),
                     true_position_rms_m(fit_nd, s)))
        print(f"PUMA seed {seed}: MCPC, {fit.observability.n_parameters} parameters, image noise {noise_px:.3f} px "
              f"(ED 0.05 mm at the board's mean depth); camera {mode}; one-stage {fit.iterations} iterations; "
              f"held-out true position RMS one-stage {rows[-1][2] * 1e3:.4f} mm, two-stage {rows[-1][3] * 1e3:.4f} "
              f"mm, one-stage without distortion {rows[-1][4] * 1e3:.4f} mm")
    a = np.array(rows)
    print(f"PUMA monocular study over {seeds} seeds (39 + 13 configurations, 5 points each): iterations max "
          f"{int(a[:, 1].max())} (book: at most 5), held-out position RMS one-stage {a[:, 2].mean() * 1e3:.4f} mm "
          f"(book: about 0.2 mm), two-stage {a[:, 3].mean() * 1e3:.4f} mm, one-stage without distortion "
          f"{a[:, 4].mean() * 1e3:.4f} mm")
    return bool(a[:, 2].mean() <= a[:, 3].mean() and a[:, 2].mean() < a[:, 4].mean())


def run(seeds: int = 5) -> bool:
    ok = _timing()
    ok &= _comparison(seeds)
    ok &= _puma_study(seeds)
    return ok


if __name__ == "__main__":
    sys.exit(0 if run(*(int(a) for a in sys.argv[1:2])) else 1)
