"""The workbench without a browser: session persistence, jobs, the wizard's computations, safe uploads and
the HTTP API (FastAPI test client)."""

from __future__ import annotations

import io
import json
import os
import re
import stat
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app import cellio
from app.analysis import acquire_from_twin, identifiability_check, identification_cell, quality_flags, scene_poses
from app.api import create_app
from app.jobs import JobBusy, JobRunner
from app.state import SESSION_FILE, Session
from app.status import step_statuses
from app.steps import STEPS, step_number, step_ref
from calib import se3
from calib.cell import load_cell, save_cell
from calib.errors import CalibrationError, CellError
from calib.identify import calibrate_cell, run_to_json
from calib.sim import measure_with_truth
from tests.workbench import copy_default_cell


@pytest.fixture
def cell_dir(tmp_path: Path) -> Path:
    return copy_default_cell(tmp_path)


@pytest.fixture
def session(cell_dir: Path, tmp_path: Path) -> Session:
    return Session(cell_dir, workspace=tmp_path / "ws")


def _identify(session: Session) -> dict:
    result = run_to_json(calibrate_cell(session.cell, cross_validation="never"), cell_path=str(session.cell_dir))
    session.set_result(result)
    return result


def _zip(files: dict[str, bytes | str], *, links: tuple[str, ...] = ()) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
        for name in links:
            info = zipfile.ZipInfo(name)
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
            z.writestr(info, "/etc/passwd")
    return buf.getvalue()


def _cell_files(cell_dir: Path, prefix: str = "") -> dict[str, bytes | str]:
    return {prefix + p.name: p.read_bytes() for p in cell_dir.iterdir() if p.is_file()}


# ---------------------------------------------------------------------------------------------------
# Session: saved atomically after every change, restored on start.


def test_session_is_saved_and_restored(session: Session, cell_dir: Path, tmp_path: Path) -> None:
    assert not session.restored
    session.set_step(step_number("Plan poses"))
    session.update_settings("plan", m=9, method="random")
    session.set_identifiability(identifiability_check(session.cell, "auto", "complete"))
    _identify(session)
    saved = json.loads((cell_dir / SESSION_FILE).read_text())
    assert saved["step"] == "Plan poses" and saved["settings"]["plan"]["m"] == 9  # by title: survives renumbering
    assert json.loads((cell_dir / "cell.json").read_text())["latest_identification"] == "identification.json"

    again = Session(cell_dir, workspace=tmp_path / "ws")
    assert again.restored and again.step == step_number("Plan poses")
    assert again.settings("plan")["m"] == 9 and again.settings("plan")["method"] == "random"
    assert again.identifiability is not None and again.identifiability["rank"] == 30
    assert again.result is not None and again.result["converged"]
    assert not list(cell_dir.glob(".*.tmp")), "an atomic write left a temporary file"


def test_interrupted_job_and_malformed_session_file(cell_dir: Path, tmp_path: Path) -> None:
    (cell_dir / SESSION_FILE).write_text(json.dumps({
        "format": "robocal-session/1", "step": "Identify", "job": {"name": "identify", "state": "running"}}))
    s = Session(cell_dir, workspace=tmp_path / "ws")
    assert s.step == step_number("Identify") and s.job.state == "interrupted" and "run it again" in s.job.message
    (cell_dir / SESSION_FILE).write_text("{not json")
    s = Session(cell_dir, workspace=tmp_path / "ws")
    assert not s.restored and s.step == 1
    assert (cell_dir / (SESSION_FILE + ".bad")).is_file(), "the unreadable session was not set aside"


def test_observers_see_every_change(session: Session) -> None:
    seen: list[frozenset[str]] = []
    session.subscribe(seen.append)
    session.set_step(2)
    session.update_settings("model", convention="dh")
    assert {"step"} <= seen[0] and "settings.model" in seen[1]
    session.set_step(2)  # no change, no notification
    assert len(seen) == 2


# ---------------------------------------------------------------------------------------------------
# Jobs: off the calling thread, cancellable, failures in words.


