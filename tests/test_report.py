"""Calibration reports (calib.report, `robocal report`): one self-contained HTML file with the result's
numbers, escaped cell strings, a manifest whose hashes match the files, the optional selection and 3D
sections, clear errors, and a PDF of the same page printed by headless chromium."""

from __future__ import annotations

import hashlib
import html as html_lib
import json
import re
import shutil
import subprocess
from pathlib import Path

import markupsafe
import numpy as np
import pytest

from calib.cli import main
from calib.errors import CalibrationError, CellError
from calib.report import _pdf, build_pdf, build_report
from calib.report._format import deg, mm

EVIL = "<script>alert('x')</script> & \"co\""


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small simulated PUMA cell, identified with cross-validation (3 folds, to stay quick)."""
    root = tmp_path_factory.mktemp("report")
    cell_dir = root / "cell"
    assert main(["simulate", "--robot", "puma560", "--poses", "16", "--verify", "6", "--candidates", "8",
                 "--seed", "4", "--out", str(cell_dir)]) == 0
    assert main(["identify", str(cell_dir), "--out", str(root / "result.json"), "--cross-validation", "always",
                 "--folds", "3"]) == 0
    return cell_dir


@pytest.fixture(scope="module")
def report(cell: Path) -> str:
    return build_report(cell)


def _result(cell: Path) -> dict:
    return json.loads((cell / "identification.json").read_text())


def _copy(cell: Path, tmp_path: Path) -> Path:
    out = tmp_path / "cell"
    shutil.copytree(cell, out)
    return out


def test_report_is_self_contained(report: str) -> None:
    import plotly.offline

    assert report.startswith("<!DOCTYPE html>")
    # plotly.js is embedded exactly once (its own code names map-tile servers it never fetches here; the
    # browser test below checks that opening the page requests nothing).
    plotly_js = plotly.offline.get_plotlyjs()
    assert report.count(plotly_js) == 1
    report = report.replace(plotly_js, "")
    # Nothing is loaded from elsewhere: no external scripts, stylesheets, images or frames.
    assert not re.search(r"<(script|img|iframe)[^>]*\ssrc\s*=", report, re.I)
    assert not re.search(r"<link[^>]*\shref\s*=\s*[\"']?(https?:)?//", report, re.I)
    assert not re.search(r"""(src|href)\s*=\s*["']?https?://""", report, re.I)
    assert not re.search(r"@import|url\(\s*[\"']?https?://", report, re.I)
    assert report.count('data-plot="plot-') >= 5


def test_report_shows_the_results_numbers(cell: Path, report: str) -> None:
    r = _result(cell)
    after, before = r["verification"]["after"], r["verification"]["before"]
    assert f"{mm(after['position_rms_m'])} mm" in report
    assert f"{mm(before['position_rms_m'])} mm" in report
    assert f"{deg(after['orientation_rms_rad'])} deg" in report
    assert f"{mm(after['per_axis']['z']['max_abs'])}" in report
    assert f"rank {r['observability']['rank']} of {r['observability']['n_parameters']}" in report
    for p in r["parameters"]:
        assert f"<code>{p['name']}</code>" in report
    for sub in r["cross_validation"]["results"]:
        assert f"{mm(sub['held_out']['position_rms_m'])}" in report
    assert "truth.json holds the true parameters" in report
    assert "No 3D view is embedded" in report and "No configuration selection was recorded" in report
    # The SI data block holds the whole result.
    block = re.search(r'<script type="application/json" id="robocal-data">(.*?)</script>', report, re.S)
    assert block is not None
    data = json.loads(block.group(1))
    assert data["result"]["parameters"] == r["parameters"]
    assert data["selection"] is None


def test_manifest_hashes_match_the_files(cell: Path, report: str) -> None:
    rows = re.findall(r'<tr><td>([^<]+)</td><td class="num">(\d+)</td><td class="hash">([0-9a-f]{64})</td></tr>',
                      report)
    listed = {html_lib.unescape(path): (int(size), digest) for path, size, digest in rows}
    files = sorted(p for p in cell.rglob("*") if p.is_file())
    assert sorted(listed) == sorted(p.relative_to(cell).as_posix() for p in files)
    for p in files:
        data = p.read_bytes()
        assert listed[p.relative_to(cell).as_posix()] == (len(data), hashlib.sha256(data).hexdigest())
    assert "truth.json: seed" in report  # the simulation seed
    import numpy
    import scipy

    assert f"<th>numpy</th><td>{numpy.__version__}</td>" in report
    assert f"<th>scipy</th><td>{scipy.__version__}</td>" in report


