"""Import FIGAROH calibration data as a robocal cell (robocal-cell/1, DESIGN.md section 4).

FIGAROH (github.com/thanhndv212/figaroh, "Free dynamics Identification and Geometrical cAlibration of RObot
and Human") keeps its calibration measurements in a CSV file, one line per robot configuration:

    x1,y1,z1,phix1,phiy1,phiz1,<joint 1>,...,<joint n>

- x1, y1, z1: the measured position of marker 1 in the measurement frame, m;
- phix1, phiy1, phiz1: its orientation as roll, pitch, yaw, rad, R = Rz(yaw) Ry(pitch) Rx(roll) (the URDF
  convention, :func:`calib.se3.matrix_from_rpy`); a marker measured in position only has no phi columns,
  and the file then becomes a "position" cell;
- one column per actuated joint of the chain, named as in the URDF, rad (revolute) or m (prismatic). A
  header that names no joint but has exactly as many further columns as the chain has joints is taken in
  chain order (with a warning in cell.json). Columns naming URDF joints outside the chain are kept verbatim.

A cell measures one frame, so a file with several markers (x2, y2, ...) is imported one marker at a time:
choose it with `marker` (`robocal import figaroh --marker K`); without it such a file is refused.

The cell gets ids row001, row002, ... in file order, a seeded evenly spread share of the rows as
"verification" (:func:`verification_rows`) and the URDF copied as robot.urdf together with the meshes it
references (:func:`bundle_meshes`), so that the cell is self-contained. cell.json records the import under
"import": format, source, rows, verify_fraction, seed, marker and warnings (meshes not found, ...).

Bad input raises :class:`calib.errors.CellError` naming the file, the 1-based data row (the header is row 0)
and the column, and saying what to do; nothing is written before the whole input has been checked.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import math
import os
import re
import shutil
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import unquote, urlparse
from xml.sax.saxutils import escape, unescape

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.cell import (
    CELL_JSON,
    MAX_ANGLE_RAD,
    MAX_LENGTH_M,
    RESULT_FILE,
    SELECTION_FILE,
    Cell,
    Kind,
    joints_outside_limits,
    new_cell,
    save_cell,
)
from calib.errors import CellError, ModelError
from calib.io import (
    NUMBER,
    check_comma_separated,
    check_magnitude,
    field_count_message,
    load_urdf_checked,
    parse_number,
    write_bytes_atomic,
)
from calib.models import urdf_model_from_urdf

Array = npt.NDArray[np.float64]
log = logging.getLogger(__name__)

FORMAT = "figaroh"
#: The marker columns of marker k are these names followed by k (x1, ..., phiz1).
POSITION_FIELDS: tuple[str, ...] = ("x", "y", "z")
ORIENTATION_FIELDS: tuple[str, ...] = ("phix", "phiy", "phiz")
#: The largest share of rows that may be held out for verification.
MAX_VERIFY_FRACTION = 0.9
#: How many folders above the URDF's own folder are searched for the meshes it references.
MESH_SEARCH_PARENTS = 4
#: The cell sub-directory the meshes are copied to.
MESH_DIR = "meshes"

_MARKER_COLUMN = re.compile(r"(phix|phiy|phiz|x|y|z)(\d+)")
# A plain decimal number; float() alone would also take "1_000", "nan" and "infinity".
_FILENAME_ATTRIBUTE = re.compile(r"""(\bfilename\s*=\s*)(["'])(.*?)\2""", re.DOTALL)


# --------------------------------------------------------------------------------------------------
# The CSV file.


@dataclass(frozen=True, eq=False)
class FigarohTable:
    """The rows of a FIGAROH calibration CSV, SI units, joints in chain order.

    Attributes:
        marker: the imported marker (the k of xk, yk, ...).
        kind: "pose" when the marker has orientation columns, else "position".
        joint_names: (n,) the chain's joints, the order of the columns of `q`.
        q: (N, n) joint readings, rad or m.
        positions: (N, 3) measured marker positions in the measurement (world) frame, m.
        rpy: (N, 3) measured roll, pitch, yaw, rad (R = Rz(yaw) Ry(pitch) Rx(roll)), or None for "position".
        extra_columns: columns of URDF joints outside the chain, kept verbatim, each (N,) text.
        warnings: what the reader had to assume or ignore, for cell.json.
    """

    marker: int
    kind: Kind
    joint_names: tuple[str, ...]
    q: Array
    positions: Array
    rpy: Array | None
    extra_columns: dict[str, tuple[str, ...]] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.q.shape[0])

    def Ts_world_marker(self) -> Array:
        """(N, 4, 4) measured marker poses in the measurement frame (a "pose" table only)."""
        if self.rpy is None:
            raise CellError(f"marker {self.marker} is measured in position only: it has no orientation")
        return se3.transform_from_xyz_rpy(self.positions, self.rpy)


