"""The workbench session: one cell directory, what the technician chose and what the jobs produced.

A :class:`Session` is the single shared state of the workbench. Every connected browser (and the HTTP
API) reads and changes the same session, so several tabs or technicians see the same thing. All access
goes through its methods, which hold one re-entrant lock; observers (the panels, the 3-D scene) are
called after each change, outside the lock, with the names of what changed.

Persistence: every change is written at once, atomically (:func:`calib.io.save_json_atomic`), into the
cell directory: `session.json` (step by title, settings, identifiability check, measure log, the Camera
step's latest calibration summary, the Hand/eye step's latest solution, job log),
`selection.json` (the configuration selection, in the form `robocal select` writes and `robocal report`
reads; cell.json `latest_selection` points at it), `identification.json` (written by
:func:`calib.identify.record_in_cell`), `exclusions.json` (the undo history of excluded and reweighted
rows, app.exclusions) and the cell files themselves (:func:`calib.cell.save_cell` after a measurement
or a weight change). A server killed at any moment loses nothing that was saved; a job that was
running is reported as interrupted when the session is restored.

Units: SI in everything stored here, as in calib.
"""

from __future__ import annotations

import contextlib
import copy
import datetime as _dt
import json
import logging
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.analysis import LIMIT_MARGIN
from app.steps import STEPS, STEPS_V1, step_number
from calib.cell import CELL_JSON, SELECTION_FILE, Cell, load_cell, save_cell
from calib.errors import CalibrationError, CellError
from calib.io import save_json_atomic
from calib.report import changed_weights

if TYPE_CHECKING:
    from calib.select import CellSelection

log = logging.getLogger(__name__)

SESSION_FILE = "session.json"
SESSION_FORMAT = "robocal-session/1"

Observer = Callable[[frozenset[str]], None]
#: The camera summary's bulky parts, left out of the snapshot (GET /api/state): the poses and the map's grid.
_CAMERA_BULK = frozenset({"Ts_camera_board", "uncertainty_map", "hull_px"})


def _saved_step(value: Any) -> int | None:
    """A saved step (a title, or a number of the pre-Camera list STEPS_V1) as today's number, None if unknown."""
    if isinstance(value, str) and value.isdigit():
        value = int(value)
    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= len(STEPS_V1):
        value = STEPS_V1[value - 1]
    return step_number(value) if isinstance(value, str) and value in STEPS else None


def now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def default_settings() -> dict[str, Any]:
    """What a new session starts with (every key a panel reads)."""
    return {
        "camera": {"method": "nonlinear", "model": "opencv5", "views": 12, "folder": "images"},
        "handeye": {"flange": "nominal", "method": "refined"},
        "model": {"convention": "auto", "subset": "complete"},
        "plan": {"pool": "candidate", "margin_deg": LIMIT_MARGIN, "method": "sa", "m": 12, "measure": "cond",
                 "iterations": 3000, "seed": 1},
        "identify": {"data": "auto", "loss": "linear", "prior": "none", "method": "auto", "approach": "two-stage",
                     "refine_camera": "auto"},
        "view": {"residual_scale": 20.0},
        "compensate": {"source": "verification", "n": 50, "method": "dls"},
    }


@dataclass
class JobStatus:
    """The last (or current) long job.

    Attributes:
        name: "select", "identify", ... ("" when none ran yet).
        state: "idle", "running", "done", "failed", "cancelled" or "interrupted" (the server stopped
            while it ran).
        fraction: progress in [0, 1].
        message: what it is doing, or how it ended, in words.
        started, finished: ISO times.
    """

    name: str = ""
    state: str = "idle"
    fraction: float = 0.0
    message: str = ""
    started: str = ""
    finished: str = ""

    @property
    def running(self) -> bool:
        return self.state == "running"

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "state": self.state, "fraction": self.fraction, "message": self.message,
                "started": self.started, "finished": self.finished}


@dataclass
class Message:
    """The last thing a step told the technician: level "info", "warning" or "error", and the text."""

    level: str
    text: str


