"""Workbench speed (issue 5): the scene update, the page load, and the live selection plot's cost.

- Scene update of 1,000 poses (measured and predicted frames, residual lines, points), server side:
  at most 50 ms; compared with drawing the same 1,000 measured frames one `add_frame` at a time.
- Page load in headless chromium: from `goto` to the calibrated robot drawn (its orange pixels on the
  canvas), next to the time to the canvas itself (skipped when chromium is missing).
- Simulated annealing with the live plot attached (a uPlot handle fed from the search thread) at most
  10 % slower than the same search without it (same seed, same path; best of 3 each).
"""

from __future__ import annotations

import contextlib
import io
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from app.analysis import pool_rows
from app.server import start_workbench
from calib.identify import calibrate_cell, run_to_json
from tests.bench import best_time

REPO = Path(__file__).resolve().parents[2]


def scene_update(tmp: Path) -> bool:
    from calib.sim import noise_preset, simulate, write_simulated_cell

    sim = simulate("puma560", n_calibration=800, n_verification=200, n_candidates=50, noise=noise_preset("II"),
                   rng=np.random.default_rng(5), seed=5)
    write_simulated_cell(sim, tmp / "big")
    with start_workbench(tmp / "big", port=0, workspace=tmp / "ws") as wb:
        sp = wb.scene.poses
        assert sp is not None and int(sp.measured.sum()) == 1000
        chosen = list(sp.ids[:12])
        t_push = best_time(lambda: wb.scene.push_poses(sp, chosen), 10)
        rows = np.flatnonzero(sp.measured)

        def one_by_one() -> None:
            with wb.viser.atomic():
                for k in rows:
                    T = sp.T_meas[k]
                    wb.viser.scene.add_frame(f"/bench/frame_{k}", position=T[:3, 3], axes_length=0.05)

        t_single = best_time(one_by_one, 3)
        for k in rows:
            wb.viser.scene.add_frame(f"/bench/frame_{k}").remove()
    ok = t_push <= 0.050
    print(f"scene update, 1,000 poses (frames, predicted frames, residual lines, points): {t_push * 1e3:.1f} ms "
          f"(budget 50 ms) {'ok' if ok else 'TOO SLOW'}; 1,000 frames one add_frame at a time: "
          f"{t_single * 1e3:.0f} ms, {t_single / t_push:.0f}x slower")
    return ok


def page_load(tmp: Path) -> bool:
    try:
        from playwright.sync_api import sync_playwright

        from tests.conftest import CHROMIUM, CHROMIUM_ARGS
        from tests.workbench import orange_mask
    except ImportError:
        print("page load: playwright is not installed, skipped")
        return True
    if not CHROMIUM.exists():
        print(f"page load: {CHROMIUM} is missing, skipped")
        return True
    cell = tmp / "puma"
    shutil.copytree(REPO / "datasets" / "puma560-sim", cell)
    with start_workbench(cell, port=0, workspace=tmp / "ws2") as wb:
        wb.session.set_result(run_to_json(calibrate_cell(wb.session.cell, cross_validation="never")))
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
            try:
                times = []
                for _ in range(2):
                    page = browser.new_page(viewport={"width": 1280, "height": 800})
                    t0 = time.perf_counter()
                    page.goto(wb.view_url)
                    page.wait_for_selector("canvas")
                    t_canvas = time.perf_counter() - t0
                    while orange_mask(page.screenshot()).sum() < 2000:
                        if time.perf_counter() - t0 > 30:
                            print("page load: the robot was not drawn within 30 s")
                            return False
                    times.append((t_canvas, time.perf_counter() - t0))
                    page.close()
            finally:
                browser.close()
    t_canvas, t_robot = min(times, key=lambda t: t[1])
    print(f"page load in headless chromium (SwiftShader): canvas after {t_canvas:.2f} s, calibrated robot drawn "
          f"after {t_robot:.2f} s ({t_robot / t_canvas:.1f}x the canvas time)")
    return True


def live_plot(tmp: Path) -> bool:
    import viser

    from app import planning
    from app.wizard.plan import LivePlot
    from calib.cell import load_cell

    cell = load_cell(REPO / "datasets" / "puma560-sim")
    rows = pool_rows(cell, "candidate", 0.0)
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        handle = server.gui.add_uplot((np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1)),
                                      ({"label": "i"}, {"label": "current"}, {"label": "best"}, {"label": "T"}),
                                      scales={"x": {"time": False}})
        plot = LivePlot(handle)

        def run(tick: object) -> object:
            return planning.run_selection(cell, rows, convention="auto", subset="complete", m=12, method="sa",
                                          measure="cond", iterations=30000, seed=3, tick=tick,  # type: ignore[arg-type]
                                          cancel=threading.Event())

        plain, plotted = [], []
        for _ in range(3):
            for label, tick, out in (("plain", lambda t: None, plain), ("plot", plot.add, plotted)):
                t = time.perf_counter()
                sel = run(tick)
                out.append((time.perf_counter() - t, sel.result.ids))  # type: ignore[attr-defined]
                del label
        t_plain, t_plot = min(t for t, _ in plain), min(t for t, _ in plotted)
        same = plain[0][1] == plotted[0][1]
    finally:
        server.stop()
    ratio = t_plot / t_plain
    ok = ratio <= 1.10 and same
    print(f"simulated annealing, 30,000 proposals on 200 candidates: {t_plain:.2f} s without the live plot, "
          f"{t_plot:.2f} s with it: ratio {ratio:.3f} (ceiling 1.10), same selection: {same} "
          f"{'ok' if ok else 'TOO SLOW'}")
    return ok


def run() -> bool:
    with tempfile.TemporaryDirectory(prefix="robocal-bench-") as tmp:
        root = Path(tmp)
        ok = scene_update(root)
        ok &= live_plot(root)
        ok &= page_load(root)
    return ok


if __name__ == "__main__":
    raise SystemExit(0 if run() else 1)
