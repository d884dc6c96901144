"""An image cell in the workbench (headless chromium): a simulated hand-camera cell of rendered board images is
opened, its identifiability checked, its images measured in step 4 into a pose cell (opened beside it, each
pose with its covariance), and that pose cell identified and verified.

Screenshots: tests/artifacts/image_cell_step1.png, image_cell_step4.png, image_cell_step6.png.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from calib.cell import load_cell
from calib.cli import main
from tests.workbench import ARTIFACTS, drawn, goto_step, open_view, screenshot_when, serve, step_state, wait_for_state

pytestmark = pytest.mark.browser


def test_an_image_cell_is_measured_and_identified_in_the_workbench(tmp_path: Path, chromium: Any) -> None:
    workspace = tmp_path / "ws"
    workspace.mkdir()
    cell = workspace / "hand-images"
    assert main(["simulate", "--robot", "puma560", "--measure", "images", "--camera", "hand", "--poses", "20",
                 "--verify", "10", "--candidates", "0", "--image-px", "640", "480", "--seed", "3",
                 "--out", str(cell)]) == 0
    with serve(cell, workspace) as served:
        page = open_view(chromium, served)
        try:
            page.get_by_text("board images").first.wait_for(timeout=20000)
            screenshot_when(page, ARTIFACTS / "image_cell_step1.png", drawn)
            assert step_state(served.state(), "Measure")["level"] == "amber"

            goto_step(page, "Model")
            page.get_by_role("button", name="Check identifiability").click()
            page.get_by_text("SVD rank test on").wait_for(timeout=30000)

            goto_step(page, "Measure")
            page.get_by_role("button", name="Measure the board images").click()
            state = wait_for_state(served, lambda s: s["job"]["state"] != "running" and "measured" in s["cell"]["name"])
            pose_dir = Path(state["cell"]["path"])
            assert pose_dir.parent == workspace and pose_dir != cell
            pose_cell = load_cell(pose_dir)
            assert pose_cell.kind == "pose" and pose_cell.covariances is not None
            assert int(pose_cell.measured.sum()) >= 25  # the board is found in (nearly) every image
            assert load_cell(cell).kind == "image"  # the image cell is kept
            goto_step(page, "Measure")
            screenshot_when(page, ARTIFACTS / "image_cell_step4.png", drawn)

            goto_step(page, "Identify")
            page.get_by_role("button", name="Identify", exact=True).click()
            state = wait_for_state(served, lambda s: s.get("result") is not None and s["job"]["state"] != "running")
            result = state["result"]
            assert result["converged"]
            after = result["verification"]["after"]["position_rms_m"]
            before = result["verification"]["before"]["position_rms_m"]
            assert after < 0.5 * before, (before, after)
            goto_step(page, "Verify")
            page.get_by_text("Forward verification on").wait_for(timeout=20000)
            screenshot_when(page, ARTIFACTS / "image_cell_step6.png", drawn)
            assert step_state(state, "Verify")["level"] in ("green", "amber")
        finally:
            page.close()