def test_job_failure_is_a_message_and_the_session_keeps_working(session: Session) -> None:
    runner = JobRunner(session)

    def bad(ctx: object) -> None:
        raise CalibrationError("the fit did not converge; measure more poses")

    runner.start("identify", bad, step=5, label="identification")
    assert runner.wait(5)
    assert session.job.state == "failed"
    msg = session.message(5)
    assert msg is not None and msg.level == "error" and "did not converge" in msg.text
    runner.start("check", lambda ctx: 42, step=2, on_done=lambda r: f"got {r}")
    assert runner.wait(5) and session.job.state == "done" and session.message(2).text == "got 42"  # type: ignore[union-attr]

    def crash(ctx: object) -> None:
        raise ZeroDivisionError("bug")

    runner.start("x", crash, step=3)
    assert runner.wait(5)
    text = session.message(3).text  # type: ignore[union-attr]
    assert "internal error" in text and "Traceback" not in text


def test_job_cancel_and_one_job_at_a_time(session: Session) -> None:
    runner = JobRunner(session)
    started = threading.Event()

    def slow(ctx: object) -> None:
        started.set()
        while True:
            ctx.check()  # type: ignore[attr-defined]
            ctx.progress(0.5, "working")  # type: ignore[attr-defined]
            time.sleep(0.01)

    runner.start("select", slow, step=3)
    assert started.wait(5) and runner.busy
    with pytest.raises(JobBusy, match="still running"):
        runner.start("identify", lambda ctx: None, step=5)
    assert runner.cancel()
    assert runner.wait(5) and not runner.busy
    assert session.job.state == "cancelled"


def test_a_cancelled_job_that_returns_its_best_so_far_keeps_it(session: Session) -> None:
    """Searches stop on cancel and return the best set so far: the job applies it instead of dropping it."""
    runner = JobRunner(session)
    started, kept = threading.Event(), []

    def search(ctx: object) -> str:
        started.set()
        while not ctx.cancel.is_set():  # type: ignore[attr-defined]
            time.sleep(0.01)
        return "best so far"

    runner.start("select", search, step=3, on_done=lambda r: kept.append(r) or f"kept {r}")
    assert started.wait(5) and runner.cancel()
    assert runner.wait(5)
    assert kept == ["best so far"] and session.job.state == "done" and session.job.message == "kept best so far"


# ---------------------------------------------------------------------------------------------------
# What the steps compute.


def test_identifiability_names_the_unobservable_combination(session: Session) -> None:
    check = identifiability_check(session.cell, "dh", "complete")
    assert check["level"] == "amber" and check["bound"] == 30
    # The null vector's sign (which name comes first) depends on the configurations.
    assert any(("link3.d - link2.d" in u or "link2.d - link3.d" in u) and "parallel" in u
               for u in check["unobservable"])
    with pytest.raises(CalibrationError, match="unknown parameters"):
        identifiability_check(session.cell, "auto", "link9.zz")


def test_digital_twin_measures_the_selected_candidates(session: Session) -> None:
    cell = session.cell
    ids = [cell.ids[i] for i in cell.indices("candidate")[:8]] + [cell.ids[0]]
    new, measured = acquire_from_twin(cell, ids, np.random.default_rng(3))
    assert measured == ids[:8], "an already measured row was measured again"
    rows = [new.ids.index(i) for i in ids]
    assert all(new.splits[r] == "calibration" for r in rows) and new.measured[rows].all()
    truth = measure_with_truth(cell.truth, new.q[rows], np.random.default_rng(0))  # type: ignore[arg-type]
    err = se3.pose_error(new.Ts_world_measured()[rows], truth)
    assert np.abs(err[:, :3]).max() < 4e-4 and np.abs(err[:, 3:]).max() < 2e-3  # within twice the noise bound
    flags = quality_flags(new, ids)
    assert set(flags) == set(ids)
    with pytest.raises(CalibrationError, match="not all measured"):
        identification_cell(cell, {"chosen_ids": ids}, "selection")
    sub, label = identification_cell(new, {"chosen_ids": ids}, "auto")
    assert "9 selected" in label and len(sub.indices("calibration")) == 9


@pytest.mark.parametrize("kind", ["position", "points"])
def test_digital_twin_measures_position_and_points_cells(kind: str, tmp_path: Path) -> None:
    from calib.cli import main
    from calib.models import model_from_dict

    out = tmp_path / kind
    assert main(["simulate", "--robot", "puma560", "--kind", kind, "--poses", "6", "--verify", "2",
                 "--candidates", "5", "--noise", "none", "--seed", "3", "--out", str(out)]) == 0
    cell = load_cell(out)
    ids = [cell.ids[i] for i in cell.indices("candidate")]
    new, measured = acquire_from_twin(cell, ids, np.random.default_rng(1))
    assert measured == ids
    rows = [new.ids.index(i) for i in ids]
    T = model_from_dict(cell.truth["model"]).fk(None, new.q[rows])  # type: ignore[index]
    np.testing.assert_allclose(new.positions[rows], T[:, :3, 3], atol=2e-6)  # the cell states 1e-6 noise
    if kind == "points":
        assert new.points is not None and np.isfinite(new.points[rows]).all()
        np.testing.assert_allclose(new.points[rows, 0], T[:, :3, 3], atol=2e-6)


