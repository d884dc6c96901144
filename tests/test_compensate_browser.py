"""The Compensate step in headless chromium on (a copy of) the simulated default cell, identified before the
workbench opens: compensate the nominal robot's poses at the verification configurations, the per-target
table and the summary with the numbers of the recorded compensation (and of the twin's inverse
verification), the landing points in the 3-D view, the corrected CSV downloaded as written, the light, and
a bad targets.csv refused in words.

Screenshots: tests/artifacts/compensate_ready.png, compensate_done.png, compensate_bad_upload.png.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from app.compensation import COMPENSATION_CSV, COMPENSATION_JSON, STATUS_WORDS, verdict
from calib.cell import load_cell
from calib.identify import calibrate_cell, record_in_cell, run_to_json
from calib.report._format import mm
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


def test_compensate_step(tmp_path: Path, chromium: Any) -> None:
    cell = copy_default_cell(tmp_path)
    record_in_cell(cell, run_to_json(calibrate_cell(load_cell(cell), cross_validation="never"), cell_path=str(cell)))
    with serve(cell, tmp_path / "ws") as served:
        page = open_view(chromium, served)
        try:
            goto_step(page, "Compensate")
            light = step_state(served.state(), "Compensate")
            assert light["level"] == "amber" and light["can_run"] and "Ready" in light["text"]
            page.get_by_text("No compensation yet.").wait_for(timeout=20000)
            screenshot_when(page, ARTIFACTS / "compensate_ready.png", drawn)

            page.get_by_role("button", name="Compensate", exact=True).click()
            state = wait_for_state(served, lambda s: s["compensation"] is not None and s["job"]["state"] == "done")
            record = json.loads((cell / COMPENSATION_JSON).read_text())
            assert state["compensation"]["summary"] == record["summary"]
            rows = record["rows"]
            assert len(rows) == len(load_cell(cell).indices("verification"))
            table = page.locator("table.robocal-compensation")
            table.wait_for(timeout=20000)
            shown = table.locator("tr.robocal-target")
            assert shown.count() == len(rows)
            for k, r in enumerate(rows):  # each target's words and numbers are the record's
                cells = shown.nth(k).locator("td").all_inner_texts()
                assert cells == [r["id"], STATUS_WORDS[r["status"]], mm(r["predicted_error_m"]),
                                 mm(r["error_nominal_m"]), mm(r["true_before_m"]), mm(r["true_after_m"])], cells
            iv = record["inverse_verification"]
            body = page.inner_text("body")
            assert f"{mm(iv['before']['position_rms_m'])} mm RMS from the targets uncompensated" in body
            # Compensation pays on the twin: the true robot lands several times closer to the reached targets.
            assert iv["after"]["position_rms_m"] < 0.2 * iv["before"]["position_rms_m"]
            level, text = verdict(record, None)
            light = step_state(served.state(), "Compensate")
            assert (light["level"], light["text"]) == (level, text)
            table.scroll_into_view_if_needed()
            screenshot_when(page, ARTIFACTS / "compensate_done.png", drawn)

            with page.expect_download(timeout=60000) as info:
                page.get_by_role("button", name="Download corrected CSV").click()
            saved = tmp_path / "corrected.csv"
            info.value.save_as(str(saved))
            assert saved.read_bytes() == (cell / COMPENSATION_CSV).read_bytes()

            bad = tmp_path / "bad-targets.csv"
            bad.write_text("id,x,y,z,qw,qx,qy,qz\nt1,1.2,0.9,0.8,1,0,0\n")
            with page.expect_file_chooser(timeout=10000) as chooser:
                page.get_by_role("button", name="Upload targets.csv").click()
            chooser.value.set_files(str(bad))
            problem = page.locator(".robocal-status.robocal-red", has_text="bad-targets.csv")
            problem.first.wait_for(timeout=20000)
            text = problem.first.inner_text()
            assert text.startswith("Problem.") and "row 1" in text and "Traceback" not in page.inner_text("body")
            assert not (cell / "targets.csv").exists()
            screenshot_when(page, ARTIFACTS / "compensate_bad_upload.png", drawn)
        finally:
            page.close()