def _read_source_text(path: Path, label: str, what: str) -> str:
    if not path.is_file():
        where = "is a directory" if path.is_dir() else "not found"
        raise CellError(f"{what} {where}; give the path of the file", file=label)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CellError(f"cannot read the {what} ({exc.strerror or exc}); check its permissions", file=label) from exc
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise CellError(f"{what} is not UTF-8 text (byte {exc.start}); save it as UTF-8", file=label) from exc


def _parse_number(text: str, label: str, row: int, column: str) -> float:
    if not text:
        raise CellError("value is empty; every row needs all marker and joint values (remove rows where the "
                        "marker was not detected)", file=label, row=row, column=column)
    return parse_number(text, label, row, column, nan_hint="FIGAROH leaves NaN where a marker was not detected: "
                                                            "remove that row or enter the measured value")


def _marker_columns(marker: int, kind: str) -> list[str]:
    fields = POSITION_FIELDS + (ORIENTATION_FIELDS if kind == "pose" else ())
    return [f"{f}{marker}" for f in fields]


def read_figaroh_csv(path: str | os.PathLike[str], *, joint_names: Sequence[str], other_joints: Sequence[str] = (),
                     marker: int | None = None, label: str | None = None,
                     joint_kinds: Sequence[str] = ()) -> FigarohTable:
    """Read and check a FIGAROH calibration CSV (see the module docstring for the columns).

    Args:
        path: the CSV file.
        joint_names: (n,) the chain's actuated joints, base to tool, as named in the URDF.
        other_joints: the URDF's actuated joints outside the chain; their columns are kept verbatim.
        marker: the marker to import; None takes the only one and refuses a file with several.
        label: the file name used in error messages; default the path as given.
        joint_kinds: (n,) "revolute" or "prismatic" per chain joint (default all revolute), for the
            plausibility limits of the readings.

    Raises:
        CellError: naming the file, the 1-based data row (header row 0) and the column, and what to do.
    """
    p = Path(path)
    label = label or str(path)
    text = _read_source_text(p, label, "FIGAROH CSV file")
    records = list(csv.reader(io.StringIO(text, newline="")))
    while records and not "".join(records[0]).strip():
        records.pop(0)  # leading blank lines
    example = ",".join([*_marker_columns(1, "pose"), *joint_names])
    if not records:
        raise CellError(f"is empty; a FIGAROH calibration file has a header line ({example}) and one line per "
                        "configuration", file=label)
    header = [h.strip() for h in records[0]]
    check_comma_separated(header, label)
    if len(header) == 1:
        raise CellError(f"the header has a single column ({header[0][:60]!r}); FIGAROH files are comma-separated: "
                        f"{example}", file=label, row=0)
    if all(NUMBER.fullmatch(h) for h in header):
        raise CellError(f"has no header line (its first line is numbers); add the header {example}",
                        file=label, row=0)
    seen: set[str] = set()
    for i, name in enumerate(header):
        if not name:
            hint = (" (a pandas index written by to_csv? write the file with index=False or delete the column)"
                    if i == 0 else "")
            raise CellError(f"column {i + 1} of the header has no name{hint}; the header should read {example}",
                            file=label, row=0)
        if name in seen:
            raise CellError("the column appears twice in the header; keep one", file=label, row=0, column=name)
        seen.add(name)

    chain = list(joint_names)
    others = [j for j in other_joints if j not in chain]
    markers: dict[int, dict[str, str]] = {}
    unknown: list[str] = []
    for name in header:
        if name in chain or name in others:
            continue
        m = _MARKER_COLUMN.fullmatch(name)
        if m:
            markers.setdefault(int(m.group(2)), {})[m.group(1)] = name
        else:
            unknown.append(name)
    if not markers:
        raise CellError(f"has no marker columns; the header should start with x1,y1,z1 (and phix1,phiy1,phiz1 for "
                        f"a full pose): {example}", file=label, row=0)
    if marker is None:
        if len(markers) > 1:
            listed = ", ".join(str(k) for k in sorted(markers))
            raise CellError(f"has {len(markers)} markers ({listed}); a cell measures one frame, so only one marker "
                            "can be imported at a time: choose it with --marker K (marker=K), once per marker",
                            file=label, row=0)
        marker = next(iter(markers))
    elif marker not in markers:
        listed = ", ".join(str(k) for k in sorted(markers))
        raise CellError(f"has no marker {marker} (no column x{marker}); its markers are {listed}",
                        file=label, row=0)
    fields = markers[marker]
    for f in POSITION_FIELDS:
        if f not in fields:
            raise CellError(f"missing column {f}{marker}: marker {marker} needs x{marker},y{marker},z{marker}",
                            file=label, row=0, column=f"{f}{marker}")
    has_orientation = [f in fields for f in ORIENTATION_FIELDS]
    if any(has_orientation) and not all(has_orientation):
        missing = ORIENTATION_FIELDS[has_orientation.index(False)]
        raise CellError(f"missing column {missing}{marker}: an orientation needs all of phix{marker},phiy{marker},"
                        f"phiz{marker} (or none of them for a position-only marker)",
                        file=label, row=0, column=f"{missing}{marker}")
    kind: Kind = "pose" if all(has_orientation) else "position"
    warnings: list[str] = []
    ignored = sorted(k for k in markers if k != marker)
    if ignored:
        warnings.append(f"imported marker {marker} only; the columns of marker(s) "
                        f"{', '.join(map(str, ignored))} were ignored")

    named = [j for j in chain if j in seen]
    if named or len(unknown) != len(chain):
        if unknown:
            raise CellError(f"is neither a marker column (x{marker}, y{marker}, z{marker}, phix{marker}, ...) nor "
                            f"a joint of the URDF chain ({', '.join(chain)}); rename it to the joint it holds, "
                            "or remove it", file=label, row=0, column=unknown[0])
        missing_joints = [j for j in chain if j not in seen]
        if missing_joints:
            raise CellError(f"missing joint column {missing_joints[0]!r}; the header must name every joint of the "
                            f"chain: {', '.join(chain)} (check --base-link and --tool-link)",
                            file=label, row=0, column=missing_joints[0])
        joint_columns = chain
    else:
        joint_columns = unknown
        warnings.append(f"the header names no joint of the URDF; columns {', '.join(unknown)} were taken as "
                        f"{', '.join(chain)} (chain order)")
    col = {name: i for i, name in enumerate(header)}
    marker_cols = _marker_columns(marker, kind)
    extra_names = [j for j in others if j in seen]

    # SI throughout: metres for the marker and prismatic joints, radians for its angles and revolute joints.
    limits = {c: (MAX_LENGTH_M, "m") for c in marker_cols[:3]}
    kinds = list(joint_kinds) or ["revolute"] * len(chain)
    limits |= {c: (MAX_LENGTH_M, "m") for c, k in zip(joint_columns, kinds, strict=True) if k == "prismatic"}
    values: list[list[float]] = []
    extras: dict[str, list[str]] = {j: [] for j in extra_names}
    for row, record in enumerate(records[1:], start=1):
        if not "".join(record).strip():
            continue  # blank lines (a trailing newline) carry nothing
        if len(record) != len(header):
            raise CellError(field_count_message(record, len(header)), file=label, row=row)
        values.append([_parse_number(record[col[c]].strip(), label, row, c) for c in (*marker_cols, *joint_columns)])
        for c, v in zip((*marker_cols, *joint_columns), values[-1], strict=True):
            check_magnitude(v, *limits.get(c, (MAX_ANGLE_RAD, "rad")), label, row, c)
        for j in extra_names:
            extras[j].append(record[col[j]].strip())
    if not values:
        raise CellError("has a header but no data rows; add one line per measured configuration", file=label, row=1)
    V = np.array(values, dtype=np.float64)
    nm = len(marker_cols)
    return FigarohTable(marker=marker, kind=kind, joint_names=tuple(chain), q=V[:, nm:], positions=V[:, :3],
                        rpy=V[:, 3:6] if kind == "pose" else None,
                        extra_columns={k: tuple(v) for k, v in extras.items()}, warnings=tuple(warnings))


