"""Per-row measurement covariances in a pose or position cell (the cov_<a>_<b> columns of measurements.csv):
read in the cell's units, kept in SI, written back exactly, and refused with the file, row and column when
they are incomplete or not a covariance."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from calib.cell import load_cell, save_cell
from calib.cell._format import covariance_columns
from calib.errors import CellError
from tests.test_cell import GOOD_CSV, where, with_config, write_cell


def _random_covariances(rng: np.random.Generator, n: int, m: int) -> np.ndarray:
    A = rng.normal(size=(n, m, m)) * 1e-4
    return A @ np.swapaxes(A, 1, 2) + 1e-10 * np.eye(m)


def test_covariance_columns_name_the_upper_triangle() -> None:
    pose = covariance_columns("pose")
    assert len(pose) == 21 and pose[:3] == ("cov_x_x", "cov_x_y", "cov_x_z") and pose[-1] == "cov_rz_rz"
    assert covariance_columns("position") == ("cov_x_x", "cov_x_y", "cov_x_z", "cov_y_y", "cov_y_z", "cov_z_z")
    assert covariance_columns("image") == ()


@pytest.mark.parametrize(("length", "angle"), [("m", "rad"), ("mm", "deg")])
def test_covariances_round_trip_in_the_cells_units(tmp_path: Path, length: str, angle: str) -> None:
    write_cell(tmp_path / "src", config=with_config(units={"length": length, "angle": angle}))
    cell = load_cell(tmp_path / "src")
    C = _random_covariances(np.random.default_rng(1), len(cell), 6)
    C[cell.splits_array == "candidate"] = np.nan
    save_cell(dataclasses.replace(cell, covariances=C), tmp_path / "out")
    text = (tmp_path / "out" / "measurements.csv").read_text()
    assert "cov_x_x" in text.splitlines()[0] and "cov_rz_rz" in text.splitlines()[0]
    back = load_cell(tmp_path / "out")
    assert back.covariances is not None
    measured = cell.splits_array != "candidate"
    np.testing.assert_allclose(back.covariances[measured], C[measured], rtol=1e-12, atol=0)
    assert np.all(np.isnan(back.covariances[~measured]))
    first_row = back.with_rows([0]).covariances
    assert first_row is not None
    np.testing.assert_array_equal(first_row[0], back.covariances[0])
    if length == "mm":  # the file's numbers are in mm^2, mm deg, deg^2
        first = dict(zip(text.splitlines()[0].split(","), text.splitlines()[1].split(","), strict=True))
        assert float(first["cov_x_x"]) == pytest.approx(C[0, 0, 0] * 1e6, rel=1e-12)
        assert float(first["cov_x_rx"]) == pytest.approx(C[0, 0, 3] * 1e3 * 180 / np.pi, rel=1e-12)
        assert float(first["cov_rx_rx"]) == pytest.approx(C[0, 3, 3] * (180 / np.pi) ** 2, rel=1e-12)


def _csv_with(columns: dict[str, list[str]]) -> str:
    lines = GOOD_CSV.strip().splitlines()
    header = lines[0] + "," + ",".join(columns)
    rows = [line + "," + ",".join(v[k] for v in columns.values()) for k, line in enumerate(lines[1:])]
    return "\n".join([header, *rows]) + "\n"


def _diagonal(value: str = "1e-8", empty_last: bool = True) -> dict[str, list[str]]:
    cols = {}
    for c in covariance_columns("pose"):
        a, b = c.split("_")[1:]
        v = value if a == b else "0"
        cols[c] = [v, v, v, "" if empty_last else v]
    return cols


def test_a_diagonal_covariance_reads(tmp_path: Path) -> None:
    write_cell(tmp_path, _csv_with(_diagonal()))
    cell = load_cell(tmp_path)
    assert cell.covariances is not None
    np.testing.assert_allclose(cell.covariances[0], 1e-8 * np.eye(6))
    assert np.all(np.isnan(cell.covariances[3]))  # the candidate


def test_bad_covariances_are_refused_where_they_are(tmp_path: Path) -> None:
    cols = _diagonal()
    del cols["cov_y_rz"]
    write_cell(tmp_path / "missing", _csv_with(cols))
    with pytest.raises(CellError, match=where("measurements.csv", 0, "cov_y_rz") + "missing"):
        load_cell(tmp_path / "missing")

    cols = _diagonal()
    cols["cov_x_y"][1] = ""
    write_cell(tmp_path / "partial", _csv_with(cols))
    with pytest.raises(CellError, match=where("measurements.csv", 2, "cov_x_y") + "empty"):
        load_cell(tmp_path / "partial")

    cols = _diagonal()
    cols["cov_x_y"][0] = "1"  # a correlation far beyond 1
    write_cell(tmp_path / "notpd", _csv_with(cols))
    with pytest.raises(CellError, match=where("measurements.csv", 1, "cov_x_x") + "positive definite"):
        load_cell(tmp_path / "notpd")

    cols = _diagonal()
    for c in cols:
        cols[c][2] = ""
    write_cell(tmp_path / "unmeasured", _csv_with(cols))
    with pytest.raises(CellError, match=where("measurements.csv", 3, "cov_x_x") + "without its covariance"):
        load_cell(tmp_path / "unmeasured")

    cols = _diagonal()
    cols["cov_q_q"] = cols.pop("cov_x_x")
    write_cell(tmp_path / "unknown", _csv_with(cols))
    with pytest.raises(CellError, match=where("measurements.csv", 0, "cov_q_q")):
        load_cell(tmp_path / "unknown")