def test_steps_without_inputs_cannot_run(session: Session) -> None:
    st = {STEPS[k - 1]: s for k, s in step_statuses(session).items()}
    assert st["Cell"].level == "green" and st["Model"].level == "amber"
    assert st["Camera"].level == "grey"  # a pose cell, no camera
    for title in ("Plan poses", "Measure", "Verify", "Report and export"):
        assert st[title].level == "red" and not st[title].can_run, (title, st[title])
    assert st["Identify"].can_run  # the cell already has 30 measured calibration rows
    session.set_identifiability(identifiability_check(session.cell, "auto", "complete"))
    session.update_settings("plan", m=4)
    plan = step_statuses(session)[step_number("Plan poses")]
    assert plan.level == "red" and "m of at least 6" in plan.text
    session.update_settings("plan", m=12)
    assert step_statuses(session)[step_number("Plan poses")].can_run


def test_plan_and_measure_are_not_needed_on_a_measured_cell_without_candidates(session: Session,
                                                                            tmp_path: Path) -> None:
    """A FIGAROH import or an uploaded measured cell: nothing to plan from, nothing to measure (grey, not red)."""
    # the default cell has 200 candidates: planning applies
    assert step_statuses(session)[step_number("Plan poses")].level == "red"
    measured = session.cell.with_rows(np.flatnonzero(session.cell.splits_array != "candidate"))
    out = tmp_path / "measured"
    save_cell(measured, out)
    st = step_statuses(Session(out, workspace=tmp_path / "ws"))
    for k in (step_number("Plan poses"), step_number("Measure")):
        assert st[k].level == "grey" and not st[k].can_run and "already measured" in st[k].text, (k, st[k])
    identify = st[step_number("Identify")]
    assert identify.can_run and identify.level == "amber"


# ---------------------------------------------------------------------------------------------------
# Uploads: size-limited, unpacked safely.


def test_upload_unpacks_a_cell_in_one_folder(cell_dir: Path, tmp_path: Path) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    path = cellio.unpack_cell_zip(_zip(_cell_files(cell_dir, "mycell/")), ws, "mycell")
    assert path == ws / "mycell" and load_cell(path).name.startswith("PUMA 560")
    again = cellio.unpack_cell_zip(cellio.zip_cell(path), ws, "mycell")
    assert again.name == "mycell-2" and len(load_cell(again)) == 240


@pytest.mark.parametrize(("files", "links", "match"), [
    ({"../evil.txt": "x", "cell.json": "{}"}, (), "outside the cell"),
    ({"/abs.txt": "x", "cell.json": "{}"}, (), "outside the cell"),
    ({"cell.json": "{}"}, ("link",), "symbolic link"),
    ({"notes.txt": "hello"}, (), "no cell.json"),
])
def test_upload_refuses_unsafe_zips(tmp_path: Path, files: dict, links: tuple, match: str) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    with pytest.raises(cellio.UploadError, match=match):
        cellio.unpack_cell_zip(_zip(files, links=links), ws, "x")
    assert not any(p for p in ws.iterdir() if not p.name.startswith(".")), "something was left in the workspace"
    assert not (tmp_path / "evil.txt").exists()


