"""The Report and export step: the HTML report, its PDF, the calibrated URDF, the result JSON, the cell.

Each button builds the file in a job (a PDF takes a few seconds of headless chromium) and sends it to
the browser that asked (viser's `send_file_download`); the same files are served by the HTTP API at
/api/download/<name>, which the panel lists.
"""

from __future__ import annotations

from typing import Any

from viser import Icon

from app.exports import DOWNLOADS, make_download
from app.status import StepStatus
from app.wizard._base import StepPanel

LABELS = {"report.html": ("HTML report", Icon.REPORT), "report.pdf": ("PDF report", Icon.FILE_DESCRIPTION),
          "calibrated.urdf": ("Calibrated URDF", Icon.FILE_CODE), "result.json": ("Result JSON", Icon.JSON),
          "cell.zip": ("Cell (.zip)", Icon.FILE_ZIP)}


class ReportPanel(StepPanel):
    title = "Report and export"

    def build(self) -> None:
        gui = self._server.gui
        gui.add_markdown("The report holds the summary, the model and its identifiability, the selection, the "
                         "data, the identified parameters with std, the verification and an offline 3-D view.")
        self._buttons = {}
        for name in DOWNLOADS:
            label, icon = LABELS[name]
            button = gui.add_button(f"Download {label}", icon=icon)
            button.on_click(self.guarded(self._download(name)))
            self._buttons[name] = button
        self._links = gui.add_markdown("")

    def _download(self, name: str) -> Any:
        def callback(event: Any) -> None:
            session, scene_html, client = self._session, self._ctx.scene_html, event.client

            def work(ctx: Any) -> Any:
                ctx.progress(0.1, f"building {name}", force=True)
                return make_download(session, name, scene_html=scene_html)

            def done(download: Any) -> str:
                if client is not None:
                    client.send_file_download(download.filename, download.content, save_immediately=True)
                return f"{download.filename} is ready ({len(download.content) / 1e3:.0f} kB)"

            self.start_job("export", work, done, f"building {name}")

        return callback

    def update(self, topics: frozenset[str], status: StepStatus) -> None:
        has_result = self._session.result is not None
        busy = self._ctx.jobs.busy
        for name, button in self._buttons.items():
            button.disabled = busy or (name != "cell.zip" and not has_result)
        if self._ctx.api_url and topics & {"init", "cell"}:
            base = self._ctx.api_url
            query = self._ctx.api_query
            self._links.content = "HTTP API: " + ", ".join(f"[{n}]({base}/api/download/{n}{query})" for n in DOWNLOADS)
