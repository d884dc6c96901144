"""The step list in headless chromium: a click on a step's line ("6. Verify") opens that step, and the
Verify step's accuracy target input saves cell.json. Screenshots: tests/artifacts/steplist_*.png."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from app.steps import step_number, step_ref
from tests.workbench import ARTIFACTS, copy_default_cell, drawn, goto_step, open_view, screenshot_when, serve

pytestmark = pytest.mark.browser


def test_a_click_on_a_step_in_the_list_opens_it(tmp_path: Path, chromium: Any) -> None:
    cell = copy_default_cell(tmp_path)
    with serve(cell, tmp_path / "ws") as served:
        page = open_view(chromium, served)
        try:
            page.get_by_text("Cell ready").wait_for(timeout=20000)
            assert served.state()["step"] == step_number("Cell")
            screenshot_when(page, ARTIFACTS / "steplist_step1.png", drawn)
            page.get_by_role("button", name=f"{step_number('Verify')}. Verify", exact=True).click()
            target = page.get_by_label("Accuracy target (mm)", exact=True)
            target.wait_for(timeout=10000)  # the Verify panel is open
            assert served.state()["step"] == step_number("Verify")
            page.get_by_text(f"Identify in {step_ref('Identify')} first").first.wait_for()
            target.fill("0.2")
            target.press("Enter")
            for _ in range(40):
                config = json.loads((cell / "cell.json").read_text())
                if "accuracy_target" in config:
                    break
                page.wait_for_timeout(250)
            assert config["accuracy_target"] == {"position_m": pytest.approx(2e-4, rel=1e-12)}
            assert config["format"] == "robocal-cell/1" and config["measurement"]["noise"]  # the rest kept
            screenshot_when(page, ARTIFACTS / "steplist_step6.png", drawn)
            goto_step(page, "Model")  # the helper the other browser tests walk the wizard with
            page.get_by_role("button", name="Check identifiability").wait_for(timeout=10000)
            assert served.state()["step"] == step_number("Model")
        finally:
            page.close()