# --------------------------------------------------------------------------------------------------
# The split.


def verification_rows(n_rows: int, fraction: float, rng: np.random.Generator) -> npt.NDArray[np.intp]:
    """Indices (ascending) of round(fraction * n_rows) rows spread evenly over the row order.

    Row k of the share is floor((k + u) * n_rows / n_verify), k = 0 .. n_verify - 1, with one random phase
    u ~ U[0, 1) drawn from `rng`: consecutive picks are floor or ceil of n_rows / n_verify apart, so a file
    recorded in sweeps is sampled across all of them. Rounding is half up (5.75 -> 6, 2.5 -> 3).

    Raises:
        CellError: `fraction` is outside [0, MAX_VERIFY_FRACTION], rounds to no row although it is not 0,
            or leaves no calibration row.
    """
    if not (math.isfinite(fraction) and 0.0 <= fraction <= MAX_VERIFY_FRACTION):
        raise CellError(f"the verification fraction must be between 0 and {MAX_VERIFY_FRACTION}, got {fraction!r}; "
                        "use for example 0.25 to hold out a quarter of the rows, 0 to fit them all")
    n_verify = math.floor(fraction * n_rows + 0.5)
    if n_verify == 0:
        if fraction > 0:
            raise CellError(f"a verification fraction of {fraction:g} of {n_rows} rows rounds to no row; use a "
                            f"fraction of at least {0.5 / n_rows:.3g}, or 0 to keep every row for calibration")
        return np.zeros(0, dtype=np.intp)
    if n_verify >= n_rows:
        raise CellError(f"a verification fraction of {fraction:g} of {n_rows} row(s) leaves no calibration row; "
                        "use a smaller fraction or import more rows")
    phase = float(rng.random())
    picks = np.floor((np.arange(n_verify) + phase) * n_rows / n_verify).astype(np.intp)
    return np.minimum(picks, n_rows - 1)  # (n - 1 + phase) may round up to n in floating point


