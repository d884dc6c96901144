"""Shared file helpers: atomic writes, JSON, strict number parsing, checked URDF reading.

Everything that writes a cell, a result or a report goes through `write_bytes_atomic`, so that an
interrupted write never leaves a half-written file behind and never loses what was saved.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from calib.errors import CellError

# A plain decimal number; float() alone would also take "1_000", "nan" and "infinity".
NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
DECIMAL_COMMA = re.compile(r"[+-]?\d*,\d+(?:[eE][+-]?\d+)?")
INTEGER = re.compile(r"[+-]?\d+")


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write `data` to `path` atomically: a temporary file in the same directory, fsync, os.replace.

    Readers see either the old file or the new one, never a partial write. An existing file keeps its
    permission bits; a new one gets rw-r--r--.

    Raises:
        CellError: the file cannot be written (permissions, full disk, missing directory).
    """
    target = Path(path)
    tmp_name: str | None = None
    try:
        mode = target.stat().st_mode & 0o7777 if target.exists() else 0o644
        fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp_name, mode)
        os.replace(tmp_name, target)
        tmp_name = None
        _fsync_directory(target.parent)
    except OSError as exc:
        raise CellError(f"cannot write the file ({exc.strerror or exc}); check that the directory exists, is "
                        "writable and that the disk is not full", file=str(target)) from exc
    finally:
        if tmp_name is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp_name)


def _fsync_directory(directory: Path) -> None:
    # The rename itself is durable only once the directory entry is flushed; not every OS allows it.
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically; see :func:`write_bytes_atomic`.

    Raises:
        CellError: the file cannot be written.
    """
    write_bytes_atomic(path, text.encode("utf-8"))


def jsonable(obj: Any) -> Any:
    """`obj` with numpy values as lists and numbers, paths as strings, NaN and infinity as None."""
    if isinstance(obj, np.ndarray | np.generic):
        obj = obj.tolist()
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return os.fspath(obj) if isinstance(obj, os.PathLike) else obj


def finite_or_none(x: float) -> float | None:
    """x as a float, or None when it is NaN or infinite (JSON has neither)."""
    return float(x) if math.isfinite(x) else None


def number_or_none(value: Any) -> float | None:
    """`value` as a finite float, or None (missing, not a number, NaN or infinite; booleans are not numbers)."""
    if value is None or isinstance(value, bool):
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def save_json_atomic(path: str | os.PathLike[str], obj: Any) -> None:
    """Write `obj` as indented JSON to `path` atomically.

    numpy arrays and scalars are converted to lists and numbers, paths to strings; NaN and infinity
    become null, since JSON has no such numbers and browsers reject the non-standard spellings.

    Raises:
        CellError: the file cannot be written.
        TypeError: `obj` holds something JSON cannot represent (a programming error).
    """
    text = json.dumps(jsonable(obj), indent=2, ensure_ascii=False, allow_nan=False)
    write_text_atomic(path, text + "\n")


def load_urdf_checked(data: bytes | str, label: str) -> Any:
    """A yourdfpy URDF (no meshes) from file contents, or a CellError naming `label` and what is wrong."""
    import yourdfpy

    # Check well-formedness first: yourdfpy reports broken XML through unrelated KeyError/TypeError.
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise CellError(f"is not well-formed XML ({exc}); fix the URDF or export it again", file=label) from exc
    if root.tag != "robot":
        raise CellError(f"is not a URDF: its root element is <{root.tag}>, expected <robot>", file=label)
    try:
        raw = data.encode() if isinstance(data, str) else data
        return yourdfpy.URDF.load(io.BytesIO(raw), load_meshes=False, build_scene_graph=False)
    except Exception as exc:  # yourdfpy raises bare KeyError/ValueError/TypeError for malformed elements
        raise CellError(f"cannot be read as a URDF ({type(exc).__name__}: {exc}); check that every link and "
                        "joint has a name and every joint a parent, child and type", file=label) from exc


def parse_number(text: str, label: str, row: int, column: str, *,
                 nan_hint: str = "enter the measured number, or set split to candidate if this configuration "
                                 "has not been measured") -> float:
    """A strict decimal number from a CSV field, or a CellError naming the file, row and column."""
    if NUMBER.fullmatch(text):
        value = float(text)
        if math.isfinite(value):
            return value
        raise CellError(f"value {text!r} overflows a float; check the number", file=label, row=row, column=column)
    if text.lower().lstrip("+-") in ("nan", "inf", "infinity"):
        raise CellError(f"value {text!r} is NaN or infinite; {nan_hint}", file=label, row=row, column=column)
    if DECIMAL_COMMA.fullmatch(text):
        raise CellError(f"value {text!r} has a decimal comma; write it with a dot ({text.replace(',', '.')})",
                        file=label, row=row, column=column)
    raise CellError(f"value {text!r} is not a number; write a plain decimal number such as 0.125 or -1.5e-3 "
                    "(a dot as decimal separator)", file=label, row=row, column=column)


def check_magnitude(value: float, limit: float, unit: str, label: str, row: int, column: str) -> None:
    """Refuse a CSV value beyond `limit` (in `unit`, the file's): a wrong unit or a mistyped exponent.

    Raises:
        CellError: naming the file, row and column.
    """
    if abs(value) > limit:
        raise CellError(f"value {value:.6g} {unit} is beyond any calibration cell (at most {limit:g} {unit}); check "
                        "the number, its exponent and the units", file=label, row=row, column=column)


def check_comma_separated(header: list[str], label: str) -> None:
    """Refuse a CSV whose header line shows semicolons or tabs between the fields instead of commas.

    A spreadsheet saves CSV that way in a locale whose decimal separator is the comma.

    Raises:
        CellError: naming the file and row 0.
    """
    for sep, name in ((";", "semicolons"), ("\t", "tabs")):
        if any(sep in field for field in header):
            raise CellError(f"is separated by {name}, not commas (a spreadsheet does that where the decimal "
                            "separator is a comma); save it as CSV with commas between the fields and a dot as the "
                            "decimal separator", file=label, row=0)


def field_count_message(record: list[str], n_header: int) -> str:
    """What to say about a CSV row with another number of fields than the header (`record`: its fields)."""
    message = f"has {len(record)} fields but the header has {n_header}"
    integers = sum(1 for f in record if INTEGER.fullmatch(f.strip()))
    if len(record) > n_header and integers >= 2 * (len(record) - n_header) and not any("." in f for f in record):
        # 0,125 written for 0.125 splits one number into two integer fields, and no field has a dot.
        return (f"{message}: its numbers look written with a decimal comma (0,125 for 0.125); write them with a "
                "dot as the decimal separator")
    return f"{message}; check for a missing value, a stray comma or a decimal comma"
