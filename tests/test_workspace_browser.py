"""Reopening a workspace cell after a restart, in headless chromium: a simulated cell is identified in one
server; a second server on the same workspace opens the default cell; the recent-cells list of step 1 shows
the simulated cell with its state, and Open restores its session (step, result, step lights).
Screenshots: tests/artifacts/workspace_*.png."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from app import cellio
from app.steps import step_number
from tests.workbench import ARTIFACTS, drawn, goto_step, open_view, screenshot_when, serve, step_state, wait_for_state

pytestmark = pytest.mark.browser


def _lights(state: dict[str, Any]) -> dict[str, tuple[str, str]]:
    return {k: (s["level"], s["text"]) for k, s in state["steps"].items()}


def test_reopen_a_workspace_cell_after_a_restart(tmp_path: Path, chromium: Any) -> None:
    ws = tmp_path / "ws"
    cell = cellio.simulate_cell(ws, robot="puma560", n_calibration=12, n_verification=5, n_candidates=0,
                                noise="II", errors="random", seed=2)
    title = cellio.title_of(cell)
    with serve(cell, ws) as served:
        page = open_view(chromium, served)
        try:
            goto_step(page, "Identify")
            page.get_by_role("button", name="Identify", exact=True).click()
            before = wait_for_state(served, lambda s: s["result"] is not None and s["job"]["state"] == "done")
        finally:
            page.close()

    with serve(None, ws) as served:  # the default cell, in the same workspace
        page = open_view(chromium, served)
        try:
            page.get_by_text("Cell ready").first.wait_for(timeout=20000)
            assert served.state()["cell"]["path"] != str(cell)
            page.get_by_role("combobox", name="Workspace cell", exact=True).click()
            page.get_by_role("option", name=title, exact=True).click()
            page.get_by_text("all 17 rows measured; identified; no report", exact=False).first.wait_for(timeout=10000)
            screenshot_when(page, ARTIFACTS / "workspace_step1_recent.png", drawn)

            page.get_by_role("button", name="Open", exact=True).click()
            after = wait_for_state(served, lambda s: s["cell"]["path"] == str(cell) and s["job"]["state"] == "done")
            assert after["restored"] and after["step"] == step_number("Identify") == before["step"]
            assert after["result"] == before["result"] and after["result"]["stale"] is False
            assert _lights(after) == _lights(before), "the step lights differ from the first server's"
            page.get_by_text(f"robocal · {title}").first.wait_for(timeout=10000)
            page.get_by_text(step_state(before, "Identify")["text"][:40], exact=False).first.wait_for(timeout=10000)
            screenshot_when(page, ARTIFACTS / "workspace_reopened_step5.png", drawn)

            goto_step(page, "Cell")
            page.get_by_text(f"{title} (open)", exact=False).first.wait_for(timeout=10000)

            # Rename the open cell; delete the other one (the default cell's copy) after ticking the confirmation.
            # viser's text input is not tied to its label (the label's "for" names another id): find it beside it.
            label = page.locator("label", has_text=re.compile(r"^Title$"))
            page.locator(".mantine-Flex-root", has=label).locator("input").fill("Reopened cell")
            page.get_by_role("button", name="Rename", exact=True).click()
            page.get_by_text("robocal · Reopened cell").first.wait_for(timeout=10000)
            assert served.state()["cell"]["name"] == "Reopened cell" and cellio.title_of(cell) == "Reopened cell"
            default_copy = ws / "puma560-sim"
            page.get_by_role("combobox", name="Workspace cell", exact=True).click()
            page.get_by_role("option", name=cellio.title_of(default_copy), exact=True).click()
            # choosing a cell clears the confirmation: tick it only once the server shows the chosen cell
            chosen = re.compile(rf"^{re.escape(default_copy.name)}$")
            page.locator("code", has_text=chosen).first.wait_for(timeout=10000)
            delete = page.get_by_role("button", name="Delete", exact=True)
            assert delete.is_disabled(), "Delete is enabled before the confirmation is ticked"
            page.get_by_label("Yes, delete it", exact=True).check()
            delete.click()
            page.get_by_text("moved ", exact=False).first.wait_for(timeout=10000)
            assert not default_copy.exists() and len(list((ws / cellio.TRASH).iterdir())) == 1
            page.get_by_text("Reopened cell (open): all 17 rows measured", exact=False).first.wait_for(timeout=10000)
            screenshot_when(page, ARTIFACTS / "workspace_step1_after.png", drawn)
        finally:
            page.close()
