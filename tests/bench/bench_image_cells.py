"""Image cells end to end over seeds (issue 11, "Must show"): simulated hand- and fixed-camera cells rendered as
images, measured and identified; the held-out position RMS (against the true poses of the verification rows, and
against their measured poses as the result JSON gives it) as a ratio to the same cell given the exact poses plus
noise drawn from each measured pose's own covariance (the twin, measured in the same run: the mean over its
draws); NEES per row; time per image. Floor: the mean ratio against the truth over seeds at most 1.2 per mount.

    python -m tests.bench.bench_image_cells [SEEDS] [WIDTH HEIGHT] [--stereo]

--stereo simulates each mount with a stereo rig (two images per row, measured together).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TWIN_DRAWS = 16


def run(seeds: int = 5, image_px: tuple[int, int] = (640, 480), stereo: bool = False) -> bool:
    from calib.camera import measure_image_cell
    from calib.cell import load_cell
    from calib.sim import RenderOptions, simulate_image_cell, write_image_cell
    from tests.test_image_cells import N_CAL, N_VER, heldout_rms_m, nees_per_row, twin_cell

    ok = True
    for mount in ("hand", "fixed"):
        ratios, measured_ratios, nees_all, render_s, measure_s = [], [], [], [], []
        for seed in range(seeds):
            with tempfile.TemporaryDirectory() as tmp:
                sim = simulate_image_cell("puma560", mount=mount, n_calibration=N_CAL, n_verification=N_VER,
                                          n_candidates=0, rng=np.random.default_rng(seed),
                                          options=RenderOptions(image_size_px=image_px), stereo=stereo)
                t = time.perf_counter()
                write_image_cell(sim, Path(tmp) / "cell")
                render_s.append((time.perf_counter() - t) / (N_CAL + N_VER))
                t = time.perf_counter()
                cell = measure_image_cell(load_cell(Path(tmp) / "cell")).cell
                measure_s.append((time.perf_counter() - t) / (N_CAL + N_VER))
            after, before, after_true = heldout_rms_m(cell)
            rng = np.random.default_rng(1000 + seed)
            twins = np.array([heldout_rms_m(twin_cell(cell, rng)) for _ in range(TWIN_DRAWS)])
            nees = nees_per_row(cell)
            ratios.append(after_true / twins[:, 2].mean())
            measured_ratios.append(after / twins[:, 0].mean())
            nees_all.append(nees)
            print(f"{mount} seed {seed}: held-out against the truth {after_true * 1e3:.4f} mm, twin "
                  f"{twins[:, 2].mean() * 1e3:.4f} mm (draws {twins[:, 2].min() * 1e3:.4f}-"
                  f"{twins[:, 2].max() * 1e3:.4f}), ratio {ratios[-1]:.3f}; against the measured poses "
                  f"{after * 1e3:.4f} mm (before {before * 1e3:.2f} mm), twin {twins[:, 0].mean() * 1e3:.4f} mm, "
                  f"ratio {measured_ratios[-1]:.3f}; NEES per row mean {nees.mean():.2f}")
        pooled = np.concatenate(nees_all)
        mean_ratio = float(np.mean(ratios))
        ok &= mean_ratio <= 1.2
        name = f"{mount} stereo" if stereo else mount
        print(f"{name}: mean ratio to the twin {mean_ratio:.3f} against the truth, {np.mean(measured_ratios):.3f} "
              f"against the measured poses, over {seeds} seeds (floor 1.2 on the first: "
              f"{'met' if mean_ratio <= 1.2 else 'NOT met'}); NEES per row {pooled.mean():.2f} over {len(pooled)} "
              f"rows (6 expected); {image_px[0]} x {image_px[1]} px: render {np.mean(render_s):.2f} s, measure "
              f"{np.mean(measure_s) * 1e3:.0f} ms per image")
    return ok


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:] if a != "--stereo"]
    sys.exit(0 if run(args[0] if args else 5, (args[1], args[2]) if len(args) == 3 else (640, 480),
                      "--stereo" in sys.argv) else 1)
