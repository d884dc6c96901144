"""Step 6's clickable per-pose chart page in headless chromium, served by the HTTP API alone (no viser, no
workbench subprocess: fast) with an access token: the page says there is nothing yet, draws the chart when
a result arrives, and a real mouse click on a bar selects that pose. Every request of the page carries the
token in its URL (the cookie alone is not relied on). In the whole workbench, the same page in the Verify
panel's iframe is clicked by tests/test_workbench_browser.py::test_wizard_walk_on_the_default_cell.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from app.api import BackgroundServer, create_app
from app.jobs import JobRunner
from app.state import Session
from calib.identify import calibrate_cell, run_to_json
from tests.workbench import ARTIFACTS, assert_shaded, bar_of, click_bar, copy_default_cell, free_port

pytestmark = pytest.mark.browser


def test_chart_page_click_selects_a_pose(tmp_path: Path, chromium: Any) -> None:
    session = Session(copy_default_cell(tmp_path), workspace=tmp_path / "ws")
    cell = session.cell
    shown: list[int] = []
    http = BackgroundServer(create_app(session, JobRunner(session), token="tok", select_pose=shown.append,
                                       current_pose=lambda: shown[-1] if shown else None),
                            "127.0.0.1", free_port())
    context = chromium.new_context(viewport={"width": 420, "height": 330})
    requests: list[str] = []
    try:
        page = context.new_page()
        page.on("request", lambda r: requests.append(r.url))
        page.goto(f"http://127.0.0.1:{http.port}/chart/per-pose?token=tok")
        page.get_by_text("No verification yet.").wait_for(timeout=10000)

        session.set_result(run_to_json(calibrate_cell(cell, cross_validation="never"), cell_path=str(cell.path)))
        ids = [cell.ids[i] for i in cell.indices("verification")]
        k = len(ids) // 2
        bar = bar_of(page, k)
        bar.wait_for(timeout=10000)  # the page polls and draws the new result
        ticks = [t for t in page.locator(".xaxislayer-above text").all_text_contents() if t]
        assert ticks == ids, ticks
        click_bar(page, page, bar)
        assert_shaded(page, bar)
        assert shown == [cell.ids.index(ids[k])], f"the click selected rows {shown}, not {ids[k]}"

        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "chart_per_pose_page.png"))
    finally:
        context.close()
        http.stop()
    api = [u for u in requests if f":{http.port}/" in u]
    assert any("/static/plotly.min.js" in u for u in api) and any("/api/per-pose" in u for u in api)
    assert any("/api/select-pose" in u for u in api)
    assert all("token=tok" in u for u in api), [u for u in api if "token=tok" not in u]
