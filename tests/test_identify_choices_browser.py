"""The Identify step's choices in headless chromium: the method on a pose cell (auto says which it used and
why; linear on rows that cannot give it is refused in words), and on an image cell one-stage against
two-stage (two-stage asks for the Measure step; one-stage runs on the images and shows its held-out pixel
and pose errors beside two-stage's and the refined camera, the numbers of the recorded result, which
Verify then reads, and whose calibrated robot the scene draws and the Report exports).

Screenshots: tests/artifacts/identify_choices_method.png, identify_choices_one_stage.png,
identify_choices_verify.png.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.analysis import calibrated_urdf, identified_models
from app.identify_choices import camera_rows, one_stage_comparison
from calib.cell import load_cell
from calib.cli import main
from calib.identify import calibrate_image_cell
from calib.report._format import deg, mm, sig
from tests.workbench import (
    ARTIFACTS,
    copy_default_cell,
    drawn,
    goto_step,
    open_view,
    screenshot_when,
    serve,
    step_state,
    wait_for_state,
)

pytestmark = pytest.mark.browser


def _choose(page: Any, label: str, option: str) -> None:
    page.get_by_role("combobox", name=label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def _recorded(cell: Path) -> dict[str, Any]:
    config = json.loads((cell / "cell.json").read_text())
    return json.loads((cell / config["latest_identification"]).read_text())


def test_the_method_choice_on_a_pose_cell(tmp_path: Path, chromium: Any) -> None:
    cell = copy_default_cell(tmp_path)
    with serve(cell, tmp_path / "ws") as served:
        page = open_view(chromium, served)
        try:
            goto_step(page, "Identify")
            page.get_by_text("auto: the error model from nominal").first.wait_for(timeout=20000)
            _choose(page, "Identification method", "linear")
            page.get_by_text("linear: the book's closed-form solution").first.wait_for(timeout=10000)
            page.get_by_role("button", name="Identify", exact=True).click()
            # These rows release no joint alone: the linear method is refused, in words, with what to measure.
            problem = page.locator(".robocal-status.robocal-red", has_text="release_configurations").first
            problem.wait_for(timeout=60000)
            assert problem.inner_text().startswith("Problem.") and "Traceback" not in page.inner_text("body")
            assert served.state()["result"] is None

            _choose(page, "Identification method", "auto")
            page.get_by_role("button", name="Identify", exact=True).click()
            state = wait_for_state(served, lambda s: s["result"] is not None and s["job"]["state"] == "done")
            result = _recorded(cell)
            assert result["method"]["requested"] == "auto" and result["method"]["used"] == "error-model"
            assert state["result"]["calibration"] == result["calibration"]
            page.get_by_text("Method: error-model (asked: auto)").first.wait_for(timeout=10000)
            assert "the linear methods cannot run on these rows" in page.inner_text("body")
            assert step_state(served.state(), "Identify")["level"] in ("green", "amber")
            screenshot_when(page, ARTIFACTS / "identify_choices_method.png", drawn)
        finally:
            page.close()


def test_one_stage_against_two_stage_on_an_image_cell(tmp_path: Path, chromium: Any) -> None:
    workspace = tmp_path / "ws"
    workspace.mkdir()
    cell = workspace / "hand-images"
    assert main(["simulate", "--robot", "puma560", "--measure", "images", "--camera", "hand", "--poses", "12",
                 "--verify", "6", "--candidates", "0", "--image-px", "640", "480", "--seed", "3",
                 "--out", str(cell)]) == 0
    with serve(cell, workspace) as served:
        page = open_view(chromium, served)
        try:
            goto_step(page, "Identify")
            # Two-stage (the default) needs the poses measured first.
            ident = step_state(served.state(), "Identify")
            assert ident["level"] == "red" and not ident["can_run"] and "Measure" in ident["text"]
            assert page.get_by_role("button", name="Identify", exact=True).is_disabled()
            _choose(page, "Approach", "One-stage (robot and camera from the image points)")
            page.get_by_role("combobox", name="Refine camera", exact=True).wait_for(timeout=10000)
            _choose(page, "Refine camera", "Intrinsics: focal lengths and image centre")
            wait_for_state(served, lambda s: step_state(s, "Identify")["can_run"])
            page.get_by_role("button", name="Identify", exact=True).click()
            wait_for_state(served, lambda s: s["result"] is not None and s["job"]["state"] == "done", timeout_s=180)
            result = _recorded(cell)
            assert result["method"] == "one-stage" and result["camera"]["mode"] == "intrinsics"
            page.locator("table.robocal-one-stage").wait_for(timeout=20000)
            # The panel's numbers are the recorded result's, one-stage against two-stage on the held-out views.
            table = page.locator("table.robocal-one-stage").inner_text()
            rows = one_stage_comparison(result)
            assert [r["method"] for r in rows] == ["one-stage", "two-stage", "nominal (before)"]
            for r in rows:
                for text in (sig(r["rms_px"]), mm(r["position_rms_m"]), deg(r["orientation_rms_rad"])):
                    assert text in table, (text, table)
            # The simulated camera is the truth: one-stage is no worse than two-stage held out (pixels), and
            # both far better than the nominal robot.
            one, two, before = rows
            assert one["rms_px"] < 1.5 * two["rms_px"] and one["rms_px"] < 0.05 * before["rms_px"]
            camera = page.locator("table.robocal-camera").inner_text()
            for c in camera_rows(result):
                assert f"{c['refined']:.3f}" in camera and f"{c['std']:.3f}" in camera
            assert "Method: one-stage (hand camera), camera refined: intrinsics" in page.inner_text("body")
            screenshot_when(page, ARTIFACTS / "identify_choices_one_stage.png", drawn)

            goto_step(page, "Verify")  # Verify reads the recorded one-stage result
            page.get_by_text("Forward verification on").first.wait_for(timeout=20000)
            assert "Traceback" not in page.inner_text("body")
            screenshot_when(page, ARTIFACTS / "identify_choices_verify.png", drawn)
        finally:
            page.close()
    # The calibrated robot the scene draws and Report exports is the one-stage fit's world model, exactly.
    run = calibrate_image_cell(load_cell(cell), level="complete", refine_camera="intrinsics")
    model, params, _ = identified_models(load_cell(cell), result)
    qs = np.asarray(load_cell(cell).q)
    np.testing.assert_allclose(model.fk(params, qs), run.after.world_urdf_model().fk(None, qs), atol=1e-9)
    assert "<robot" in calibrated_urdf(load_cell(cell), result)
