"""`build_pdf`: the report's HTML printed to PDF by headless chromium (Debian's `chromium`).

The page is written to a temporary directory and printed from a file:// URL with a fresh profile,
no network services and a virtual-time budget, so that plotly has drawn every plot (the plots have a
fixed size, see calib.report._plots) before the page is printed. The same HTML gives the same content.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from calib.errors import CalibrationError

#: Debian's package installs it here; shutil.which finds other installations first.
DEFAULT_CHROMIUM = "/usr/bin/chromium"
#: Virtual time given to the page's scripts before printing, ms (plotly draws in well under 1 s).
VIRTUAL_TIME_BUDGET_MS = 20_000


def find_chromium() -> str:
    """The chromium executable.

    Raises:
        CalibrationError: chromium is not installed.
    """
    found = shutil.which("chromium")
    if found:
        return found
    if os.access(DEFAULT_CHROMIUM, os.X_OK):
        return DEFAULT_CHROMIUM
    raise CalibrationError("PDF export needs chromium: apt-get install chromium")


def build_pdf(html: str, pdf_path: str | os.PathLike[str], *, timeout_s: float = 180.0) -> Path:
    """Print a report's HTML to a PDF file with headless chromium.

    Args:
        html: the report (build_report's output).
        pdf_path: where to write the PDF; replaced atomically when printing succeeds.
        timeout_s: give up after this long (chromium is killed).

    Returns:
        The PDF's path.

    Raises:
        CalibrationError: chromium is missing, fails, times out or writes no PDF.
    """
    chromium = find_chromium()
    target = Path(pdf_path)
    if not target.parent.is_dir():
        raise CalibrationError(f"cannot write {target}: the directory {target.parent} does not exist")
    with tempfile.TemporaryDirectory(prefix="robocal-pdf-") as tmp:
        page = Path(tmp) / "report.html"
        page.write_text(html, encoding="utf-8")
        out = Path(tmp) / "report.pdf"
        profile = Path(tmp) / "profile"
        cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--disable-extensions", "--mute-audio", f"--user-data-dir={profile}",
               "--run-all-compositor-stages-before-draw", f"--virtual-time-budget={VIRTUAL_TIME_BUDGET_MS}",
               "--no-pdf-header-footer", f"--print-to-pdf={out}", page.as_uri()]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False,
                                  stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired as exc:
            raise CalibrationError(f"PDF export: chromium did not finish within {timeout_s:.0f} s; try again, or "
                                   "open the HTML report and print it from a browser") from exc
        except OSError as exc:
            raise CalibrationError(f"PDF export: cannot run {chromium} ({exc}); reinstall chromium") from exc
        if proc.returncode != 0 or not out.is_file() or out.stat().st_size == 0:
            tail = "\n".join((proc.stderr or "").strip().splitlines()[-5:])
            raise CalibrationError(f"PDF export: chromium failed (exit status {proc.returncode}) and wrote no PDF"
                                   + (f": {tail}" if tail else ""))
        with out.open("rb") as f:
            if f.read(5) != b"%PDF-":
                raise CalibrationError("PDF export: chromium wrote a file that is not a PDF")
        from calib.io import write_bytes_atomic

        write_bytes_atomic(target, out.read_bytes())
    return target
