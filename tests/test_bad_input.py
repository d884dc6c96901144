"""Bad input (issue 9), one test per case: each is refused with one line that names the file, row and
column (or both cells), never a traceback, and `robocal check` refuses what `robocal identify` refuses."""

from __future__ import annotations

import csv
import json
import logging
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from calib.cell import load_cell
from calib.cli import main
from calib.errors import CellError
from tests.test_cell import GOOD_CSV, HEADER, where, with_config, write_cell

IDENTIFY_FAST = ["--params", "base-tool", "--cross-validation", "never"]


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small simulated PUMA cell: 12 calibration and 4 verification rows."""
    out = tmp_path_factory.mktemp("sim") / "cell"
    assert main(["simulate", "--robot", "puma560", "--poses", "12", "--verify", "4", "--candidates", "0",
                 "--seed", "3", "--out", str(out)]) == 0
    return out


def _copy(cell: Path, tmp_path: Path, name: str = "cell") -> Path:
    return Path(shutil.copytree(cell, tmp_path / name))


def _edit_csv(cell: Path, edit: Any) -> None:
    """Rewrite measurements.csv after `edit(rows)` changed its rows (lists of fields, header first)."""
    path = cell / "measurements.csv"
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    edit(rows)
    with path.open("w", newline="") as f:
        csv.writer(f).writerows(rows)


def _set_field(cell: Path, row: int, column: str, text: str) -> None:
    def edit(rows: list[list[str]]) -> None:
        rows[row][rows[0].index(column)] = text
    _edit_csv(cell, edit)


def _edit_config(cell: Path, edit: Any) -> None:
    config = json.loads((cell / "cell.json").read_text())
    edit(config)
    (cell / "cell.json").write_text(json.dumps(config))


def _refusal(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    """Run the CLI, expect exit status 2 and one line of error; return that line without its prefix."""
    capsys.readouterr()
    assert main(list(args)) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    prefix = f"robocal {args[0]}: error: "
    assert lines[0].startswith(prefix), lines[0]
    return lines[0][len(prefix):]


def _check_and_identify_refuse(capsys: pytest.CaptureFixture[str], cell: Path, tmp_path: Path) -> str:
    """`check` and `identify` refuse `cell` with the same message (identify writing nothing); returns it."""
    out = tmp_path / "result.json"
    checked = _refusal(capsys, "check", str(cell))
    identified = _refusal(capsys, "identify", str(cell), *IDENTIFY_FAST, "--out", str(out))
    assert checked == identified
    assert not out.exists() and not (cell / "identification.json").exists()
    return checked


# --------------------------------------------------------------------------------------------------
# Values: magnitudes, noise with a unit in it.


@pytest.mark.parametrize(("row", "column", "text", "message"), [
    (3, "x", "1e300", "value 1e\\+300 m is beyond any calibration cell \\(at most 1000 m\\)"),
    (2, "q2", "-1e300", "value -1e\\+300 rad is beyond any calibration cell"),
    (5, "z", "2e3", "value 2000 m is beyond any calibration cell"),
])
def test_a_huge_value_is_refused_by_check_and_identify(sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                       row: int, column: str, text: str, message: str) -> None:
    """1e300 in a measurement used to reach the solver's SVD (LinAlgError in greedy_independent)."""
    cell = _copy(sim, tmp_path)
    _set_field(cell, row, column, text)
    refused = _check_and_identify_refuse(capsys, cell, tmp_path)
    assert refused.startswith(f"measurements.csv, row {row}, column {column!r}: ")
    with pytest.raises(CellError, match=where("measurements.csv", row, column) + message):
        load_cell(cell)


def test_mm_limits_are_in_the_files_unit(tmp_path: Path) -> None:
    """A mm cell may hold 999 m (999000 mm); a metre cell may not hold 1001 m."""
    mm = with_config(units={"length": "mm", "angle": "rad"})
    write_cell(tmp_path / "mm", f"{HEADER}\na,,0.1,0.2,999000,0,0,1,0,0,0\n", config=mm)
    assert load_cell(tmp_path / "mm").positions[0, 0] == pytest.approx(999.0)
    write_cell(tmp_path / "m", f"{HEADER}\na,,0.1,0.2,1001,0,0,1,0,0,0\n")
    with pytest.raises(CellError, match=where("measurements.csv", 1, "x") + "beyond any calibration cell"):
        load_cell(tmp_path / "m")