@dataclass
class _Data:
    """Everything the session holds; only :class:`Session` touches it, under its lock."""

    cell: Cell
    step: int = 1
    settings: dict[str, Any] = field(default_factory=default_settings)
    identifiability: dict[str, Any] | None = None
    selection: dict[str, Any] | None = None
    measure: dict[str, Any] = field(default_factory=dict)
    camera: dict[str, Any] | None = None  # the Camera step's latest calibration (app.camera summary)
    handeye: dict[str, Any] | None = None  # the Hand/eye step's latest solution (app.handeye_step summary)
    result: dict[str, Any] | None = None
    result_stale: bool = False
    compensation: dict[str, Any] | None = None  # the Compensate step's latest record (app.compensation)
    job: JobStatus = field(default_factory=JobStatus)
    messages: dict[int, Message] = field(default_factory=dict)
    restored: bool = False


class Session:
    """The shared, persisted state of one workbench (see the module docstring).

    Args:
        cell_dir: the cell directory to work in (it must hold a valid cell).
        workspace: where new cells (uploads, imports, simulations, copies of shipped cells) are created.

    Raises:
        CellError: the cell cannot be loaded.
    """

    def __init__(self, cell_dir: str | Path, *, workspace: str | Path) -> None:
        self.workspace = Path(workspace)
        self.workspace.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._observers: list[Observer] = []
        self._version = 0
        cell = load_cell(cell_dir)
        self._d = _Data(cell=cell)
        self._restore()

    # ------------------------------------------------------------------------------------------
    # Observers and locking.

    def subscribe(self, observer: Observer) -> None:
        """Call `observer(topics)` after every change; topics name what changed ("cell", "step", ...)."""
        with self._lock:
            self._observers.append(observer)

    @contextmanager
    def _changing(self, *topics: str, persist: bool = True) -> Iterator[_Data]:
        """Mutate the data under the lock, save the session, then tell the observers (outside the lock)."""
        with self._lock:
            yield self._d
            self._version += 1
            if persist:
                self._save()
            observers = list(self._observers)
        self._notify(observers, frozenset(topics))

    @staticmethod
    def _notify(observers: Iterable[Observer], topics: frozenset[str]) -> None:
        for observer in observers:
            try:
                observer(topics)
            except Exception:  # one broken panel must not stop the others (nor the job that changed state)
                log.exception("session observer failed for %s", sorted(topics))

    @property
    def version(self) -> int:
        """Increases with every change (for caches)."""
        return self._version

    # ------------------------------------------------------------------------------------------
    # Reading (copies, so that callers never hold references into the locked state).

    @property
    def cell(self) -> Cell:
        with self._lock:
            return self._d.cell  # immutable

    @property
    def cell_dir(self) -> Path:
        with self._lock:
            assert self._d.cell.path is not None
            return self._d.cell.path

    @property
    def step(self) -> int:
        with self._lock:
            return self._d.step

    def settings(self, group: str) -> dict[str, Any]:
        with self._lock:
            return copy.deepcopy(self._d.settings[group])

    @property
    def identifiability(self) -> dict[str, Any] | None:
        with self._lock:
            return copy.deepcopy(self._d.identifiability)

    @property
    def selection(self) -> dict[str, Any] | None:
        with self._lock:
            return copy.deepcopy(self._d.selection)

    @property
    def measure(self) -> dict[str, Any]:
        with self._lock:
            return copy.deepcopy(self._d.measure)

    @property
    def camera(self) -> dict[str, Any] | None:
        """The Camera step's latest calibration summary (app.camera.summarize), shared read-only."""
        with self._lock:
            return self._d.camera

    @property
    def handeye(self) -> dict[str, Any] | None:
        """The Hand/eye step's latest solution (handeye.json's object, app.handeye_step), shared read-only."""
        with self._lock:
            return self._d.handeye

    @property
    def result(self) -> dict[str, Any] | None:
        """The latest identification result (robocal-result/1), shared read-only: do not modify it."""
        with self._lock:
            return self._d.result

    @property
    def compensation(self) -> dict[str, Any] | None:
        """The Compensate step's latest record (app.compensation.run_compensation), shared read-only."""
        with self._lock:
            return self._d.compensation

    def set_compensation(self, record: dict[str, Any]) -> None:
        """Keep a compensation record (run_compensation has saved it in the cell already)."""
        with self._changing("compensation") as d:
            d.compensation = record

    @property
    def result_stale(self) -> bool:
        with self._lock:
            return self._d.result_stale

    @property
    def job(self) -> JobStatus:
        with self._lock:
            return copy.copy(self._d.job)

    def message(self, step: int) -> Message | None:
        with self._lock:
            return self._d.messages.get(step)

    @property
    def restored(self) -> bool:
        """True when this session was found in the cell directory at start (a restart)."""
        with self._lock:
            return self._d.restored

    def snapshot(self) -> dict[str, Any]:
        """A JSON-ready picture of the session (what GET /api/state returns, before the step statuses)."""
        with self._lock:
            d = self._d
            cell = d.cell
            counts = {s: int(sum(1 for x in cell.splits if x == s)) for s in ("calibration", "verification",
                                                                               "candidate")}
            result = None
            if d.result is not None:
                ver = d.result.get("verification") or {}
                result = {"model": d.result.get("model"), "subset": d.result.get("subset"),
                          "converged": d.result.get("converged"), "iterations": d.result.get("iterations"),
                          "calibration": d.result.get("calibration"),
                          "verification": {"n": ver.get("n"), "before": ver.get("before"), "after": ver.get("after")},
                          "stale": d.result_stale}
            return {
                "format": SESSION_FORMAT,
                "cell": {"name": cell.name, "path": str(cell.path), "kind": cell.kind, "rows": counts,
                         "joints": list(cell.joint_names), "simulated": cell.truth is not None},
                "step": d.step, "step_name": STEPS[d.step - 1],
                "settings": copy.deepcopy(d.settings),
                "identifiability": copy.deepcopy(d.identifiability),
                "selection": _selection_summary(d.selection),
                "measure": copy.deepcopy(d.measure),
                "camera": None if d.camera is None else {k: copy.deepcopy(v) for k, v in d.camera.items()
                                                         if k not in _CAMERA_BULK},
                "handeye": copy.deepcopy(d.handeye),
                "result": result,
                "compensation": None if d.compensation is None else
                {k: copy.deepcopy(d.compensation.get(k)) for k in ("method", "targets", "summary",
                                                                   "inverse_verification", "result_key")},
                "job": d.job.as_dict(),
                "messages": {str(k): {"level": m.level, "text": m.text} for k, m in d.messages.items()},
                "restored": d.restored,
            }

    # ------------------------------------------------------------------------------------------
    # Changing.

    def set_step(self, step: int) -> None:
        if not 1 <= step <= len(STEPS):
            raise ValueError(f"step must be 1..{len(STEPS)}, got {step}")
        with self._lock:
            if self._d.step == step:
                return
        with self._changing("step") as d:
            d.step = step

    def update_settings(self, group: str, **values: Any) -> None:
        """Change settings of a group ("camera", "model", "plan", "identify", "view"); unknown keys are refused."""
        with self._lock:
            current = self._d.settings[group]
            unknown = set(values) - set(current)
            if unknown:
                raise KeyError(f"unknown {group} settings: {sorted(unknown)}")
            if all(current[k] == v for k, v in values.items()):
                return
        topics = {"settings", f"settings.{group}"}
        with self._changing(*topics) as d:
            d.settings[group].update(values)
            if group == "model":  # the check was for the old model
                d.identifiability = None

    def set_message(self, step: int, level: str, text: str) -> None:
        """What a step tells the technician (shown in its panel); level "info", "warning" or "error"."""
        with self._changing("message") as d:
            d.messages[step] = Message(level, text)

    def clear_message(self, step: int) -> None:
        with self._lock:
            if step not in self._d.messages:
                return
        with self._changing("message") as d:
            d.messages.pop(step, None)

    def set_identifiability(self, check: dict[str, Any] | None) -> None:
        with self._changing("identifiability") as d:
            d.identifiability = copy.deepcopy(check)

    def set_selection(self, record: dict[str, Any], selection: CellSelection) -> None:
        """Store a configuration selection as `robocal select` does (calib.select.write_selection_to_cell:
        selection.json, cell.json latest_selection and planning.selection, chosen rows marked in the cell)."""
        from calib.select import write_selection_to_cell

        with self._changing("selection", "cell-data") as d:
            d.cell, _ = write_selection_to_cell(d.cell, selection, record=record)
            d.selection = copy.deepcopy(record)

    def set_cell_measured(self, cell: Cell, measure: dict[str, Any]) -> None:
        """Save a cell with new measurements (atomically, in its own directory) and the measure log."""
        with self._changing("cell-data", "measure") as d:
            assert cell.path is not None and d.cell.path is not None
            assert cell.path.resolve() == d.cell.path.resolve(), "measurements go into the session's own cell"
            pointers = {k: d.cell.config[k] for k in ("latest_selection", "latest_identification")
                        if k in d.cell.config}
            d.cell = save_cell(cell.replace(config={**cell.config, **pointers}), cell.path)
            d.measure = copy.deepcopy(measure)
            d.result_stale = d.result is not None

    def set_camera(self, summary: dict[str, Any]) -> None:
        """Keep a new camera calibration (app.camera summary; saved in session.json, not yet in the cell)."""
        with self._changing("camera") as d:
            d.camera = copy.deepcopy(summary)

    def save_camera(self) -> dict[str, Any]:
        """Write the latest camera calibration into the cell (app.camera.save_camera: camera.json, the previous
        one kept as a backup, and for an image cell measurement.camera pointing at it); returns the summary.

        Raises:
            CalibrationError: there is no calibration, or it cannot be written (what was saved is kept).
        """
        from app.camera import save_camera

        with self._changing("camera", "cell-data") as d:
            if d.camera is None:
                raise CalibrationError("there is no camera calibration to save; calibrate first")
            d.cell, d.camera = save_camera(d.cell, d.camera)
            return copy.deepcopy(d.camera)

    def set_handeye(self, summary: dict[str, Any]) -> None:
        """Keep a new hand/eye solution (saved in session.json, not yet in the cell)."""
        with self._changing("handeye") as d:
            d.handeye = copy.deepcopy(summary)

    def save_handeye(self) -> dict[str, Any]:
        """Write the latest hand/eye solution into the cell as handeye.json (app.handeye_step.save_handeye, the
        previous one kept), where the Identify step starts BASE and TOOL from it; returns the summary.

        Raises:
            CalibrationError: there is no solution to save.
        """
        from app.handeye_step import save_handeye

        with self._changing("handeye") as d:
            if d.handeye is None:
                raise CalibrationError("there is no hand/eye solution to save; solve first")
            d.handeye = save_handeye(self.cell_dir, d.handeye)
            return copy.deepcopy(d.handeye)

    def set_accuracy_target(self, position_m: float | None) -> None:
        """Set the cell's accuracy target (cell.json accuracy_target.position_m), or remove it with None,
        saving cell.json atomically; its other keys (an orientation target, the result pointers) are kept.

        Raises:
            CellError: the value is out of range (nothing is changed).
        """
        with self._changing("accuracy-target") as d:  # an error inside leaves the session unsaved and unchanged
            config = copy.deepcopy(d.cell.config)
            if position_m is None:
                config.pop("accuracy_target", None)
            else:
                config["accuracy_target"] = {**(config.get("accuracy_target") or {}), "position_m": position_m}
            cell = d.cell.replace(config=config)  # validates before anything is written
            save_json_atomic(self.cell_dir / CELL_JSON, config)
            d.cell = cell

    def set_result(self, result: dict[str, Any]) -> None:
        """Store an identification result (identification.json via calib.identify.record_in_cell)."""
        from calib.identify import record_in_cell

        with self._changing("result") as d:
            record_in_cell(self.cell_dir, result)
            d.cell = _with_config(d.cell, self.cell_dir)
            d.result = result
            d.result_stale = False

    def set_job(self, job: JobStatus, *, persist: bool = True) -> None:
        """Replace the job status; progress ticks pass persist=False (only start and end are saved)."""
        with self._changing("job" if persist else "job-progress", persist=persist) as d:
            d.job = copy.copy(job)

    def open_cell(self, cell_dir: str | Path) -> None:
        """Switch the session to another cell directory (restoring that cell's own saved session).

        Raises:
            CellError: the cell cannot be loaded (the session stays on the current cell).
        """
        cell = load_cell(cell_dir)
        with self._changing("cell", "cell-data", "step", "settings", "identifiability", "selection", "measure",
                            "camera", "handeye", "result", "compensation", "job", "message", persist=False) as d:
            job = d.job
            if job.running:  # the job ends in the new cell: the old cell's session must not keep it as running
                d.job = JobStatus(job.name, "done", 1.0, f"opened another cell: {cell.path}", job.started, now_iso())
                self._save()
            self._d = _Data(cell=cell)
            self._restore()
            if job.running:  # the worker thread still reports into the session
                self._d.job = job
            self._save()
            del d

    # ------------------------------------------------------------------------------------------
    # Excluding and reweighting rows, and undoing the last such change (app.exclusions).

    def exclusions(self) -> dict[str, Any]:
        """The excluded ids, the rows of other non-1 weights ({id: weight}) and the label of the change
        Undo would revert (None when there is none)."""
        from app import exclusions

        with self._lock:
            return exclusions.summary(self._d.cell, exclusions.History.read(self.cell_dir))

    def set_weights(self, ids: Sequence[str], weight: float) -> None:
        """Give rows `ids` the weight `weight` (0 excludes them from identification and verification),
        saving measurements.csv atomically; undoable. The result turns stale when the weights now differ
        from those it was computed with.

        Raises:
            CellError: an unknown id, a candidate row or a weight out of range (nothing is changed).
        """
        from app import exclusions

        with self._lock:
            self._d.cell.with_weights(dict.fromkeys(ids, weight))  # validates before anything is written
            if all(self._d.cell.weights[self._d.cell.row_of[i]] == weight for i in ids):
                return
        with self._changing("cell-data", "weights") as d:
            cell = d.cell
            new = cell.with_weights(dict.fromkeys(ids, weight))
            changed = [i for i in dict.fromkeys(ids) if cell.weights[cell.row_of[i]] != weight]
            history = exclusions.History.read(self.cell_dir)
            change = exclusions.WeightChange(exclusions.change_label(changed, weight),
                                             {i: float(cell.weights[cell.row_of[i]]) for i in changed},
                                             d.result_stale)
            residuals = exclusions.residuals_m(cell, d.result, changed) if weight == 0 else {}
            d.cell = save_cell(new, self.cell_dir)
            history.pushed(change, residuals).write(self.cell_dir)
            d.result_stale = d.result is not None and (d.result_stale or bool(changed_weights(d.cell, d.result)))

    def undo(self) -> str:
        """Revert the last exclusion or reweighting (app.exclusions: the history is saved in the cell, so
        it survives a reload and a restart); returns what was undone, in words. The result's stale flag
        returns to what it was before the change, unless the weights still differ from the result's.

        Raises:
            CalibrationError: there is nothing to undo.
        """
        from app import exclusions

        with self._changing("cell-data", "weights") as d:
            history = exclusions.History.read(self.cell_dir)
            change = history.last
            if change is None:
                raise CalibrationError("there is nothing to undo: no row was excluded or reweighted in this cell")
            d.cell = save_cell(d.cell.with_weights({i: w for i, w in change.before.items() if i in d.cell.row_of}),
                               self.cell_dir)
            history.popped().write(self.cell_dir)
            d.result_stale = d.result is not None and (change.result_stale or bool(changed_weights(d.cell, d.result)))
        return change.label

    # ------------------------------------------------------------------------------------------
    # The workspace (app.cellio): the open cell's title, and the list of cells that every panel shows.

    def set_title(self, title: str) -> None:
        """Rename the open cell (app.cellio.rename_cell: cell.json "name" and the cell its recorded results
        name), under the lock, so that no save of the cell writes the old title back.

        Raises:
            WorkspaceError: the title is not acceptable or another workspace cell has it (nothing changes).
        """
        from app.cellio import rename_cell, titled

        with self._changing("cell-title", "workspace") as d:
            title = rename_cell(self.cell_dir, self.workspace, title)
            d.cell = d.cell.replace(name=title, config={**d.cell.config, "name": title})
            d.result = titled(d.result, title, self.cell_dir) if d.result is not None else None
            d.selection = titled(d.selection, title, self.cell_dir) if d.selection is not None else None

    def workspace_changed(self) -> None:
        """Tell the observers that the workspace's cells changed (one renamed, copied or deleted)."""
        with self._changing("workspace", persist=False):
            pass

    # ------------------------------------------------------------------------------------------
    # Persistence.

    def _path(self, name: str) -> Path:
        return self.cell_dir / name

    def _save(self) -> None:
        d = self._d
        data = {
            "format": SESSION_FORMAT,
            "saved": now_iso(),
            "cell": d.cell.name,
            "step": STEPS[d.step - 1],
            "settings": d.settings,
            "identifiability": d.identifiability,
            "measure": d.measure,
            "camera": d.camera,
            "handeye": d.handeye,
            "result_stale": d.result_stale,
            "job": d.job.as_dict(),
            "messages": {STEPS[k - 1]: {"level": m.level, "text": m.text} for k, m in d.messages.items()},
        }
        save_json_atomic(self._path(SESSION_FILE), data)

    def _restore(self) -> None:
        """Read session.json, selection.json and the latest identification of the cell, when present.

        A malformed session file is set aside (renamed) rather than trusted; the cell itself is never
        touched here.
        """
        d = self._d
        path = self._path(SESSION_FILE)
        saved = _read_json(path)
        if saved is not None and saved.get("format") == SESSION_FORMAT:
            d.restored = True
            d.step = _saved_step(saved.get("step")) or 1
            stored = saved.get("settings")
            if isinstance(stored, dict):
                for group, values in stored.items():
                    if group in d.settings and isinstance(values, dict):
                        d.settings[group].update({k: v for k, v in values.items() if k in d.settings[group]})
            ident = saved.get("identifiability")
            d.identifiability = ident if isinstance(ident, dict) else None
            measure = saved.get("measure")
            d.measure = measure if isinstance(measure, dict) else {}
            camera = saved.get("camera")
            d.camera = camera if isinstance(camera, dict) else None
            handeye = saved.get("handeye")
            d.handeye = handeye if isinstance(handeye, dict) else None
            d.result_stale = bool(saved.get("result_stale", False))
            job = saved.get("job")
            if isinstance(job, dict):
                d.job = JobStatus(**{k: job[k] for k in ("name", "state", "fraction", "message", "started",
                                                         "finished") if k in job})
                if d.job.state == "running":
                    d.job.state = "interrupted"
                    d.job.message = (f"the server stopped while '{d.job.name}' was running; what it had not "
                                     "saved is lost: run it again")
            messages = saved.get("messages")
            if isinstance(messages, dict):
                for k, m in messages.items():
                    step = _saved_step(k)
                    if isinstance(m, dict) and step is not None:
                        d.messages[step] = Message(str(m.get("level", "info")), str(m.get("text", "")))
        elif saved is not None:
            log.warning("%s is not a robocal session; ignoring it", path)
        if d.camera is None:  # a session saved elsewhere (or none): the cell's saved camera calibration
            from calib.report._camera import read_camera_summary

            d.camera = read_camera_summary(self.cell_dir)
        if d.handeye is None:  # likewise the cell's saved hand/eye solution
            from app.handeye_step import saved_handeye

            d.handeye = saved_handeye(self.cell_dir)
        selection_name = d.cell.config.get("latest_selection", SELECTION_FILE)
        if isinstance(selection_name, str) and "/" not in selection_name and ".." not in selection_name:
            d.selection = _read_json(self._path(selection_name))
        result_name = d.cell.config.get("latest_identification")
        if isinstance(result_name, str) and "/" not in result_name and ".." not in result_name:
            result = _read_json(self._path(result_name))
            if result is not None and result.get("format") == "robocal-result/1":
                d.result = result
        from app.compensation import read_compensation

        d.compensation = read_compensation(self.cell_dir)


def _with_config(cell: Cell, cell_dir: Path) -> Cell:
    """`cell` with cell.json re-read (after a key such as latest_identification was added)."""
    config = json.loads((cell_dir / CELL_JSON).read_text(encoding="utf-8"))
    return cell.replace(config=config)


def _read_json(path: Path) -> dict[str, Any] | None:
    """A JSON object from `path`, or None when absent; a malformed file is renamed aside and logged."""
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        aside = path.with_name(path.name + ".bad")
        log.warning("%s is unreadable (%s); moved to %s", path, exc, aside.name)
        with contextlib.suppress(OSError):
            path.replace(aside)
        return None
    return data if isinstance(data, dict) else None


def _selection_summary(selection: dict[str, Any] | None) -> dict[str, Any] | None:
    if selection is None:
        return None
    keys = ("method", "measure", "m", "chosen_ids", "iterations", "seed", "pool", "stop_reason")
    out = {k: copy.deepcopy(selection[k]) for k in keys if k in selection}
    out["before"] = (selection.get("before") or {}).get("value")
    out["after"] = (selection.get("after") or {}).get("value")
    return out


__all__ = ["STEPS", "CellError", "JobStatus", "Message", "Session"]