# --------------------------------------------------------------------------------------------------
# Meshes.


@dataclass(frozen=True)
class MeshBundle:
    """The meshes a URDF references, found on disk and planned for copying into a cell.

    Attributes:
        urdf_text: the URDF with every found mesh URI replaced by its path in the cell (relative to the
            cell directory, where robot.urdf lives); URIs not found are kept as they were.
        files: (destination relative to the cell, source file) per mesh to copy.
        missing: the URIs that were not found, in URDF order.
        searched: the folders searched, the URDF's folder first.
    """

    urdf_text: str
    files: tuple[tuple[str, Path], ...]
    missing: tuple[str, ...]
    searched: tuple[Path, ...]

    def warnings(self) -> list[str]:
        above = max(len(self.searched) - 1, 0)
        return [f"mesh {uri} not found next to the URDF or in the {above} folder(s) above it; its URI was kept, "
                "so a viewer draws that link without it: copy the mesh into the cell's meshes/ folder and point "
                "robot.urdf at it" for uri in self.missing]


def _safe_parts(path: str) -> tuple[str, ...] | None:
    parts = tuple(p for p in PurePosixPath(path.replace("\\", "/")).parts if p not in ("", "."))
    if not parts or ".." in parts or parts[0] == "/":
        return None
    return parts