@pytest.mark.parametrize(("noise", "message"), [
    ({"position_m": "0.05mm"}, "measurement.noise.position_m is '0.05mm': it must be a number of m"),
    ({"position_m": -1e-4}, "measurement.noise.position_m is -0.0001"),
    ({"position_m": True}, "measurement.noise.position_m is True"),
    ({"position_m": 1e300}, "between 1e-12 and 1"),
    ({"position_m": 5e-5, "orientation_rad": "0.3mrad"}, "measurement.noise.orientation_rad is '0.3mrad'"),
    ({"orientation_rad": 3e-4}, "measurement.noise.position_m is missing"),
    ("0.05 mm", "measurement.noise must be an object"),
])
def test_noise_is_validated_for_check_and_identify(sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                   noise: Any, message: str) -> None:
    """The noise "0.05mm" used to crash identify (ValueError in float()); check accepted it."""
    cell = _copy(sim, tmp_path)
    _edit_config(cell, lambda c: c["measurement"].update(noise=noise))
    refused = _check_and_identify_refuse(capsys, cell, tmp_path)
    assert refused.startswith("cell.json: measurement.noise")
    with pytest.raises(CellError, match=where("cell.json") + message):
        load_cell(cell)


# --------------------------------------------------------------------------------------------------
# `check` refuses what identify refuses (identify's own pre-solve checks, not a copy).


def _identical_configurations(rows: list[list[str]]) -> None:
    joints = [rows[0].index(f"q{i}") for i in range(1, 7)]
    for r in rows[1:]:
        if r[1] == "calibration":
            for j in joints:
                r[j] = rows[1][j]


def _outside_limits(rows: list[list[str]]) -> None:
    rows[4][rows[0].index("q3")] = "12.5"


def _no_calibration_rows(rows: list[list[str]]) -> None:
    for r in rows[1:]:
        r[1] = "verification"


@pytest.mark.parametrize(("edit", "message"), [
    (_identical_configurations, "all 12 calibration configurations are identical"),
    (_outside_limits, "row cal0003: joint q3 = 12.5 rad is outside its limits"),
    (_no_calibration_rows, "there are no measured calibration rows"),
])
def test_check_refuses_what_identify_refuses(sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             edit: Any, message: str) -> None:
    cell = _copy(sim, tmp_path)
    _edit_csv(cell, edit)
    load_cell(cell)  # a valid cell, but not one that can calibrate
    assert message in _check_and_identify_refuse(capsys, cell, tmp_path)


def test_check_accepts_a_good_cell(sim: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(sim)]) == 0
    assert "12 calibration, 4 verification, 0 candidate" in capsys.readouterr().out


# --------------------------------------------------------------------------------------------------
# The robot file (and every other file) lies inside the cell.


def _outside_urdf(tmp_path: Path, cell: Path) -> Path:
    outside = tmp_path / "elsewhere" / "robot.urdf"
    outside.parent.mkdir()
    shutil.copy(cell / "robot.urdf", outside)
    return outside


@pytest.mark.parametrize("how", ["absolute", "dotdot", "symlink", "system file"])
def test_the_robot_file_must_lie_inside_the_cell(sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                 how: str) -> None:
    """An outside robot file (even a valid one) was read, copied into saved cells and offered as cell.zip."""
    cell = _copy(sim, tmp_path)
    outside = _outside_urdf(tmp_path, cell)
    if how == "symlink":
        (cell / "robot.urdf").unlink()
        (cell / "robot.urdf").symlink_to(outside)
        file, message = "robot.urdf", "is a symbolic link that leads outside the cell directory"
    else:
        name = {"absolute": str(outside), "dotdot": "../elsewhere/robot.urdf", "system file": "/etc/hostname"}[how]
        _edit_config(cell, lambda c: c["robot"].update(urdf=name))
        file, message = "cell.json", "the robot file must be named relative to the cell directory and lie inside it"
    with pytest.raises(CellError, match=where(file) + message):
        load_cell(cell)
    assert _refusal(capsys, "check", str(cell)).startswith(f"{file}: ")


