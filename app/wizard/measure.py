"""The Measure step: acquire the selected poses from the digital twin (simulated cells) or import the
measurements (a measurements.csv for the cell); per-pose quality flags."""

from __future__ import annotations

from typing import Any

import numpy as np
from viser import Icon

from app import cellio
from app.analysis import acquire_from_twin, quality_flags
from app.planning import chosen_ids
from app.state import now_iso
from app.status import StepStatus
from app.steps import step_ref
from app.wizard._base import StepPanel
from calib.errors import CalibrationError


class MeasurePanel(StepPanel):
    title = "Measure"

    def build(self) -> None:
        gui = self._server.gui
        self._plan = gui.add_markdown("")
        self._acquire = self.run_button("Acquire from digital twin", icon=Icon.TARGET,
                                        hint="measure the selected poses with the simulated cell's truth.json")
        self._acquire.on_click(self.guarded(self._acquire_twin))
        self._import = gui.add_upload_button("Import measurements (CSV)", icon=Icon.FILE_SPREADSHEET,
                                             mime_type=".csv,text/csv",
                                             hint="a measurements.csv for this cell: the same ids and joints, with "
                                                  "x, y, z (and qw, qx, qy, qz) filled in for the measured rows")
        self._import.on_upload(self.guarded(self._import_csv))
        self._images = self.run_button("Measure the board images", icon=Icon.CAMERA,
                                       hint="detect the board in every row's image and measure its pose (with "
                                            "its uncertainty): the result is a pose cell, opened next")
        self._images.on_click(self.guarded(self._measure_images))
        self._left_out = gui.add_markdown("")
        self._flags = gui.add_markdown("")

    def _measure_images(self, _: Any) -> None:
        session = self._session
        cell = session.cell
        self.start_job("open", lambda ctx: cellio.measure_images_cell(cell, session.workspace, ctx),
                       cellio.opener(session), f"measuring the {len(cell.indices('calibration'))} calibration and "
                       f"{len(cell.indices('verification'))} verification images")

    def _selected_ids(self) -> list[str]:
        sel = self._session.selection
        if sel is None:
            raise CalibrationError(f"select the poses to measure in {step_ref('Plan poses')} first")
        return chosen_ids(sel)

    def _acquire_twin(self, _: Any) -> None:
        session = self._session
        ids = self._selected_ids()
        cell = session.cell
        seed = int(session.settings("plan")["seed"]) + 7919 * (1 + len(session.measure.get("log", [])))

        def work(ctx: Any) -> tuple[Any, list[str], dict[str, list[str]]]:
            ctx.progress(0.2, f"measuring {len(ids)} poses with the digital twin", force=True)
            new, done = acquire_from_twin(cell, ids, np.random.default_rng(seed))
            ctx.progress(0.7, "checking the measurements", force=True)
            return new, done, quality_flags(new, ids, float(session.settings("plan")["margin_deg"]))

        def done(out: tuple[Any, list[str], dict[str, list[str]]]) -> str:
            new, measured, flags = out
            log = [*session.measure.get("log", []), {"time": now_iso(), "source": "digital twin", "seed": seed,
                                                     "ids": measured}]
            session.set_cell_measured(new, {"flags": flags, "log": log, "source": "digital twin"})
            flagged = sum(1 for f in flags.values() if f)
            return (f"measured {len(measured)} poses with the digital twin ({len(ids) - len(measured)} were measured "
                    f"already); {flagged} carry quality flags")

        self.start_job("measure", work, done, "acquisition")

    def _import_csv(self, _: Any) -> None:
        session = self._session
        upload = self._import.value
        cell = session.cell

        def work(ctx: Any) -> Any:
            ctx.progress(0.3, f"reading {upload.name}", force=True)
            new = cellio.import_measurements(cell, upload.name or "the CSV", upload.content)
            sel = session.selection
            ids = chosen_ids(sel) if sel else [new.ids[i] for i in np.flatnonzero(new.measured)]
            return new, quality_flags(new, ids, float(session.settings("plan")["margin_deg"]))

        def done(out: Any) -> str:
            new, flags = out
            log = [*session.measure.get("log", []), {"time": now_iso(), "source": upload.name, "rows": len(new)}]
            session.set_cell_measured(new, {"flags": flags, "log": log, "source": upload.name})
            return f"imported {upload.name}: {int(np.sum(new.measured))} measured rows"

        self.start_job("measure", work, done, "the measurement import")

    def update(self, topics: frozenset[str], status: StepStatus) -> None:
        cell = self._session.cell
        images = cell.kind == "image"
        self._acquire.visible = cell.truth is not None and not images
        self._import.disabled = images  # viser's upload button ignores `visible` (its client never reads it)
        self._images.visible = images
        if not topics & {"selection", "cell", "cell-data", "measure", "init"}:
            return
        if images:
            self._left_out.content = ""
            self._plan.content = ("Each row holds an image of the board: measuring detects the board, finds its pose "
                                  "in each image with its uncertainty, and opens the resulting pose cell (a new "
                                  "workspace cell; this one is kept).")
            self._flags.content = ""
            return
        left_out = ((cell.config.get("measurement") or {}).get("measured_from") or {}).get("left_out") or []
        self._left_out.content = "" if not left_out else (
            "Measured from board images; rows left out:\n\n| row | why |\n|---|---|\n" + "\n".join(
                f"| {r.get('id')} | {r.get('status')}: {r.get('message')} |" for r in left_out))
        sel = self._session.selection
        if sel is None:
            self._plan.content = f"Nothing to measure yet: select poses in {step_ref('Plan poses')}."
            self._flags.content = ""
            return
        rows = cell.rows_of(chosen_ids(sel))
        n_measured = int(cell.measured[rows].sum())
        how = ("the digital twin (truth.json) measures them with the cell's simulated noise" if cell.truth is not None
               else "measure them on the robot, then import the CSV")
        self._plan.content = f"**{n_measured} of {len(rows)}** selected poses measured; {how}."
        flags = self._session.measure.get("flags", {})
        lines = []
        for r in rows:
            rid = cell.ids[r]
            f = flags.get(rid)
            if f is None:
                f = ["not measured yet"] if not cell.measured[r] else []
            mark = "ok" if not f else "⚠ " + "; ".join(f)
            lines.append(f"| {rid} | {mark} |")
        self._flags.content = "| pose | quality |\n|---|---|\n" + "\n".join(lines)
