"""The Cell step: reopen, rename, duplicate or delete a cell of the workspace, open a shipped cell, upload a zipped
cell, import FIGAROH data, or simulate a cell."""

from __future__ import annotations

from typing import Any

import numpy as np
from viser import Icon
from viser._messages import FileTransferStartUpload, RemoveNotificationMessage

from app import cellio
from app.planning import chosen_ids
from app.status import StepStatus
from app.steps import step_ref
from app.wizard._base import StepPanel, notify
from calib.cell import Cell
from calib.errors import CalibrationError
from calib.models.robots import ROBOTS
from calib.sim import NOISE_PRESETS

#: What a row of each cell kind measures, in words.
MEASURED = {"pose": "poses", "position": "positions", "points": "known points on the tool", "image": "board images"}
#: The recent-cells list shows this many cells in words (the dropdown has them all).
RECENT_SHOWN = 8


def measurement_words(cell: Cell, selection: dict[str, Any] | None) -> str:
    """What the Cell step says about the cell's measurements: what is measured and what, if anything, still needs it."""
    if cell.kind == "image":
        n = int(np.sum(cell.splits_array != "candidate"))
        return f"{n} rows hold a board image: {step_ref('Measure')} measures the board's pose in each (a new pose " \
            "cell)."
    how = "measure them with the digital twin (truth.json)" if cell.truth is not None else "import them"
    chosen = cell.rows_of(chosen_ids(selection))
    if len(chosen):
        missing = int(np.sum(~cell.measured[chosen]))
        if missing:
            return (f"{missing} of the {len(chosen)} selected poses still need measurements: {how} in "
                    f"{step_ref('Measure')}.")
        return f"All {len(chosen)} selected poses are measured: go on to {step_ref('Identify')}."
    rows, measured = len(cell), int(np.sum(cell.measured))
    if measured == rows:
        return f"All {rows} rows are measured: go on to {step_ref('Identify')}."
    if measured == 0:
        return (f"None of the {rows} rows is measured yet: plan poses in {step_ref('Plan poses')}, then {how} in "
                f"{step_ref('Measure')}.")
    return (f"{measured} of {rows} rows are measured; the other {rows - measured} are candidate configurations: "
            f"identify from the measured rows in {step_ref('Identify')}, or plan poses among the candidates in "
            f"{step_ref('Plan poses')} and {how} in {step_ref('Measure')}.")