def test_other_cell_files_must_not_leave_the_cell(sim: Path, tmp_path: Path) -> None:
    cell = _copy(sim, tmp_path)
    outside = tmp_path / "measurements.csv"
    shutil.move(cell / "measurements.csv", outside)
    (cell / "measurements.csv").symlink_to(outside)
    with pytest.raises(CellError, match=where("measurements.csv") + "leads outside the cell"):
        load_cell(cell)


def test_a_symlink_inside_the_cell_is_fine(sim: Path, tmp_path: Path) -> None:
    cell = _copy(sim, tmp_path)
    (cell / "models").mkdir()
    shutil.move(cell / "robot.urdf", cell / "models" / "puma.urdf")
    (cell / "robot.urdf").symlink_to(Path("models") / "puma.urdf")
    assert load_cell(cell).robot_model().n_joints == 6


# --------------------------------------------------------------------------------------------------
# Paths on the command line.


def test_identify_accepts_the_cell_json_path(sim: Path, tmp_path: Path) -> None:
    """`robocal identify CELL/cell.json` used to run the whole fit and then fail to record it."""
    cell = _copy(sim, tmp_path)
    out = tmp_path / "result.json"
    assert main(["identify", str(cell / "cell.json"), *IDENTIFY_FAST, "--out", str(out)]) == 0
    recorded = json.loads((cell / "identification.json").read_text())
    assert recorded == json.loads(out.read_text()) and recorded["cell"]["path"] == str(cell)
    assert json.loads((cell / "cell.json").read_text())["latest_identification"] == "identification.json"


@pytest.mark.parametrize(("out", "message"), [
    ("missing/result.json", "--out {tmp}/missing/result.json: the directory {tmp}/missing does not exist"),
    (".", "--out {tmp} is a directory"),
])
def test_identify_refuses_an_unwritable_output_before_fitting(sim: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str],
                                                              out: str, message: str) -> None:
    target = (tmp_path / out).resolve()
    assert _refusal(capsys, "identify", str(sim), "--out", str(target)).startswith(message.format(tmp=tmp_path))


