"""Every step of the workbench on the simulated SCARA cell (a prismatic joint, a small robot) in headless
chromium: framed in the view, the plan's margin in mm, identification and verification, the report.

Screenshots: tests/artifacts/scara_step<N>.png (look at them). Each is checked for a drawn 3-D view with
the robot's orange in it (a SCARA that sits tiny in a corner has few orange pixels) and each step's light
for what the step has done.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest

from tests.workbench import (
    ARTIFACTS,
    REPO,
    drawn,
    goto_step,
    open_view,
    orange_mask,
    screenshot_when,
    serve,
    step_state,
)

pytestmark = pytest.mark.browser

SCARA = REPO / "datasets" / "scara-sim", step_state, ARTIFACTS, REPO
def _shot(page: Any, step: int, min_orange: int = 0) -> bytes:
    """The step's screenshot; from step 5 on the calibrated robot is drawn in orange, `min_orange` pixels."""
    def ready(png: bytes) -> bool:
        return drawn(png) and int(orange_mask(png).sum()) > min_orange

    png = screenshot_when(page, ARTIFACTS / f"scara_step{step}.png", ready)
    assert drawn(png), f"step {step}: the 3-D view is blank"
    assert int(orange_mask(png).sum()) >= min_orange, f"step {step}: the calibrated robot is not in view"
    return png


def test_every_step_on_the_scara_cell(tmp_path: Path, chromium: Any) -> None:
    cell = tmp_path / "scara-sim"
    shutil.copytree(SCARA, cell)
    with serve(cell, tmp_path / "ws") as served:
        page = open_view(chromium, served)
        try:
            page.get_by_text("Cell ready").wait_for(timeout=20000)
            assert "SCARA" in page.get_by_text("SCARA").first.inner_text()
            _shot(page, 1)

            goto_step(page, "Model")
            page.get_by_role("button", name="Check identifiability").click()
            page.get_by_text("SVD rank test on").wait_for(timeout=20000)
            _shot(page, 2)
            assert step_state(served.state(), "Model")["level"] in ("green", "amber")

            goto_step(page, "Plan poses")
            assert page.get_by_label("Limit margin (deg, mm)", exact=True).input_value() == "2"
            box = page.get_by_label("Poses to select (m)", exact=True)
            box.fill("8")
            box.press("Enter")
            box = page.get_by_label("Iterations", exact=True)
            box.fill("1500")
            box.press("Enter")
            page.get_by_role("button", name="Run selection").click()
            page.get_by_text("Chose 8 of").wait_for(timeout=30000)
            _shot(page, 3)

            goto_step(page, "Measure")
            page.get_by_role("button", name="Acquire from digital twin").click()
            page.get_by_text("8 of 8").wait_for(timeout=20000)
            _shot(page, 4)
            flags = served.state()["measure"].get("flags", {})
            near = [rid for rid, f in flags.items() if any("near its limit" in x for x in f)]
            assert not near, f"the planner picked poses the measure step flags near a limit: {near}"

            goto_step(page, "Identify")
            page.get_by_role("button", name="Identify", exact=True).click()
            page.get_by_text("Converged in").first.wait_for(timeout=60000)
            _shot(page, 5, min_orange=800)
            state = served.state()
            assert state["result"]["converged"], state["result"]
            assert step_state(state, "Identify")["level"] in ("green", "amber"), step_state(state, "Identify")

            goto_step(page, "Verify")
            page.get_by_text("Forward verification on").wait_for(timeout=20000)
            _shot(page, 6, min_orange=800)
            verify = step_state(served.state(), "Verify")
            assert verify["level"] in ("green", "amber") and verify["text"], verify

            goto_step(page, "Report and export")
            page.get_by_text("Everything can be downloaded").wait_for()
            _shot(page, 7)
        finally:
            page.close()
