"""The workbench end to end in headless chromium: the wizard walked on (a copy of) the default cell, two
browsers on one session, bad input in the page, and a kill -9 and restart that finds the saved session.

Screenshots of every step go to tests/artifacts/wizard_step<N>.png (look at them: a test that passes on a
blank canvas proves nothing; each step's shot is checked for a drawn 3-D view).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import pytest

from app.steps import step_number
from tests.workbench import (
    ARTIFACTS,
    assert_shaded,
    bar_of,
    click_bar,
    copy_default_cell,
    drawn,
    goto_step,
    orange_mask,
    screenshot_when,
    serve,
    start,
    step_state,
    stop,
)

pytestmark = pytest.mark.browser

VIEWPORT = {"width": 1280, "height": 800}


def _shot(page: Any, name: str, ready: Any = drawn) -> bytes:
    png = screenshot_when(page, ARTIFACTS / name, ready)
    assert drawn(png), f"{name}: the 3-D view is blank or not drawn in full"
    return png


def _open(browser: Any, url: str, **kwargs: Any) -> Any:
    page = browser.new_page(viewport=VIEWPORT, **kwargs)
    page.goto(url)
    page.wait_for_selector("canvas")
    page.get_by_text("robocal").first.wait_for()
    return page


def _set_number(page: Any, label: str, value: int) -> None:
    box = page.get_by_label(label, exact=True)
    box.fill(str(value))
    box.press("Enter")


def _check_and_select(page: Any, *, method_iterations: int) -> None:
    goto_step(page, "Model")
    page.get_by_role("button", name="Check identifiability").click()
    page.get_by_text("SVD rank test on").wait_for(timeout=20000)
    goto_step(page, "Plan poses")
    _set_number(page, "Iterations", method_iterations)
    page.get_by_role("button", name="Run selection").click()
    page.get_by_text("Chose 12 of").wait_for(timeout=30000)


def _choose_file(page: Any, button: Any, path: Path, attempts: int = 3) -> None:
    """Click an upload button and give its file chooser `path`; a click that lands while the panel still
    moves (a folder opening, on a loaded machine) opens no chooser, so it is tried again."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    for attempt in range(attempts):
        try:
            with page.expect_file_chooser(timeout=10000) as chooser:
                button.click()
            chooser.value.set_files(str(path))
            return
        except PlaywrightTimeout:
            if attempt == attempts - 1:
                raise


def _download(page: Any, button: str, out: Path) -> Path:
    with page.expect_download(timeout=60000) as info:
        page.get_by_role("button", name=button).click()
    download = info.value
    path = out / download.suggested_filename
    download.save_as(str(path))
    return path


