"""The files the workbench hands out (the Report and export step and GET /api/download/...), built on demand.

- report.html: `calib.report.build_report(cell_dir, scene_html=...)` with the workbench's 3-D scene
  exported by viser (`server.scene.as_html()`), so the report embeds an offline 3-D view.
- report.pdf: the same HTML printed by `calib.report.build_pdf` (headless chromium).
  Building either is noted in the workspace (app.cellio.note_report) for the recent-cells list.
- calibrated.urdf: the identified robot (:func:`app.analysis.calibrated_urdf`).
- result.json: the identification result as stored (identification.json).
- cell.zip: the whole cell directory (:func:`app.cellio.zip_cell`).

The report gains the Compensate step's table as its last section when the cell has a compensation.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from app.analysis import calibrated_urdf
from app.cellio import note_report, safe_name, zip_cell
from app.steps import step_ref
from calib.errors import CalibrationError

if TYPE_CHECKING:
    from app.state import Session

DOWNLOADS: dict[str, str] = {
    "report.html": "text/html; charset=utf-8",
    "report.pdf": "application/pdf",
    "calibrated.urdf": "application/xml",
    "result.json": "application/json",
    "cell.zip": "application/zip",
}


COMPENSATION_TEMPLATE = "compensation.html.j2"


@dataclass(frozen=True)
class Download:
    filename: str  # what the browser saves it as
    content: bytes
    media_type: str


def _need_result(session: Session) -> dict:
    result = session.result
    if result is None:
        raise CalibrationError(f"there is no identification result yet; run {step_ref('Identify')} first")
    return result


def report_html(session: Session, scene_html: Callable[[], str] | None) -> str:
    result = _need_result(session)
    from calib.report import build_report

    page = build_report(session.cell_dir, scene_html=scene_html() if scene_html is not None else None)
    record = session.compensation
    return page if record is None else with_compensation(page, record, result)


def with_compensation(page: str, record: dict, result: dict) -> str:
    """The report `page` with the Compensate step's table (static/report/compensation.html.j2) as its last
    section, rendered with the report's own filters."""
    from app.compensation import STATUS_WORDS, result_key
    from calib.report._build import _environment

    rows = record.get("rows") or []
    section = _environment().get_template(COMPENSATION_TEMPLATE).render(
        c=record, s=record["summary"], words=STATUS_WORDS, truth=bool(rows) and "true_before_m" in rows[0],
        stale=record.get("result_key") != result_key(result))
    head, end, tail = page.rpartition("</main>")
    return f"{head}{section}\n{end}{tail}" if end else page


def make_download(session: Session, name: str, *, scene_html: Callable[[], str] | None = None) -> Download:
    """Build one of DOWNLOADS for the session's cell.

    Raises:
        CalibrationError: the file cannot be made yet (no result, no report module), in words.
        KeyError: an unknown name.
    """
    if name not in DOWNLOADS:
        raise KeyError(name)
    stem = safe_name(session.cell_dir.name)
    media = DOWNLOADS[name]
    if name == "cell.zip":
        return Download(f"{stem}.zip", zip_cell(session.cell_dir), media)
    result = _need_result(session)
    if name == "result.json":
        return Download(f"{stem}-result.json", (json.dumps(result, indent=2) + "\n").encode(), media)
    if name == "calibrated.urdf":
        return Download(f"{stem}-calibrated.urdf", calibrated_urdf(session.cell, result).encode(), media)
    html = report_html(session, scene_html)
    if name == "report.html":
        download = Download(f"{stem}-report.html", html.encode("utf-8"), media)
    else:
        from calib.report import build_pdf

        with tempfile.TemporaryDirectory(prefix="robocal-pdf-") as tmp:
            path = build_pdf(html, Path(tmp) / "report.pdf")
            download = Download(f"{stem}-report.pdf", path.read_bytes(), media)
    note_report(session.workspace, session.cell_dir, download.filename)  # for the recent-cells list
    return download
