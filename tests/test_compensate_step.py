"""The workbench's Compensate step without a browser (app.compensation): its targets, its numbers against
calib.compensate's own, the files it writes, the step's light, the report's section and bad uploads; and
the Identify step's words for the method used and for one-stage against two-stage (app.identify_choices)."""

from __future__ import annotations

import csv
import io
import threading
from pathlib import Path

import numpy as np
import pytest

from app.compensation import (
    COMPENSATION_CSV,
    COMPENSATION_JSON,
    TARGETS_CSV,
    compensation_setup,
    generated_targets,
    read_compensation,
    run_compensation,
    save_uploaded_targets,
)
from app.exports import report_html
from app.identify_choices import camera_rows, method_text, one_stage_comparison
from app.state import Session
from app.status import step_statuses
from app.steps import step_number
from calib import se3
from calib.cell import Cell
from calib.compensate import compensate, inverse_verification, read_targets, uncompensated_joints
from calib.errors import CalibrationError, CellError
from calib.identify import Cancelled, calibrate_cell, run_to_json
from tests.workbench import copy_default_cell

COMPENSATE = step_number("Compensate")


@pytest.fixture(scope="module")
def identified(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """A copy of the default (simulated PUMA) cell and its identification, by the auto method."""
    cell_dir = copy_default_cell(tmp_path_factory.mktemp("comp"))
    session = Session(cell_dir, workspace=cell_dir.parent / "ws")
    result = run_to_json(calibrate_cell(session.cell, cross_validation="never", method="auto"),
                         cell_path=str(cell_dir))
    session.set_result(result)
    return cell_dir, result


def _light(session: Session) -> tuple[str, str, bool]:
    s = step_statuses(session)[COMPENSATE]
    return s.level, s.text, s.can_run


def test_grey_before_an_identification(tmp_path: Path) -> None:
    session = Session(copy_default_cell(tmp_path), workspace=tmp_path / "ws")
    level, text, can_run = _light(session)
    assert (level, can_run) == ("grey", False) and "Identify" in text


def test_the_step_agrees_with_the_library_and_the_twin(identified: tuple[Path, dict], tmp_path: Path) -> None:
    """The panel's record is calib.compensate's answer for the same targets (the joints to 1e-12: the same
    computation), its inverse verification the library's, and the files are DESIGN 4a's."""
    cell_dir, result = identified
    session = Session(cell_dir, workspace=cell_dir.parent / "ws")
    assert _light(session)[0] == "amber" and _light(session)[2]
    ticks: list[float] = []
    record = run_compensation(session.cell, result, source="verification", n=0, method="dls",
                              progress=lambda f, _: ticks.append(f), cancel=threading.Event())
    assert ticks == sorted(ticks) and ticks[-1] == 1.0 and len(ticks) >= 4
    cell = session.cell
    setup = compensation_setup(cell, result)
    targets = generated_targets(cell, setup, "verification", 0)
    ver = cell.indices("verification")
    assert len(targets) == len(ver) == record["summary"]["n"]
    # The targets are where the robot as known before calibration puts its tool at the verification joints.
    np.testing.assert_allclose(targets.Ts_world_tool, setup.uncompensated.fk(None, cell.q[ver]), atol=1e-12)
    comp = compensate(setup, targets, method="dls")
    rows = record["rows"]
    np.testing.assert_allclose([[r[j] for j in cell.joint_names] for r in rows], comp.q, atol=1e-12)
    np.testing.assert_allclose([r["predicted_error_m"] for r in rows], comp.predicted_error_m, rtol=1e-9)
    assert [r["status"] for r in rows] == comp.status.tolist()
    before = uncompensated_joints(setup, targets)
    ok = comp.status == "ok"
    iv = inverse_verification(cell.truth, targets.Ts_world_tool[ok], before.q[ok], comp.q[ok])
    got = record["inverse_verification"]
    assert got["n"] == int(ok.sum())
    for key in ("before", "after"):
        assert got[key]["position_rms_m"] == pytest.approx(iv[key]["position_rms_m"], rel=1e-9)
    # Compensation pays: the true robot lands several times closer, and within a few times the prediction.
    assert got["after"]["position_rms_m"] < 0.2 * got["before"]["position_rms_m"]
    landing = np.array([r["landing_compensated"] for r in rows])[ok]
    np.testing.assert_allclose(landing, targets.Ts_world_tool[ok, :3, 3], atol=1e-7)  # the identified robot is on
    # The corrected CSV: DESIGN 4a's columns, the joints at full precision.
    with (cell_dir / COMPENSATION_CSV).open() as f:
        table = list(csv.DictReader(f))
    assert list(table[0]) == ["id", *cell.joint_names, "cx", "cy", "cz", "cqw", "cqx", "cqy", "cqz",
                              "predicted_error_m", "predicted_error_rad", "status"]
    np.testing.assert_array_equal([[float(r[j]) for j in cell.joint_names] for r in table], comp.q)
    assert read_compensation(cell_dir) == record
    # The light: amber (a verification pose near a joint limit is refused), then per the accuracy target.
    session = Session(cell_dir, workspace=cell_dir.parent / "ws")
    level, text, _ = _light(session)
    assert level == ("green" if ok.all() else "amber") and f"{int(ok.sum())} of {len(rows)} targets reached" in text
    # The report gains the table, with every target.
    page = report_html(session, None)
    section = page[page.index('<section id="compensation">'):]
    assert section.count("<tr>") == len(rows) + 1 and f"{1e3 * got['after']['position_rms_m']:.3f}" in section
    assert page.index('<section id="compensation">') < page.index("</main>")


def test_green_within_the_target_amber_above(identified: tuple[Path, dict], tmp_path: Path) -> None:
    cell_dir, result = identified
    session = Session(cell_dir, workspace=cell_dir.parent / "ws")
    cell = session.cell
    _upload_reachable(cell, result, 4)
    record = run_compensation(cell, result, source="upload", n=0, method="redefine")
    session.set_compensation(record)
    assert record["summary"]["status"]["ok"] == 4, record["summary"]
    rms = record["summary"]["predicted_error_m"]["rms"]
    session.set_accuracy_target(2 * rms)
    level, text, _ = _light(session)
    assert level == "green" and "Within the accuracy target" in text
    session.set_accuracy_target(0.5 * rms)
    level, text, _ = _light(session)
    assert level == "amber" and "Above the accuracy target" in text
    session.set_accuracy_target(None)


def _upload_reachable(cell: Cell, result: dict, n: int) -> None:
    """A targets.csv of `n` poses the identified robot reaches (at the cell's first configurations)."""
    T = compensation_setup(cell, result).identified.fk(None, cell.q[:n])
    q = se3.quat_from_matrix(T)
    lines = ["id,x,y,z,qw,qx,qy,qz"] + [f"p{k}," + ",".join(repr(float(v)) for v in (*T[k, :3, 3], *q[k]))
                                         for k in range(n)]
    assert save_uploaded_targets(cell, "mine.csv", ("\n".join(lines) + "\n").encode()) == n


def test_a_new_identification_makes_the_compensation_stale(identified: tuple[Path, dict]) -> None:
    cell_dir, result = identified
    session = Session(cell_dir, workspace=cell_dir.parent / "ws")
    session.set_compensation(run_compensation(session.cell, result, source="random", n=3, method="dls"))
    other = run_to_json(calibrate_cell(session.cell, cross_validation="never", subset="offsets-lengths"),
                        cell_path=str(cell_dir))
    session.set_result(other)
    level, text, can_run = _light(session)
    assert level == "amber" and "again" in text and can_run
    assert "another identification" in report_html(session, None)
    session.set_result(result)


def test_cancel_stops_between_batches(identified: tuple[Path, dict]) -> None:
    cell_dir, result = identified
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(Cancelled):
        run_compensation(Session(cell_dir, workspace=cell_dir.parent / "ws").cell, result, source="random", n=5,
                         method="dls", cancel=cancel)


def test_uploaded_targets(identified: tuple[Path, dict], tmp_path: Path) -> None:
    cell_dir, result = identified
    session = Session(cell_dir, workspace=cell_dir.parent / "ws")
    cell = session.cell
    _upload_reachable(cell, result, 3)
    assert len(read_targets(cell_dir / TARGETS_CSV, cell)) == 3
    record = run_compensation(cell, result, source="upload", n=0, method="newton")
    assert [r["id"] for r in record["rows"]] == ["p0", "p1", "p2"]
    assert all(r["predicted_error_m"] < 1e-3 for r in record["rows"])
    with pytest.raises(CellError, match=r"bad\.csv.*qw") as err:
        save_uploaded_targets(cell, "bad.csv", b"id,x,y,z,qw,qx,qy,qz\np0,1,2,3,1,1,0,0\n")
    assert "norm" in str(err.value)
    assert len(read_targets(cell_dir / TARGETS_CSV, cell)) == 3  # the good file is kept
    with pytest.raises(CalibrationError, match="number of targets"):
        run_compensation(cell, result, source="random", n=0, method="dls")
    assert (cell_dir / COMPENSATION_JSON).is_file()


def test_one_stage_results_are_refused_in_words(identified: tuple[Path, dict]) -> None:
    cell_dir, result = identified
    with pytest.raises(CalibrationError, match="one-stage"):
        compensation_setup(Session(cell_dir, workspace=cell_dir.parent / "ws").cell,
                           {**result, "method": "one-stage"})


def test_identify_words() -> None:
    """The method block and a one-stage result in words and numbers (app.identify_choices)."""
    assert method_text({"method": {"requested": "auto", "used": "linear+error-model", "reason": "far off"}}) == \
        "Method: **linear+error-model** (asked: auto): far off."
    ver = {"n": 4, "after": {"position_rms_m": 1e-4, "orientation_rms_rad": 2e-4},
           "before": {"position_rms_m": 1e-2, "orientation_rms_rad": 2e-2}}
    result = {"method": "one-stage", "mount": "hand", "verification": ver,
              "image_verification": {"after": {"rms_px": 0.05}, "before": {"rms_px": 9.0}},
              "two_stage": {"image_verification": {"rms_px": 0.3},
                            "verification": {"after": {"position_rms_m": 2e-3, "orientation_rms_rad": 3e-3}}},
              "camera": {"mode": "intrinsics", "refined": ["fx", "fy", "cx", "cy"],
                         "K": [[501, 0, 321], [0, 502, 241], [0, 0, 1]], "std": {"fx": 0.1, "fy": 0.2, "cx": 0.3,
                                                                               "cy": 0.4},
                         "prior": {"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]]}}}
    assert "one-stage" in method_text(result) and "intrinsics" in method_text(result)
    rows = one_stage_comparison(result)
    assert [(r["method"], r["rms_px"], r["position_rms_m"]) for r in rows] == [
        ("one-stage", 0.05, 1e-4), ("two-stage", 0.3, 2e-3), ("nominal (before)", 9.0, 1e-2)]
    assert camera_rows(result)[1] == {"name": "fy", "prior": 500.0, "refined": 502.0, "std": 0.2}
    assert one_stage_comparison({**result, "verification": {"n": 0}}) == []


def test_csv_text_round_trips(identified: tuple[Path, dict]) -> None:
    """The corrected CSV the step offers parses back to the record's joints (full float64 precision)."""
    cell_dir, result = identified
    record = read_compensation(cell_dir)
    if record is None:  # this test ran first (or on another worker): compensate as the step would
        cell = Session(cell_dir, workspace=cell_dir.parent / "ws").cell
        record = run_compensation(cell, result, source="verification", n=0, method="dls",
                                  progress=lambda f, _: None, cancel=threading.Event())
    table = list(csv.DictReader(io.StringIO((cell_dir / COMPENSATION_CSV).read_text())))
    assert [r["id"] for r in table] == [r["id"] for r in record["rows"]]
    joints = Session(cell_dir, workspace=cell_dir.parent / "ws").cell.joint_names
    assert all(float(t[j]) == r[j] for t, r in zip(table, record["rows"], strict=True) for j in joints)
