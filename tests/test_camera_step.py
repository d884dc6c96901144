"""The Camera step's app functions (app.camera, app.steps, the session's camera summary and step numbering): the
digital twin's views, the folder check, bad input in words, the verdict, saving with a backup, and sessions saved
before the Camera step reopening on the same step."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from app import camera as cam
from app.state import SESSION_FILE, Session
from app.status import step_statuses
from app.steps import STEPS, STEPS_V1, step_number
from calib.camera import Board, Camera, read_camera_json
from calib.cell import load_cell
from calib.cli import main
from calib.errors import CalibrationError
from calib.identify import Cancelled

REPO = Path(__file__).resolve().parents[1]
DATASETS = Path(__file__).resolve().parents[2] / "shared" / "datasets"
BOARD = Board("chessboard", 9, 6, 0.025)
CAMERA = Camera(np.array([[280.0, 0.0, 161.0], [0.0, 278.0, 119.0], [0.0, 0.0, 1.0]]),
                [-0.12, 0.09, 0.0004, -0.0003, 0.0], (320, 240))  # small images: fast to render


@pytest.fixture(scope="module")
def image_cell(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small simulated hand-camera image cell (12 images of 320 x 240 px)."""
    out = tmp_path_factory.mktemp("camera-step") / "hand"
    assert main(["simulate", "--robot", "puma560", "--measure", "images", "--camera", "hand", "--poses", "8",
                 "--verify", "4", "--candidates", "0", "--image-px", "320", "240", "--seed", "5",
                 "--out", str(out)]) == 0
    return out


def _copy(cell: Path, tmp_path: Path) -> Path:
    import shutil

    target = tmp_path / cell.name
    shutil.copytree(cell, target)
    return target


# --- steps by title -------------------------------------------------------------------------------------------


def test_a_session_saved_with_the_old_numbering_reopens_on_the_same_step(tmp_path: Path) -> None:
    import shutil

    cell = tmp_path / "puma"
    shutil.copytree(REPO / "datasets" / "puma560-sim", cell)
    for old, title in enumerate(STEPS_V1, start=1):
        (cell / SESSION_FILE).write_text(json.dumps({"format": "robocal-session/1", "step": old,
                                                     "messages": {str(old): {"level": "error", "text": "it broke"}}}))
        session = Session(cell, workspace=tmp_path / "ws")
        assert STEPS[session.step - 1] == title
        message = session.message(step_number(title))
        assert message is not None and message.text == "it broke"
    session.set_step(step_number("Verify"))
    saved = json.loads((cell / SESSION_FILE).read_text())
    assert saved["step"] == "Verify" and saved["messages"] == {"Report and export": {"level": "error",
                                                                                     "text": "it broke"}}
    assert Session(cell, workspace=tmp_path / "ws").step == step_number("Verify")
    (cell / SESSION_FILE).write_text(json.dumps({"format": "robocal-session/1", "step": "No such step"}))
    assert Session(cell, workspace=tmp_path / "ws").step == 1


def test_a_pose_cell_needs_no_camera(tmp_path: Path) -> None:
    import shutil

    cell = tmp_path / "puma"
    shutil.copytree(REPO / "datasets" / "puma560-sim", cell)
    status = step_statuses(Session(cell, workspace=tmp_path / "ws"))[step_number("Camera")]
    assert status.level == "grey" and "no camera to calibrate" in status.text


# --- the twin --------------------------------------------------------------------------------------------------


def test_twin_views_are_tilted_inside_the_image_and_spread_over_it() -> None:
    Ts = cam.twin_poses(BOARD, CAMERA, 9, np.random.default_rng(0))
    lo, hi = BOARD.extent()
    corners = np.array([[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0]])
    centres = []
    for T in Ts:
        q = CAMERA.project_board(T, corners)
        assert q.min() >= 0.02 * 320 and q[:, 0].max() <= 319 - 0.02 * 320 and q[:, 1].max() <= 239 - 0.02 * 320
        tilt = np.degrees(np.arccos(T[2, 2]))  # the board normal against the optical axis
        assert 15 - 1e-9 <= tilt <= 45 + 1e-9
        centres.append(q.mean(axis=0))
    centres = np.array(centres)
    # the views' centres reach towards every side of the image (the coverage Zhang's method needs)
    assert centres[:, 0].min() < 120 and centres[:, 0].max() > 200
    assert centres[:, 1].min() < 95 and centres[:, 1].max() > 145


