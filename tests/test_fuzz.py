"""Fuzzing (hypothesis) of what reads outside input: the cell loader, the FIGAROH importer and the upload
unpacker. Whatever the input, the outcome is a result or a CalibrationError that names the file (and, for
a CSV, the row; the column where one field is at fault), never another exception; nothing is written
outside the target directory. Each test is bounded (max_examples, deadline): about 15 s in all."""

from __future__ import annotations

import csv
import io
import json
import random
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app import cellio
from calib.cell import MAX_LENGTH_M, load_cell
from calib.errors import CalibrationError, CellError
from calib.importers.figaroh import import_figaroh
from tests.test_cell import CELL_JSON, GOOD_CSV, URDF_2R, write_cell
from tests.test_figaroh import JOINTS, POSE_COLUMNS, _pose_rows, _qs, _write_urdf

FUZZ = settings(max_examples=120, deadline=2000, suppress_health_check=[HealthCheck.too_slow])

#: Field texts that have broken or nearly broken parsers: numbers out of range, locale formats, unicode
#: digits, keywords, separators and quotes.
SPECIAL = ["", " ", "1e300", "-1e300", "1e-400", "1e999", "nan", "-inf", "Infinity", "0,5", "1.5.2", "1_0", "0x10",
           "+", "-", "e5", ".", "١٢", "１", " 0.1 ", "\t", ";", '"', "'", "\n", "\r", "\x00", "\ufeff", "calibration",
           "verification", "candidate", "note", "weight", "x", "qw", "j1", "id", "split", "1" * 400, "-0"]
field_text = st.one_of(st.sampled_from(SPECIAL), st.text(max_size=10), st.floats().map(repr),
                       st.integers(-10**6, 10**6).map(str))
json_value = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=12), st.sampled_from(SPECIAL)),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
    max_leaves=6)
CONFIG_KEYS = [("name",), ("format",), ("robot",), ("robot", "urdf"), ("robot", "base_link"), ("robot", "tool_link"),
               ("measurement",), ("measurement", "kind"), ("measurement", "noise"),
               ("measurement", "noise", "position_m"), ("measurement", "points"), ("units",), ("units", "length"),
               ("units", "angle")]


def _rows(text: str) -> list[list[str]]:
    return list(csv.reader(io.StringIO(text, newline="")))


def _csv_text(rows: list[list[str]]) -> str:
    out = io.StringIO()
    # CRLF, as a spreadsheet writes it: the writer then quotes a field holding a bare "\r" (with "\n" it
    # would not, and the reader would see the row split in two, which is another file than the one meant).
    csv.writer(out, lineterminator="\r\n").writerows(rows)
    return out.getvalue()


def _mutate_rows(data: st.DataObject, rows: list[list[str]]) -> tuple[int, int]:
    """Change one field of `rows` (or insert or delete one); returns (row, column index) of the change."""
    r = data.draw(st.integers(0, len(rows) - 1), label="row")
    c = data.draw(st.integers(0, len(rows[r]) - 1), label="column")
    how = data.draw(st.sampled_from(["set", "set", "set", "insert", "delete"]), label="how")
    if how == "set":
        rows[r][c] = data.draw(field_text, label="text")
    elif how == "insert":
        rows[r].insert(c, data.draw(field_text, label="text"))
    else:
        del rows[r][c]
    return r, c


def _set_key(config: dict[str, Any], keys: tuple[str, ...], value: Any) -> None:
    for k in keys[:-1]:
        if not isinstance(config.get(k), dict):
            config[k] = {}
        config = config[k]
    config[keys[-1]] = value


@FUZZ
@given(data=st.data())
def test_fuzz_the_cell_loader(data: st.DataObject) -> None:
    config = json.loads(json.dumps(CELL_JSON))
    rows = _rows(GOOD_CSV)
    target = data.draw(st.sampled_from(["csv", "csv", "csv", "config", "csv bytes"]), label="target")
    raw: bytes | None = None
    if target == "csv":
        changed_row, _ = _mutate_rows(data, rows)
    elif target == "config":
        _set_key(config, data.draw(st.sampled_from(CONFIG_KEYS), label="key"), data.draw(json_value, label="value"))
    else:
        raw = data.draw(st.binary(max_size=200), label="bytes")
    with tempfile.TemporaryDirectory() as tmp:
        cell_dir = write_cell(Path(tmp) / "cell", _csv_text(rows), config=config)
        if raw is not None:
            (cell_dir / "measurements.csv").write_bytes(raw)
        try:
            cell = load_cell(cell_dir)
        except CellError as exc:
            assert exc.file is not None and str(exc).startswith(exc.file)
            if target == "csv":  # one field changed: the error names the file and a row
                assert exc.file == "measurements.csv" and exc.row is not None, str(exc)
                # A changed header can make any row wrong; a changed data row is the one named (or, when
                # its id now repeats a later row's, that row).
                assert changed_row in (0, exc.row) or "duplicate id" in str(exc), str(exc)
            return
    measured = cell.measured
    assert np.all(np.isfinite(cell.q)) and np.all(np.abs(cell.positions[measured]) <= MAX_LENGTH_M)
    if cell.quaternions is not None:
        np.testing.assert_allclose(np.linalg.norm(cell.quaternions[measured], axis=1), 1.0, atol=1e-6)


