"""The Hand/eye step in headless chromium: a simulated hand-camera image cell (a robot without kinematic errors, so
that the nominal flange poses are exact and only the images' noise remains) has its camera mount solved by every
method, the answer is checked against the simulator's truth.json within its predicted covariance, handeye.json is
saved, the Measure step carries it into the pose cell, and the Identify step starts BASE and TOOL from it and
records that start. A SCARA's parallel axes are refused in words that say what cannot be found.

Screenshots: tests/artifacts/handeye_step_solved.png (the check, the answer and the solved frames in 3-D),
handeye_step_methods.png (the residual chart and the methods side by side), handeye_step_identify.png (the
Identify step's start), handeye_step_scara.png (the refusal).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.stats import chi2

from app.steps import step_number
from calib import se3
from calib.cell import load_cell
from calib.cli import main
from calib.handeye import METHODS
from tests.test_handeye_step import true_mount
from tests.workbench import ARTIFACTS, drawn, goto_step, open_view, screenshot_when, serve, step_state, wait_for_state

pytestmark = pytest.mark.browser


def _solved(served: Any) -> dict[str, Any]:
    return wait_for_state(served, lambda s: s["job"]["name"] == "handeye" and s["job"]["state"] != "running")


def test_the_handeye_step_solves_saves_and_starts_identification(tmp_path: Path, chromium: Any) -> None:
    workspace = tmp_path / "ws"
    workspace.mkdir()
    cell_dir = workspace / "hand-images"
    assert main(["simulate", "--robot", "puma560", "--measure", "images", "--camera", "hand", "--poses", "10",
                 "--verify", "2", "--candidates", "0", "--image-px", "640", "480", "--error-mm", "0",
                 "--error-mrad", "0", "--seed", "3", "--out", str(cell_dir)]) == 0
    X, Y = true_mount(load_cell(cell_dir))
    with serve(cell_dir, workspace) as served:
        page = open_view(chromium, served)
        try:
            page.get_by_text("board images").first.wait_for(timeout=20000)
            goto_step(page, "Hand/eye")
            page.get_by_text("Not solved yet").first.wait_for(timeout=10000)
            page.get_by_role("combobox", name="Method", exact=True).click()
            page.get_by_role("option", name="All methods side by side").click()
            page.mouse.move(400, 700)  # away from the dropdown: its tooltip closes
            wait_for_state(served, lambda s: s["settings"]["handeye"]["method"] == "all", timeout_s=10)
            page.get_by_role("button", name="Solve the camera mount").click()
            state = _solved(served)
            assert state["job"]["state"] == "done", state["job"]
            doc = state["handeye"]
            assert doc["setup"] == "eye-in-hand" and doc["method"] == "refined" and doc["n_poses"] == 12
            assert doc["source"]["flange_poses"] == "nominal robot model" and len(doc["methods"]) == len(METHODS)
            # The images' noise alone: the error in the metric of the predicted covariance is chi-square with 12
            # degrees of freedom (0.999 quantile: one run in a thousand fails by chance).
            e = np.concatenate([se3.pose_error(np.array(doc["T_flange_camera"]), X),
                                se3.pose_error(np.array(doc["T_base_target"]), Y)])
            nees = float(e @ np.linalg.solve(np.array(doc["uncertainty"]["covariance"]), e))
            assert nees < chi2.ppf(0.999, 12), nees
            light = step_state(state, "Hand/eye")
            assert light["level"] == "green" and "Not saved yet" in light["text"], light

            page.get_by_text("Distance from the chosen answer").first.wait_for(timeout=10000)
            page.get_by_text("T_flange_camera is").first.wait_for()  # the distance from the nominal camera
            page.get_by_text(f"{step_number('Hand/eye')}. Hand/eye", exact=True).nth(1).scroll_into_view_if_needed()
            screenshot_when(page, ARTIFACTS / "handeye_step_solved.png", drawn)
            page.get_by_text("Distance from the chosen answer").first.scroll_into_view_if_needed()
            screenshot_when(page, ARTIFACTS / "handeye_step_methods.png", drawn)

            page.get_by_role("button", name="Save handeye.json into the cell").click()
            state = wait_for_state(served, lambda s: (s["handeye"] or {}).get("saved") is not None, timeout_s=20)
            saved = json.loads((cell_dir / "handeye.json").read_text())
            assert saved["T_flange_camera"] == doc["T_flange_camera"] and saved["saved"]["backup"] is None
            assert "Identify) starts BASE and TOOL from it" in step_state(state, "Hand/eye")["text"]

            goto_step(page, "Measure")
            page.get_by_role("button", name="Measure the board images").click()
            state = wait_for_state(served, lambda s: s["job"]["state"] != "running" and "measured" in s["cell"]["name"])
            pose_dir = Path(state["cell"]["path"])
            assert json.loads((pose_dir / "handeye.json").read_text()) == saved  # carried into the pose cell
            assert step_state(state, "Hand/eye")["level"] == "green"  # the pose cell's own solution, restored

            goto_step(page, "Identify")
            page.get_by_text("BASE and TOOL start from the hand/eye solution of").first.wait_for(timeout=10000)
            page.get_by_role("button", name="Identify", exact=True).click()
            state = wait_for_state(served, lambda s: s.get("result") is not None and s["job"]["state"] != "running")
            assert state["result"]["converged"]
            result = json.loads((pose_dir / "identification.json").read_text())
            assert result["initial_base_tool"]["source"] == "handeye", result["initial_base_tool"]
            page.get_by_text("BASE and TOOL started from the hand/eye solution").first.wait_for(timeout=10000)
            screenshot_when(page, ARTIFACTS / "handeye_step_identify.png", drawn)
        finally:
            page.close()


def test_a_scara_is_refused_in_words_that_say_what_cannot_be_found(tmp_path: Path, chromium: Any) -> None:
    workspace = tmp_path / "ws"
    workspace.mkdir()
    cell_dir = workspace / "scara"
    assert main(["simulate", "--robot", "scara", "--poses", "10", "--verify", "0", "--candidates", "0",
                 "--noise", "handeye-I", "--seed", "2", "--out", str(cell_dir)]) == 0
    config = json.loads((cell_dir / "cell.json").read_text())
    config["measurement"]["measured_from"] = {"mount": "hand"}  # as a measured hand-camera image cell says
    (cell_dir / "cell.json").write_text(json.dumps(config))
    with serve(cell_dir, workspace) as served:
        page = open_view(chromium, served)
        try:
            page.get_by_text("Intelledex SCARA").first.wait_for(timeout=20000)
            goto_step(page, "Hand/eye")
            page.get_by_role("button", name="Solve the camera mount").click()
            state = _solved(served)
            assert state["job"]["state"] == "failed" and state["handeye"] is None
            key = str(step_number("Hand/eye"))  # the failure's message lands just after the job's state
            state = wait_for_state(served, lambda s: key in s["messages"])
            text = state["messages"][key]["text"]
            assert "rotation axes (nearly) parallel" in text and "cannot be found" in text, text
            page.get_by_text("cannot be found").first.wait_for(timeout=10000)  # in the panel's red light
            page.mouse.move(400, 700)
            screenshot_when(page, ARTIFACTS / "handeye_step_scara.png", drawn)
        finally:
            page.close()
