"""The Compensate step (book chapter 11): pick targets (the nominal robot's poses at the cell's verification
configurations, random ones in the joint limits, or an uploaded targets.csv), choose the method (the library's
most accurate by default), compensate them in a job with progress and Cancel (app.compensation), then the
per-target table (status in words, predicted error, and on a simulated cell where the true robot lands before
and after), the landing points in the 3-D view (layer "compensation") and the corrected CSV to download.
"""

from __future__ import annotations

import html
from typing import Any

from viser import Icon

from app.compensation import (
    COMPENSATION_CSV,
    MAX_TARGETS,
    METHOD_LABELS,
    SOURCE_LABELS,
    STATUS_WORDS,
    run_compensation,
    save_uploaded_targets,
)
from app.status import StepStatus
from app.wizard._base import StepPanel, notify
from app.wizard._choices import WordDropdown, capitalized
from calib.compensate import STATUS_TEXT
from calib.errors import CalibrationError
from calib.report._format import deg, mm  # the report's display formatters

#: Rows the panel's table shows (the CSV and the report hold them all).
TABLE_ROWS = 60


class CompensatePanel(StepPanel):
    title = "Compensate"

    def build(self) -> None:
        gui = self._server.gui
        settings = self._session.settings("compensate")
        gui.add_markdown("Corrected joint commands and redefined targets that put the **identified** robot on "
                         "each target pose (a controller that knows only its nominal model runs the redefined "
                         "targets; DESIGN 4a).")
        self._source = WordDropdown.add(gui, "Targets", capitalized(SOURCE_LABELS), settings["source"],
                                        hint="the desired tool poses, in the cell's world frame")
        self._n = gui.add_number("Number of targets", int(settings["n"]), min=1, max=MAX_TARGETS, step=1,
                                 hint="random configurations within the joint limits (a fixed seed)")
        self._upload = gui.add_upload_button("Upload targets.csv", icon=Icon.FILE_SPREADSHEET,
                                             mime_type=".csv,text/csv",
                                             hint="id, x, y, z (and qw, qx, qy, qz) per target in the cell's world "
                                                  "frame and units; optional joint columns give start joints")
        self._upload.on_upload(self.guarded(self._uploaded))
        self._method = WordDropdown.add(gui, "Compensation method", capitalized(METHOD_LABELS), settings["method"],
                                        hint="how the joints are found (book chapter 11)")
        for handle in (self._source, self._method):
            handle.on_update(self.guarded(self._changed))
        self._n.on_update(self.guarded(self._changed))
        run = self.run_button("Compensate", icon=Icon.PLAYER_PLAY)
        run.on_click(self.guarded(self._run))
        self.job_controls("compensate", "Cancel compensation")
        self._summary = gui.add_markdown("")
        self._download = gui.add_button("Download corrected CSV", icon=Icon.FILE_DOWNLOAD, disabled=True,
                                        hint="DESIGN 4a: joints, redefined targets cx..cqz in the base frame, "
                                             "predicted errors and status per target")
        self._download.on_click(self.guarded(self._send_csv))
        with self._server.gui.add_folder("Targets", expand_by_default=True):
            self._table = gui.add_html("")

    def _changed(self, _: Any) -> None:
        self._session.update_settings("compensate", source=self._source.code, method=self._method.code,
                                      n=int(self._n.value))

    def _uploaded(self, event: Any) -> None:
        upload = self._upload.value
        n = save_uploaded_targets(self._session.cell, upload.name, upload.content)
        self._session.clear_message(self.step)
        self._session.update_settings("compensate", source="upload")
        notify(self._server, f"Step {self.step}: {self.title}", f"{upload.name}: {n} targets kept as the cell's "
               "targets.csv; press Compensate", client=getattr(event, "client", None))

    def _run(self, _: Any) -> None:
        session = self._session
        cell, result = session.cell, session.result
        if result is None:
            raise CalibrationError("there is no identification to compensate with; identify first")
        settings = session.settings("compensate")

        def work(ctx: Any) -> dict[str, Any]:
            return run_compensation(cell, result, source=settings["source"], n=int(settings["n"]),
                                    method=settings["method"], progress=ctx.progress,
                                    cancel=ctx.cancel)

        def done(record: dict[str, Any]) -> str:
            session.set_compensation(record)
            s = record["summary"]
            return f"compensated {s['n']} targets: {s['status']['ok']} reached"

        self.start_job("compensate", work, done, "compensation")

    def _send_csv(self, event: Any) -> None:
        path = self._session.cell_dir / COMPENSATION_CSV
        if not path.is_file():
            raise CalibrationError("there is no corrected CSV yet; press Compensate first")
        if event.client is not None:
            name = f"{self._session.cell_dir.name}-{COMPENSATION_CSV}"
            event.client.send_file_download(name, path.read_bytes(), save_immediately=True)

    def update(self, topics: frozenset[str], status: StepStatus) -> None:
        if topics & {"settings.compensate", "init", "cell"}:
            settings = self._session.settings("compensate")
            self._source.show(settings["source"])
            self._method.show(settings["method"])
            if int(self._n.value) != int(settings["n"]):
                self._n.value = int(settings["n"])
            self._n.visible = settings["source"] == "random"
        record = self._session.compensation
        self._download.disabled = record is None or self._ctx.jobs.busy
        if topics & {"compensation", "init", "cell", "accuracy-target"}:
            self._summary.content = summary_markdown(record)
            self._table.content = "" if record is None else targets_table(record)


