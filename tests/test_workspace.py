"""The workspace's cells (app.cellio): the recent-cells list with each cell's state, unique titles, rename,
duplicate and delete (to .trash/), the HTTP routes over them (token, Origin, content type), and step 1's
words about what is measured."""

from __future__ import annotations

import io
import json
import os
import shutil
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app import cellio
from app.api import Origins, create_app
from app.jobs import JobRunner
from app.state import SESSION_FILE, Session
from app.steps import step_ref
from app.wizard.cell import measurement_words
from calib.cell import CELL_JSON, RESULT_FILE, load_cell
from calib.identify import calibrate_cell, run_to_json
from calib.report._inputs import result_mismatches
from tests.workbench import copy_default_cell

TOKEN = "workspace-token"
VIEW, API = 18090, 18091


def _identify(session: Session) -> None:
    session.set_result(run_to_json(calibrate_cell(session.cell, cross_validation="never"),
                                   cell_path=str(session.cell_dir)))


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small simulated cell (12 calibration, 5 verification, 3 candidate rows), identified, left at step 5."""
    ws = tmp_path_factory.mktemp("template")
    cell = cellio.simulate_cell(ws, robot="puma560", n_calibration=12, n_verification=5, n_candidates=3, noise="II",
                                errors="random", seed=1)
    session = Session(cell, workspace=ws)
    _identify(session)
    session.set_step(5)
    return cell


def _add(ws: Path, template: Path, name: str, title: str, *, identified: bool = True) -> Path:
    """A copy of the template in the workspace as `name`, titled `title` (without its result and session when
    not `identified`)."""
    target = ws / name
    shutil.copytree(template, target)
    config = json.loads((target / CELL_JSON).read_text())
    if not identified:
        config.pop("latest_identification")
        (target / RESULT_FILE).unlink()
        (target / SESSION_FILE).unlink()
    (target / CELL_JSON).write_text(json.dumps({**config, "name": title}))
    return target


def _age(cell_dir: Path, minutes_ago: float) -> None:
    """Every file of the cell last changed `minutes_ago` minutes ago."""
    t = time.time() - 60 * minutes_ago
    for p in cell_dir.iterdir():
        os.utime(p, (t, t))


def _title(cell_dir: Path) -> str:
    return json.loads((cell_dir / CELL_JSON).read_text())["name"]


# ---------------------------------------------------------------------------------------------------
# The list.


def test_the_list_gives_each_cells_state_newest_first(tmp_path: Path, template: Path) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    fresh = _add(ws, template, "fresh", "Fresh", identified=False)
    done = _add(ws, template, "done", "Done")
    stale = _add(ws, template, "stale", "Stale")
    session = Session(stale, workspace=ws)
    session.set_cell_measured(session.cell, {})  # new measurements after the identification
    broken = ws / "broken"
    broken.mkdir()
    (broken / CELL_JSON).write_text('{"format": "robocal-cell/1", "name": "Broken"}')
    for hidden in (ws / ".trash" / "old", ws / ".upload-x"):  # deleted cells and unfinished uploads
        shutil.copytree(template, hidden)
    outside = _add(tmp_path, template, "outside", "Outside")
    (ws / "link").symlink_to(outside, target_is_directory=True)
    for k, cell_dir in enumerate((broken, fresh, done, stale)):  # stale changed last
        _age(cell_dir, 40 - 10 * k)
    cellio.note_report(ws, done, "done-report.html")
    cellio.note_report(ws, outside, "outside-report.html")  # not a workspace cell: not recorded

    entries = cellio.list_cells(ws, open_dir=stale)
    assert [e.dir for e in entries] == ["stale", "done", "fresh", "broken"]
    by = {e.dir: e for e in entries}
    cell = load_cell(template)
    rows, measured = len(cell), int(np.sum(cell.measured))
    assert (rows, measured) == (20, 17)
    for name in ("stale", "done", "fresh"):
        assert (by[name].rows, by[name].measured, by[name].problem) == (rows, measured, ""), name
        assert f"{measured} of {rows} rows measured" in by[name].state
    assert by["stale"].open and not any(by[n].open for n in ("done", "fresh", "broken"))
    assert by["done"].identified and not by["done"].stale and "; identified;" in by["done"].state
    assert by["stale"].identified and by["stale"].stale and "identify again" in by["stale"].state
    assert not by["fresh"].identified and "not identified" in by["fresh"].state
    assert by["done"].reported and not by["done"].report_stale and "report built" in by["done"].state
    assert not by["fresh"].reported and "no report" in by["fresh"].state
    assert by["broken"].problem and by["broken"].state.startswith("cannot be opened: ")
    assert by["done"].changed < by["stale"].changed and by["done"].title == "Done"

    later = time.time() + 120  # identified again after the report was built
    os.utime(done / RESULT_FILE, (later, later))
    again = {e.dir: e for e in cellio.list_cells(ws)}["done"]
    assert again.report_stale and "report built before the latest identification" in again.state
    assert json.loads(json.dumps(again.as_dict()))["state"] == again.state  # the API's JSON


def test_workspace_cell_names_only_cells_of_the_workspace(tmp_path: Path, template: Path) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    _add(ws, template, "a", "A")
    (ws / "empty").mkdir()
    shutil.copytree(template, ws / ".trash" / "b")
    (ws / "link").symlink_to(_add(tmp_path, template, "outside", "Outside"), target_is_directory=True)
    assert cellio.workspace_cell(ws, "a") == ws / "a"
    for name in ("", "..", "../outside", ".trash", ".trash/b", "a/", "/etc", "empty", "link", "missing", "a\\b"):
        with pytest.raises(cellio.UnknownCellError, match="has no cell"):
            cellio.workspace_cell(ws, name)


# ---------------------------------------------------------------------------------------------------
# Titles.


def test_every_new_cell_gets_a_title_no_other_cell_has(tmp_path: Path, template: Path) -> None:
    ws = tmp_path / "ws"
    args: dict = {"robot": "puma560", "n_calibration": 6, "n_verification": 2, "n_candidates": 0, "noise": "II",
                  "errors": "random", "seed": 3}
    first, second = cellio.simulate_cell(ws, **args), cellio.simulate_cell(ws, **args)
    assert _title(second) == _title(first) + " (2)"

    shipped, other = _title(cellio.DEFAULT_CELL), tmp_path / "other"
    other.mkdir()
    _add(other, template, "taken", shipped.upper())  # titles that differ in case only are the same to a technician
    copy = cellio.working_copy(cellio.DEFAULT_CELL, other)
    assert _title(copy) == shipped + " (2)"
    assert cellio.working_copy(cellio.DEFAULT_CELL, other) == copy and _title(copy) == shipped + " (2)", "not reused"

    # An uploaded cell that was identified elsewhere: its result names the new title, so the report takes it.
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in template.iterdir():
            z.write(p, p.name)
    third = tmp_path / "third"
    third.mkdir()
    _add(third, template, "same", _title(template))
    uploaded = cellio.unpack_cell_zip(buf.getvalue(), third, "upload")
    assert _title(uploaded) == _title(template) + " (2)"
    result = json.loads((uploaded / RESULT_FILE).read_text())
    assert result["cell"] == {"name": _title(uploaded), "path": str(uploaded)}
    assert result_mismatches(load_cell(uploaded), result) == []


def test_unique_title_counts_and_copies(tmp_path: Path, template: Path) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    a = _add(ws, template, "a", "Cell")
    assert cellio.unique_title(ws, "Cell") == "Cell (2)" and cellio.unique_title(ws, "Cell", exclude=a) == "Cell"
    assert cellio.unique_title(ws, "Cell", copy=True) == "Cell (copy)"
    _add(ws, template, "b", "Cell (copy)")
    assert cellio.unique_title(ws, "Cell", copy=True) == "Cell (copy 2)"


# ---------------------------------------------------------------------------------------------------
# Rename, duplicate, delete.


def test_rename_another_cell_and_refusals(tmp_path: Path, template: Path) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    session = Session(_add(ws, template, "open", "Open"), workspace=ws)
    other = _add(ws, template, "other", "Other")
    _add(ws, template, "third", "Third")
    seen: list[frozenset[str]] = []
    session.subscribe(seen.append)
    assert cellio.rename(session, "other", "  New \t title ") == "New title"
    assert _title(other) == "New title" and seen[-1] == {"workspace"}
    result = json.loads((other / RESULT_FILE).read_text())
    assert result["cell"]["name"] == "New title" and result_mismatches(load_cell(other), result) == []
    assert cellio.rename(session, "other", "new TITLE") == "new TITLE", "its own title (another case) is free"
    for title, match in (("third", "another cell of the workspace is titled"), ("OPEN", "another cell"),
                         ("  ", "empty"), ("x" * 121, "at most 120"), ("a\x00b", "control characters")):
        with pytest.raises(cellio.WorkspaceError, match=match):
            cellio.rename(session, "other", title)
    assert _title(other) == "new TITLE"
    with pytest.raises(cellio.UnknownCellError):
        cellio.rename(session, "../other", "Elsewhere")


def test_rename_the_open_cell_keeps_the_session_in_step(tmp_path: Path, template: Path) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    cell_dir = _add(ws, template, "open", "Open")
    session = Session(cell_dir, workspace=ws)
    seen: list[frozenset[str]] = []
    session.subscribe(seen.append)
    assert cellio.rename(session, "open", "Renamed") == "Renamed"
    assert session.cell.name == "Renamed" and "cell-title" in seen[-1]
    assert session.result is not None and session.result["cell"]["name"] == "Renamed"
    session.set_cell_measured(session.cell, {})  # the next save of the cell keeps the new title
    assert _title(cell_dir) == "Renamed"
    again = Session(cell_dir, workspace=ws)
    assert again.restored and again.cell.name == "Renamed" and again.step == 5 and again.result is not None
    assert result_mismatches(again.cell, again.result) == []
    assert json.loads((cell_dir / SESSION_FILE).read_text())["cell"] == "Renamed"


def test_duplicate_copies_measurements_and_saved_state(tmp_path: Path, template: Path) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    source = _add(ws, template, "source", "Source")
    _age(source, 60)
    before = {p.name: p.read_bytes() for p in source.iterdir()}
    copy = cellio.duplicate_cell(source, ws)
    assert copy.parent == ws and copy.name == "source-copy" and _title(copy) == "Source (copy)"
    assert [e.dir for e in cellio.list_cells(ws)] == ["source-copy", "source"], "the copy is not the newest"
    assert (copy / "measurements.csv").read_bytes() == before["measurements.csv"]
    assert {p.name: p.read_bytes() for p in source.iterdir()} == before, "the original changed"
    opened = Session(copy, workspace=ws)
    assert opened.restored and opened.step == 5 and opened.result is not None
    assert opened.result["cell"] == {"name": "Source (copy)", "path": str(copy)}
    assert result_mismatches(opened.cell, opened.result) == []
    second = cellio.duplicate_cell(source, ws)
    assert second.name == "source-copy-2" and _title(second) == "Source (copy 2)"
    assert not [p for p in ws.iterdir() if p.name.startswith(".copy-")], "the staging folder was left behind"


def test_delete_moves_to_trash_never_the_open_or_a_shipped_cell(tmp_path: Path, template: Path) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    session = Session(_add(ws, template, "open", "Open"), workspace=ws)
    gone = _add(ws, template, "gone", "Gone")
    cellio.note_report(ws, gone, "gone-report.html")
    with pytest.raises(cellio.WorkspaceError, match="is the open cell; open another cell first"):
        cellio.delete(session, "open")
    with pytest.raises(cellio.WorkspaceError, match="not a cell of the workspace"):
        cellio.delete_cell(cellio.DEFAULT_CELL, ws, open_dir=None)
    assert (cellio.DEFAULT_CELL / CELL_JSON).is_file()
    for name in ("..", ".trash", str(cellio.DEFAULT_CELL)):
        with pytest.raises(cellio.UnknownCellError):
            cellio.delete(session, name)
    trash = cellio.delete(session, "gone")
    assert not gone.exists() and trash.parent == ws / cellio.TRASH and (trash / RESULT_FILE).is_file()
    assert [e.dir for e in cellio.list_cells(ws)] == ["open"]
    remade = _add(ws, template, "gone", "Gone again")  # a new cell of the deleted one's name has no report
    assert not {e.dir: e for e in cellio.list_cells(ws)}["gone"].reported and remade.is_dir()
    assert (session.cell_dir / CELL_JSON).is_file()


# ---------------------------------------------------------------------------------------------------
# The HTTP routes.


@pytest.fixture
def served(tmp_path: Path, template: Path) -> tuple[TestClient, Session, Path]:
    ws = tmp_path / "ws"
    ws.mkdir()
    session = Session(_add(ws, template, "open", "Open", identified=False), workspace=ws)
    _add(ws, template, "other", "Other")
    app = create_app(session, JobRunner(session), token=TOKEN, origins=Origins.serving("127.0.0.1", (VIEW, API)),
                     port=API)
    client = TestClient(app, base_url=f"http://127.0.0.1:{API}", headers={"Authorization": f"Bearer {TOKEN}"})
    return client, session, ws


def test_api_lists_and_reopens_cells(served: tuple[TestClient, Session, Path]) -> None:
    client, session, ws = served
    r = client.get("/api/cells")
    assert r.status_code == 200 and r.json()["workspace"] == str(ws)
    cells = {c["dir"]: c for c in r.json()["cells"]}
    assert set(cells) == {"open", "other"} and cells["open"]["open"] and not cells["other"]["open"]
    assert cells["other"]["identified"] and not cells["open"]["identified"] and cells["other"]["measured"] == 17
    r = client.post("/api/open-cell", json={"dir": "other"})
    assert r.status_code == 200 and r.json()["step"] == 5, r.text
    assert session.cell_dir == ws / "other" and session.step == 5 and session.result is not None
    state = client.get("/api/state").json()
    assert state["cell"]["name"] == "Other" and state["result"]["converged"] and state["result"]["stale"] is False
    assert client.post("/api/open-cell", json={"dir": "nowhere"}).status_code == 404
    assert client.post("/api/open-cell", json={"dir": "../other"}).status_code == 404
    assert client.post("/api/open-cell", json={"name": "other"}).status_code == 400


def test_api_rename_duplicate_delete(served: tuple[TestClient, Session, Path]) -> None:
    client, session, ws = served
    r = client.post("/api/rename-cell", json={"dir": "other", "title": "Renamed"})
    assert r.status_code == 200 and r.json()["title"] == "Renamed" and _title(ws / "other") == "Renamed"
    r = client.post("/api/rename-cell", json={"dir": "other", "title": "open"})
    assert r.status_code == 409 and "another cell" in r.json()["detail"]
    r = client.post("/api/rename-cell", json={"dir": "other", "title": "x" * 200})
    assert r.status_code == 400 and "at most 120" in r.json()["detail"]
    r = client.post("/api/duplicate-cell", json={"dir": "other"})
    assert r.status_code == 200 and r.json() == {"dir": "other-copy", "title": "Renamed (copy)"}, r.text
    assert session.job.state == "done" and session.cell_dir == ws / "open", "duplicating opened the copy"
    r = client.post("/api/delete-cell", json={"dir": "other-copy"})
    assert r.status_code == 400 and '"confirm": true' in r.json()["detail"]
    assert client.post("/api/delete-cell", json={"dir": "other-copy", "confirm": "yes"}).status_code == 400
    r = client.post("/api/delete-cell", json={"dir": "open", "confirm": True})
    assert r.status_code == 409 and "open cell" in r.json()["detail"]
    r = client.post("/api/delete-cell", json={"dir": "other-copy", "confirm": True})
    assert r.status_code == 200 and not (ws / "other-copy").exists() and Path(r.json()["trash"]).is_dir()
    assert sorted(c["dir"] for c in client.get("/api/cells").json()["cells"]) == ["open", "other"]


ROUTES: list[tuple[str, dict]] = [("/api/open-cell", {"dir": "other"}),
                                  ("/api/rename-cell", {"dir": "other", "title": "X"}),
                                  ("/api/duplicate-cell", {"dir": "other"}),
                                  ("/api/delete-cell", {"dir": "other", "confirm": True})]


@pytest.mark.parametrize(("route", "body"), ROUTES, ids=[r for r, _ in ROUTES])
def test_api_workspace_routes_need_token_origin_and_json(served: tuple[TestClient, Session, Path], route: str,
                                                         body: dict) -> None:
    client, session, ws = served

    def before() -> tuple:
        return session.cell_dir, sorted(p.name for p in ws.iterdir()), _title(ws / "other")

    start = before()
    text = json.dumps(body)
    r = client.post(route, content=text, headers={"Content-Type": "text/plain"})
    assert r.status_code == 415 and "application/json" in r.json()["detail"]
    r = client.post(route, content=text, headers={"Content-Type": "application/json", "Origin": "http://evil.example"})
    assert r.status_code == 403
    r = client.post(route, content=text, headers={"Content-Type": "application/json", "Authorization": "Bearer no"})
    assert r.status_code == 401
    r = client.post(route, content=text, headers={"Content-Type": "application/json",
                                                  "Host": f"evil.example:{API}"})
    assert r.status_code == 403
    assert before() == start, "a refused request changed the workspace"
    r = client.post(route, content=text, headers={"Content-Type": "application/json",
                                                  "Origin": f"http://127.0.0.1:{VIEW}"})
    assert r.status_code == 200, r.text
    assert client.get("/api/cells", headers={"Authorization": "Bearer no"}).status_code == 401


# ---------------------------------------------------------------------------------------------------
# Step 1's words about the measurements.


def test_step1_says_what_is_measured(tmp_path: Path) -> None:
    cell = load_cell(copy_default_cell(tmp_path))
    rows, measured = len(cell), int(np.sum(cell.measured))
    assert 0 < measured < rows
    words = measurement_words(cell, None)
    assert words.startswith(f"{measured} of {rows} rows are measured; the other {rows - measured} are candidate")
    assert "digital twin" in words
    all_measured = cell.with_rows(np.flatnonzero(cell.measured)).replace(truth=None)
    assert measurement_words(all_measured, None) == (
        f"All {measured} rows are measured: go on to {step_ref('Identify')}.")
    candidates = [cell.ids[i] for i in np.flatnonzero(~cell.measured)[:2]]
    selection = {"chosen_ids": [*candidates, cell.ids[int(np.flatnonzero(cell.measured)[0])]]}
    assert measurement_words(cell.replace(truth=None), selection) == (
        f"2 of the 3 selected poses still need measurements: import them in {step_ref('Measure')}.")
    none = cell.with_rows(np.flatnonzero(~cell.measured)).replace(truth=None)
    assert measurement_words(none, None).startswith(f"None of the {rows - measured} rows is measured yet")


def test_api_delete_waits_for_a_running_job(tmp_path: Path, template: Path) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    session = Session(_add(ws, template, "open", "Open", identified=False), workspace=ws)
    _add(ws, template, "other", "Other")
    jobs = JobRunner(session)
    client = TestClient(create_app(session, jobs), base_url=f"http://127.0.0.1:{API}")
    release = threading.Event()
    jobs.start("duplicate", lambda ctx: release.wait(10), step=1)
    try:
        r = client.post("/api/delete-cell", json={"dir": "other", "confirm": True})
        assert r.status_code == 409 and "a job is running" in r.json()["detail"]
        assert (ws / "other").is_dir()
    finally:
        release.set()
        jobs.wait(10)
    assert client.post("/api/delete-cell", json={"dir": "other", "confirm": True}).status_code == 200


def test_step1_recent_cells_controls(tmp_path: Path, template: Path) -> None:
    """Step 1's controls, driven as viser calls them (the browser test clicks Open, Rename and Delete)."""
    from app.server import start_workbench

    ws = tmp_path / "ws"
    ws.mkdir()
    _add(ws, template, "other", "Other")
    with start_workbench(_add(ws, template, "open", "Open", identified=False), port=0, workspace=ws) as wb:
        panel = wb.wizard._panels[0]
        assert panel._recent.value == "Other", "the cell worked on before is not the one offered"
        assert panel._delete.disabled, "Delete is enabled before the confirmation is ticked"
        panel._confirm.value = True
        assert not panel._delete.disabled
        panel._recent.value = "Open (open)"
        assert panel._delete.disabled and not panel._confirm.value, "the open cell can be deleted"
        panel._recent.value = "Other"
        panel._new_title.value = "Open"
        panel.guarded(panel._rename)(None)  # a title in use: the step says so
        message = wb.session.message(1)
        assert message is not None and message.level == "error" and "another cell" in message.text
        panel._new_title.value = "Renamed"
        panel.guarded(panel._rename)(None)
        assert _title(ws / "other") == "Renamed" and wb.session.message(1) is None
        assert panel._recent.value == "Renamed" and "Renamed" in panel._recent_list.content
        panel.guarded(panel._duplicate)(None)
        assert wb.jobs.wait(10)
        assert _title(ws / "other-copy") == "Renamed (copy)" and panel._recent.value == "Renamed (copy)"
        panel._confirm.value = True
        panel.guarded(panel._delete_chosen)(None)
        assert not (ws / "other-copy").exists() and "Renamed (copy)" not in panel._entries