def _mesh_candidates(uri: str, roots: Sequence[Path]) -> list[tuple[Path, tuple[str, ...]]]:
    """Where the file `uri` may be, most likely first, each with its path below the folder searched (to
    name the copy); empty for a URI that is no local file (http://...)."""
    scheme = urlparse(uri).scheme if "://" in uri else ""
    if scheme in ("package", "model"):
        rest = unquote(uri.split("://", 1)[1])
        package, _, tail_text = rest.partition("/")
        tail, qualified = _safe_parts(tail_text), _safe_parts(rest)
        if not tail or not qualified:
            return []
        # The package folder itself (the URDF lives inside it), then a package next to it (a ROS workspace),
        # then the bare tail (a data set that ships the package's meshes/ without the package folder).
        return ([(root.joinpath(*tail), tail) for root in roots if root.name == package]
                + [(root.joinpath(*qualified), tail) for root in roots]
                + [(root.joinpath(*tail), tail) for root in roots])
    if scheme == "file":
        path = Path(unquote(urlparse(uri).path))
        return [(path, (path.name,))]
    if scheme:
        return []
    path = Path(unquote(uri))
    if path.is_absolute():
        return [(path, (path.name,))]
    parts = tuple(p for p in PurePosixPath(uri.replace("\\", "/")).parts if p not in ("", ".", ".."))
    nearest = [((roots[0] / path).resolve(), parts or (path.name,))]
    safe = _safe_parts(uri)  # a plain relative path is also looked up above the URDF, as package tails are
    return nearest + ([(root.joinpath(*safe), safe) for root in roots[1:]] if safe else [])


def _find_mesh(uri: str, roots: Sequence[Path]) -> tuple[Path, tuple[str, ...]] | None:
    return next(((path, parts) for path, parts in _mesh_candidates(uri, roots) if path.is_file()), None)


def _package(uri: str) -> str | None:
    if uri.startswith(("package://", "model://")):
        package = uri.split("://", 1)[1].partition("/")[0]
        return package if _safe_parts(package) == (package,) else None
    return None


