"""Getting cells into and out of the workbench: the workspace, shipped cells, uploads, exports.

- The **workspace** (`$ROBOCAL_WORKSPACE`, default `~/.robocal/cells`) holds every cell the workbench
  creates: copies of shipped cells, unpacked uploads, FIGAROH imports and simulated cells.
- **Shipped cells** (`datasets/`) are never modified: opening one works on its copy in the workspace,
  made on first use and reused afterwards, so that its saved session is found again on restart.
- **Uploads** are zip files of a cell directory, limited in size (the upload and what it unpacks to) and
  unpacked safely: every member must be a plain file or directory whose path stays inside the new cell
  (no absolute paths, no "..", no symbolic links, no device files). Nothing is unpickled or evaluated:
  the cell is then read by :func:`calib.cell.load_cell`, which parses JSON, CSV and URDF only.
- **Exports**: the cell directory as a zip (:func:`zip_cell`).
- **The workspace's cells** (the recent-cells list of step 1 and `GET /api/cells`): each with its state
  (:func:`list_cells`), renamed, duplicated or moved to the workspace's `.trash/` folder (never destroyed,
  never the open cell, never a shipped one). No two cells share a title by accident: every new cell (a copy of a
  shipped cell, an upload, an import, a simulation, a duplicate) is given a free title (" (2)", " (copy)"),
  and renaming to a title in use is refused.
"""

from __future__ import annotations

import datetime as _dt
import functools
import io
import json
import os
import re
import shutil
import stat
import tempfile
import threading
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any

import numpy as np

from app.handeye_step import HANDEYE_FILE
from app.state import SESSION_FILE
from calib.cell import CELL_JSON, RESULT_FILE, SELECTION_FILE, Cell, load_cell, save_cell
from calib.errors import CalibrationError, CellError
from calib.io import save_json_atomic
from calib.report._camera import SUMMARY_FILE

if TYPE_CHECKING:
    from app.state import Session

REPO = Path(__file__).resolve().parents[1]
DATASETS = REPO / "datasets"
DEFAULT_CELL = DATASETS / "puma560-sim"

#: Largest upload accepted (bytes), and the most it may unpack to, and the most members.
MAX_UPLOAD_BYTES = 25 * 1024 * 1024
MAX_UNPACKED_BYTES = 200 * 1024 * 1024
MAX_MEMBERS = 5000


class UploadError(CalibrationError):
    """An upload was refused; the message says why and what to do."""


#: What zipfile raises for a damaged or unsupported archive: its own errors, and those of the layers below
#: it (zlib's for corrupt deflate data, ValueError for offsets that point nowhere, NotImplementedError for
#: compression methods and versions it lacks, RuntimeError for encryption).
ZIP_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, OSError, EOFError, ValueError,
              NotImplementedError, RuntimeError)


def workspace_dir() -> Path:
    """The workspace directory ($ROBOCAL_WORKSPACE or ~/.robocal/cells), created when missing."""
    root = Path(os.environ.get("ROBOCAL_WORKSPACE") or Path.home() / ".robocal" / "cells")
    root.mkdir(parents=True, exist_ok=True)
    return root


def shipped_cells() -> dict[str, Path]:
    """The cells shipped in datasets/, by directory name."""
    if not DATASETS.is_dir():
        return {}
    return {p.name: p for p in sorted(DATASETS.iterdir()) if (p / CELL_JSON).is_file()}


def is_shipped(path: Path) -> bool:
    try:
        Path(path).resolve().relative_to(DATASETS.resolve())
    except ValueError:
        return False
    return True