def test_cell_strings_are_escaped(cell: Path, tmp_path: Path) -> None:
    c = _copy(cell, tmp_path)
    config = json.loads((c / "cell.json").read_text())
    config["name"] = EVIL
    (c / "cell.json").write_text(json.dumps(config))
    (c / "selection.json").write_text(json.dumps({"method": EVIL, "chosen": ["</script><script>alert(2)//"],
                                                  "trace": [{"current": 3.0, "best": 3.0}, {"current": 2.0,
                                                                                            "best": 2.0}]}))
    page = build_report(c)
    assert "<script>alert(" not in page and "</script><script>" not in page
    assert f"<h1>{markupsafe.escape(EVIL)}</h1>" in page
    # The result was computed under the old name: the report says so instead of mixing the two up.
    assert "was computed for a cell named" in page


def test_a_plot_with_missing_numbers_renders(cell: Path, tmp_path: Path) -> None:
    """A null in a stored figure's data (saved NaN) is drawn as a gap, not a crash of the whole report."""
    c = _copy(cell, tmp_path)
    result = _result(c)
    result["correlation"]["matrix"][0][1] = None
    (c / "identification.json").write_text(json.dumps(result))
    page = build_report(c)  # raised ValueError (NaN is not JSON) before
    assert "orrelation" in page


def test_selection_section(cell: Path, tmp_path: Path) -> None:
    c = _copy(cell, tmp_path)
    cal_ids = [line.split(",")[0] for line in (c / "measurements.csv").read_text().splitlines()[1:]
               if ",calibration," in line][:6]
    n = 50
    selection = {"method": "sa", "measure": "cond", "seed": 11,
                 "settings": {"chi0": 0.9, "G": 0.5, "L": 36, "k_s": 1},
                 "chosen": cal_ids, "measure_before": 42.0, "measure_after": 17.5,
                 "trace": {"iteration": list(range(n)), "current": [40.0 - k * 0.4 for k in range(n)],
                           "best": [40.0 - k * 0.45 for k in range(n)],
                           "temperature": [1.0 / (k + 1) for k in range(n)], "acceptance": [0.5] * n}}
    (c / "selection.json").write_text(json.dumps(selection))
    page = build_report(c)
    assert "method <b>simulated annealing</b> (<code>sa</code>)" in page
    assert "measure <b>condition number</b> (<code>cond</code>)" in page
    assert f"{len(cal_ids)} configurations chosen ({len(cal_ids)} of them are calibration rows" in page
    assert re.search(r'<td><b>condition number</b> \(optimized\)</td><td class="num">42</td><td class="num">17.5</td>'
                     r"<td>lower</td>", page)
    assert "Configuration selection: cond against iteration" in page  # the convergence plot
    assert "selection.json: seed" in page
    assert re.search(r'<tr><td>selection.json</td><td class="num">\d+</td>', page)