def test_the_twin_calibration_states_its_true_error_within_its_predicted_uncertainty() -> None:
    run = cam.calibrate(BOARD, twin=(CAMERA, 10, 3), label="the twin")
    s = run.summary
    assert s["usable"] == s["images"] == 10 and len(run.thumbnails) == 10
    assert s["Ts_camera_board"] and len(s["Ts_camera_board"]) == 10
    # The twin renders through CAMERA: one calibration's true projection error is one sample of what its
    # covariance predicts (uncertainty_rms_px); three times the prediction is far in the tail.
    assert 0 < s["true_error"]["rms_px"] < 3 * s["uncertainty_rms_px"]
    level, text = cam.camera_verdict(s)
    assert s["verdict"] == {"level": level, "text": text}
    json.dumps(s, allow_nan=False)  # the summary is strict JSON (session.json, the API)
    with pytest.raises(Cancelled):
        cam.calibrate(BOARD, twin=(CAMERA, 6, 3), label="the twin", cancelled=lambda: True)


# --- sources and bad input -------------------------------------------------------------------------------------


def test_image_folders_outside_the_cell_and_the_workspace_are_refused(tmp_path: Path) -> None:
    ws, cell = tmp_path / "ws", tmp_path / "ws" / "cell"
    (cell / "images").mkdir(parents=True)
    (tmp_path / "elsewhere").mkdir()
    assert cam.images_folder("images", cell, ws) == (cell / "images").resolve()
    assert cam.images_folder(str(ws), cell, ws) == ws.resolve()
    for bad in ("../../elsewhere", str(tmp_path / "elsewhere"), "/etc"):
        with pytest.raises(CalibrationError, match="outside the cell directory and the workspace"):
            cam.images_folder(bad, cell, ws)
    with pytest.raises(CalibrationError, match="not a folder"):
        cam.images_folder("missing", cell, ws)
    with pytest.raises(CalibrationError, match="give the folder"):
        cam.images_folder("  ", cell, ws)


