"""The report's manifest: software versions, seeds of the stochastic steps and a SHA-256 of every data
file in the cell, so that a reader can tell later whether the data behind a report has changed."""

from __future__ import annotations

import hashlib
import platform
import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

#: Outputs written next to the data, not data: a report does not hash earlier reports.
NOT_DATA_SUFFIXES = (".html", ".htm", ".pdf")


@dataclass(frozen=True)
class FileHash:
    """One file of the cell: path relative to the cell (POSIX separators), size in bytes, SHA-256 hex."""

    path: str
    size: int
    sha256: str


@dataclass(frozen=True)
class Seed:
    """A seed found in a cell's files: the file, the key path inside it (`import.seed`) and the value."""

    file: str
    key: str
    value: Any


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def data_files(cell_dir: Path) -> tuple[list[FileHash], list[str]]:
    """SHA-256 of every regular file under `cell_dir` (sorted by path), and what was skipped and why.

    Hidden files (editor and atomic-write leftovers), symbolic links (they may point outside the cell)
    and report outputs (.html, .pdf) are skipped and listed.
    """
    files: list[FileHash] = []
    skipped: list[str] = []
    for p in sorted(cell_dir.rglob("*")):
        rel = p.relative_to(cell_dir).as_posix()
        if any(part.startswith(".") for part in p.relative_to(cell_dir).parts):
            skipped.append(f"{rel} (hidden)")
        elif p.is_symlink():
            skipped.append(f"{rel} (symbolic link)")
        elif p.is_dir():
            continue
        elif p.suffix.lower() in NOT_DATA_SUFFIXES:
            skipped.append(f"{rel} (report output, not data)")
        elif p.is_file():
            files.append(FileHash(rel, p.stat().st_size, sha256_file(p)))
    return files, skipped


def find_seeds(obj: Any, file: str, prefix: str = "") -> list[Seed]:
    """Every key named `seed` or ending in `_seed` in a JSON object, depth first."""
    found: list[Seed] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            key = f"{prefix}.{k}" if prefix else str(k)
            if (k == "seed" or str(k).endswith("_seed")) and not isinstance(v, dict | list):
                found.append(Seed(file, key, v))
            else:
                found.extend(find_seeds(v, file, key))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            found.extend(find_seeds(v, file, f"{prefix}[{i}]"))
    return found


def software_versions() -> dict[str, str]:
    """Versions of what computed and rendered the report."""
    import numpy
    import scipy

    from calib import __version__

    versions = {"robocal": __version__, "python": platform.python_version(), "numpy": numpy.__version__,
                "scipy": scipy.__version__}
    for dist in ("jinja2", "plotly"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = "not installed"
    versions["platform"] = f"{platform.system()} {platform.machine()} ({sys.platform})"
    return versions
