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
"""

from __future__ import annotations

import io
import os
import re
import shutil
import stat
import tempfile
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any

import numpy as np

from calib.cell import CELL_JSON, Cell, load_cell
from calib.errors import CalibrationError, CellError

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
        shutil.copytree(cell_dir, target)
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


def opener(session: Session) -> Callable[[Any], str]:
    """The `on_done` of a job that makes a cell directory: open it for every client, at step 1.

    Every way of switching cells (shipped, uploaded in the GUI or through the HTTP API, imported,
    simulated) runs as the one job of the JobRunner, so no other job can finish into the new cell.
    """
    def done(path: Any) -> str:
        session.open_cell(path)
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
    except BaseException:
        if "target" in locals():
            shutil.rmtree(locals()["target"], ignore_errors=True)
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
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
