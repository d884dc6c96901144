"""Step 1, Cell: open a shipped cell, upload a zipped cell, import FIGAROH data, or simulate a cell."""

from __future__ import annotations

from typing import Any

import numpy as np
from viser import Icon
from viser._messages import FileTransferStartUpload, RemoveNotificationMessage

from app import cellio
from app.status import StepStatus
from app.wizard._base import StepPanel
from calib.errors import CalibrationError
from calib.models.robots import ROBOTS
from calib.sim import NOISE_PRESETS

#: What a row of each cell kind measures, in words.
MEASURED = {"pose": "poses", "position": "positions", "points": "known points on the tool", "image": "board images"}

class CellPanel(StepPanel):
    step = 1
    title = "Cell"

    def build(self) -> None:
        gui = self._server.gui
        self._summary = gui.add_markdown("")
        shipped = list(cellio.shipped_cells()) or ["(none)"]
        with gui.add_folder("Open a shipped cell"):
            self._shipped = gui.add_dropdown("Cell", shipped, initial_value=shipped[0],
                                             hint="example cells shipped with robocal; opened as a working copy")
            open_button = self.run_button("Open shipped cell", icon=Icon.FOLDER_OPEN)
            open_button.on_click(self.guarded(self._open_shipped))
        with gui.add_folder("Upload a cell (.zip)", expand_by_default=False):
            gui.add_markdown(f"A zip of a cell directory (cell.json, measurements.csv, robot.urdf ...), at most "
                             f"{cellio.MAX_UPLOAD_BYTES // 2**20} MB.")
            self._upload = gui.add_upload_button("Upload cell zip", icon=Icon.UPLOAD, mime_type=".zip,application/zip")
            self._upload.on_upload(self.guarded(self._uploaded))
            # viser's page says "File uploaded successfully." as soon as the bytes arrive, before the cell is
            # unpacked and checked; that toast is hidden (per client, by the transfer's id) so that the job's
            # outcome, the cell opened or what is wrong with the zip, is the only word on the upload.
            self._upload_toasts: dict[int, str] = {}
            self._server._websock_server.register_handler(FileTransferStartUpload, self._upload_started)
        with gui.add_folder("Import FIGAROH (CSV + URDF)", expand_by_default=False):
            self._fig_csv = gui.add_upload_button("FIGAROH CSV", icon=Icon.FILE_SPREADSHEET, mime_type=".csv,text/csv")
            self._fig_urdf = gui.add_upload_button("Robot URDF", icon=Icon.FILE_CODE, mime_type=".urdf,.xml")
            self._fig_state = gui.add_markdown("No files chosen yet.")
            self._fig_base = gui.add_text("Base link", "base_link")
            self._fig_tool = gui.add_text("Tool link", "tool0")
            self._fig_files: dict[str, tuple[str, bytes]] = {}
            self._fig_csv.on_upload(self.guarded(lambda _: self._figaroh_file("csv", self._fig_csv)))
            self._fig_urdf.on_upload(self.guarded(lambda _: self._figaroh_file("urdf", self._fig_urdf)))
            fig_button = self.run_button("Import FIGAROH", icon=Icon.FILE_IMPORT)
            fig_button.on_click(self.guarded(self._import_figaroh))
        with gui.add_folder("Create a simulated cell", expand_by_default=False):
            self._robot = gui.add_dropdown("Robot", list(ROBOTS), initial_value="puma560" if "puma560" in ROBOTS
                                           else next(iter(ROBOTS)))
            self._errors = gui.add_dropdown("Errors", ["random", "book"], initial_value="random",
                                            hint="random: U(±2 mm, ±0.005 rad); book: the book's 'actual' table")
            self._noise = gui.add_dropdown("Noise", list(NOISE_PRESETS), initial_value="II",
                                           hint="measurement noise presets of Tables 13.3.4 and 8.5.1")
            self._n_cal = gui.add_number("Calibration poses", 20, min=0, max=2000, step=1)
            self._n_ver = gui.add_number("Verification poses", 10, min=0, max=2000, step=1)
            self._n_cand = gui.add_number("Candidates", 150, min=0, max=5000, step=1)
            self._seed = gui.add_number("Seed", 1, min=0, max=2**31 - 1, step=1)
            sim_button = self.run_button("Create simulated cell", icon=Icon.ROBOT)
            sim_button.on_click(self.guarded(self._simulate))

    def update(self, topics: frozenset[str], status: StepStatus) -> None:
        if not topics & {"cell", "cell-data", "init"}:
            return
        cell = self._session.cell
        counts = cell.split_counts()
        measured = int(np.sum(cell.measured))
        self._summary.content = (
            f"**{cell.name}**  \n`{cell.path}`\n\n"
            f"Robot: {len(cell.joint_names)} joints ({', '.join(cell.joint_names)}); measures "
            f"**{MEASURED[cell.kind]}** in the measurement frame.\n\n"
            f"| calib. | verif. | candid. | measured |\n|---:|---:|---:|---:|\n"
            f"| {counts['calibration']} | {counts['verification']} | {counts['candidate']} | {measured} |\n\n"
            + ("Simulated: truth.json is the digital twin for step 4." if cell.truth is not None else
               "Measured cell: import measurements in step 4."))

    # ------------------------------------------------------------------------------------------

    def _switch(self, work: Any, label: str) -> None:
        """Run `work(ctx) -> cell directory` as a job, then open that directory."""
        self.start_job("open", work, cellio.opener(self._session), label)

    def _open_shipped(self, _: Any) -> None:
        cells = cellio.shipped_cells()
        name = self._shipped.value
        if name not in cells:
            raise CalibrationError("no shipped cell is available in this installation")
        self._switch(lambda ctx: cellio.working_copy(cells[name], self._session.workspace), f"opening {name}")

    def _upload_started(self, client_id: int, message: FileTransferStartUpload) -> None:
        if message.source_component_uuid == self._upload._impl.uuid:
            self._upload_toasts[client_id] = f"upload-{message.transfer_uuid}"  # the page's id for its toast

    def _uploaded(self, event: Any) -> None:
        toast = self._upload_toasts.pop(event.client_id, None)
        if toast is not None and event.client is not None:
            event.client._websock_connection.queue_message(RemoveNotificationMessage(toast))
        upload = self._upload.value
        name, data = upload.name, upload.content
        stem = name.rsplit(".", 1)[0] if name else "upload"
        self._switch(lambda ctx: cellio.unpack_cell_zip(data, self._session.workspace, stem),
                     f"unpacking {name or 'the upload'}")

    def _figaroh_file(self, kind: str, button: Any) -> None:
        upload = button.value
        self._fig_files[kind] = (upload.name, upload.content)
        chosen = [f"{k.upper()}: `{v[0]}` ({len(v[1]) / 1e3:.1f} kB)" for k, v in self._fig_files.items()]
        self._fig_state.content = "  \n".join(chosen)

    def _import_figaroh(self, _: Any) -> None:
        if set(self._fig_files) != {"csv", "urdf"}:
            raise CalibrationError("choose both files first: the FIGAROH CSV and the robot's URDF")
        (csv_name, csv_data), (urdf_name, urdf_data) = self._fig_files["csv"], self._fig_files["urdf"]
        base, tool = self._fig_base.value.strip(), self._fig_tool.value.strip()
        self._switch(lambda ctx: cellio.import_figaroh_cell(
            self._session.workspace, csv_name=csv_name, csv_data=csv_data, urdf_name=urdf_name, urdf_data=urdf_data,
            base_link=base, tool_link=tool), f"importing {csv_name}")

    def _simulate(self, _: Any) -> None:
        args = {"robot": self._robot.value, "n_calibration": int(self._n_cal.value),
                "n_verification": int(self._n_ver.value), "n_candidates": int(self._n_cand.value),
                "noise": self._noise.value, "errors": self._errors.value, "seed": int(self._seed.value)}
        self._switch(lambda ctx: cellio.simulate_cell(self._session.workspace, **args),
                     f"simulating a {args['robot']} cell")