def test_selection_section_shows_tables_not_dictionaries(cell: Path, tmp_path: Path) -> None:
    """selection.json as `robocal select` writes it: measures before and after, filters, held parameters and
    settings are tables of figures and words."""
    c = _copy(cell, tmp_path)
    held = {f"link{j}.beta": f"a rotation about joint {j + 1}'s axis is taken up downstream" for j in range(1, 4)}
    held["tool.bz"] = "b is a unit vector: its largest component follows from the other two"
    selection = {"method": "detmax", "measure": "O1", "seed": 3, "iterations": 40, "stop_reason": "converged",
                 "settings": {"trials": None, "restarts": 2, "G": 0.25},
                 "pool": {"candidates": 10, "feasible": 7, "searched": 7},
                 "filters": [{"name": "fixed camera", "before": 10, "removed": 3, "kept": 7,
                              "reasons": {"outside the image": 2, "board edge-on": 1}, "note": ""}],
                 "held_parameters": held, "chosen_ids": ["a", "b"],
                 "before": {"ids": ["c", "d"], "value": 0.07, "measures": {"O1": 0.07, "cond": 24.0, "n_rows": 12}},
                 "after": {"value": 0.08, "measures": {"O1": 0.08, "cond": 17.0, "n_rows": 12}},
                 "initial_temperature": {"T0": 0.5, "formula": "book"}}
    (c / "selection.json").write_text(json.dumps(selection))
    section = build_report(c).split('<section id="selection">')[1].split("</section>")[0]
    assert "{" not in section and "None" not in section and "list of" not in section
    assert "2 configurations chosen of 7 feasible candidates" in section and "The search converged." in section
    assert re.search(r'<b>O1 \(Borm &amp; Menq\)</b> \(optimized\)</td><td class="num">0.07</td><td class="num">0.08'
                     r"</td><td>higher</td>", section)
    assert '<td>condition number</td><td class="num">24</td><td class="num">17</td><td>lower</td>' in section
    assert ('<td>fixed camera</td><td class="num">10</td><td class="num">3</td><td class="num">7</td>'
            "<td>outside the image: 2; board edge-on: 1</td>") in section
    assert "<th>trials</th><td>not set</td>" in section and "<th>restarts</th><td>2</td>" in section
    # One row per reason: the three joints' rotations are one group.
    assert re.search(r"<td>a rotation about the next joint&#39;s axis is taken up downstream</td>"
                     r'<td class="num">3</td><td>link1.beta, link2.beta, link3.beta</td>', section)
    assert "Random set the measure was compared with: c, d" in section
    assert "<th>initial_temperature: T0</th><td>0.5</td>" in section


def test_histograms_count_in_whole_numbers(cell: Path) -> None:
    from calib.report._plots import count_axis_step, histogram_figure

    assert [count_axis_step(n) for n in (0, 3, 5, 6, 11, 26, 60, 1000)] == [1, 1, 1, 2, 5, 10, 20, 200]
    rows = [{"position_m": 1e-4 * k} for k in (1, 1, 2, 3, 3, 3, 5)]
    layout = histogram_figure(rows, rows)["layout"]
    for axis in ("yaxis", "yaxis2"):
        assert layout[axis]["dtick"] == 1 and layout[axis]["tickformat"] == "d"


def test_scene_is_embedded_as_srcdoc(cell: Path) -> None:
    scene = ('<!DOCTYPE html><html><head><script>var s = "</script>"; var t = \'&amp;\';</script></head>'
             '<body><p title="a&b">3D</p></body></html>')
    page = build_report(cell, scene_html=scene)
    assert f'srcdoc="{markupsafe.escape(scene)}"' in page
    assert "No 3D view is embedded" not in page


def test_unverified_position_cell(tmp_path: Path) -> None:
    c = tmp_path / "pos"
    assert main(["simulate", "--robot", "planar2r", "--poses", "10", "--verify", "0", "--candidates", "0",
                 "--kind", "position", "--seed", "2", "--out", str(c)]) == 0
    assert main(["identify", str(c), "--out", str(tmp_path / "r.json"), "--cross-validation", "never"]) == 0
    page = build_report(c)
    assert "Not verified" in page and "in-sample" in page
    assert "Position-only measurements" in page