def _click_the_per_pose_chart(page: Any, served: Any, png_before: bytes) -> None:
    """Step 6: a real click on a bar of the per-pose chart (the API's page in the panel's iframe) drives the
    robot to that pose, in the View panel and the scene, and the chart shades the pose."""
    chart = served.per_pose()
    worst, ids = chart["selected"], chart["ids"]
    assert worst in ids, f"'Show worst pose' showed {worst}, not a verification pose"
    target = next(i for i in ids[len(ids) // 2:] + ids if i != worst)
    page.get_by_text("Click a bar to show that pose").wait_for()
    frame = page.frame_locator("iframe.robocal-per-pose")
    page.locator("iframe.robocal-per-pose").scroll_into_view_if_needed()
    bar = bar_of(frame, ids.index(target))
    bar.wait_for(timeout=20000)
    click_bar(page, frame, bar)
    page.get_by_text(f"{target} (verification):").first.wait_for(timeout=10000)
    assert page.get_by_role("combobox", name="Pose", exact=True).input_value() == f"{target} (verification)"
    assert served.per_pose()["selected"] == target, "the scene does not show the clicked pose"
    assert_shaded(frame, bar)
    png = _shot(page, "wizard_step6_chart.png", lambda png: drawn(png) and orange_mask(png).sum() > 1000)
    moved = int((orange_mask(png) != orange_mask(png_before)).sum())
    assert moved > 500, f"the robot did not move in the view ({moved} pixels changed)"
    page.locator("iframe.robocal-per-pose").screenshot(path=str(ARTIFACTS / "wizard_step6_chart_frame.png"))


def test_wizard_walk_on_the_default_cell(tmp_path: Path, chromium: Any) -> None:
    cell = copy_default_cell(tmp_path)
    with serve(cell, tmp_path / "ws") as served:
        page = _open(chromium, served.view_url, accept_downloads=True)
        try:
            page.get_by_text("Cell ready").wait_for(timeout=20000)
            _shot(page, "wizard_step1.png")

            goto_step(page, "Model")
            page.get_by_role("button", name="Check identifiability").click()
            page.get_by_text("SVD rank test on").wait_for(timeout=20000)
            page.locator(".js-plotly-plot:visible").first.scroll_into_view_if_needed()
            _shot(page, "wizard_step2.png")
            assert served.state()["identifiability"]["rank"] == 30

            goto_step(page, "Plan poses")
            assert page.get_by_role("combobox", name="Method").input_value() == "Simulated annealing"
            _set_number(page, "Iterations", 2000)
            page.get_by_role("button", name="Run selection").click()
            page.get_by_text("Chose 12 of").wait_for(timeout=30000)
            page.locator(".uplot:visible").first.scroll_into_view_if_needed()
            _shot(page, "wizard_step3.png")
            sel = served.state()["selection"]
            assert sel["method"] == "sa" and len(sel["chosen_ids"]) == 12 and sel["after"] <= sel["before"]
            selection = json.loads((cell / "selection.json").read_text())
            assert selection["format"] == "robocal-selection/1" and len(selection["trace"]) > 3

            goto_step(page, "Measure")
            page.get_by_role("button", name="Acquire from digital twin").click()
            page.get_by_text("12 of 12").wait_for(timeout=20000)
            _shot(page, "wizard_step4.png")

            goto_step(page, "Identify")
            page.get_by_role("button", name="Identify", exact=True).click()
            page.get_by_text("Converged in").first.wait_for(timeout=60000)
            page.get_by_text("parameter").first.wait_for()
            _shot(page, "wizard_step5.png", lambda png: drawn(png) and orange_mask(png).sum() > 1000)
            state = served.state()
            assert state["result"]["converged"] and step_state(state, "Identify")["level"] in ("green", "amber")
            after = state["result"]["verification"]["after"]["position_rms_m"]
            before = state["result"]["verification"]["before"]["position_rms_m"]
            assert after < 0.2 * before, "calibration did not improve the held-out poses"

            goto_step(page, "Verify")
            page.get_by_text("Forward verification on").wait_for(timeout=20000)
            page.get_by_role("button", name="Show worst pose").click()
            page.get_by_text("Error vs calibrated robot").first.wait_for(timeout=10000)
            png = _shot(page, "wizard_step6.png", lambda png: drawn(png) and orange_mask(png).sum() > 1000)
            assert orange_mask(png).sum() > 1000, "the calibrated (orange) robot is not drawn"
            _click_the_per_pose_chart(page, served, png)

            goto_step(page, "Report and export")
            page.get_by_text("Everything can be downloaded").wait_for()
            out = tmp_path / "downloads"
            out.mkdir()
            html = _download(page, "Download HTML report", out)
            cell_zip = _download(page, "Download Cell (.zip)", out)
            _shot(page, "wizard_step7.png")
        finally:
            page.close()
    text = html.read_text(encoding="utf-8")
    assert text.lstrip().lower().startswith("<!doctype html") and "PUMA 560" in text
    start_tag = text.index('id="robocal-data"')
    data = json.loads(text[text.index(">", start_tag) + 1:text.index("</script>", start_tag)])
    assert data, "the report's embedded data are empty"
    names = zipfile.ZipFile(cell_zip).namelist()
    assert {f"{cell.name}/{f}" for f in ("selection.json", "identification.json", "session.json")} <= set(names)


def test_two_browsers_share_the_session_and_bad_input_is_a_message(tmp_path: Path, chromium: Any) -> None:
    cell = copy_default_cell(tmp_path)
    bad = tmp_path / f"broken_{'x' * 90}.zip"  # one long word in the message, which must wrap in the panel
    bad.write_bytes(b"PK\x03\x04 this is not a zip at all")
    with serve(cell, tmp_path / "ws") as served:
        a = chromium.new_context(viewport=VIEWPORT)
        b = chromium.new_context(viewport=VIEWPORT)
        try:
            pa = a.new_page()
            pb = b.new_page()
            for p in (pa, pb):
                p.goto(served.view_url)
                p.wait_for_selector("canvas")
                p.get_by_text("Cell ready").wait_for(timeout=20000)
            # A checks the model; B sees step 2 and its result without touching anything.
            goto_step(pa, "Model")
            pa.get_by_role("button", name="Check identifiability").click()
            pb.get_by_text("SVD rank test on").wait_for(timeout=20000)
            assert "rank 30" in pb.inner_text("body")
            # B picks a pose; A's pose list follows.
            pb.get_by_role("combobox", name="Pose", exact=True).click()
            pb.get_by_role("option", name="ver0030 (verification)").click()
            pa.get_by_text("ver0030 (verification):").wait_for(timeout=10000)
            # A uploads a malformed zip: both see the problem in words, nobody sees a traceback.
            goto_step(pa, "Cell")
            pa.get_by_text("Upload a cell (.zip)").click()
            upload = pa.get_by_role("button", name="Upload cell zip")
            upload.wait_for(state="visible", timeout=20000)
            _choose_file(pa, upload, bad)
            for p in (pa, pb):
                p.get_by_text("the upload is not a zip file").first.wait_for(timeout=20000)
                assert "Traceback" not in p.inner_text("body")
            # Only the failure: no "uploaded successfully" toast beside it, and the step's light is the
            # problem (red), not the green "Cell ready"; the message wraps inside the panel.
            assert pa.get_by_text("File uploaded successfully").count() == 0
            light = pa.locator(".robocal-status:visible")
            assert light.count() == 1 and "robocal-red" in (light.get_attribute("class") or "")
            assert "the upload is not a zip file" in light.inner_text()
            assert light.evaluate("e => e.scrollWidth <= e.clientWidth + 1"), "the message runs out of the panel"
            screenshot_when(pa, ARTIFACTS / "bad_upload.png", drawn)
            screenshot_when(pb, ARTIFACTS / "bad_upload_other_browser.png", drawn)
            state = served.state()
            assert state["cell"]["path"] == str(cell) and step_state(state, "Cell")["level"] == "green"
            # The session keeps working.
            goto_step(pb, "Plan poses")
            pb.get_by_text("configurations in the pool").wait_for()
        finally:
            a.close()
            b.close()


def test_kill_and_restart_finds_the_saved_session(tmp_path: Path, chromium: Any) -> None:
    cell = copy_default_cell(tmp_path)
    served = start(cell, tmp_path / "ws")
    try:
        page = _open(chromium, served.view_url)
        _check_and_select(page, method_iterations=300)
        chosen = served.state()["selection"]["chosen_ids"]
        page.close()
    finally:
        stop(served.proc, kill=True)  # kill -9 by PID: no clean shutdown
    assert served.proc.returncode == -9
    assert not list(cell.glob(".*.tmp")), "a write was left half done"

    again = start(cell, tmp_path / "ws")
    try:
        assert any("restored the saved session" in line for line in again.output)
        state = again.state()
        assert state["restored"] and state["step"] == step_number("Plan poses")
        assert state["identifiability"]["rank"] == 30
        assert state["selection"]["chosen_ids"] == chosen
        assert step_state(state, "Plan poses")["level"] == "green" and step_state(state, "Measure")["can_run"]
    finally:
        assert stop(again.proc) == 0