@settings(FUZZ, max_examples=50)
@given(data=st.data())
def test_fuzz_the_figaroh_importer(data: st.DataObject) -> None:
    """Every file the importer accepts gives a cell the loader accepts; every refusal names the CSV and a row."""
    _, values = _pose_rows(_qs(5))
    rows = [[*POSE_COLUMNS, *JOINTS], *([repr(float(v)) for v in r] for r in values)]
    changed_row, _ = _mutate_rows(data, rows)
    with tempfile.TemporaryDirectory() as tmp:
        urdf = _write_urdf(Path(tmp) / "src")
        source = Path(tmp) / "calib.csv"
        source.write_text(_csv_text(rows))
        try:
            import_figaroh(source, urdf, base_link="world", tool_link="tool0", out_dir=Path(tmp) / "cell", rng=0)
        except CellError as exc:
            assert exc.file == str(source) and exc.row is not None, str(exc)
            assert changed_row in (0, exc.row), str(exc)
            assert not (Path(tmp) / "cell").exists(), "a refused import wrote a cell"
            return
        load_cell(Path(tmp) / "cell")


def _tiny_cell_files() -> dict[str, bytes]:
    return {"cell.json": json.dumps(CELL_JSON).encode(), "measurements.csv": GOOD_CSV.encode(),
            "robot.urdf": URDF_2R.encode()}


def _zip(members: list[tuple[str, bytes, int, int]]) -> bytes:
    buf = io.BytesIO()
    with warnings.catch_warnings(), zipfile.ZipFile(buf, "w") as z:
        warnings.simplefilter("ignore", UserWarning)  # duplicate member names are part of the fuzz
        for name, content, compression, mode in members:
            info = zipfile.ZipInfo(name)
            info.compress_type = compression
            info.external_attr = mode << 16
            z.writestr(info, content)
    return buf.getvalue()


member_name = st.one_of(st.sampled_from(["cell.json", "measurements.csv", "robot.urdf", "c/cell.json", "../x",
                                         "/abs", "a/../../x", "C:/x", "..\\x", "images/a.png", "x\x00y", "",
                                         "a/", "d/e/f/g", "cell.json/x"]),
                        st.text(min_size=1, max_size=12))
member = st.tuples(member_name, st.binary(max_size=64),
                   st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA]),
                   st.sampled_from([0, 0o100644, 0o120777, 0o040755, 0o010644]))


@settings(FUZZ, max_examples=80)
@given(data=st.data())
def test_fuzz_the_upload_unpacker(data: st.DataObject) -> None:
    """Damaged zips, unsafe or odd members, wrong cells: a CalibrationError, and nothing left behind."""
    how = data.draw(st.sampled_from(["flip", "members", "cell plus members", "bytes"]), label="how")
    cell = [(n, c, zipfile.ZIP_DEFLATED, 0o100644) for n, c in _tiny_cell_files().items()]
    if how == "flip":
        body = bytearray(_zip(cell))
        rnd = random.Random(data.draw(st.integers(0, 2**32), label="seed"))
        for _ in range(data.draw(st.integers(1, 8), label="flips")):
            body[rnd.randrange(len(body))] = rnd.randrange(256)
        upload = bytes(body)
    elif how == "bytes":
        upload = data.draw(st.binary(max_size=300), label="bytes")
    else:
        extra = data.draw(st.lists(member, max_size=4), label="members")
        upload = _zip((cell if how == "cell plus members" else []) + extra)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        ws = root / "ws"
        ws.mkdir()
        try:
            path = cellio.unpack_cell_zip(upload, ws, "up")
        except CalibrationError as exc:
            assert str(exc) and "Traceback" not in str(exc)
            assert list(ws.iterdir()) == [], "a refused upload left files in the workspace"
        else:
            assert path.parent == ws and load_cell(path).name
        assert [p.name for p in root.iterdir()] == ["ws"], "the upload wrote outside the workspace"
