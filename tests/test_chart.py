"""Step 6's clickable per-pose chart without a browser: the figure feed (GET /api/per-pose), the pose
selection it posts (POST /api/select-pose), its page and plotly.js, and the token on all of them."""

from __future__ import annotations

import json
import math
import pkgutil
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.api import create_app
from app.charts import PER_POSE_HEIGHT, PerPoseFeed
from app.jobs import JobRunner
from app.state import Session
from calib.identify import calibrate_cell, run_to_json
from tests.workbench import copy_default_cell


class View:
    """Stands in for the 3-D view: records the rows it was asked to show and shows the last one."""

    def __init__(self, current: int | None = None) -> None:
        self.current = current
        self.shown: list[int] = []

    def select(self, row: int) -> None:
        self.shown.append(row)
        self.current = row


def strict(text: str) -> Any:
    """Parse JSON, failing on NaN / Infinity tokens (json.loads accepts them by default)."""
    def refuse(token: str) -> None:
        raise AssertionError(f"the JSON holds {token}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def identified(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One identification of the default cell (shared by the tests: it takes a few seconds)."""
    tmp = tmp_path_factory.mktemp("identified")
    cell_dir = copy_default_cell(tmp)
    session = Session(cell_dir, workspace=tmp / "ws")
    return run_to_json(calibrate_cell(session.cell, cross_validation="never"), cell_path=str(cell_dir))


@pytest.fixture
def session(tmp_path: Path) -> Session:
    return Session(copy_default_cell(tmp_path), workspace=tmp_path / "ws")


def _client(session: Any, view: View, **kwargs: Any) -> TestClient:
    return TestClient(create_app(session, JobRunner(session), select_pose=view.select,
                                 current_pose=lambda: view.current, **kwargs))


def test_per_pose_before_and_after_a_result(session: Session, identified: dict[str, Any]) -> None:
    cell = session.cell
    view = View(current=cell.indices("calibration")[0])
    client = _client(session, view)
    r = client.get("/api/per-pose")
    assert r.status_code == 200 and r.headers["cache-control"] == "no-store"
    empty = strict(r.text)
    assert empty["figure"] is None and empty["ids"] == [] and empty["message"] == "No verification yet."
    assert empty["selected"] == cell.ids[view.current] and empty["version"] == session.version

    session.set_result(identified)
    full = strict(client.get("/api/per-pose").text)
    verification = [cell.ids[i] for i in cell.indices("verification")]
    assert full["ids"] == verification and full["message"] is None and not full["stale"]
    assert full["version"] == session.version > empty["version"] and full["revision"] != empty["revision"]
    fig = full["figure"]
    bars = [t for t in fig["data"] if t["type"] == "bar"]
    assert len(bars) == 4 and all(t["x"] == verification for t in bars)  # before/after, position/orientation
    after = {r["id"]: r["position_m"] for r in identified["verification"]["per_pose"]["after"]}
    drawn = next(t for t in bars if t["name"] == "after calibration" and t["yaxis"] == "y")["y"]
    assert drawn == pytest.approx([1e3 * after[i] for i in verification]), "the bars are not the result's mm"
    assert fig["layout"]["height"] == PER_POSE_HEIGHT and fig["layout"]["hovermode"] == "x"
    assert fig["layout"]["shapes"] == [], "a calibration row is shown: nothing on the chart to highlight"

    # The pose shown in the 3-D view is shaded behind its bars (category index k: k - 0.5 .. k + 0.5).
    k = 3
    view.current = cell.ids.index(verification[k])
    shaded = strict(client.get(f"/api/per-pose?since={full['revision']}").text)
    assert shaded["selected"] == verification[k] and not shaded["unchanged"]
    (band,) = shaded["figure"]["layout"]["shapes"]
    assert (band["x0"], band["x1"], band["xref"], band["layer"]) == (k - 0.5, k + 0.5, "x", "below")
    again = strict(client.get(f"/api/per-pose?since={shaded['revision']}").text)
    assert again["unchanged"] and again["figure"] is None and again["revision"] == shaded["revision"]


def test_select_pose_drives_the_view(session: Session, identified: dict[str, Any]) -> None:
    session.set_result(identified)
    cell = session.cell
    view = View()
    client = _client(session, view)
    target = cell.ids[cell.indices("verification")[-1]]
    r = client.post("/api/select-pose", json={"id": target})
    assert r.status_code == 200 and r.json() == {"selected": target, "row": cell.ids.index(target)}
    assert view.shown == [cell.ids.index(target)]
    assert strict(client.get("/api/per-pose").text)["selected"] == target

    r = client.post("/api/select-pose", json={"id": "no-such-pose"})
    assert r.status_code == 404 and "no row 'no-such-pose'" in r.json()["detail"]
    for bad in ({"content": b"not json", "headers": {"Content-Type": "application/json"}}, {"json": {"row": 3}},
                {"json": ["ver"]}):
        r = client.post("/api/select-pose", **bad)  # type: ignore[arg-type]
        assert r.status_code == 400 and '{"id"' in r.json()["detail"]
    assert view.shown == [cell.ids.index(target)], "a refused request moved the robot"
    blind = TestClient(create_app(session, JobRunner(session)))
    assert blind.post("/api/select-pose", json={"id": target}).status_code == 503


def test_per_pose_json_is_robust(session: Session, identified: dict[str, Any]) -> None:
    """No verification rows, a stale result, and NaN errors: valid JSON and a message in words."""
    cell = session.cell
    ver = identified["verification"]
    after = [dict(r) for r in ver["per_pose"]["after"]]
    after[0]["position_m"] = math.nan
    after[1]["orientation_rad"] = math.inf
    nan_result = {**identified, "verification": {**ver, "per_pose": {**ver["per_pose"], "after": after}}}
    fake = SimpleNamespace(version=7, result=nan_result, result_stale=True, cell=cell)
    view = View(current=cell.ids.index(after[0]["id"]))
    text = _client(fake, view).get("/api/per-pose").text
    assert "NaN" not in text and "Infinity" not in text
    data = strict(text)
    assert data["stale"] and data["figure"] is not None and data["selected"] == after[0]["id"]
    drawn = next(t for t in data["figure"]["data"] if t["name"] == "after calibration")["y"]
    assert drawn[0] is None and all(isinstance(v, float) for v in drawn[1:]), "NaN is a gap in the bars"

    no_rows = {**identified, "verification": {"n": 0, "per_pose": {"before": [], "after": []}}}
    for result, message in ((no_rows, "No verification rows in this cell."), (None, "No verification yet."),
                            ({**identified, "verification": None}, "No verification rows in this cell.")):
        data = PerPoseFeed(SimpleNamespace(version=1, result=result, result_stale=False, cell=cell)).payload(None)  # type: ignore[arg-type]
        assert data["figure"] is None and data["ids"] == [] and data["message"] == message
        assert not data["stale"] and data["selected"] is None


def test_chart_page_and_plotly_js(session: Session) -> None:
    client = _client(session, View())
    page = client.get("/chart/per-pose")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    import plotly

    text = page.text
    assert f"/static/plotly.min.js\", {{v: \"{plotly.__version__}\"}}" in text
    assert "plotly_click" in text and "/api/select-pose" in text and "/api/per-pose" in text
    assert 'get("token")' in text, "the page does not read the token from its own URL"
    js = client.get("/static/plotly.min.js?v=1", headers={"Accept-Encoding": "gzip"})
    shipped = pkgutil.get_data("plotly", "package_data/plotly.min.js")
    assert js.status_code == 200 and js.headers["content-encoding"] == "gzip" and js.content == shipped
    assert "max-age=31536000" in js.headers["cache-control"]
    plain = client.get("/static/plotly.min.js", headers={"Accept-Encoding": "identity"})
    assert "content-encoding" not in plain.headers and plain.content == shipped


def test_chart_routes_require_the_token(session: Session, identified: dict[str, Any]) -> None:
    session.set_result(identified)
    view = View()
    client = _client(session, view, token="s3cret")
    target = session.cell.ids[session.cell.indices("verification")[0]]
    for method, path in (("GET", "/chart/per-pose"), ("GET", "/api/per-pose"), ("GET", "/static/plotly.min.js"),
                         ("POST", "/api/select-pose")):
        r = client.request(method, path, json={"id": target} if method == "POST" else None)
        assert r.status_code == 401 and "token" in r.json()["detail"], path
    assert view.shown == [], "a request without the token moved the robot"
    assert client.get("/api/per-pose", headers={"Authorization": "Bearer s3cret"}).status_code == 200
    fresh = _client(session, view, token="s3cret")  # no cookie: the page's own fetches carry ?token=
    r = fresh.post("/api/select-pose?token=s3cret", json={"id": target})
    assert r.status_code == 200 and view.shown == [session.cell.ids.index(target)]