def test_upload_refuses_non_zip_oversize_and_bad_cells(cell_dir: Path, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    with pytest.raises(cellio.UploadError, match="not a zip"):
        cellio.unpack_cell_zip(b"PK\x03\x04 garbage", ws, "x")
    files = _cell_files(cell_dir)
    lines = files["measurements.csv"].decode().splitlines()  # type: ignore[union-attr]
    q1 = lines[0].split(",").index("q1")
    row = lines[1].split(",")
    row[q1] = "oops"
    files["measurements.csv"] = ("\n".join([lines[0], ",".join(row), *lines[2:]]) + "\n").encode()
    with pytest.raises(CellError, match=r"measurements\.csv, row 1, column 'q1'"):
        cellio.unpack_cell_zip(_zip(files), ws, "bad")
    assert [p.name for p in ws.iterdir()] == [], "a rejected cell was left in the workspace"
    monkeypatch.setattr(cellio, "MAX_UPLOAD_BYTES", 1000)
    with pytest.raises(cellio.UploadError, match="limit is"):
        cellio.unpack_cell_zip(b"x" * 2000, ws, "x")
    monkeypatch.setattr(cellio, "MAX_UNPACKED_BYTES", 10)
    monkeypatch.setattr(cellio, "MAX_UPLOAD_BYTES", 10**8)
    with pytest.raises(cellio.UploadError, match="unpacks to"):
        cellio.unpack_cell_zip(_zip(_cell_files(cell_dir)), ws, "x")


def _damaged_deflate(good: bytes) -> bytes:
    """`good` with the compressed bytes of its first member overwritten (the zip directory intact)."""
    body = bytearray(good)
    with zipfile.ZipFile(io.BytesIO(good)) as z:
        info = z.infolist()[0]
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    body[start:start + 8] = b"\xff" * 8
    return bytes(body)


def _flagged(good: bytes, flag: int) -> bytes:
    """`good` with a general-purpose flag bit set on every member (bit 0: encrypted, bit 6: strong encryption)."""
    body = bytearray(good)
    for signature, offset in ((b"PK\x03\x04", 6), (b"PK\x01\x02", 8)):
        k = body.find(signature)
        while k >= 0:
            body[k + offset] |= flag
            k = body.find(signature, k + 4)
    return bytes(body)


@pytest.mark.parametrize(("damage", "match"), [
    ("deflate", "the zip is damaged or uses what cannot be read here"),
    ("encrypted", "the zip is damaged or uses what cannot be read here"),
    ("strong encryption", "the zip is damaged or uses what cannot be read here"),
    ("truncated", "not a zip file"),
    ("control character", "with control characters"),
])
def test_upload_refuses_damaged_and_unsupported_zips(cell_dir: Path, tmp_path: Path, damage: str, match: str) -> None:
    """zlib errors, encryption and unsupported features used to escape as tracebacks (zlib.error,
    NotImplementedError, RuntimeError)."""
    ws = tmp_path / "ws"
    ws.mkdir()
    files = _cell_files(cell_dir)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, data in files.items():
            z.writestr(name, data)
    good = buf.getvalue()
    upload = {"deflate": lambda: _damaged_deflate(good), "encrypted": lambda: _flagged(good, 0x01),
              "strong encryption": lambda: _flagged(good, 0x40), "truncated": lambda: good[: len(good) // 2],
              "control character": lambda: _zip({**files, "notes\x07.txt": "x"})}[damage]()
    with pytest.raises(cellio.UploadError, match=match):
        cellio.unpack_cell_zip(upload, ws, "x")
    assert list(ws.iterdir()) == [], "a refused upload left files in the workspace"


def test_api_upload_of_a_damaged_zip_is_a_400(client: TestClient, cell_dir: Path) -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, data in _cell_files(cell_dir).items():
            z.writestr(name, data)
    r = client.post("/api/upload?name=damaged", content=_damaged_deflate(buf.getvalue()),
                    headers={"Content-Type": "application/zip"})
    assert r.status_code == 400 and "the zip is damaged" in r.json()["detail"]


def test_shipped_cells_are_opened_as_a_reused_working_copy(tmp_path: Path) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    first = cellio.working_copy(cellio.DEFAULT_CELL, ws)
    assert first == ws / "puma560-sim" and (first / "cell.json").is_file()
    (first / "session.json").write_text("{}")
    assert cellio.working_copy(cellio.DEFAULT_CELL, ws) == first and (first / "session.json").is_file()
    assert not (cellio.DEFAULT_CELL / "session.json").exists()
    own = tmp_path / "own"
    assert cellio.working_copy(own, ws) == own


# ---------------------------------------------------------------------------------------------------
# The HTTP API.


@pytest.fixture
def client(session: Session) -> TestClient:
    return TestClient(create_app(session, JobRunner(session)))


def test_api_state(client: TestClient, session: Session) -> None:
    r = client.get("/api/state")
    assert r.status_code == 200
    state = r.json()
    assert state["cell"]["rows"] == {"calibration": 30, "verification": 10, "candidate": 200}
    steps = state["steps"]
    assert steps[str(step_number("Cell"))]["level"] == "green"
    assert steps[str(step_number("Plan poses"))]["can_run"] is False
    assert [steps[str(k)]["title"] for k in range(1, len(STEPS) + 1)] == list(STEPS)
    assert state["job"]["busy"] is False and state["result"] is None


def test_api_downloads(client: TestClient, session: Session, monkeypatch: pytest.MonkeyPatch) -> None:
    r = client.get("/api/download/result.json")
    assert r.status_code == 409 and f"run {step_ref('Identify')}" in r.json()["detail"]
    assert client.get("/api/download/secrets.txt").status_code == 404
    result = _identify(session)
    r = client.get("/api/download/result.json")
    assert r.status_code == 200 and r.json()["converged"] and "attachment" in r.headers["content-disposition"]
    urdf = client.get("/api/download/calibrated.urdf")
    assert urdf.status_code == 200
    import yourdfpy

    robot = yourdfpy.URDF.load(io.StringIO(urdf.text), load_meshes=False)
    cell = session.cell
    q = cell.q[cell.indices("verification")[0]]
    robot.update_cfg(dict(zip(cell.joint_names, q, strict=True)))
    T_world_tool = robot.get_transform(frame_to="tool0", frame_from="world")
    from app.analysis import identified_models

    model, params, _ = identified_models(cell, result)
    np.testing.assert_allclose(T_world_tool, model.fk(params, q), atol=1e-9)
    z = zipfile.ZipFile(io.BytesIO(client.get("/api/download/cell.zip").content))
    assert {"puma560-sim/cell.json", "puma560-sim/identification.json", "puma560-sim/session.json"} <= set(z.namelist())
    html = client.get("/api/download/report.html")
    assert html.status_code == 200 and html.text.lstrip().lower().startswith("<!doctype html")
    assert "robocal-data" in html.text

    def fake_pdf(text: str, path: Path) -> Path:  # the real printing is calib.report's (tests/test_report.py)
        # The same report as the HTML download, but for its generation time (it may tick over a second).
        stamp = re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC")
        assert stamp.sub("T", text) == stamp.sub("T", html.text)
        Path(path).write_bytes(b"%PDF-1.7 fake")
        return Path(path)

    import calib.report

    monkeypatch.setattr(calib.report, "build_pdf", fake_pdf)
    pdf = client.get("/api/download/report.pdf")
    assert pdf.status_code == 200 and pdf.content.startswith(b"%PDF-")
    assert pdf.headers["content-type"] == "application/pdf"


def test_api_upload(client: TestClient, session: Session, cell_dir: Path) -> None:
    zip_type = {"Content-Type": "application/zip"}
    r = client.post("/api/upload?name=broken", content=b"this is not a zip", headers=zip_type)
    assert r.status_code == 400 and "not a zip" in r.json()["detail"]
    assert session.cell_dir == cell_dir, "a failed upload changed the session's cell"
    files = _cell_files(cell_dir)
    files["cell.json"] = b'{"format": "robocal-cell/1", "name": "x", "measurement": {"kind": "pose"}}'
    r = client.post("/api/upload?name=bad", content=_zip(files), headers={"Content-Type": "application/zip"})
    assert r.status_code == 400 and "robot" in r.json()["detail"]
    good = _zip(_cell_files(cell_dir, "uploaded/"))
    r = client.post("/api/upload", files={"file": ("uploaded.zip", good, "application/zip")})
    assert r.status_code == 415 and "--data-binary" in r.json()["detail"]
    r = client.post("/api/upload?name=uploaded", content=good, headers={"Content-Type": "application/zip"})
    assert r.status_code == 200, r.text
    assert session.cell_dir == session.workspace / "uploaded"
    assert client.get("/api/state").json()["cell"]["path"].endswith("uploaded")


def test_api_upload_holds_the_job_slot_while_it_unpacks(session: Session, cell_dir: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """An upload is the one job while it unpacks: a job started meanwhile is refused, so none can finish
    into the new cell."""
    jobs = JobRunner(session)
    client = TestClient(create_app(session, jobs))
    unpacking, release = threading.Event(), threading.Event()
    unpack = cellio.unpack_cell_zip

    def slow_unpack(*args: object) -> Path:
        unpacking.set()
        assert release.wait(10)
        return unpack(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(cellio, "unpack_cell_zip", slow_unpack)
    good = _zip(_cell_files(cell_dir, "uploaded/"))
    answers: list[int] = []
    upload = threading.Thread(target=lambda: answers.append(client.post(
        "/api/upload?name=uploaded", content=good, headers={"Content-Type": "application/zip"}).status_code))
    upload.start()
    assert unpacking.wait(10)
    with pytest.raises(JobBusy, match="still running"):
        jobs.start("identify", lambda ctx: None, step=5)
    release.set()
    upload.join(20)
    assert answers == [200] and session.cell_dir == session.workspace / "uploaded"


def test_api_upload_size_limit(client: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cellio, "MAX_UPLOAD_BYTES", 1000)
    r = client.post("/api/upload", content=b"x" * 200_000, headers={"Content-Type": "application/octet-stream"})
    assert r.status_code == 413 and "larger than" in r.json()["detail"]


def test_workspace_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("ROBOCAL_WORKSPACE", str(tmp_path / "w"))
    assert cellio.workspace_dir() == tmp_path / "w" and (tmp_path / "w").is_dir()
    assert os.environ["ROBOCAL_WORKSPACE"]


# ---------------------------------------------------------------------------------------------------
# New cells from step 1, and measurements imported in step 4.


def test_simulated_and_imported_cells_land_in_the_workspace(tmp_path: Path) -> None:
    ws = tmp_path / "ws"
    ws.mkdir()
    path = cellio.simulate_cell(ws, robot="puma560", n_calibration=5, n_verification=2, n_candidates=10,
                                noise="I", errors="random", seed=4)
    cell = load_cell(path)
    assert path.parent == ws and cell.truth is not None and len(cell) == 17
    shared = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "ur10-figaroh"
    if (shared / "calibration.csv").is_file():
        out = cellio.import_figaroh_cell(
            ws, csv_name="calibration.csv", csv_data=(shared / "calibration.csv").read_bytes(),
            urdf_name="ur10_robot.urdf", urdf_data=(shared / "urdf" / "ur10_robot.urdf").read_bytes(),
            base_link="world", tool_link="wrist_3_link")
        assert len(load_cell(out)) == 23 and out.parent == ws
    with pytest.raises(CellError, match=r"^r\.urdf: ") as info:
        cellio.import_figaroh_cell(ws, csv_name="c.csv", csv_data=b"x1,y1\n1,2\n", urdf_name="r.urdf",
                                   urdf_data=b"<robot name='r'><link name='a'/></robot>", base_link="a", tool_link="b")
    assert ".figaroh-" not in str(info.value)
    assert not [p for p in ws.iterdir() if p.name.startswith(".")], "a staging directory was left behind"


def test_imported_measurements_are_checked_against_the_cell(session: Session) -> None:
    cell = session.cell
    text = (session.cell_dir / "measurements.csv").read_text()
    good = cellio.import_measurements(cell, "mine.csv", text.encode())
    assert good.path == cell.path and int(good.measured.sum()) == int(cell.measured.sum())
    with pytest.raises(CellError, match=r"mine\.csv, row 2"):
        lines = text.splitlines()
        lines[2] = lines[2].replace(lines[2].split(",")[3], "abc", 1)
        cellio.import_measurements(cell, "mine.csv", ("\n".join(lines) + "\n").encode())


def test_declared_camera_and_board_are_drawn(cell_dir: Path, tmp_path: Path) -> None:
    """cell.json planning: a hand camera rides on the flange over the board; a fixed camera (the default
    cell's) and the tool target are drawn too."""
    import contextlib

    import viser

    from app.scene import SceneView

    (cell_dir / "camera.json").write_text(json.dumps({"K": [[900, 0, 320], [0, 900, 240], [0, 0, 1]],
                                                      "image_size_px": [640, 480]}))
    config = json.loads((cell_dir / "cell.json").read_text())
    planning = config.setdefault("planning", {})
    assert "fixed_camera" in planning  # the shipped cell's stationary camera
    planning["target"] = {"size_m": [0.08, 0.08]}
    planning["hand_camera"] = {"T_tool_camera": se3.translation([0.0, 0.05, 0.02]).tolist()}  # K from camera.json
    planning["board"] = {"T_world_board": se3.translation([0.8, 0.2, 0.0]).tolist(), "size_m": [0.3, 0.2]}
    (cell_dir / "cell.json").write_text(json.dumps(config))
    session = Session(cell_dir, workspace=tmp_path / "ws2")
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        added: list[str] = []
        for method in ("add_camera_frustum", "add_box"):
            original = getattr(server.scene, method)

            def spy(name: str, *a: object, _original=original, **k: object) -> object:
                added.append(name)
                return _original(name, *a, **k)

            setattr(server.scene, method, spy)
        SceneView(server, session)
        assert {"/world/camera/frustum_00", "/world/flange/camera/frustum_00", "/world/board",
                "/world/flange/target"} <= set(added)
    finally:
        server.stop()


def test_points_cells_are_drawn_as_frames_fitted_to_their_points(tmp_path: Path) -> None:
    """A points cell's rows become measured frames (the Kabsch fit of its known points) with pose errors."""
    from calib.cli import main as cli_main

    cell_dir = tmp_path / "points"
    assert cli_main(["simulate", "--kind", "points", "--poses", "12", "--verify", "3", "--candidates", "5",
                     "--noise", "none", "--seed", "4", "--out", str(cell_dir)]) == 0
    cell = load_cell(cell_dir)
    sp = scene_poses(cell, None)
    assert sp.oriented and sp.measured.sum() == 15 and not sp.measured[-5:].any()
    truth = json.loads((cell_dir / "truth.json").read_text())
    T_marker = np.array(truth["T_tool_marker"])
    # Noise-free: the nominal robot with its fitted base and tool misses by the kinematic errors only (mm),
    # and the fitted tool frame is the true marker to within those errors.
    d = np.linalg.norm(sp.error[sp.measured, :3], axis=1)
    assert 1e-5 < np.median(d) < 0.02
    assert np.linalg.norm(sp.T_tool_measured[:3, 3] - T_marker[:3, 3]) < 0.02
    flags = quality_flags(cell, [i for i, m in zip(cell.ids, cell.measured, strict=True) if m])
    assert all("check this measurement" not in " ".join(v) for v in flags.values())


def test_identify_step_counts_a_points_cells_equations(tmp_path: Path) -> None:
    """Three points per row give 9 equations: 8 rows are enough for 30 parameters (a pose-count rule of
    3 per row would ask for 11 and block the step)."""
    from calib.cli import main as cli_main

    cell_dir = tmp_path / "points"
    assert cli_main(["simulate", "--kind", "points", "--poses", "8", "--verify", "2", "--candidates", "0",
                     "--seed", "5", "--out", str(cell_dir)]) == 0
    session = Session(cell_dir, workspace=tmp_path / "ws")
    session.update_settings("identify", data="cell")
    check = identifiability_check(session.cell, "auto", "complete")
    assert check["n_free"] == 30 and check["equations_per_row"] == 9 and check["min_poses"] == 4
    session.set_identifiability(check)
    status = step_statuses(session)[step_number("Identify")]
    assert status.can_run, status.text


def test_quality_flags_name_a_measurement_far_off_the_others(session: Session) -> None:
    """A row 60 mm off where the nominal robot (placed by the closed-form fit) puts it is flagged by id, and
    only that row."""
    cell = session.cell
    rows = np.flatnonzero(cell.measured)
    bad = int(rows[3])
    positions = cell.positions.copy()
    positions[bad] += [0.06, 0.0, 0.0]  # the nominal robot itself misses by several mm
    flagged = quality_flags(cell.replace(positions=positions), [cell.ids[r] for r in rows])
    off = [rid for rid, why in flagged.items() if any("check this measurement" in w for w in why)]
    assert off == [cell.ids[bad]]


def test_calibrated_robot_is_rebuilt_for_a_new_result_only(session: Session) -> None:
    """New measurements move the poses, not the calibrated robot (rebuilding its URDF costs ~50 ms and
    re-sends it to every browser); a new result rebuilds it."""
    import contextlib

    import viser

    from app.scene import SceneView

    result = _identify(session)
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        built: list[str] = []
        add_frame = server.scene.add_frame

        def spy(name: str, *a: object, **k: object) -> object:
            if name == "/world/robot_calibrated":
                built.append(name)
            return add_frame(name, *a, **k)

        server.scene.add_frame = spy  # type: ignore[method-assign]
        scene = SceneView(server, session)
        assert len(built) == 1
        scene.refresh(frozenset({"cell-data"}))
        assert len(built) == 1
        session.set_result(dict(result))  # a new result object
        scene.refresh(frozenset({"result"}))
        assert len(built) == 2
    finally:
        server.stop()


def test_the_job_slot_frees_only_after_the_outcome_is_recorded(session: Session,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """A job started while the last one's outcome is being written would have its status overwritten: the
    runner refuses it until then."""
    runner = JobRunner(session)
    tried: list[str] = []
    set_job = session.set_job

    def recording(job: object, **kw: object) -> None:
        if getattr(job, "state", "") == "done" and not tried:
            try:
                runner.start("second", lambda ctx: None, step=3)
                tried.append("started")
            except JobBusy:
                tried.append("refused")
        set_job(job, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(session, "set_job", recording)
    runner.start("first", lambda ctx: None, step=3)
    assert runner.wait(5)
    assert tried == ["refused"] and session.job.name == "first" and session.job.state == "done"


# ---------------------------------------------------------------------------------------------------
# Messages that stay true.


def test_opening_another_cell_leaves_the_old_cell_with_a_finished_job(session: Session, cell_dir: Path,
                                                                       tmp_path: Path) -> None:
    """The job that opens another cell ends in the new cell's session; the old cell's saved session must not
    keep it as running, or a restart on the old cell reports a finished job as interrupted."""
    runner = JobRunner(session)
    other = cellio.working_copy(cellio.DEFAULT_CELL, session.workspace)
    runner.start("open", lambda ctx: other, step=1, on_done=cellio.opener(session), label="opening a copy")
    assert runner.wait(10) and session.cell_dir == other and session.job.state == "done"
    old = Session(cell_dir, workspace=tmp_path / "ws")
    assert old.job.state == "done" and "interrupted" not in old.job.message, old.job
    assert str(other) in old.job.message
    assert Session(other, workspace=tmp_path / "ws").job.state == "done"


def test_a_failed_api_upload_is_the_callers_to_report(session: Session, cell_dir: Path) -> None:
    """The API caller gets the failure (a 400); the browsers get no step message, no job line and no
    notification that would stay on every step."""
    jobs = JobRunner(session)
    client = TestClient(create_app(session, jobs))
    heard: list[object] = []
    jobs.on_finish(heard.append)
    session.set_message(1, "info", "opened puma560-sim")
    before = session.job
    zip_type = {"Content-Type": "application/zip"}
    r = client.post("/api/upload?name=broken", content=b"this is not a zip", headers=zip_type)
    assert r.status_code == 400 and "not a zip" in r.json()["detail"]
    assert heard == [] and session.job == before
    msg = session.message(1)
    assert msg is not None and msg.level == "info" and msg.text == "opened puma560-sim"
    assert json.loads((cell_dir / SESSION_FILE).read_text())["job"] == before.as_dict()
    good = _zip(_cell_files(cell_dir, "uploaded/"))
    r = client.post("/api/upload?name=uploaded", content=good, headers={"Content-Type": "application/zip"})
    assert r.status_code == 200 and session.job.state == "done" and [o.state for o in heard] == ["done"]  # type: ignore[attr-defined]


def test_a_step_that_failed_shows_the_failure_not_its_green_light(session: Session) -> None:
    import contextlib

    import viser

    from app.status import StepStatus
    from app.wizard._base import Context, StepPanel

    class Panel(StepPanel):
        step, title = 1, "Cell"

        def build(self) -> None:
            pass

    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        panel = Panel(server, Context(session=session, jobs=JobRunner(session), scene=None))  # type: ignore[arg-type]
        ready = StepStatus("green", "Cell ready: 30 calibration rows.", True)
        panel.refresh(frozenset({"message"}), ready)
        assert "robocal-green" in panel._light.content and not panel._message.visible
        session.set_message(1, "error", "unpacking a<b>.zip failed: the upload is not a zip file")
        panel.refresh(frozenset({"message"}), ready)
        light = panel._light.content
        assert "robocal-red" in light and "<b>Problem.</b>" in light and "Cell ready" not in light
        assert "a&lt;b&gt;.zip" in light and "overflow-wrap:anywhere" in light and not panel._message.visible
        session.set_message(1, "warning", "opening x was cancelled; nothing was changed")
        panel.refresh(frozenset({"message"}), ready)
        assert "robocal-green" in panel._light.content and panel._message.visible
        assert "was cancelled" in panel._message.content
    finally:
        server.stop()