def bundle_meshes(urdf_text: str, urdf_dir: str | os.PathLike[str], *,
                  parents: int = MESH_SEARCH_PARENTS) -> MeshBundle:
    """Find the meshes (and textures) `urdf_text` references and plan their copy into a cell's meshes/.

    A package://pkg/a/b.stl (or model://) URI is looked up among the URDF's folder and the `parents`
    folders above it, nearest first: as a/b.stl in a folder named pkg, as pkg/a/b.stl, then as a/b.stl. A
    relative path is taken relative to the URDF's folder, then (without "..") below the folders above it;
    file:// URIs and absolute paths as they are. A found file is copied to meshes/<its path below the folder
    it was found in, without a leading meshes/> (so package://ur_description/meshes/ur10e/visual/base.dae
    becomes meshes/ur10e/visual/base.dae; a second file of that name goes to meshes/<pkg>/...), and its URI
    in the URDF is rewritten to that path, relative to the cell directory. Nothing is written here.

    Raises:
        CellError: the URDF is not well-formed XML.
    """
    directory = Path(urdf_dir).resolve()
    roots = (directory, *directory.parents[:parents])
    try:
        root = ET.fromstring(urdf_text)
    except ET.ParseError as exc:
        raise CellError(f"the URDF is not well-formed XML ({exc}); fix it or export it again") from exc
    uris: list[str] = []
    for element in root.iter():
        if element.tag in ("mesh", "texture") and element.get("filename") and element.get("filename") not in uris:
            uris.append(str(element.get("filename")))
    rename: dict[str, str] = {}
    taken: dict[str, Path] = {}
    files: list[tuple[str, Path]] = []
    missing: list[str] = []
    for uri in uris:
        found = _find_mesh(uri, roots)
        if found is None:
            missing.append(uri)
            continue
        source, parts = found
        source = source.resolve()
        tail = parts[1:] if len(parts) > 1 and parts[0] == MESH_DIR else parts
        # Two packages may each have a meshes/base.stl: the second goes under meshes/<package>/ (or a number).
        package = _package(uri)
        names = ([(MESH_DIR, *tail)] + ([(MESH_DIR, package, *tail)] if package else [])
                 + [(MESH_DIR, str(i), *tail) for i in range(2, len(uris) + 2)])
        dest = next(d for d in map("/".join, names) if taken.get(d, source) == source)
        if dest not in taken:
            taken[dest] = source
            files.append((dest, source))
        rename[uri] = dest

    def _rewrite(m: re.Match[str]) -> str:
        value = unescape(m.group(3), {"&quot;": '"', "&apos;": "'"})
        if value not in rename:
            return m.group(0)
        return f"{m.group(1)}{m.group(2)}{escape(rename[value])}{m.group(2)}"

    text = _FILENAME_ATTRIBUTE.sub(_rewrite, urdf_text) if rename else urdf_text
    return MeshBundle(urdf_text=text, files=tuple(files), missing=tuple(missing), searched=roots)


# --------------------------------------------------------------------------------------------------
# The import.


def _check_out_dir(out: Path) -> bool:
    """True when `out` holds an earlier FIGAROH import that this one replaces; raise when it holds other things."""
    if not out.exists():
        return False
    if not out.is_dir():
        raise CellError("exists and is not a directory; choose a new directory for the cell", file=str(out))
    if not any(out.iterdir()):
        return False
    previous: Any = None
    with contextlib.suppress(OSError, ValueError):
        previous = json.loads((out / CELL_JSON).read_text(encoding="utf-8"))
    imported = isinstance(previous, dict) and isinstance(previous.get("import"), dict) \
        and previous["import"].get("format") == FORMAT
    if not imported:
        raise CellError("exists and is not empty (and not a cell imported from FIGAROH, which would be replaced); "
                        "choose a new or empty directory for the cell", file=str(out))
    return True


def _remove_previous_outputs(out: Path) -> None:
    """Delete what was made from an earlier import's data (its identification, selection and meshes): kept,
    the report and the workbench would present them as results of the new data."""
    for name in (RESULT_FILE, SELECTION_FILE):
        with contextlib.suppress(FileNotFoundError):
            (out / name).unlink()
            log.info("re-import into %s: removed the earlier import's %s", out, name)
    if (out / MESH_DIR).is_dir():
        shutil.rmtree(out / MESH_DIR)


