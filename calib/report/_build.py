"""`build_report`: a cell and its identification result -> one self-contained HTML file.

The page is rendered from the jinja2 template `report.html.j2` with autoescaping on, so every string
that comes from a cell (names, row ids, warnings) is HTML-escaped. plotly.js is embedded once; each
plot's figure sits in a `<script type="application/json">` block escaped for that context. A 3D scene
(viser's static export, itself a whole HTML document) is embedded as an iframe's `srcdoc`, escaped
as an attribute value. Nothing is fetched from the network when the file is opened.

Templates: `static/report/` at the top of the repository (DESIGN.md section 2). A wheel carries them
as `calib/report/static/` (pyproject.toml, `[tool.hatch.build.targets.wheel.force-include]`); an
editable install or a source checkout reads them from the repository. :func:`template_dir` finds either.
"""

from __future__ import annotations

import datetime
import json
from pathlib import Path
from typing import Any

from calib.errors import CalibrationError
from calib.io import jsonable
from calib.report import _context
from calib.report._camera import camera_section
from calib.report._format import FILTERS
from calib.report._inputs import RESULT_FILE, ReportInputs, load_inputs
from calib.report._manifest import data_files, find_seeds, software_versions

TEMPLATE = "report.html.j2"
STYLESHEET = "report.css"


def template_dir() -> Path:
    """The directory holding the report templates (installed wheel, else the source checkout).

    Raises:
        CalibrationError: neither exists (a broken installation).
    """
    here = Path(__file__).resolve().parent
    for candidate in (here / "static", here.parents[1] / "static" / "report"):
        if (candidate / TEMPLATE).is_file():
            return candidate
    raise CalibrationError(f"the report templates ({TEMPLATE}) are missing from {here / 'static'} and from the "
                           "source checkout's static/report; reinstall robocal")


def _script_json(obj: Any) -> Any:
    """JSON text safe inside a `<script>` element: `<`, `>`, `&` and `'` escaped as \\u sequences."""
    from markupsafe import Markup
    from plotly.utils import PlotlyJSONEncoder

    text = json.dumps(jsonable(obj), cls=PlotlyJSONEncoder, allow_nan=False, ensure_ascii=False)  # NaN as null
    for ch, esc in (("<", "\\u003c"), (">", "\\u003e"), ("&", "\\u0026"), ("'", "\\u0027")):
        text = text.replace(ch, esc)
    return Markup(text)


class _Plots:
    """Gives each plot figure in the context an element id and its escaped JSON."""

    def __init__(self) -> None:
        self.count = 0

    def wrap(self, obj: Any) -> Any:
        if isinstance(obj, dict):
            out = {}
            for k, v in obj.items():
                if isinstance(k, str) and k.endswith("plot"):
                    out[k] = None if v is None else self._plot(v)
                else:
                    out[k] = self.wrap(v)
            return out
        return obj

    def _plot(self, fig: dict[str, Any]) -> dict[str, Any]:
        self.count += 1
        return {"id": f"plot-{self.count}", "json": _script_json(fig)}


def _manifest(inputs: ReportInputs) -> dict[str, Any]:
    files, skipped = data_files(inputs.cell_dir)
    seeds = find_seeds(inputs.cell.config, "cell.json")
    if inputs.cell.truth is not None:
        seeds += find_seeds(inputs.cell.truth, "truth.json")
    if inputs.selection is not None and inputs.selection_path is not None:
        seeds += find_seeds(inputs.selection, inputs.selection_path.name)
    seeds += find_seeds(inputs.result, inputs.result_path.name)
    try:
        result_rel = inputs.result_path.resolve().relative_to(inputs.cell_dir.resolve()).as_posix()
    except ValueError:
        result_rel = str(inputs.result_path)
    result_mtime = datetime.datetime.fromtimestamp(inputs.result_path.stat().st_mtime, tz=datetime.UTC)
    return {"versions": software_versions(), "result_software": inputs.result.get("software") or {},
            "seeds": seeds, "files": files, "skipped": skipped, "result_file": result_rel,
            "result_time": result_mtime.strftime("%Y-%m-%d %H:%M:%S UTC"),
            "selection_file": inputs.selection_path.name if inputs.selection_path else None}


