"""robocal report: a cell's identification as one self-contained HTML file, and a PDF (calib.report)."""

from __future__ import annotations

import argparse
from pathlib import Path

from calib.cli import command
from calib.cli._common import check_output
from calib.errors import CalibrationError


def _report_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("cell", type=Path, help="cell directory (with an identification: robocal identify CELL first)")
    p.add_argument("--out", required=True, type=Path, help="the HTML report to write (one self-contained file)")
    p.add_argument("--pdf", type=Path, help="also print the report to this PDF file (needs chromium)")
    p.add_argument("--result", type=Path, help="report this identification result file instead of the cell's "
                   "latest one (for a run made with --no-record)")
    p.add_argument("--scene-html", type=Path, help="embed this 3D view: a whole HTML document such as viser's "
                   "static scene export (without it the report says that no 3D view is embedded)")
    p.add_argument("--scene-image", type=Path, help="a PNG still of that view, shown in the PDF (a WebGL view "
                   "does not print)")


@command("report", "write the calibration report of a cell: HTML, and optionally PDF")(_report_args)
def report_cmd(args: argparse.Namespace) -> int:
    from calib.io import write_text_atomic
    from calib.report import build_pdf, build_report

    check_output(args.out, "--out")
    check_output(args.pdf, "--pdf")
    scene = None
    if args.scene_html is not None:
        try:
            scene = args.scene_html.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"cannot read the 3D view {args.scene_html}: {exc}; give an HTML file "
                                   "(UTF-8) such as viser's scene export") from exc
    image = None
    if args.scene_image is not None:
        try:
            image = args.scene_image.read_bytes()
        except OSError as exc:
            raise CalibrationError(f"cannot read the 3D view image {args.scene_image}: {exc}") from exc
    html = build_report(args.cell, scene_html=scene, scene_image=image, result=args.result)
    write_text_atomic(args.out, html)
    print(f"wrote {args.out} ({len(html.encode('utf-8')) / 1e6:.1f} MB, self-contained)")
    if args.pdf is not None:
        build_pdf(html, args.pdf)
        print(f"wrote {args.pdf}")
    return 0