def import_figaroh(csv_path: str | os.PathLike[str], urdf_path: str | os.PathLike[str], *, base_link: str,
                   tool_link: str, out_dir: str | os.PathLike[str], verify_fraction: float = 0.25,
                   rng: np.random.Generator | int, name: str | None = None, marker: int | None = None) -> Cell:
    """Turn a FIGAROH calibration CSV and its URDF into a cell directory `out_dir`; returns the saved cell.

    The measured frame is the marker's (pose or position, in the measurement frame, which becomes the cell's
    world frame); base and tool transforms are left unknown, so identification estimates them.

    Args:
        csv_path: the FIGAROH CSV (columns in the module docstring).
        urdf_path: the nominal robot; copied into the cell as robot.urdf with its meshes (:func:`bundle_meshes`).
        base_link: the URDF link the chain starts from (FIGAROH's base_frame, or the robot's base link).
        tool_link: the URDF link the marker is attached to (FIGAROH's tool_frame).
        out_dir: the cell directory to write: new, empty, or a cell of an earlier FIGAROH import (replaced).
        verify_fraction: share of the rows held out as "verification", in [0, 0.9] (:func:`verification_rows`).
        rng: the generator, or an integer seed (recorded in cell.json), for the split's phase.
        name: the cell name; default "<robot> (<csv file name>, FIGAROH)".
        marker: the marker to import from a file with several (x2, ...); None when there is one.

    Raises:
        CellError: missing or unreadable files, a malformed CSV or URDF (naming file, row and column), links
            not in the URDF, a bad fraction, or an output directory that holds something else.
    """
    csv_file, urdf_file, out = Path(csv_path), Path(urdf_path), Path(out_dir)
    seed = None if isinstance(rng, np.random.Generator) else int(rng)
    generator = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(seed)
    if not (math.isfinite(verify_fraction) and 0.0 <= verify_fraction <= MAX_VERIFY_FRACTION):
        verification_rows(1, verify_fraction, generator)  # raises with the message
    replacing = _check_out_dir(out)

    urdf_label = str(urdf_path)
    urdf_text = _read_source_text(urdf_file, urdf_label, "URDF file")
    urdf = load_urdf_checked(urdf_text, urdf_label)
    try:
        model = urdf_model_from_urdf(urdf, base_link, tool_link)
    except ModelError as exc:
        raise CellError(f"{exc}; check --base-link and --tool-link", file=urdf_label) from exc
    others = [j for j in urdf.actuated_joint_names if j not in model.joint_names]
    table = read_figaroh_csv(csv_file, joint_names=model.joint_names, other_joints=others, marker=marker,
                             label=str(csv_path), joint_kinds=[j.kind for j in model.joints])
    N = len(table)
    splits = np.full(N, "calibration", dtype=object)
    splits[verification_rows(N, verify_fraction, generator)] = "verification"
    bundle = bundle_meshes(urdf_text, urdf_file.parent)

    warnings = [*table.warnings, *bundle.warnings()]
    width = max(3, len(str(N)))
    quaternions = se3.quat_from_matrix(se3.matrix_from_rpy(table.rpy)) if table.rpy is not None else None
    robot_name = str(urdf.robot.name or urdf_file.stem)
    record: dict[str, Any] = {"format": FORMAT, "source": csv_file.name, "urdf_source": urdf_file.name, "rows": N,
                              "marker": table.marker, "verify_fraction": float(verify_fraction), "seed": seed,
                              "meshes_copied": len(bundle.files), "warnings": warnings}
    cell = new_cell(name=name or f"{robot_name} ({csv_file.name}, FIGAROH)", kind=table.kind, q=table.q,
                    positions=table.positions, quaternions=quaternions,
                    ids=[f"row{i + 1:0{width}d}" for i in range(N)], splits=[str(s) for s in splits],
                    urdf=bundle.urdf_text, base_link=base_link, tool_link=tool_link, config={"import": record})
    for row_id, joint, value in joints_outside_limits(cell):
        warnings.append(f"row {row_id}: joint {joint} = {value:.6g} is outside the URDF's limits")
    cell = cell.replace(extra_columns=table.extra_columns,
                        config={**cell.config, "import": {**record, "warnings": warnings}})
    for message in warnings:
        log.warning("import %s: %s", csv_file.name, message)

    try:
        out.mkdir(parents=True, exist_ok=True)
        if replacing:  # only now that the new data has parsed: a failed re-import leaves the old cell whole
            _remove_previous_outputs(out)
    except OSError as exc:
        raise CellError(f"cannot create the cell directory ({exc.strerror or exc})", file=str(out)) from exc
    for dest, source in bundle.files:
        target = out / dest
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            data = source.read_bytes()
        except OSError as exc:
            raise CellError(f"cannot copy mesh {source} ({exc.strerror or exc})", file=str(target)) from exc
        write_bytes_atomic(target, data)
    return save_cell(cell, out)
