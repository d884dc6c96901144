"""The Camera step: calibrate the cell's camera from images (a folder, a zip, or the digital twin), judge it, and
save it into the cell as camera.json (app.camera does the work; calib.camera the calibration).

It shows the per-image detection status with the reason, thumbnails with the detected corners and the scaled
residual vectors, the per-image error bars, the projection-uncertainty map, the RMS, the held-out RMS and the
cross-validation ratio, the parameters with their std and the outlier corners; the 3-D view draws the camera and
every board pose (the "Camera calibration views" layer). After a restart the summary comes back from the session
(the thumbnails need the images: they are drawn when the camera is calibrated again).
"""

from __future__ import annotations

import base64
import html
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from viser import Icon

from app import camera as cam
from app.charts import figure
from app.status import StepStatus
from app.steps import step_ref
from app.wizard._base import LazyPlotly, StepPanel, notify
from app.wizard._choices import WordDropdown
from calib.errors import CalibrationError
from calib.report._camera import camera_errors_figure, camera_uncertainty_figure
from calib.report._format import MISSING

if TYPE_CHECKING:
    from calib.camera import Board

METHOD_WORDS = {"nonlinear": "Nonlinear bundle (default)", "tsai": "Tsai RAC (book)", "fast-rac": "Fast RAC (book)",
                "perpendicular": "Optical axis perpendicular (book)", "opencv": "OpenCV calibrateCamera"}
MODEL_WORDS = {"opencv5": "OpenCV, 5 coefficients", "opencv8": "OpenCV rational, 8 coefficients",
               "book": "Book: Tsai's radial k"}
STATUS_COLORS = {"found": "#2f9e44", "partial": "#e8890c"}  # any other status (not found, blurred, ...) is red


def _px(value: Any, digits: int = 3) -> str:
    return MISSING if value is None else f"{float(value):.{digits}f}"


