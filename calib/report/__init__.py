"""Calibration reports (book notes ch. 12-13, section 6): a cell and its identification result as one
self-contained HTML file, and the same page as a PDF.

    html = build_report(cell_dir)                  # the cell's latest identification
    html = build_report(cell_dir, scene_html=server.scene.as_html())   # with viser's 3D export
    build_pdf(html, "report.pdf")                  # headless chromium

calib never imports viser: the workbench passes its own scene export in. jinja2 and plotly are
imported only when a report is built.
"""

from calib.report._build import build_report as build_report
from calib.report._build import report_context as report_context
from calib.report._build import template_dir as template_dir
from calib.report._inputs import ReportInputs as ReportInputs
from calib.report._inputs import changed_weights as changed_weights
from calib.report._inputs import load_inputs as load_inputs
from calib.report._pdf import build_pdf as build_pdf
from calib.report._pdf import find_chromium as find_chromium
