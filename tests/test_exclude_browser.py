"""Excluding a pose in headless chromium (issue 10, "Must show": excluding a pose and re-running): on a copy of
the default simulated cell, identify, show the worst verification pose, exclude it with the per-pose chart's
button, identify again, see it greyed (a grey bar after the others, "excluded" in the pose list and the
Verify step's table) and the verification figures change, then undo with the View panel's Undo.

Screenshots: tests/artifacts/exclude_1_worst.png (before), exclude_2_excluded.png (excluded, result stale),
exclude_3_rerun.png (identified again), exclude_3_table.png (the Verify step's table), exclude_4_undone.png
(the View panel's controls after the undo), and exclude_chart.png (the chart's frame).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from tests.workbench import ARTIFACTS, copy_default_cell, drawn, goto_step, open_view, screenshot_when, serve

pytestmark = pytest.mark.browser

EXCLUDED_FILL = "rgb(189, 189, 189)"  # calib.report._plots.EXCLUDED_COLOR as plotly writes it


def _until(what: str, check: Callable[[], Any], timeout_s: float = 60.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.2)


def _identify(page: Any, served: Any, n_verification: int) -> dict[str, Any]:
    goto_step(page, "Identify")
    page.get_by_role("button", name="Identify", exact=True).click()

    def done() -> dict[str, Any] | None:
        state = served.state()
        result = state["result"]
        ok = result and not result["stale"] and result["verification"]["n"] == n_verification \
            and not state["job"]["busy"]
        return state if ok else None

    return _until(f"an identification on {n_verification} verification rows", done)


def test_exclude_the_worst_pose_rerun_and_undo(tmp_path: Path, chromium: Any) -> None:
    cell = copy_default_cell(tmp_path)
    with serve(cell, tmp_path / "ws") as served:
        page = open_view(chromium, served)
        try:
            page.get_by_text("Cell ready").wait_for(timeout=20000)
            first = _identify(page, served, 10)["result"]["verification"]

            goto_step(page, "Verify")
            page.get_by_text("Forward verification on").wait_for(timeout=20000)
            page.get_by_role("button", name="Show worst pose").click()
            per_pose = json.loads((cell / "identification.json").read_text())["verification"]["per_pose"]["after"]
            expected = max(per_pose, key=lambda r: r["position_m"])["id"]

            def shown() -> str | None:  # the view showed row 0 (a calibration row) before the click took effect
                return expected if served.per_pose()["selected"] == expected else None

            worst = _until("the worst pose in the view", shown)
            page.get_by_text(f"{worst} (verification):").first.wait_for(timeout=20000)
            screenshot_when(page, ARTIFACTS / "exclude_1_worst.png", drawn)

            # Exclude it from the chart (the page's button, POST /api/exclude-pose from the chart's origin).
            frame = page.frame_locator("iframe.robocal-per-pose")
            page.locator("iframe.robocal-per-pose").scroll_into_view_if_needed()
            frame.get_by_role("button", name=f"Exclude {worst}").click()
            frame.get_by_role("button", name=f"Include {worst} again").wait_for(timeout=20000)
            frame.get_by_text("the excluded rows changed since this identification").wait_for(timeout=20000)
            state = served.state()
            assert state["exclusions"]["excluded_ids"] == [worst] and state["result"]["stale"]
            assert state["exclusions"]["undo"] == f"exclude {worst}"
            pose_list = page.get_by_role("combobox", name="Pose", exact=True)
            _until("the pose list's excluded mark",
                   lambda: pose_list.input_value() == f"{worst} (verification, excluded)", timeout_s=10)
            page.get_by_text("Excluded and reweighted rows").wait_for()
            page.get_by_text("Excluded from identification").first.wait_for()
            screenshot_when(page, ARTIFACTS / "exclude_2_excluded.png", drawn)

            # Identify again: the figures leave the row out; the chart draws it grey after the others.
            second = _identify(page, served, 9)["result"]["verification"]
            assert second["after"]["position_max_m"] < first["after"]["position_max_m"], \
                "the worst pose still sets the maximum error"
            assert second["after"]["position_rms_m"] != first["after"]["position_rms_m"]
            goto_step(page, "Verify")
            page.get_by_text("Forward verification on 9 held-out poses").wait_for(timeout=20000)
            chart = served.per_pose()
            assert chart["ids"][-1] == worst and len(chart["ids"]) == 10
            grey = frame.locator(f'.barlayer .point path[style*="{EXCLUDED_FILL}"]')
            _until("the excluded pose's grey bar", lambda: grey.count() > 0, timeout_s=15)
            page.locator("iframe.robocal-per-pose").scroll_into_view_if_needed()
            screenshot_when(page, ARTIFACTS / "exclude_3_rerun.png", drawn)
            page.locator("iframe.robocal-per-pose").screenshot(path=str(ARTIFACTS / "exclude_chart.png"))
            table = page.get_by_text("Excluded and reweighted rows")
            table.scroll_into_view_if_needed()
            page.get_by_text("in the figures above when excluded").wait_for()
            screenshot_when(page, ARTIFACTS / "exclude_3_table.png", drawn)

            # Undo (the View panel's one Undo control): the row is back, the new result is stale.
            page.get_by_role("button", name=f"Undo: exclude {worst}").click()
            _until("the undo", lambda: served.state()["exclusions"]["excluded_ids"] == [])
            state = served.state()
            assert state["result"]["stale"] and state["exclusions"]["undo"] is None
            page.get_by_text(f"{worst} (verification):").first.wait_for(timeout=20000)
            _until("the pose list without the mark", lambda: pose_list.input_value() == f"{worst} (verification)",
                   timeout_s=10)
            frame.get_by_role("button", name=f"Exclude {worst}").wait_for(timeout=20000)
            screenshot_when(page, ARTIFACTS / "exclude_4_undone.png", drawn)
        finally:
            page.close()
    assert "weight" not in (cell / "measurements.csv").read_text().splitlines()[0], \
        "undo left a weight column: the row is not back to a normal one"