def test_report_refuses_another_cells_result(sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The same robot, name and row ids, other measurements (another seed): the result is refused, naming
    both cells; the result reported with its own cell gives the report."""
    mine = _copy(sim, tmp_path, "mine")
    other = tmp_path / "other"
    assert main(["simulate", "--robot", "puma560", "--poses", "12", "--verify", "4", "--candidates", "0",
                 "--seed", "4", "--out", str(other)]) == 0
    result = tmp_path / "other-result.json"
    assert main(["identify", str(other), *IDENTIFY_FAST, "--out", str(result), "--no-record"]) == 0
    refused = _refusal(capsys, "report", str(mine), "--result", str(result), "--out", str(tmp_path / "r.html"))
    assert f"({mine})" in refused and f"({other})" in refused
    assert "its verification errors are not those of this cell's measurements" in refused
    assert not (tmp_path / "r.html").exists()
    assert main(["report", str(other), "--result", str(result), "--out", str(tmp_path / "r.html")]) == 0
    assert (tmp_path / "r.html").stat().st_size > 0


def test_report_refuses_a_result_of_another_robot(sim: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "scara"
    assert main(["simulate", "--robot", "scara", "--poses", "10", "--verify", "3", "--candidates", "0",
                 "--out", str(other)]) == 0
    result = tmp_path / "scara.json"
    assert main(["identify", str(other), *IDENTIFY_FAST, "--out", str(result), "--no-record"]) == 0
    refused = _refusal(capsys, "report", str(sim), "--result", str(result), "--out", str(tmp_path / "r.html"))
    assert "its robot is not this cell's" in refused and "Intelledex SCARA" in refused


# --------------------------------------------------------------------------------------------------
# Spreadsheet CSVs, quaternions that are nearly unit.


def test_a_semicolon_separated_csv_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_cell(tmp_path, GOOD_CSV.replace(",", ";"))
    with pytest.raises(CellError, match=where("measurements.csv", 0) + "is separated by semicolons, not commas"):
        load_cell(tmp_path)
    assert "separated by semicolons" in _refusal(capsys, "check", str(tmp_path))


@pytest.mark.parametrize(("row", "column", "message"), [
    ("a,,0,0,0,5,0,0,1,0,0,0", None, "has 12 fields but the header has 11: its numbers look written with a decimal "
                                   "comma \\(0,125 for 0.125\\)"),
    ('a,,0,0,"0,5",0,0,1,0,0,0', "x", "value '0,5' has a decimal comma; write it with a dot \\(0.5\\)"),
])
def test_a_decimal_comma_says_so(tmp_path: Path, row: str, column: str | None, message: str) -> None:
    write_cell(tmp_path, f"{HEADER}\n{row}\n")
    with pytest.raises(CellError, match=where("measurements.csv", 1, column) + message):
        load_cell(tmp_path)


def test_a_nearly_unit_quaternion_is_normalised_with_a_warning(tmp_path: Path,
                                                               caplog: pytest.LogCaptureFixture) -> None:
    norm = 1.0 + 4e-4
    q = np.array([0.6, 0.8, 0.0, 0.0]) * norm
    write_cell(tmp_path, f"{HEADER}\na,,0,0,0,0,0,{','.join(repr(float(v)) for v in q)}\nb,,0.1,0,0,0,0,1,0,0,0\n")
    with caplog.at_level(logging.WARNING, logger="calib.cell"):
        cell = load_cell(tmp_path)
    assert cell.quaternions is not None
    np.testing.assert_allclose(cell.quaternions[0], [0.6, 0.8, 0.0, 0.0], rtol=0, atol=1e-15)
    assert cell.quaternions[1].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert "measurements.csv: normalised the quaternions of 1 row(s) whose norm was off 1 by up to 0.0004 (rows a)" \
        in caplog.text
    write_cell(tmp_path, f"{HEADER}\na,,0,0,0,0,0,{','.join(repr(float(v)) for v in q * (1 + 1e-3))}\n")
    with pytest.raises(CellError, match=where("measurements.csv", 1, "qw") + "norm 1.0014"):
        load_cell(tmp_path)


def test_check_accepts_a_cell_that_is_only_planned(sim: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """Candidates without measurements are a valid cell to plan from, not one identify refuses for bad data."""
    cell = _copy(sim, tmp_path)

    def only_candidates(rows: list[list[str]]) -> None:
        for r in rows[1:]:
            r[1] = "candidate"
            for k in range(rows[0].index("x"), len(r)):
                r[k] = ""
    _edit_csv(cell, only_candidates)
    assert main(["check", str(cell)]) == 0
    assert "no row is measured yet" in capsys.readouterr().err


def test_check_refuses_implausible_units(sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Data in metres declared as mm: identify's plausibility check, refused by check too."""
    cell = _copy(sim, tmp_path)
    _edit_config(cell, lambda c: c.update(units={"length": "mm", "angle": "rad"}))
    assert "look like metres" in _check_and_identify_refuse(capsys, cell, tmp_path)


def test_check_refuses_too_few_rows_for_the_subset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """4 pose rows give 24 equations: enough for base and tool (12), not for the complete model (30)."""
    out = tmp_path / "few"
    assert main(["simulate", "--robot", "puma560", "--poses", "4", "--verify", "0", "--candidates", "0",
                 "--seed", "3", "--out", str(out)]) == 0
    capsys.readouterr()
    checked = _refusal(capsys, "check", str(out))
    assert checked.startswith("too few measurements: 4 rows give 24 equations for 30 parameters")
    assert _refusal(capsys, "identify", str(out), "--cross-validation", "never", "--out",
                    str(tmp_path / "r.json")) == checked
    assert main(["check", str(out), "--params", "base-tool"]) == 0