class CameraPanel(StepPanel):
    title = "Camera"

    def build(self) -> None:
        gui = self._server.gui
        settings = self._session.settings("camera")
        self._latest: cam.CameraStepRun | None = None  # this session's last run (its thumbnails)
        self._board: tuple[str, Board] | None = None  # an uploaded board.json (name, board)
        self._intro = gui.add_markdown("")
        self._method = WordDropdown.add(gui, "Method", METHOD_WORDS, settings["method"],
                                        hint="as `robocal camera calibrate --method`; the book's methods calibrate "
                                             "each view, then the bundle starts from their median")
        self._model = WordDropdown.add(gui, "Model", MODEL_WORDS, settings["model"], hint="the distortion model")
        self._method.on_update(self.guarded(self._changed))
        self._model.on_update(self.guarded(self._changed))
        self._board_info = gui.add_markdown("")
        self._board_upload = gui.add_upload_button("Use another board.json", icon=Icon.FILE_UPLOAD,
                                                   mime_type=".json,application/json",
                                                   hint="the board in the images, when it is not the cell's own")
        self._board_upload.on_upload(self.guarded(self._board_uploaded))
        with gui.add_folder("Images", expand_by_default=True):
            self._views = gui.add_number("Twin views", int(settings["views"]), min=6, max=40, step=1,
                                         hint="views of the board the digital twin renders through the cell's camera")
            self._twin = self.run_button("Calibrate from the digital twin", icon=Icon.CUBE)
            self._twin.on_click(self.guarded(self._from_twin))
            self._path = gui.add_text("Image folder", str(settings["folder"]),
                                      hint="relative to the cell directory (its own 'images'), or a folder (or zip) "
                                           "inside the workspace")
            self._from_path = self.run_button("Calibrate from the folder", icon=Icon.FOLDER_OPEN)
            self._from_path.on_click(self.guarded(self._from_folder))
            self._zip = gui.add_upload_button("Calibrate from a zip of images", icon=Icon.FILE_ZIP,
                                              mime_type=".zip,application/zip",
                                              hint="a zip of the board images (one camera, one resolution)")
            self._zip.on_upload(self.guarded(self._from_zip))
        self.job_controls("camera", "Cancel calibration")
        self._summary = gui.add_markdown("")
        self._save = self.run_button("Save camera.json into the cell", icon=Icon.DEVICE_FLOPPY,
                                     hint="the previous camera.json is kept as camera.previous-N.json")
        self._save.on_click(self.guarded(self._save_camera))
        self._errors = LazyPlotly(self._server, self._folder, aspect=1.6)
        self._uncertainty = LazyPlotly(self._server, self._folder, aspect=1.25)
        with gui.add_folder("Per-image results", expand_by_default=True):
            self._thumbs = gui.add_html("")
            self._images = gui.add_html("")
        with gui.add_folder("Parameters and outliers", expand_by_default=False):
            self._params = gui.add_html("")

    # ------------------------------------------------------------------------------------------
    # Inputs.

    def _changed(self, _: Any) -> None:
        self._session.update_settings("camera", method=self._method.code, model=self._model.code)

    def _board_uploaded(self, _: Any) -> None:
        upload = self._board_upload.value
        name = upload.name or "board.json"
        self._board = (name, cam.board_from_upload(name, upload.content))
        self._session.clear_message(self.step)
        self._show_board()

    def _the_board(self) -> tuple[Board, str]:
        if self._board is not None:
            return self._board[1], f"the uploaded {self._board[0]}"
        board = cam.cell_board(self._session.cell)
        if board is None:
            raise CalibrationError("this cell names no board: upload the board.json of the board in the images "
                                   "('Use another board.json')")
        return board, "the cell's board.json"

    # ------------------------------------------------------------------------------------------
    # Calibrating (one job, three sources).

    def _from_twin(self, _: Any) -> None:
        cell = self._session.cell
        twin = cam.twin_camera(cell)
        if twin is None:
            raise CalibrationError("the digital twin needs the cell's camera: this cell has no camera.json (an image "
                                   "cell's measurement.camera) to render through")
        camera, where = twin
        views = int(self._views.value)
        self._session.update_settings("camera", views=views)
        self._start(dict(twin=(camera, views, cam.TWIN_SEED)), f"the digital twin: {views} views through {where}")

    def _from_folder(self, _: Any) -> None:
        session = self._session
        text = str(self._path.value)
        path = cam.images_folder(text, session.cell_dir, session.workspace)
        session.update_settings("camera", folder=text)
        self._start(dict(source=path), f"the folder {text}",
                    truth_if_own=path == (session.cell_dir / "images").resolve())

    def _from_zip(self, _: Any) -> None:
        upload = self._zip.value
        data, name = upload.content, upload.name or "images.zip"
        self._start(dict(zip_data=data), f"the uploaded {name}")

    def _start(self, source: dict[str, Any], label: str, *, truth_if_own: bool = False) -> None:
        session = self._session
        board, board_words = self._the_board()
        method, model = self._method.code, self._model.code
        cell = session.cell
        stated = cam.cell_camera(cell)
        # a simulated cell's own images were rendered through its true camera: the true error can be stated
        truth = cam.true_camera(cell) if truth_if_own else None

        def work(ctx: Any) -> cam.CameraStepRun:
            kwargs = dict(source)
            with tempfile.TemporaryDirectory(prefix="robocal-camera-") as tmp:
                if "zip_data" in kwargs:
                    kwargs["source"] = cam.zip_to_temp(kwargs.pop("zip_data"), Path(tmp))
                return cam.calibrate(board, label=f"{label}, {board_words}", method=method, model=model,
                                     prior=None if stated is None else stated.camera, truth=truth,
                                     progress=ctx.progress, cancelled=ctx.cancel.is_set, **kwargs)

        def done(run: cam.CameraStepRun) -> str:
            self._latest = run
            session.set_camera(run.summary)
            s = run.summary
            held = "" if s["heldout_rms_px"] is None else f", held out {s['heldout_rms_px']:.3f} px"
            return (f"calibrated the camera from {s['usable']} of {s['images']} images: RMS {s['rms_px']:.3f} px"
                    f"{held}; check it, then save camera.json")

        self.start_job("camera", work, done, f"camera calibration from {label}")

    def _save_camera(self, event: Any) -> None:
        summary = self._session.save_camera()
        saved = summary["saved"]
        kept = f" (the previous one kept as {saved['backup']})" if saved.get("backup") else ""
        text = f"saved the calibrated camera as the cell's {saved['file']}{kept}"
        if self._session.cell.kind == "image":
            text += f"; {step_ref('Measure')} measures with it"
        self._session.clear_message(self.step)
        notify(self._server, f"Step {self.step}: {self.title}", text, client=getattr(event, "client", None))

    # ------------------------------------------------------------------------------------------
    # Showing.

    def update(self, topics: frozenset[str], status: StepStatus) -> None:
        session = self._session
        summary = session.camera
        self._save.disabled = self._save.disabled or summary is None or bool(summary.get("saved"))
        if "cell" in topics:
            self._latest, self._board = None, None
        if topics & {"settings.camera", "init"}:
            settings = session.settings("camera")
            self._method.show(settings["method"])
            self._model.show(settings["model"])
        if not topics & {"cell", "cell-data", "camera", "init"}:
            return
        cell = session.cell
        twin = cam.twin_camera(cell)
        self._twin.visible = self._views.visible = twin is not None
        self._intro.content = (
            "Calibrate the camera from board images: the digital twin renders views of the board through "
            f"{twin[1]}" if twin is not None else
            "Calibrate a camera from board images: upload a zip of them (or name a folder in the workspace) and the "
            "board.json of the board they show") + (
            ". Saving writes camera.json into the cell (the previous one kept)"
            + (f", and {step_ref('Measure')} measures with it." if cell.kind == "image" else "."))
        self._show_board()
        self._show_summary(summary)

    def _show_board(self) -> None:
        try:
            board, words = self._the_board()
        except CalibrationError as exc:
            self._board_info.content = f"**Board:** none yet: {exc}."
            return
        self._board_info.content = f"**Board:** {html.escape(board.describe())} ({words})."

    def _show_summary(self, s: dict[str, Any] | None) -> None:
        if s is None:
            self._summary.content = "No camera calibration yet."
            for chart in (self._errors, self._uncertainty):
                chart.show(None)
            self._thumbs.content = self._images.content = self._params.content = ""
            return
        true = s.get("true_error")
        rows = [("RMS reprojection error (in sample)", f"{_px(s['rms_px'])} px"),
                ("Held out (each half scored by the other half's camera)", f"{_px(s['heldout_rms_px'])} px"),
                ("Cross-validation ratio (about 1 when the model fits)", _px(s["cv_ratio"], 2)),
                ("Projection uncertainty, RMS / max", f"{_px(s['uncertainty_rms_px'])} / "
                                                      f"{_px(s['uncertainty_max_px'])} px"),
                ("Image covered by the boards", f"{100 * s['coverage']:.0f} %")]
        if true is not None:
            rows.append(("True error, RMS / max (against the camera that made the images)",
                         f"**{_px(true['rms_px'])} / {_px(true['max_px'])} px**"))
        saved = s.get("saved")
        where = (f"Saved as the cell's **{saved['file']}**" + (f" (previous: {saved['backup']})"
                                                               if saved.get("backup") else "") + "."
                 if saved else "**Not saved** into the cell yet.")
        self._summary.content = (
            f"From {html.escape(str(s['source']))}: **{s['usable']} of {s['images']}** images used, "
            f"{METHOD_WORDS.get(s['method'], s['method'])}, {MODEL_WORDS.get(s['model'], s['model'])}, "
            f"{html.escape(str(s['board']))}, {s['image_size_px'][0]} x {s['image_size_px'][1]} px. {where}\n\n"
            "| | |\n|---|---:|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows))
        self._errors.show(figure(camera_errors_figure(s), title="Error of each image (RMS, px)", height=230))
        self._uncertainty.show(figure(camera_uncertainty_figure(s), title="Projection uncertainty (1-sigma, px)",
                                      height=290))
        self._thumbs.content = self._thumbnail_html()
        self._images.content = _image_table(s)
        self._params.content = _parameter_html(s)

    def _thumbnail_html(self) -> str:
        run = self._latest
        if run is None or run.summary.get("time") != (self._session.camera or {}).get("time"):
            return ('<p style="font-size:0.8rem;margin:2px 0">Thumbnails are drawn when the camera is calibrated in '
                    "this session (the images are not kept).</p>")
        figures = "".join(
            f'<figure style="margin:0;width:49%"><img alt="{html.escape(name)}" style="width:100%;display:block" '
            f'src="data:image/png;base64,{base64.b64encode(png).decode()}"><figcaption style="font-size:0.7rem;'
            f'overflow-wrap:anywhere">{html.escape(name)}</figcaption></figure>' for name, png in run.thumbnails)
        return (f'<p style="font-size:0.8rem;margin:2px 0">Detected corners (green), residual vectors (red, drawn '
                f"{run.residual_scale:.3g} times their length), outlier corners circled (magenta).</p>"
                f'<div style="display:flex;flex-wrap:wrap;gap:2%;row-gap:4px">{figures}</div>')


def _image_table(s: dict[str, Any]) -> str:
    """Every image's detection status with its reason and its errors, as an HTML table sized for the panel."""
    cell = "padding:1px 3px;vertical-align:top;font-size:0.75rem"
    rows = []
    for v in s["views"]:
        color = STATUS_COLORS.get(v["status"], "#e03131")
        rows.append(f'<tr><td style="{cell};overflow-wrap:anywhere">{html.escape(v["name"])}</td>'
                    f'<td style="{cell};color:{color};font-weight:600;white-space:nowrap">{html.escape(v["status"])}'
                    f'</td><td style="{cell};text-align:right">{_px(v.get("rms_px"))}</td>'
                    f'<td style="{cell};text-align:right">{_px(v.get("heldout_px"))}</td>'
                    f'<td style="{cell}">{html.escape(v["message"])}</td></tr>')
    head = "".join(f'<th style="{cell};text-align:left">{h}</th>' for h in ("image", "status", "RMS px", "held out",
                                                                            "why"))
    return f'<table style="border-collapse:collapse;width:100%"><tr>{head}</tr>{"".join(rows)}</table>'


def _parameter_html(s: dict[str, Any]) -> str:
    cell = "padding:1px 3px;text-align:right;font-size:0.78rem"
    rows = "".join(f'<tr><td style="{cell};text-align:left">{html.escape(p["name"])}</td>'
                   f'<td style="{cell}">{p["value"]:.6g}</td>'
                   f'<td style="{cell}">{"held" if p["held"] else "± " + format(p["std"], ".3g")}</td></tr>'
                   for p in s["parameters"])
    outliers = s.get("outliers") or []
    words = (", ".join(f"{html.escape(o['name'])} point {o['index']} ({o['normalized']:.1f} σ)" for o in outliers[:20])
             + (f" and {len(outliers) - 20} more" if len(outliers) > 20 else "")) if outliers else "none"
    return (f'<table style="border-collapse:collapse">{rows}</table><p style="font-size:0.8rem">Outlier corners '
            f"(beyond {s['outlier_threshold']:g} σ): {words}.</p>")