def test_errors_name_the_problem(cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    c = _copy(cell, tmp_path)
    (c / "identification.json").unlink()
    with pytest.raises(CalibrationError, match=r"run robocal identify .* --out result.json first"):
        build_report(c)
    assert main(["report", str(c), "--out", str(tmp_path / "r.html")]) == 2
    assert "run robocal identify" in capsys.readouterr().err
    assert not (tmp_path / "r.html").exists()
    (c / "identification.json").write_text('{"model": "cpc", ')
    with pytest.raises(CellError, match=r"identification.json: is not valid JSON"):
        build_report(c)
    (c / "identification.json").write_text('{"model": "cpc"}')
    with pytest.raises(CellError, match=r"identification.json: is not an identification result"):
        build_report(c)
    shutil.copy(cell / "identification.json", c / "identification.json")
    (c / "selection.json").write_text("[1, 2")
    with pytest.raises(CellError, match=r"selection.json: is not valid JSON"):
        build_report(c)


def test_cli_writes_the_report(cell: Path, tmp_path: Path) -> None:
    scene = tmp_path / "scene.html"
    scene.write_text("<!DOCTYPE html><html><body>scene</body></html>")
    out = tmp_path / "report.html"
    assert main(["report", str(cell), "--out", str(out), "--scene-html", str(scene)]) == 0
    text = out.read_text(encoding="utf-8")
    assert "<iframe" in text and "srcdoc=" in text
    assert main(["report", str(cell), "--out", str(out), "--scene-html", str(tmp_path / "missing.html")]) == 2


def test_pdf_without_chromium(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(_pdf.shutil, "which", lambda name: None)
    monkeypatch.setattr(_pdf, "DEFAULT_CHROMIUM", str(tmp_path / "no-chromium"))
    with pytest.raises(CalibrationError, match=r"PDF export needs chromium: apt-get install chromium"):
        build_pdf("<html></html>", tmp_path / "r.pdf")


def _page_count(pdf: Path) -> int:
    if shutil.which("pdfinfo"):
        out = subprocess.run(["pdfinfo", str(pdf)], capture_output=True, text=True, timeout=30, check=True).stdout
        pages = re.search(r"^Pages:\s+(\d+)", out, re.M)
        assert pages is not None, out
        return int(pages.group(1))
    return len(re.findall(rb"/Type\s*/Page(?![s\w])", pdf.read_bytes()))


@pytest.mark.skipif(shutil.which("chromium") is None and not Path(_pdf.DEFAULT_CHROMIUM).exists(),
                    reason="chromium is not installed (apt-get install chromium)")
def test_pdf(report: str, tmp_path: Path) -> None:
    pdf = build_pdf(report, tmp_path / "report.pdf")
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF-")
    assert _page_count(pdf) >= 2
    if shutil.which("pdftoppm") is None:
        return
    # The plots are drawn in the PDF: the verification page carries the bars' colours.
    PIL = pytest.importorskip("PIL.Image")
    subprocess.run(["pdftoppm", "-r", "40", "-png", str(pdf), str(tmp_path / "page")], check=True, timeout=60)
    before_bar = np.array([0xC0, 0x50, 0x4D])  # calib.report._plots.BEFORE_COLOR
    hits = 0
    for page in sorted(tmp_path.glob("page*.png")):
        rgb = np.asarray(PIL.open(page).convert("RGB"), dtype=int)
        hits += int(np.sum(np.all(np.abs(rgb - before_bar) < 12, axis=-1)))
    assert hits > 500, "no plot bars found in the PDF pages: plotly did not draw before printing"


@pytest.mark.browser
def test_report_renders_in_chromium(chromium, report: str, tmp_path: Path) -> None:  # noqa: ANN001
    page_file = tmp_path / "report.html"
    page_file.write_text(report, encoding="utf-8")
    page = chromium.new_page(viewport={"width": 1000, "height": 800})
    requests: list[str] = []
    errors: list[str] = []
    page.on("request", lambda r: requests.append(r.url))
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(page_file.as_uri())
        page.wait_for_selector("body[data-plots-ready='1']", timeout=30_000)
        n_plots = page.locator("script[data-plot]").count()
        assert page.locator(".plot-area .main-svg").count() >= n_plots >= 5
        assert not errors
        assert all(u.startswith(("file:", "data:", "about:", "blob:")) for u in requests), requests
        page.screenshot(path=str(tmp_path / "report.png"))
    finally:
        page.close()


def test_templates_ship_with_the_package() -> None:
    import tomllib

    from calib.report import template_dir

    root = Path(__file__).resolve().parents[1]
    assert template_dir() == root / "static" / "report"  # a source checkout reads the repository's copy
    config = tomllib.loads((root / "pyproject.toml").read_text())
    forced = config["tool"]["hatch"]["build"]["targets"]["wheel"]["force-include"]
    assert forced["static/report"] == "calib/report/static"  # where a wheel's template_dir() looks first


@pytest.mark.browser
def test_viser_scene_export_runs_inside_the_report(chromium, cell: Path, tmp_path: Path) -> None:  # noqa: ANN001
    """viser's static export, embedded as srcdoc in a sandboxed iframe, draws the scene (not a blank canvas)."""
    viser = pytest.importorskip("viser")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        server.scene.add_frame("/world", axes_length=0.3)
        server.scene.add_icosphere("/world/ball", radius=0.4, color=(230, 20, 20))
        scene = server.scene.as_html()
    finally:
        server.stop()
    page_file = tmp_path / "report.html"
    page_file.write_text(build_report(cell, scene_html=scene), encoding="utf-8")
    page = chromium.new_page(viewport={"width": 1000, "height": 800})
    logs: list[str] = []
    page.on("console", lambda m: logs.append(m.text))
    try:
        page.goto(page_file.as_uri())
        page.frame_locator("iframe.scene").locator("canvas").first.wait_for(timeout=30_000)
        PIL = pytest.importorskip("PIL.Image")
        import io

        red = 0
        for _ in range(40):  # the client draws a few frames after loading; give it up to about 10 s
            page.wait_for_timeout(250)
            shot = PIL.open(io.BytesIO(page.locator("iframe.scene").screenshot())).convert("RGB")
            rgb = np.asarray(shot, dtype=int)
            red = int(np.sum((rgb[..., 0] > 120) & (rgb[..., 1] < 80) & (rgb[..., 2] < 80)))
            if red > 200:
                break
        assert red > 200, f"the 3D view in the report's iframe is blank; console: {logs[-5:]}"
    finally:
        page.close()


def test_a_result_with_only_the_contract_keys(cell: Path, tmp_path: Path) -> None:
    """DESIGN.md section 4 promises only some keys; every other section degrades to what is there."""
    c = _copy(cell, tmp_path)
    r = _result(c)
    keys = ("position_rms_m", "position_max_m", "orientation_rms_rad", "orientation_max_rad")
    minimal = {
        "model": r["model"], "converged": r["converged"], "iterations": r["iterations"],
        "observability": {k: r["observability"][k] for k in ("rank", "n_parameters", "cond", "O1")},
        "parameters": [{k: p[k] for k in ("name", "unit", "nominal", "identified", "std")} for p in r["parameters"]],
        "calibration": {k: r["calibration"][k] for k in ("n", "position_rms_m", "orientation_rms_rad")},
        "verification": {"n": r["verification"]["n"],
                         "before": {k: r["verification"]["before"][k] for k in keys},
                         "after": {k: r["verification"]["after"][k] for k in keys}}}
    (c / "identification.json").write_text(json.dumps(minimal))
    page = build_report(c)
    assert f"{mm(minimal['verification']['after']['position_rms_m'])} mm" in page
    assert "Cross-validation" in page and "Not run for this result" in page


def test_a_result_from_the_selected_poses_is_this_cells(tmp_path: Path) -> None:
    """The workbench identifies from the selected poses (12 of the 30 calibration rows) and records their
    ids: the report must not warn that the cell 'now has 30' rows (it did), nor refuse the result."""
    from app.analysis import identification_cell
    from calib.cell import load_cell
    from calib.identify import calibrate_cell, record_in_cell, run_to_json
    from calib.report._inputs import result_mismatches

    cell_dir = tmp_path / "cell"
    shutil.copytree(Path(__file__).resolve().parents[1] / "datasets" / "puma560-sim", cell_dir)
    cell = load_cell(cell_dir)
    chosen = [cell.ids[i] for i in cell.indices("calibration")[:12]]
    data_cell, _ = identification_cell(cell, {"chosen_ids": chosen}, "selection")
    run = calibrate_cell(data_cell, cross_validation="never")
    result = run_to_json(run, cell_path=str(cell_dir))
    result["data"] = {"label": "the 12 selected poses", "calibration_ids": list(run.after.calibration_ids)}
    assert result_mismatches(cell, result) == []
    record_in_cell(cell_dir, result)
    assert "identify again" not in build_report(cell_dir)
    gone = {**result, "data": {**result["data"], "calibration_ids": [*chosen[:11], "nowhere"]}}
    assert result_mismatches(cell, gone)[0].startswith("it was identified from calibration rows the cell no longer")