class CellPanel(StepPanel):
    title = "Cell"

    def build(self) -> None:
        gui = self._server.gui
        self._summary = gui.add_markdown("")
        with gui.add_folder("Recent cells"):
            self._recent_list = gui.add_markdown("")
            self._recent = gui.add_dropdown("Workspace cell", ["(none)"],
                                            hint="the workspace's cells, the one changed last first")
            self._recent.on_update(self.guarded(lambda _: self._show_recent()))
            self._recent_state = gui.add_markdown("")
            reopen = self.run_button("Open", icon=Icon.FOLDER_OPEN, hint="open the cell with its saved session")
            reopen.on_click(self.guarded(self._open_recent))
            self._new_title = gui.add_text("Title", "",
                                           hint="the cell's title (cell.json name); no two cells share one")
            rename = gui.add_button("Rename", icon=Icon.PENCIL)
            rename.on_click(self.guarded(self._rename))
            duplicate = self.run_button("Duplicate", icon=Icon.COPY, hint="a copy with its measurements and state")
            duplicate.on_click(self.guarded(self._duplicate))
            self._confirm = gui.add_checkbox("Yes, delete it", False,
                                             hint="Delete moves the cell to the workspace's .trash/ folder")
            self._confirm.on_update(lambda _: self._sync_delete())
            self._delete = gui.add_button("Delete", icon=Icon.TRASH, color="red", disabled=True)
            self._delete.on_click(self.guarded(self._delete_chosen))
        self._entries: dict[str, cellio.CellEntry] = {}  # by dropdown label
        self._chosen_dir: str | None = None  # the directory of the cell chosen in the dropdown
        self._shown: tuple[str, str] | None = None  # (directory, title) the title input and the checkbox are for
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
        if topics & {"init", "cell", "cell-title", "cell-data", "result", "workspace", "job"}:
            self._refresh_recent()
        if not topics & {"cell", "cell-title", "cell-data", "selection", "init"}:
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
            + measurement_words(cell, self._session.selection))

    # ------------------------------------------------------------------------------------------
    # The recent cells.

    def _refresh_recent(self) -> None:
        session = self._session
        entries: dict[str, cellio.CellEntry] = {}
        for entry in cellio.list_cells(session.workspace, open_dir=session.cell_dir):
            label = entry.title + (" (open)" if entry.open else "")
            entries[label if label not in entries else f"{label} [{entry.dir}]"] = entry
        self._entries = entries
        lines = [f"- **{e.title}**{' (open)' if e.open else ''}: {e.state}"
                 for e in list(entries.values())[:RECENT_SHOWN]]
        if len(entries) > RECENT_SHOWN:
            lines.append(f"- and {len(entries) - RECENT_SHOWN} more (in the list below)")
        self._recent_list.content = "\n".join(lines) or f"The workspace ({session.workspace}) has no cells yet."
        labels = list(entries) or ["(none)"]
        keep = [k for k, e in entries.items() if e.dir == self._chosen_dir]
        others = [k for k, e in entries.items() if not e.open]  # by default the cell last worked on before this one
        if tuple(self._recent.options) != tuple(labels):
            self._recent.options = labels
        self._recent.value = (keep or others or labels)[0]
        self._show_recent()

    def _show_recent(self) -> None:
        entry = self._entries.get(self._recent.value)
        self._chosen_dir = entry.dir if entry is not None else None
        self._recent_state.content = f"`{entry.dir}`: {entry.state}." if entry is not None else ""
        shown = (entry.dir, entry.title) if entry is not None else None
        if shown != self._shown:  # another cell (or title) chosen: its inputs start afresh, a list refresh keeps them
            self._shown = shown
            self._new_title.value = entry.title if entry is not None else ""
            self._confirm.value = False
        self._sync_delete()

    def _sync_delete(self) -> None:
        entry = self._entries.get(self._recent.value)
        # Not while a job runs: it may be copying or opening this very cell.
        self._delete.disabled = self._ctx.jobs.busy or entry is None or entry.open or not self._confirm.value
        self._delete.hint = ("the open cell cannot be deleted: open another cell first" if entry is not None
                             and entry.open else "tick 'Yes, delete it' first" if not self._confirm.value else None)

    def _chosen(self) -> cellio.CellEntry:
        entry = self._entries.get(self._recent.value)
        if entry is None:
            raise CalibrationError("the workspace has no cell to choose yet: open, upload, import or simulate one")
        return entry

    def _done(self, text: str) -> None:
        self._session.clear_message(self.step)
        notify(self._server, f"Step {self.step}: {self.title}", text)

    def _open_recent(self, _: Any) -> None:
        entry = self._chosen()
        path = cellio.workspace_cell(self._session.workspace, entry.dir)
        self.start_job("open", lambda ctx: path, cellio.opener(self._session, at_step_1=False),
                       f"opening {entry.title}")

    def _rename(self, _: Any) -> None:
        entry = self._chosen()
        title = cellio.rename(self._session, entry.dir, self._new_title.value)
        self._done(f"renamed {entry.title!r} to {title!r}")

    def _duplicate(self, _: Any) -> None:
        entry = self._chosen()
        source = cellio.workspace_cell(self._session.workspace, entry.dir)

        def done(path: Any) -> str:
            self._chosen_dir = path.name  # the list shows the copy
            self._session.workspace_changed()
            return f"copied {entry.title!r} to {cellio.title_of(path)!r} ({path.name})"

        self.start_job("duplicate", lambda ctx: cellio.duplicate_cell(source, self._session.workspace), done,
                       f"copying {entry.title}")

    def _delete_chosen(self, _: Any) -> None:
        entry = self._chosen()
        if not self._confirm.value:
            raise cellio.WorkspaceError("tick 'Yes, delete it' first: deleting a cell needs confirmation")
        trash = cellio.delete(self._session, entry.dir)
        self._done(f"moved {entry.title!r} to {trash}")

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
