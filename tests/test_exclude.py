"""Excluding or reweighting a row and undoing it (issue 10, "A technician's workflow"): the weight saved in the
cell, identification and verification without the row exactly as without it in the file, the result's record
of it, the report's table, the stale flag, undo across a restart, and the HTTP routes with their auth, Origin
and content-type checks. The browser walk is tests/test_exclude_browser.py."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.analysis import identifiability_check
from app.api import create_app
from app.charts import PerPoseFeed
from app.exclusions import EXCLUSIONS_FILE, annotate
from app.jobs import JobRunner
from app.state import Session
from app.status import step_statuses
from app.steps import step_number
from calib.cell import Cell, load_cell, save_cell
from calib.errors import CellError
from calib.identify import TooFewMeasurementsError, calibrate_cell, run_to_json
from calib.report import build_report
from tests.test_security import API, ORIGINS, TOKEN
from tests.workbench import copy_default_cell

# The fit of a row of weight 0 and the fit of the cell without that row are the same computation on the
# same rows: equal up to the solver's round-off (1e-10 in parameters of size ~1, metres and radians).
TOL = 1e-10


@pytest.fixture
def cell_dir(tmp_path: Path) -> Path:
    return copy_default_cell(tmp_path)


@pytest.fixture
def session(cell_dir: Path, tmp_path: Path) -> Session:
    return Session(cell_dir, workspace=tmp_path / "ws")


def _ids(cell: Cell, split: str) -> list[str]:
    return [cell.ids[i] for i in cell.indices(split)]  # type: ignore[arg-type]


def _identify(session: Session) -> dict[str, Any]:
    result = run_to_json(calibrate_cell(session.cell, cross_validation="never"), cell_path=str(session.cell_dir))
    result = annotate(result, session.cell_dir)
    session.set_result(result)
    return result


def _without(cell: Cell, ids: list[str]) -> Cell:
    return cell.with_rows([i for i, rid in enumerate(cell.ids) if rid not in ids])


def _params(result: dict[str, Any]) -> np.ndarray:
    return np.array([p["identified"] for p in result["parameters"]])


def test_exclusion_is_saved_in_the_cell_and_reread(session: Session, cell_dir: Path) -> None:
    cal = _ids(session.cell, "calibration")
    session.set_weights([cal[2]], 0.0)
    session.set_weights([cal[5]], 2.5)
    header = (cell_dir / "measurements.csv").read_text().splitlines()[0].split(",")
    assert "weight" in header
    again = load_cell(cell_dir)
    assert again.weights[again.row_of[cal[2]]] == 0.0 and again.weights[again.row_of[cal[5]]] == 2.5
    assert int(np.sum(again.weights != 1.0)) == 2
    assert session.exclusions() == {"excluded_ids": [cal[2]], "weights": {cal[2]: 0.0, cal[5]: 2.5},
                                    "undo": f"weight 2.5 for {cal[5]}"}


def test_weights_out_of_range_or_on_candidates_are_refused(session: Session) -> None:
    cell = session.cell
    before = (session.cell_dir / "measurements.csv").read_text()
    candidate = _ids(cell, "candidate")[0]
    with pytest.raises(CellError, match="candidate"):
        session.set_weights([candidate], 0.0)
    with pytest.raises(CellError, match="from 0"):
        session.set_weights([_ids(cell, "calibration")[0]], -1.0)
    with pytest.raises(CellError, match="no row"):
        session.set_weights(["nope"], 0.0)
    assert (session.cell_dir / "measurements.csv").read_text() == before, "a refused change touched the cell"


def test_a_fit_without_the_row_equals_the_fit_of_the_cell_without_it(session: Session) -> None:
    cell = session.cell
    cal, ver = _ids(cell, "calibration"), _ids(cell, "verification")
    dropped = [cal[3], ver[2]]
    kwargs: dict[str, Any] = {"cross_validation": "always", "folds": 4, "prior_strengths": [None]}
    excluded = run_to_json(calibrate_cell(cell.with_weights(dict.fromkeys(dropped, 0.0)), **kwargs))
    deleted = run_to_json(calibrate_cell(_without(cell, dropped), **kwargs))
    np.testing.assert_allclose(_params(excluded), _params(deleted), rtol=0, atol=TOL)
    assert excluded["calibration"]["n"] == deleted["calibration"]["n"] == len(cal) - 1
    assert excluded["degrees_of_freedom"] == deleted["degrees_of_freedom"]
    assert excluded["noise"]["position_m"] == pytest.approx(deleted["noise"]["position_m"], rel=TOL)
    # Verification figures without the excluded verification row.
    assert excluded["verification"]["n"] == deleted["verification"]["n"] == len(ver) - 1
    for when in ("before", "after"):
        for key in ("position_rms_m", "position_max_m", "orientation_rms_rad"):
            assert excluded["verification"][when][key] == pytest.approx(deleted["verification"][when][key],
                                                                        rel=TOL, abs=TOL)
    assert ver[2] not in {r["id"] for r in excluded["verification"]["per_pose"]["after"]}
    # Cross-validation: neither a fold nor a held-out prediction.
    for a, b in zip(excluded["cross_validation"]["results"], deleted["cross_validation"]["results"], strict=True):
        assert a["held_out"]["n"] == b["held_out"]["n"] == len(cal) - 1
        assert a["held_out"]["position_rms_m"] == pytest.approx(b["held_out"]["position_rms_m"], rel=TOL)
    # The record: which rows, and the error of the fit at each (rows it never saw).
    data = excluded["data"]
    assert data["excluded_ids"] == dropped and data["weights"] == dict.fromkeys(dropped, 0.0)
    assert cal[3] not in data["calibration_ids"] and len(data["calibration_ids"]) == len(cal) - 1
    row = cell.row_of[ver[2]]
    from calib.identify import nominal_model

    model, _ = nominal_model(cell, excluded["model"])
    world = np.array([p["identified_world"] for p in excluded["parameters"]])
    expected = np.linalg.norm(cell.positions[row] - model.fk(world, cell.q[row])[:3, 3])
    entry = next(r for r in data["weighted_rows"] if r["id"] == ver[2])
    assert entry["split"] == "verification" and entry["position_m"] == pytest.approx(expected, rel=1e-9)


def test_excluding_too_many_rows_says_how_many_remain_and_are_needed(session: Session) -> None:
    cell = session.cell
    cal = _ids(cell, "calibration")
    session.set_weights(cal[4:], 0.0)
    with pytest.raises(TooFewMeasurementsError, match=rf"4 remain after excluding {len(cal) - 4} \(weight 0\), "
                                                      r"and the fit needs at least 6; include 2 of the excluded"):
        calibrate_cell(session.cell, cross_validation="never")
    session.set_identifiability(identifiability_check(session.cell, "auto", "complete"))  # the rows it needs
    status = step_statuses(session)[step_number("Identify")]
    assert status.level == "red" and not status.can_run and f"{len(cal) - 4} are excluded" in status.text


def test_stale_flag_and_undo_survive_a_restart(session: Session, cell_dir: Path, tmp_path: Path) -> None:
    _identify(session)
    worst = max(session.result["verification"]["per_pose"]["after"], key=lambda r: r["position_m"])  # type: ignore[index]
    assert not session.result_stale
    session.set_weights([worst["id"]], 0.0)
    assert session.result_stale and "excluded rows changed" in step_statuses(session)[step_number("Identify")].text
    history = json.loads((cell_dir / EXCLUSIONS_FILE).read_text())
    assert history["residual_when_excluded_m"][worst["id"]] == pytest.approx(worst["position_m"], rel=1e-9)

    restarted = Session(cell_dir, workspace=tmp_path / "ws")  # a page reload or a server restart
    assert restarted.result_stale and restarted.exclusions()["undo"] == f"exclude {worst['id']}"
    assert restarted.undo() == f"exclude {worst['id']}"
    assert not restarted.result_stale, "the weights are the result's again"
    assert load_cell(cell_dir).weights[restarted.cell.row_of[worst["id"]]] == 1.0
    assert restarted.exclusions() == {"excluded_ids": [], "weights": {}, "undo": None}
    with pytest.raises(Exception, match="nothing to undo"):
        restarted.undo()


def test_the_result_and_report_record_the_exclusion(session: Session, cell_dir: Path) -> None:
    ver = _ids(session.cell, "verification")
    _identify(session)
    before = {r["id"]: r["position_m"] for r in session.result["verification"]["per_pose"]["after"]}  # type: ignore[index]
    session.set_weights([ver[0]], 0.0)
    result = _identify(session)
    entry = result["data"]["weighted_rows"][0]
    assert entry["id"] == ver[0] and entry["residual_when_excluded_m"] == pytest.approx(before[ver[0]], rel=1e-9)
    assert result["verification"]["n"] == len(ver) - 1
    page = build_report(cell_dir)
    table = page[page.index("Excluded and reweighted rows"):]
    table = table[:table.index("</table>")]
    assert ver[0] in table and "verification" in table and "(excluded)" in table
    assert f"{1e3 * before[ver[0]]:.3f} mm" in table, "the residual when excluded is not shown"
    assert "identify again" not in page, "the report warns about a change that did not happen"
    # The chart draws the excluded row, after the verification rows, and offers to include it again.
    payload = PerPoseFeed(session).payload(session.cell.row_of[ver[0]])
    assert payload["ids"][-1] == ver[0] and payload["selected_weight"] == 0.0
    assert payload["figure"]["data"][-1]["x"] == [ver[0]]
    # Bringing it back without identifying again: the report says the result is not this cell's any more.
    session.set_weights([ver[0]], 1.0)
    assert session.result_stale
    assert "excluded or reweighted since it was computed" in build_report(cell_dir)


def test_check_and_identify_list_excluded_rows(session: Session, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    from calib.cli import main

    cal = _ids(session.cell, "calibration")
    cell = save_cell(session.cell.with_weights({cal[0]: 0.0, cal[1]: 0.5}), session.cell_dir)
    assert main(["check", str(cell.path)]) == 0
    out = capsys.readouterr().out
    assert f"row {cal[0]} (calibration): excluded" in out and f"row {cal[1]} (calibration): weight 0.5" in out
    out_json = tmp_path / "result.json"
    assert main(["identify", str(cell.path), "--cross-validation", "never", "--no-record", "--out", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert f"calibration ({len(cal) - 1} rows)" in out
    assert f"row {cal[0]} (calibration): excluded (weight 0); its error under this fit" in out
    assert json.loads(out_json.read_text())["data"]["excluded_ids"] == [cal[0]]


def test_api_exclude_and_undo(session: Session) -> None:
    app = create_app(session, JobRunner(session), token=TOKEN, origins=ORIGINS, port=API)
    api = TestClient(app, base_url=f"http://127.0.0.1:{API}", headers={"Authorization": f"Bearer {TOKEN}"})
    rid = _ids(session.cell, "verification")[0]
    body = {"ids": [rid], "weight": 0}
    anonymous = TestClient(app, base_url=f"http://127.0.0.1:{API}")
    assert anonymous.post("/api/exclude-pose", json=body).status_code == 401
    assert anonymous.post("/api/undo", json={}).status_code == 401
    for route, payload in (("/api/exclude-pose", body), ("/api/undo", {})):
        r = api.post(route, json=payload, headers={"Origin": "http://evil.example"})
        assert r.status_code == 403 and "refused" in r.json()["detail"], route
        r = api.post(route, content=json.dumps(payload), headers={"Content-Type": "text/plain"})
        assert r.status_code == 415, route
        assert api.post(route, json=payload, headers={"Host": f"evil.example:{API}"}).status_code == 403, route
    assert session.exclusions()["excluded_ids"] == [], "a refused request changed the cell"
    assert api.post("/api/exclude-pose", json={"ids": rid}).status_code == 400
    assert api.post("/api/exclude-pose", json={"ids": [rid], "weight": "0"}).status_code == 400
    assert api.post("/api/exclude-pose", json={"ids": ["nope"], "weight": 0}).status_code == 404
    assert api.post("/api/exclude-pose", json={"ids": [rid], "weight": -2}).status_code == 400
    assert api.post("/api/undo", json={}).status_code == 409

    r = api.post("/api/exclude-pose", json=body, headers={"Origin": f"http://127.0.0.1:{API}"})
    assert r.status_code == 200 and r.json()["excluded_ids"] == [rid] and r.json()["undo"] == f"exclude {rid}"
    assert api.get("/api/state").json()["exclusions"]["excluded_ids"] == [rid]
    r = api.post("/api/undo", content=b"{}", headers={"Content-Type": "application/json"})
    assert r.status_code == 200 and r.json()["undone"] == f"exclude {rid}" and r.json()["excluded_ids"] == []
    assert load_cell(session.cell_dir).weights[session.cell.row_of[rid]] == 1.0


def test_excluded_rows_are_drawn_grey(session: Session) -> None:
    import contextlib
    import io

    import viser

    from app.scene import EXCLUDED_COLOR, SPLIT_COLORS, SceneView

    ver = _ids(session.cell, "verification")
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        scene = SceneView(server, session)
        session.subscribe(scene.refresh)
        _identify(session)
        session.set_weights([ver[1]], 0.0)
        handles = scene._handles  # the pose layers as drawn (private: what viser was sent)
        points = np.asarray(handles["/world/poses/points_verification"].colors).reshape(len(ver), 3)
        lines = np.asarray(handles["/world/poses/residuals_verification"].colors).reshape(len(ver), 2, 3)
        grey = np.all(points == EXCLUDED_COLOR, axis=1)
        assert grey.tolist() == [i == 1 for i in range(len(ver))]
        assert np.all(points[~grey] == SPLIT_COLORS["verification"])
        assert np.all(lines[1] == EXCLUDED_COLOR) and not np.any(np.all(lines[~grey] == EXCLUDED_COLOR, axis=2))
    finally:
        server.stop()