def summary_markdown(record: dict[str, Any] | None) -> str:
    """The compensation in a few lines: targets, method, counts, predicted errors, the twin's before and after."""
    if record is None:
        return "No compensation yet."
    s = record["summary"]
    counts = ", ".join(f"{n} {STATUS_WORDS[k]}" for k, n in s["status"].items() if n)
    pm, pr = s["predicted_error_m"], s["predicted_error_rad"]
    lines = [f"**{s['n']} targets** ({html.escape(record['targets']['label'])}), method **{s['method']}**: {counts}."]
    if pm["rms"] is not None:
        orient = "" if pr["rms"] is None else f", {deg(pr['rms'])}° RMS"
        lines.append(f"Predicted error of the reached targets: **{mm(pm['rms'])} mm RMS** (max {mm(pm['max'])} mm)"
                     f"{orient}.")
    iv = record.get("inverse_verification")
    if iv:
        lines.append(f"On the digital twin (inverse verification, {iv['n']} reached targets): the true robot lands "
                     f"**{mm(iv['before']['position_rms_m'])} mm RMS** from the targets uncompensated and "
                     f"**{mm(iv['after']['position_rms_m'])} mm RMS** compensated.")
    lines.append("3-D view: dark points are the targets; orange where the uncompensated commands put the identified "
                 "robot; the large points where the compensated ones do, coloured by the predicted error"
                 + ("; magenta and blue where the true robot lands before and after" if iv else "")
                 + " (offsets × the residual scale).")
    return "\n\n".join(lines)


def targets_table(record: dict[str, Any]) -> str:
    """The per-target table (HTML): id, status in words (what to do in its tooltip), predicted error, the
    uncompensated error and on a simulated cell the true robot's errors before and after; the first TABLE_ROWS
    rows."""
    rows = record["rows"]
    truth = bool(rows) and "true_before_m" in rows[0]
    cell = "padding:1px 3px;text-align:right;white-space:nowrap"
    heads = ["target", "status", "predicted", "uncomp."] + (["true before", "true after"] if truth else [])
    head = "".join(f"<th style='{cell}'>{h}</th>" for h in heads)
    body = []
    for r in rows[:TABLE_ROWS]:
        status = str(r["status"])
        colour = "#2f9e44" if status == "ok" else "#e8890c"
        values = [mm(r["predicted_error_m"]), mm(r["error_nominal_m"])]
        if truth:
            values += [mm(r["true_before_m"]), mm(r["true_after_m"])]
        body.append(f"<tr class='robocal-target'><td style='{cell};text-align:left'>{html.escape(str(r['id']))}</td>"
                    f"<td style='padding:1px 3px;color:{colour}' title='{html.escape(STATUS_TEXT[status])}'>"
                    f"{STATUS_WORDS[status]}</td>"
                    + "".join(f"<td style='{cell}'>{v}</td>" for v in values) + "</tr>")
    more = (f"<p style='margin:2px 0'>… and {len(rows) - TABLE_ROWS} more (all in the CSV and the report).</p>"
            if len(rows) > TABLE_ROWS else "")
    return ("<div style='font-size:0.72rem;line-height:1.3'><p style='margin:0 0 2px 0'>Errors in mm: predicted "
            "(compensated), where the uncompensated commands put the identified robot"
            + (", and where the twin's true robot lands before and after compensation" if truth else "")
            + ".</p><table class='robocal-compensation' "
            f"style='border-collapse:collapse;width:100%;font-variant-numeric:tabular-nums'><thead><tr "
            f"style='border-bottom:1px solid #ced4da'>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
            f"{more}</div>")
