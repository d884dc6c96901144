"""The Camera step in headless chromium: a simulated hand-camera image cell's own images are calibrated, the
result is checked against the camera that rendered them (truth.json) and against its own predicted uncertainty,
the thumbnails, charts and 3-D views are drawn, and saving writes camera.json into the cell with the previous one
kept, for the Measure step to use.

Screenshots: tests/artifacts/camera_step_calibrated.png (the panel and the camera calibration views in 3-D),
camera_step_images.png (the per-image results further down the panel).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.steps import step_number
from calib.camera import read_camera_json
from calib.cli import main
from tests.workbench import ARTIFACTS, drawn, goto_step, open_view, screenshot_when, serve, step_state, wait_for_state

pytestmark = pytest.mark.browser


def test_the_camera_step_calibrates_an_image_cells_camera_and_saves_it(tmp_path: Path, chromium: Any) -> None:
    workspace = tmp_path / "ws"
    workspace.mkdir()
    cell = workspace / "hand-images"
    assert main(["simulate", "--robot", "puma560", "--measure", "images", "--camera", "hand", "--poses", "12",
                 "--verify", "4", "--candidates", "0", "--image-px", "640", "480", "--seed", "3",
                 "--out", str(cell)]) == 0
    stated = (cell / "camera.json").read_bytes()
    truth = json.loads((cell / "truth.json").read_text())["images"]["camera"]
    with serve(cell, workspace) as served:
        page = open_view(chromium, served)
        try:
            page.get_by_text("board images").first.wait_for(timeout=20000)
            assert step_state(served.state(), "Camera")["level"] == "amber"  # not calibrated here yet
            goto_step(page, "Camera")
            page.get_by_text("Not calibrated here yet").first.wait_for(timeout=10000)
            page.get_by_role("button", name="Calibrate from the folder").click()
            state = wait_for_state(served, lambda s: s["camera"] is not None and s["job"]["state"] != "running")
            assert state["job"]["state"] == "done", state["job"]
            camera = state["camera"]
            assert camera["usable"] == camera["images"] == 16 and all(v["status"] == "found" for v in camera["views"])
            # The images were rendered by truth.json's camera: its true error (a grid of pixels back-projected by the
            # estimate, re-projected by the truth) must be of the size the calibration predicts for itself. One
            # calibration is one sample of that error: 3 times the predicted RMS is far in the tail.
            true_rms = camera["true_error"]["rms_px"]
            assert 0 < true_rms < 3 * camera["uncertainty_rms_px"], (true_rms, camera["uncertainty_rms_px"])
            K, K_true = np.array(camera["camera"]["K"]), np.array(truth["K"])
            assert np.allclose(K, K_true, rtol=5e-3), (K, K_true)
            light = step_state(state, "Camera")
            assert light["level"] == camera["verdict"]["level"] and light["text"].startswith(camera["verdict"]["text"])
            assert "Not saved yet" in light["text"]

            page.get_by_text("From the folder images").first.wait_for(timeout=10000)
            thumbnail = page.locator("img[alt='cal0000.png']")  # a thumbnail with its corners and residuals
            thumbnail.wait_for(timeout=10000)
            page.get_by_text(f"{step_number('Camera')}. Camera", exact=True).nth(1).scroll_into_view_if_needed()
            screenshot_when(page, ARTIFACTS / "camera_step_calibrated.png", drawn)

            page.get_by_role("button", name="Save camera.json into the cell").click()
            state = wait_for_state(served, lambda s: (s["camera"] or {}).get("saved") is not None, timeout_s=20)
            assert state["camera"]["saved"]["backup"] == "camera.previous-1.json"
            assert (cell / "camera.previous-1.json").read_bytes() == stated  # the previous camera is kept
            saved = read_camera_json(cell / "camera.json")
            assert np.array_equal(saved.camera.K, K) and saved.method == "nonlinear"
            assert json.loads((cell / "cell.json").read_text())["measurement"]["camera"] == "camera.json"
            assert "Saved as the cell's camera.json" in step_state(state, "Camera")["text"]

            thumbnail.scroll_into_view_if_needed()
            screenshot_when(page, ARTIFACTS / "camera_step_images.png", drawn)
        finally:
            page.close()