def _png_data_uri(png: bytes | None) -> str | None:
    """A PNG as a data: URI (the still image of the 3D view for print), checked to be a PNG."""
    if png is None:
        return None
    if not png.startswith(b"\x89PNG\r\n\x1a\n"):
        raise CalibrationError("the 3D view image must be a PNG file")
    import base64

    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def report_context(inputs: ReportInputs, *, scene_html: str | None = None,
                   scene_image: bytes | None = None) -> dict[str, Any]:
    """Everything the template shows, sections in the order of the book notes' section 6."""
    result = inputs.result
    ident_ok = _context.identifiability_section(result)
    ident = _context.identification_section(result)
    cv = _context.cross_validation_section(result)
    summary = _context.summary_section(inputs, ident, ident_ok, cv)
    plots = _Plots()
    ctx = {
        "title": f"Calibration report: {inputs.cell.name}",
        "generated": datetime.datetime.now(tz=datetime.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "summary": summary, "cell": _context.cell_section(inputs), "identifiability": ident_ok,
        "selection": _context.selection_section(inputs), "data": _context.data_section(inputs),
        "identification": ident, "verification": _context.verification_section(result), "cross_validation": cv,
        "manifest": _manifest(inputs), "scene_html": scene_html, "scene_image": _png_data_uri(scene_image),
        "camera_calibration": camera_section(inputs.cell_dir),
    }
    ctx = plots.wrap(ctx)
    ctx["n_plots"] = plots.count
    ctx["data_block"] = _script_json({"format": "robocal-report-data/1", "units": "SI (m, rad)",
                                      "result": result, "selection": inputs.selection})
    return ctx


def _environment() -> Any:
    import jinja2

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(template_dir()), autoescape=True,
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters.update(FILTERS)
    return env


def build_report(cell_dir: str | Path, *, scene_html: str | None = None, scene_image: bytes | None = None,
                 result: str | Path | None = None) -> str:
    """The calibration report of a cell, as one self-contained HTML document.

    Args:
        cell_dir: the cell directory; its latest identification (cell.json "latest_identification",
            written by `robocal identify`) is reported, with selection.json when present.
        scene_html: a 3D view of the cell as a whole HTML document (viser's `server.scene.as_html()`),
            embedded in an iframe; None leaves the 3D section with a note that it is absent.
        scene_image: a PNG still of that view (viser's `client.get_render`), shown where the page is
            printed, since a WebGL canvas does not print; optional.
        result: an identification result file to report instead of the cell's latest one.

    Returns:
        The HTML text (UTF-8 when written). Lengths in mm and angles in degrees on display; the SI
        result is embedded as JSON in `<script id="robocal-data" type="application/json">`.

    Raises:
        CalibrationError: the cell has no identification result ("run robocal identify ... first"),
            or a file of the cell is malformed (the message names it).
    """
    import plotly.offline

    inputs = load_inputs(cell_dir, result=result)
    ctx = report_context(inputs, scene_html=scene_html, scene_image=scene_image)
    from markupsafe import Markup

    plotly_js = plotly.offline.get_plotlyjs()
    if "</script" in plotly_js.lower():  # would end the inline script early; plotly never ships it
        raise CalibrationError("this plotly version's JavaScript cannot be inlined; install another plotly")
    ctx["plotly_js"] = Markup(plotly_js) if ctx["n_plots"] else None
    env = _environment()
    ctx["stylesheet"] = Markup((template_dir() / STYLESHEET).read_text(encoding="utf-8"))
    return env.get_template(TEMPLATE).render(**ctx)


__all__ = ["RESULT_FILE", "build_report", "report_context", "template_dir"]
