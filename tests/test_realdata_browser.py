"""The workbench on the real UR10 import in headless chromium: identify the complete model, see the
Verify light amber with cross-validation's recommendation, switch to the recommended fit with one
click, and see the verdict change; plan and measure say "not needed". Screenshots of every step:
tests/artifacts/ur10_step<N>.png, with ur10_step6_complete.png and ur10_step6_recommended.png."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from app.steps import step_number
from calib.cli import main
from tests.workbench import ARTIFACTS, drawn, goto_step, open_view, screenshot_when, serve, step_state, wait_for_state

DATA = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "ur10-figaroh"
pytestmark = [pytest.mark.browser, pytest.mark.realdata,
              pytest.mark.skipif(not (DATA / "calibration.csv").exists(), reason="shared UR10 data set not present")]



def test_ur10_verdict_follows_cross_validation(tmp_path: Path, chromium: Any) -> None:
    cell = tmp_path / "ur10"
    assert main(["import", "figaroh", str(DATA / "calibration.csv"), "--urdf", str(DATA / "urdf" / "ur10_robot.urdf"),
                 "--base-link", "base_link", "--tool-link", "wrist_3_link", "--out", str(cell)]) == 0
    with serve(cell, tmp_path / "ws") as served:
        page = open_view(chromium, served)
        try:
            page.get_by_text("Cell ready").wait_for(timeout=20000)
            screenshot_when(page, ARTIFACTS / "ur10_step1.png", drawn)
            goto_step(page, "Model")
            page.get_by_role("button", name="Check identifiability").click()
            page.get_by_text("SVD rank test on").wait_for(timeout=30000)
            screenshot_when(page, ARTIFACTS / "ur10_step2.png", drawn)
            steps = served.state()["steps"]
            for title in ("Plan poses", "Measure"):  # a measured import needs no planning or measuring
                k = str(step_number(title))
                assert steps[k]["level"] == "grey" and "already measured" in steps[k]["text"], steps[k]
            goto_step(page, "Plan poses")
            screenshot_when(page, ARTIFACTS / "ur10_step3.png", drawn)
            goto_step(page, "Measure")
            screenshot_when(page, ARTIFACTS / "ur10_step4.png", drawn)
            goto_step(page, "Identify")
            page.get_by_role("button", name="Identify", exact=True).click()
            state = wait_for_state(served, lambda s: s.get("result") is not None)
            assert state["result"]["subset"] == "complete"
            page.get_by_text("Converged in").first.wait_for(timeout=30000)
            screenshot_when(page, ARTIFACTS / "ur10_step5.png", drawn)
            goto_step(page, "Verify")
            button = page.get_by_role("button", name="Use the recommended fit", exact=False)
            button.wait_for(timeout=20000)
            verify = step_state(state, "Verify")
            assert verify["level"] == "amber", verify  # was green for 4.99 -> 4.51 mm
            assert "cross-validation prefers another fit" in verify["text"] and "Use the" in verify["text"]
            page.get_by_text("Cross-validation", exact=False).first.scroll_into_view_if_needed()
            screenshot_when(page, ARTIFACTS / "ur10_step6_complete.png", drawn)

            recommended = button.inner_text()
            subset = recommended.partition("(")[2].rstrip(")").split(",")[0]  # "... fit (base-tool)"
            assert subset and subset != "complete", recommended
            button.click()
            state = wait_for_state(served, lambda s: s.get("result") is not None and s["result"]["subset"] == subset
                              and s["job"]["state"] != "running")
            new = step_state(state, "Verify")
            assert "cross-validation prefers another fit" not in new["text"], new
            page.get_by_text("(used)", exact=False).first.wait_for(timeout=20000)
            page.get_by_text(new["text"][:40], exact=False).first.scroll_into_view_if_needed()
            screenshot_when(page, ARTIFACTS / "ur10_step6_recommended.png", drawn)
            goto_step(page, "Report and export")
            page.get_by_text("Everything can be downloaded").wait_for()
            screenshot_when(page, ARTIFACTS / "ur10_step7.png", drawn)
        finally:
            page.close()