def _zip(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def test_bad_input_is_refused_in_words(image_cell: Path, tmp_path: Path) -> None:
    import cv2

    board = cam.cell_board(load_cell(image_cell))
    assert board is not None
    with pytest.raises(CalibrationError, match="not a zip file"):
        cam.zip_to_temp(b"not a zip", tmp_path)
    empty = cam.zip_to_temp(_zip({"notes.txt": b"hello"}), tmp_path)
    with pytest.raises(CalibrationError, match="holds no images"):
        cam.calibrate(board, source=empty, label="a zip")
    images = sorted((image_cell / "images").iterdir())
    small = cv2.imencode(".png", np.full((120, 160), 128, np.uint8))[1].tobytes()
    mixed = cam.zip_to_temp(_zip({"a.png": images[0].read_bytes(), "b.png": small}), tmp_path)
    with pytest.raises(CalibrationError, match="different sizes"):
        cam.calibrate(board, source=mixed, label="a zip")
    with pytest.raises(CalibrationError, match="only 0 of 12 images show"):
        cam.calibrate(Board("chessboard", 8, 5, 0.025), source=image_cell / "images", label="the wrong board")
    with pytest.raises(CalibrationError, match="JSON"):
        cam.board_from_upload("board.json", b"{not json")
    assert cam.board_from_upload("b.json", json.dumps({"format": "robocal-board/1", "type": "chessboard", "cols": 9,
                                                        "rows": 6, "square": 25, "units": "mm"}).encode()) == BOARD


# --- the verdict -----------------------------------------------------------------------------------------------


def test_the_verdict_is_green_only_on_good_held_out_evidence() -> None:
    good = {"usable": 15, "images": 15, "method": "nonlinear", "model": "opencv5", "rms_px": 0.2,
            "heldout_rms_px": 0.22, "cv_ratio": 1.1, "coverage": 0.7}
    assert cam.camera_verdict(good)[0] == "green"
    for change, words in (({"heldout_rms_px": None, "cv_ratio": None}, "held-out check"),
                          ({"cv_ratio": cam.MAX_GOOD_CV_RATIO * 1.5}, "predicted spread"),
                          ({"heldout_rms_px": 0.2 * cam.MAX_GOOD_HELDOUT_RATIO * 1.1}, "held-out error"),
                          ({"usable": cam.MIN_GOOD_VIEWS - 1}, "few images"),
                          ({"rms_px": cam.MAX_GOOD_RMS_PX * 2, "heldout_rms_px": cam.MAX_GOOD_RMS_PX * 2}, "high RMS"),
                          ({"coverage": cam.MIN_GOOD_COVERAGE / 2}, "poor coverage")):
        level, text = cam.camera_verdict({**good, **change})
        assert level == "amber" and words in text, (change, text)


# --- saving and restoring ----------------------------------------------------------------------------------------


def test_saving_keeps_every_previous_camera_and_points_the_cell_at_the_new_one(image_cell: Path,
                                                                               tmp_path: Path) -> None:
    cell_dir = _copy(image_cell, tmp_path)
    original = (cell_dir / "camera.json").read_bytes()
    session = Session(cell_dir, workspace=tmp_path / "ws")
    assert step_statuses(session)[step_number("Camera")].level == "amber"
    with pytest.raises(CalibrationError, match="no camera calibration to save"):
        session.save_camera()
    truth = cam.true_camera(session.cell)
    assert truth is not None
    board = cam.cell_board(session.cell)
    assert board is not None
    run = cam.calibrate(board, source=cell_dir / "images", label="the cell's images", truth=truth)
    session.set_camera(run.summary)
    assert "Not saved yet" in step_statuses(session)[step_number("Camera")].text
    first = session.save_camera()
    assert first["saved"]["backup"] == "camera.previous-1.json"
    assert (cell_dir / "camera.previous-1.json").read_bytes() == original
    saved = read_camera_json(cell_dir / "camera.json")
    assert np.array_equal(saved.camera.K, np.array(run.summary["camera"]["K"]))
    assert saved.rms_px == pytest.approx(run.summary["rms_px"], rel=1e-12)
    assert load_cell(cell_dir).config["measurement"]["camera"] == "camera.json"
    # the session's cell carries the new camera: a later save of the cell (calib.cell.save_cell writes camera.json
    # from it) must not bring the old one back
    assert session.cell.camera == load_cell(cell_dir).camera == json.loads((cell_dir / "camera.json").read_text())
    calibrated = (cell_dir / "camera.json").read_bytes()
    session.set_camera(run.summary)
    assert session.save_camera()["saved"]["backup"] == "camera.previous-2.json"
    assert (cell_dir / "camera.previous-2.json").read_bytes() == calibrated  # nothing saved is ever lost

    again = Session(cell_dir, workspace=tmp_path / "ws")  # a restart restores the summary and its light
    assert again.camera is not None and again.camera["saved"]["backup"] == "camera.previous-2.json"
    assert "Saved as the cell's camera.json" in step_statuses(again)[step_number("Camera")].text
    (cell_dir / SESSION_FILE).unlink()  # the summary saved beside camera.json comes back without a session
    assert Session(cell_dir, workspace=tmp_path / "ws").camera is not None


def test_the_cell_report_shows_the_camera_that_measured_the_images(image_cell: Path, tmp_path: Path) -> None:
    """Saved camera -> Measure (the pose cell keeps the calibration's summary and the new camera.json) -> identify ->
    the report's Measurement system section has the camera's figures and charts."""
    import threading

    from app import cellio
    from calib.report import build_report

    cell_dir = _copy(image_cell, tmp_path)
    session = Session(cell_dir, workspace=tmp_path / "ws")
    board = cam.cell_board(session.cell)
    assert board is not None
    run = cam.calibrate(board, source=cell_dir / "images", label="the cell's images",
                        truth=cam.true_camera(session.cell))
    session.set_camera(run.summary)
    session.save_camera()

    class Job:
        cancel = threading.Event()

        def progress(self, *_: object) -> None:
            pass

    pose_dir = cellio.measure_images_cell(session.cell, session.workspace, Job())
    assert json.loads((pose_dir / "camera.json").read_text()) == json.loads((cell_dir / "camera.json").read_text())
    assert main(["identify", str(pose_dir), "--params", "base-tool", "--out", str(tmp_path / "result.json")]) == 0
    html = build_report(pose_dir)
    section = html[html.index("<h3>Camera calibration</h3>"):html.index('<section id="identifiability">')]
    assert f"{run.summary['rms_px']:.4f} px" in section and f"{run.summary['true_error']['rms_px']:.4f}" in section
    assert section.count('class="plot-area"') == 2  # the per-image bars and the uncertainty map