def safe_name(text: str, fallback: str = "cell") -> str:
    """A directory name from free text: letters, digits, '-', '_' and '.', at most 60 characters."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-.")[:60]
    return name or fallback


def new_directory(workspace: Path, name: str) -> Path:
    """A not-yet-existing directory `workspace/name`, or name-2, name-3, ..."""
    base = safe_name(name)
    candidate = workspace / base
    k = 2
    while candidate.exists():
        candidate = workspace / f"{base}-{k}"
        k += 1
    return candidate


def working_copy(cell_dir: Path, workspace: Path) -> Path:
    """The directory to work in for `cell_dir`: itself, or for a shipped cell its workspace copy
    (`workspace/<name>`, copied once and reused so that its session survives restarts)."""
    cell_dir = Path(cell_dir)
    if not is_shipped(cell_dir):
        return cell_dir
    target = workspace / cell_dir.name
    if not (target / CELL_JSON).is_file():
        if target.exists():
            target = new_directory(workspace, cell_dir.name)
        shutil.copytree(cell_dir, target, copy_function=shutil.copy)  # new file times: the list's "changed"
        claim_title(target, workspace)
    return target


# ----------------------------------------------------------------------------------------------
# Uploads.


def _member_path(info: zipfile.ZipInfo) -> PurePosixPath:
    name = info.filename.replace("\\", "/")
    if not name.isprintable():
        raise UploadError(f"the zip holds a file named {info.filename!r}, with control characters; rename it")
    path = PurePosixPath(name)
    if not name or name.startswith("/") or re.match(r"^[A-Za-z]:", name) or ".." in path.parts:
        raise UploadError(f"the zip holds {info.filename!r}, a path outside the cell; zip the cell directory's "
                          "contents only")
    mode = info.external_attr >> 16
    if stat.S_ISLNK(mode):
        raise UploadError(f"the zip holds a symbolic link ({info.filename}); links are not accepted, zip real files")
    kind = stat.S_IFMT(mode)  # 0 when the zip records permissions only
    if kind and kind not in (stat.S_IFREG, stat.S_IFDIR):
        raise UploadError(f"the zip holds {info.filename!r}, which is not a plain file")
    return path


def unpack_cell_zip(data: bytes, workspace: Path, name: str) -> Path:
    """Unpack a zipped cell into a new workspace directory and check it; returns the directory.

    The zip may hold the cell's files at its top level or inside one folder.

    Raises:
        UploadError: too large, not a zip, unsafe members, or no cell.json.
        CellError: the unpacked cell is invalid (the directory is removed again).
    """
    if len(data) > MAX_UPLOAD_BYTES:
        raise UploadError(f"the upload is {len(data) / 1e6:.1f} MB; the limit is {MAX_UPLOAD_BYTES / 1e6:.0f} MB")
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except ZIP_ERRORS:
        raise UploadError("the upload is not a zip file (or a damaged one); zip the cell directory (cell.json, "
                          "measurements.csv, robot.urdf ...) and upload the .zip") from None
    with archive:
        infos = archive.infolist()
        if len(infos) > MAX_MEMBERS:
            raise UploadError(f"the zip holds {len(infos)} entries; at most {MAX_MEMBERS} are accepted")
        paths = [_member_path(i) for i in infos]
        total = sum(i.file_size for i in infos)
        if total > MAX_UNPACKED_BYTES:
            raise UploadError(f"the zip unpacks to {total / 1e6:.0f} MB; at most {MAX_UNPACKED_BYTES / 1e6:.0f} MB")
        files = [(i, p) for i, p in zip(infos, paths, strict=True) if not i.is_dir()]
        if not any(p.name == CELL_JSON and len(p.parts) <= 2 for _, p in files):
            raise UploadError("the zip has no cell.json (at its top level or in one folder); it is not a robocal cell")
        tops = {p.parts[0] for _, p in files}
        strip = len(tops) == 1 and all(len(p.parts) > 1 for _, p in files)
        target = new_directory(workspace, name)
        staging = Path(tempfile.mkdtemp(prefix=".upload-", dir=workspace))
        try:
            written = 0
            for info, path in files:
                rel = PurePosixPath(*path.parts[1:]) if strip else path
                dest = staging.joinpath(*rel.parts)
                dest.parent.mkdir(parents=True, exist_ok=True)
                with archive.open(info) as src, open(dest, "wb") as out:
                    while chunk := src.read(1 << 20):
                        written += len(chunk)
                        if written > MAX_UNPACKED_BYTES:  # the sizes in the directory can lie
                            raise UploadError(f"the zip unpacks to more than {MAX_UNPACKED_BYTES / 1e6:.0f} MB")
                        out.write(chunk)
            load_cell(staging)  # raises CellError naming the file, row and column
            staging.rename(target)
            claim_title(target, workspace)
        except CalibrationError:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        except ZIP_ERRORS as exc:
            shutil.rmtree(staging, ignore_errors=True)
            raise UploadError(f"the zip is damaged or uses what cannot be read here ({exc}); zip the cell again, "
                              "without encryption") from exc
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
    return target


def zip_cell(cell_dir: Path) -> bytes:
    """The cell directory as a zip (files under one folder named after it); temporary files left out."""
    buf = io.BytesIO()
    root = Path(cell_dir)
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for path in sorted(root.rglob("*")):
            if path.is_symlink() or not path.is_file() or path.name.startswith(".") or path.suffix in (".tmp", ".bad"):
                continue
            z.write(path, (PurePosixPath(root.name) / path.relative_to(root).as_posix()).as_posix())
    return buf.getvalue()


def opener(session: Session, *, at_step_1: bool = True) -> Callable[[Any], str]:
    """The `on_done` of a job that makes (or finds) a cell directory: open it for every client, at step 1, or
    with `at_step_1=False` at the step its saved session was left at (reopening a workspace cell).

    Every way of switching cells (shipped, uploaded in the GUI or through the HTTP API, imported,
    simulated, reopened) runs as the one job of the JobRunner, so no other job can finish into the new cell.
    """
    def done(path: Any) -> str:
        session.open_cell(path)
        if at_step_1:
            session.set_step(1)
        return f"opened {session.cell.name} ({path})"

    return done


# ----------------------------------------------------------------------------------------------
# New cells: simulation and FIGAROH import.


def simulate_cell(workspace: Path, *, robot: str, n_calibration: int, n_verification: int, n_candidates: int,
                  noise: str, errors: str, seed: int) -> Path:
    """A new simulated cell in the workspace (calib.sim), named after robot, noise and seed."""
    from calib.sim import noise_preset, simulate, write_simulated_cell

    if errors not in ("random", "book"):
        raise CalibrationError(f"errors must be 'random' or 'book', got {errors!r}")
    sim = simulate(robot, n_calibration=n_calibration, n_verification=n_verification, n_candidates=n_candidates,
                   noise=noise_preset(noise), rng=np.random.default_rng(seed), errors=errors,  # type: ignore[arg-type]
                   camera="fixed", seed=seed)
    target = new_directory(workspace, f"{robot}-sim-{noise}-seed{seed}")
    write_simulated_cell(sim, target)
    claim_title(target, workspace)
    return target


def import_figaroh_cell(workspace: Path, *, csv_name: str, csv_data: bytes, urdf_name: str, urdf_data: bytes,
                        base_link: str, tool_link: str, seed: int = 0) -> Path:
    """A new cell from an uploaded FIGAROH CSV and its URDF (calib.importers.figaroh.import_figaroh).

    Meshes cannot come with a single URDF upload: the robot is drawn from its primitive geometry, or
    without meshes (the importer says so in its warnings).
    """
    from calib.importers.figaroh import import_figaroh

    for label, data in ((csv_name, csv_data), (urdf_name, urdf_data)):
        if not data:
            raise UploadError(f"{label or 'a file'} is empty; choose the FIGAROH CSV and its URDF")
        if len(data) > MAX_UPLOAD_BYTES:
            raise UploadError(f"{label} is larger than {MAX_UPLOAD_BYTES / 1e6:.0f} MB")
    staging = Path(tempfile.mkdtemp(prefix=".figaroh-", dir=workspace))
    try:
        csv_path = staging / safe_name(Path(csv_name).name, "calibration.csv")
        urdf_path = staging / safe_name(Path(urdf_name).name, "robot.urdf")
        csv_path.write_bytes(csv_data)
        urdf_path.write_bytes(urdf_data)
        target = new_directory(workspace, f"{Path(csv_name).stem}-figaroh")
        try:
            import_figaroh(csv_path, urdf_path, base_link=base_link, tool_link=tool_link, out_dir=target, rng=seed)
        except CellError as exc:  # name the uploaded files, not the staging directory
            raise CellError(str(exc).replace(f"{staging}{os.sep}", "")) from exc
        claim_title(target, workspace)
    except BaseException:
        if "target" in locals():
            shutil.rmtree(locals()["target"], ignore_errors=True)
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target


def measure_images_cell(cell: Cell, workspace: Path, ctx: Any) -> Path:
    """The pose cell of an image cell (calib.camera.measure_image_cell: the board's pose in every row's
    image, each with its covariance) as a new workspace cell beside it; the rows left out (board not found,
    ...) are listed in its cell.json measurement.measured_from.left_out. The Camera step's saved calibration
    summary goes with it (the cell report shows the camera's figures). The image cell's handeye.json (the Hand/eye
    step's saved solution, in the same robot base and flange frames) comes along, for the Identify step's start.

    Raises:
        CalibrationError: not an image cell, its camera or board missing, no row measured, cancelled.
    """
    from calib.camera import measure_image_cell

    def progress(done: int, total: int, row: Any) -> None:
        ctx.progress(done / max(total, 1), f"{done} of {total} images: {row.id} {row.status}")

    measured = measure_image_cell(cell, progress=progress, cancel=ctx.cancel)
    pose_cell = measured.cell
    config = {**pose_cell.config}
    config["measurement"] = {**config["measurement"], "measured_from": {
        **config["measurement"]["measured_from"],
        "left_out": [{"id": r.id, "split": r.split, "status": r.status, "message": r.message}
                     for r in measured.failed]}}
    assert cell.path is not None
    target = new_directory(workspace, f"{cell.path.name}-measured")
    try:
        save_cell(pose_cell.replace(config=config), target)
        if (cell.path / SUMMARY_FILE).is_file():  # the Camera step's calibration of the camera that measured it
            shutil.copy2(cell.path / SUMMARY_FILE, target / SUMMARY_FILE)
        if (cell.path / HANDEYE_FILE).is_file():
            shutil.copy2(cell.path / HANDEYE_FILE, target / HANDEYE_FILE)
        claim_title(target, workspace)
    except BaseException:
        shutil.rmtree(target, ignore_errors=True)
        raise
    return target


def _link_or_copy(source: str, dest: str) -> None:
    try:
        os.link(source, dest)
    except OSError:
        shutil.copy2(source, dest)


def import_measurements(cell: Cell, name: str, data: bytes) -> Cell:
    """The cell with its measurements.csv replaced by an uploaded one (validated by load_cell first).

    Raises:
        UploadError, CellError: too large, or the CSV does not fit the cell (named file, row, column).
    """
    if len(data) > MAX_UPLOAD_BYTES:
        raise UploadError(f"{name} is larger than {MAX_UPLOAD_BYTES / 1e6:.0f} MB")
    assert cell.path is not None
    with tempfile.TemporaryDirectory(prefix=".measure-", dir=cell.path.parent) as tmp:
        staging = Path(tmp) / "cell"
        shutil.copytree(cell.path, staging, ignore=shutil.ignore_patterns("images", "*.tmp"))
        (staging / "measurements.csv").write_bytes(data)
        images = cell.path / "images"
        if images.is_dir():
            # Hard links (a copy across file systems): the loader refuses symbolic links that leave the cell.
            shutil.copytree(images, staging / "images", copy_function=_link_or_copy)
        try:
            checked = load_cell(staging)
        except CellError as exc:
            raise CellError(str(exc).replace("measurements.csv", name, 1)) from exc

    return checked.replace(path=cell.path, config=cell.config)


# ----------------------------------------------------------------------------------------------
# The workspace's cells: the recent-cells list with each cell's state, unique titles, rename, duplicate and
# delete (to the workspace's .trash/ folder).

TRASH = ".trash"
#: The workbench's record of the last report it built of each workspace cell, in the workspace (a file in the
#: cell would change the cell's files that the report itself lists, between the HTML and the PDF).
REPORT_LOG = ".reports.json"
REPORT_LOG_FORMAT = "robocal-reports/1"
MAX_TITLE = 120

# Choosing titles among the workspace's (creating, renaming, duplicating) and the report log: one at a time.
_WORKSPACE = threading.RLock()


class WorkspaceError(CalibrationError):
    """A workspace operation was refused (a title in use, the open cell, no confirmation); the message says what
    to do."""


class UnknownCellError(WorkspaceError):
    """The workspace has no cell of that directory name."""


class TitleError(WorkspaceError):
    """A title that cannot be a cell's (empty, too long, control characters)."""


@dataclass(frozen=True)
class CellEntry:
    """One cell of the workspace, as the recent-cells list shows it.

    Attributes:
        dir: the directory name in the workspace (what opening, renaming, duplicating and deleting take).
        title: cell.json "name".
        path: the cell directory.
        rows: rows of measurements.csv; measured: those that hold a measurement (both 0 when the cell cannot
            be read).
        identified: the cell has an identification result; stale: its measurements changed after it.
        reported: when the workbench last built the cell's report (ISO time, UTC), or "".
        report_stale: that report is older than the latest identification.
        changed: when a file of the cell last changed (ISO time, UTC; a copy's files are new): saving the
            session counts, so the cell last worked on comes first.
        open: it is the workbench's open cell.
        problem: why the cell cannot be opened (the loader's message), or "".
    """

    dir: str
    title: str
    path: Path
    rows: int
    measured: int
    identified: bool
    stale: bool
    reported: str
    report_stale: bool
    changed: str
    open: bool
    problem: str = ""

    @property
    def state(self) -> str:
        """The state in words: "38 of 240 rows measured; identified; no report; changed 2026-12-16 17:40 UTC"."""
        changed = f"changed {self.changed[:16].replace('T', ' ')} UTC"
        if self.problem:
            return f"cannot be opened: {self.problem}; {changed}"
        rows = f"all {self.rows} rows measured" if self.measured == self.rows else \
            f"{self.measured} of {self.rows} rows measured"
        identified = ("identified, but the measurements changed since: identify again" if self.stale else
                      "identified" if self.identified else "not identified")
        reported = ("no report" if not self.reported else
                    "report built before the latest identification" if self.report_stale else
                    f"report built {self.reported[:16].replace('T', ' ')} UTC")
        return "; ".join((rows, identified, reported, changed))

    def as_dict(self) -> dict[str, Any]:
        """The JSON of GET /api/cells (the path as text, and the state in words as "state")."""
        return {"dir": self.dir, "title": self.title, "path": str(self.path), "rows": self.rows,
                "measured": self.measured, "identified": self.identified, "stale": self.stale,
                "reported": self.reported or None, "report_stale": self.report_stale, "changed": self.changed,
                "open": self.open, "problem": self.problem or None, "state": self.state}


def _iso(timestamp: float) -> str:
    return _dt.datetime.fromtimestamp(timestamp, _dt.UTC).isoformat(timespec="seconds")


def _read_object(path: Path) -> dict[str, Any]:
    """A JSON object from `path`; {} when it is absent or unreadable (the list must show every other cell)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def _cell_dirs(workspace: Path) -> list[Path]:
    """The workspace's cell directories (its hidden folders, .trash/ and unfinished uploads, left out)."""
    if not workspace.is_dir():
        return []
    return [p for p in workspace.iterdir() if not p.name.startswith(".") and not p.is_symlink()
            and (p / CELL_JSON).is_file()]


def _same(a: Path | None, b: Path | None) -> bool:
    return a is not None and b is not None and Path(a).resolve() == Path(b).resolve()


@functools.lru_cache(maxsize=256)
def _row_counts(path: str, _stamp: tuple[tuple[str, int], ...]) -> tuple[int, int, str]:
    """(rows, measured rows, problem) of the cell at `path`; cached while its files keep their times."""
    try:
        cell = load_cell(path)
    except CalibrationError as exc:
        return 0, 0, str(exc)
    # an image cell's rows hold images, not measurements, until step 4 measures them into a pose cell
    return len(cell), 0 if cell.kind == "image" else int(np.sum(cell.measured)), ""


def _reports(workspace: Path) -> dict[str, Any]:
    """The report log: {cell directory name: {"file": ..., "built": ISO time}}."""
    log = _read_object(workspace / REPORT_LOG)
    cells = log.get("cells") if log.get("format") == REPORT_LOG_FORMAT else None
    return cells if isinstance(cells, dict) else {}


def _entry(path: Path, open_dir: Path | None, report: Any) -> CellEntry:
    config = _read_object(path / CELL_JSON)
    stats = {p.name: p.stat() for p in path.iterdir() if p.is_file() and p.suffix not in (".tmp", ".bad")}
    times = {name: st.st_mtime for name, st in stats.items()}
    stamp = tuple(sorted((name, st.st_mtime_ns) for name, st in stats.items() if name != SESSION_FILE))
    rows, measured, problem = _row_counts(str(path), stamp)
    result_name = config.get("latest_identification")
    identified = isinstance(result_name, str) and result_name in times
    session = _read_object(path / SESSION_FILE)
    reported = str(report.get("built") or "") if isinstance(report, dict) else ""
    report_stale = bool(reported) and identified and reported < _iso(times[str(result_name)])
    return CellEntry(dir=path.name, title=title_of(path), path=path, rows=rows,
                     measured=measured, identified=identified, stale=identified and session.get("result_stale") is True,
                     reported=reported, report_stale=report_stale, changed=_iso(max(times.values(), default=0.0)),
                     open=_same(path, open_dir), problem=problem)


def list_cells(workspace: Path, *, open_dir: Path | None = None) -> list[CellEntry]:
    """The workspace's cells with their state, the one changed last first.

    Args:
        workspace: the workspace directory.
        open_dir: the workbench's open cell (marked `open`), or None.
    """
    reports = _reports(workspace)
    entries = []
    for path in _cell_dirs(workspace):
        try:
            entries.append(_entry(path, open_dir, reports.get(path.name)))
        except OSError:  # deleted or moved while the list was read
            continue
    return sorted(entries, key=lambda e: (e.changed, e.dir), reverse=True)


def workspace_cell(workspace: Path, name: str) -> Path:
    """The cell directory `workspace/name`, for a name the recent-cells list gave.

    Raises:
        UnknownCellError: `name` is not the directory name of one of the workspace's cells (a path, a hidden
            folder, a link, a directory without cell.json).
    """
    path = Path(workspace) / str(name)
    if (not isinstance(name, str) or not name or name.startswith(".") or PurePosixPath(name).name != name
            or "\\" in name or path.is_symlink() or not (path / CELL_JSON).is_file()
            or path.resolve().parent != Path(workspace).resolve()):
        raise UnknownCellError(f"the workspace ({workspace}) has no cell {name!r}; choose one of the recent cells "
                               "(GET /api/cells lists their directory names)")
    return path


def title_of(cell_dir: Path) -> str:
    """The cell's title (cell.json "name"; its directory name when it has none)."""
    return str(_read_object(cell_dir / CELL_JSON).get("name") or cell_dir.name)


def _title_key(title: str) -> str:
    return " ".join(title.split()).casefold()


def titles_in_use(workspace: Path, *, exclude: Path | None = None) -> set[str]:
    """The titles of the workspace's cells (compared without case and repeated spaces), but `exclude`'s."""
    return {_title_key(title_of(p)) for p in _cell_dirs(workspace) if not _same(p, exclude)}


def unique_title(workspace: Path, title: str, *, exclude: Path | None = None, copy: bool = False) -> str:
    """`title`, or when another workspace cell has it "title (2)", "(3)" ...; with `copy`, "title (copy)",
    "title (copy 2)" ... The cell `exclude` (the one being titled) does not count."""
    taken = titles_in_use(workspace, exclude=exclude)
    for k in range(1, len(taken) + 2):  # one of these is free
        if copy:
            candidate = f"{title} (copy)" if k == 1 else f"{title} (copy {k})"
        else:
            candidate = title if k == 1 else f"{title} ({k})"
        if _title_key(candidate) not in taken:
            return candidate
    raise AssertionError("unreachable: more candidates than titles in use")


def check_title(title: str) -> str:
    """A title as typed, with its spaces tidied.

    Raises:
        TitleError: it is empty, too long or holds control characters.
    """
    clean = " ".join(str(title).split())
    if not clean:
        raise TitleError("the title is empty; type the cell's new title")
    if len(clean) > MAX_TITLE:
        raise TitleError(f"the title has {len(clean)} characters; at most {MAX_TITLE} are accepted")
    if not clean.isprintable():
        raise TitleError("the title holds control characters; type plain text")
    return clean


def titled(record: dict[str, Any], title: str, cell_dir: Path) -> dict[str, Any]:
    """An identification or selection record naming the cell `title` at `cell_dir` (its "cell" block): the
    report takes a result naming another cell for another cell's."""
    block = record.get("cell")
    if not isinstance(block, dict):
        return record
    return {**record, "cell": {**block, "name": title, "path": str(cell_dir)}}


def write_title(cell_dir: Path, title: str, *, recorded_dir: Path | None = None) -> None:
    """Set the cell's title (cell.json "name") and the cell named by its recorded identification and
    selection, each file atomically; `recorded_dir` is the directory they name (default: `cell_dir`)."""
    config = _read_object(cell_dir / CELL_JSON)
    for key, default in (("latest_identification", RESULT_FILE), ("latest_selection", SELECTION_FILE)):
        name = config.get(key, default)
        path = cell_dir / name if isinstance(name, str) and PurePosixPath(name).name == name else None
        record = _read_object(path) if path is not None else {}
        if path is not None and record:
            save_json_atomic(path, titled(record, title, recorded_dir or cell_dir))
    save_json_atomic(cell_dir / CELL_JSON, {**config, "name": title})


def claim_title(cell_dir: Path, workspace: Path) -> str:
    """Give a new workspace cell a title no other workspace cell has (" (2)" ...); returns it."""
    with _WORKSPACE:
        title = title_of(cell_dir)
        free = unique_title(workspace, title, exclude=cell_dir)
        if free != title:
            write_title(cell_dir, free)
        return free


def rename_cell(cell_dir: Path, workspace: Path, title: str) -> str:
    """Retitle a workspace cell (its directory keeps its name, so its saved session stays with it); returns the
    title as written.

    The open cell is renamed through :meth:`app.state.Session.set_title`, which keeps the session's copy of
    it in step.

    Raises:
        WorkspaceError: the title is not acceptable, or another workspace cell has it.
    """
    title = check_title(title)
    with _WORKSPACE:
        if _title_key(title) in titles_in_use(workspace, exclude=cell_dir):
            raise WorkspaceError(f"another cell of the workspace is titled {title!r}; choose another title")
        write_title(cell_dir, title)
    return title


def duplicate_cell(cell_dir: Path, workspace: Path) -> Path:
    """A copy of a workspace cell with its measurements and saved session, titled "<title> (copy)" (or
    "(copy 2)" ...), in a new workspace directory "<dir>-copy"; returns that directory."""
    with _WORKSPACE:
        title = unique_title(workspace, title_of(cell_dir), copy=True)
        target = new_directory(workspace, f"{cell_dir.name}-copy")
        staging = Path(tempfile.mkdtemp(prefix=".copy-", dir=workspace)) / "cell"
        try:
            shutil.copytree(cell_dir, staging, symlinks=True, ignore=shutil.ignore_patterns("*.tmp", "*.bad"),
                            copy_function=shutil.copy)  # new file times: the copy was made now
            write_title(staging, title, recorded_dir=target)
            staging.rename(target)
        except OSError as exc:  # shutil.Error too: a file that vanished, a full disk
            raise WorkspaceError(f"{cell_dir.name} could not be copied ({exc}); nothing was created") from exc
        finally:
            shutil.rmtree(staging.parent, ignore_errors=True)
    return target


def delete_cell(cell_dir: Path, workspace: Path, *, open_dir: Path | None) -> Path:
    """Move a workspace cell into the workspace's .trash/ folder (from where it can be moved back by hand);
    returns where it went.

    Raises:
        WorkspaceError: it is the open cell, or a shipped one.
    """
    if _same(cell_dir, open_dir):
        raise WorkspaceError(f"{cell_dir.name} is the open cell; open another cell first, then delete this one")
    if is_shipped(cell_dir) or not _same(cell_dir.parent, workspace):
        raise WorkspaceError(f"{cell_dir} is not a cell of the workspace; only workspace cells can be deleted")
    trash = workspace / TRASH
    trash.mkdir(exist_ok=True)
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
    target = new_directory(trash, f"{cell_dir.name}-{stamp}")
    with _WORKSPACE:
        cell_dir.rename(target)
        _log_report(workspace, cell_dir.name, None)  # a new cell of the same name has no report yet
    return target


def _log_report(workspace: Path, name: str, report: dict[str, Any] | None) -> None:
    with _WORKSPACE:
        reports = _reports(workspace)
        if report is not None:
            reports[name] = report
        elif reports.pop(name, None) is None:
            return
        save_json_atomic(workspace / REPORT_LOG, {"format": REPORT_LOG_FORMAT, "cells": reports})


def note_report(workspace: Path, cell_dir: Path, filename: str) -> None:
    """Record that the workbench built a report (`filename`) of the cell now, for the recent-cells list (only
    for a cell of the workspace: no other is listed)."""
    if _same(cell_dir.parent, workspace):
        _log_report(workspace, cell_dir.name, {"file": filename, "built": _dt.datetime.now(_dt.UTC).isoformat(
            timespec="seconds")})


# The session-aware entry points that step 1 and the HTTP API share: they name cells by their directory name
# in the workspace and tell every panel that the list changed.


def rename(session: Session, name: str, title: str) -> str:
    """Retitle the workspace cell `name` (the open cell through the session); returns the new title."""
    path = workspace_cell(session.workspace, name)
    if _same(path, session.cell_dir):
        session.set_title(title)
        return session.cell.name
    title = rename_cell(path, session.workspace, title)
    session.workspace_changed()
    return title


def delete(session: Session, name: str) -> Path:
    """Move the workspace cell `name` to .trash/ (never the open cell); returns where it went."""
    target = delete_cell(workspace_cell(session.workspace, name), session.workspace, open_dir=session.cell_dir)
    session.workspace_changed()
    return target
