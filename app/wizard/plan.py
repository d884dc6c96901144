"""Step 3, Plan poses: the candidate pool and its filters, then the configuration selection (book ch. 12)
with a live plot of the cost and the temperature, a progress bar and cancel; the measure before and after."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from viser import Icon

from app import planning
from app.analysis import pool_rows
from app.status import StepStatus
from app.wizard._base import StepPanel
from app.wizard._choices import WordDropdown, capitalized
from calib.report._format import sig  # the report's display formatters

POOL_LABELS = {"candidate": "candidate rows", "all": "candidate + calibration rows"}
#: The live plot is pushed at most this often (s), with at most this many points; the search never waits.
PLOT_INTERVAL_S = 0.25
PLOT_POINTS = 2000


class LivePlot:
    """Cost (current, best) and temperature against iteration, fed from a search thread.

    `add` is cheap (it appends to lists); the uPlot handle is pushed at most every PLOT_INTERVAL_S,
    thinned to PLOT_POINTS, so the live plot costs the search almost nothing.
    """

    def __init__(self, handle: Any) -> None:
        self._handle = handle
        self._lock = threading.Lock()
        self._cols: tuple[list[float], ...] = ([], [], [], [])
        self._last = 0.0

    def reset(self) -> None:
        with self._lock:
            self._cols = ([], [], [], [])
            self._last = 0.0
        self._push()

    def add(self, tick: planning.Tick) -> None:
        with self._lock:
            for col, v in zip(self._cols, (tick.iteration, tick.current, tick.best, tick.temperature), strict=True):
                col.append(float(v))
            now = time.monotonic()
            if now - self._last < PLOT_INTERVAL_S:
                return
            self._last = now
        self._push()

    def show_trace(self, selection: dict[str, Any]) -> None:
        """Draw a finished selection's stored trace (selection.json)."""
        cols = planning.trace_columns(selection)
        with self._lock:
            self._cols = (cols["iteration"], cols["current"], cols["best"], cols["temperature"])
        self._push()

    def _push(self) -> None:
        with self._lock:
            cols = [np.asarray(c, dtype=np.float64) for c in self._cols]
        n = len(cols[0])
        if n > PLOT_POINTS:
            idx = np.unique(np.linspace(0, n - 1, PLOT_POINTS).astype(int))
            cols = [c[idx] for c in cols]
        if n == 0:
            cols = [np.zeros(1), np.full(1, np.nan), np.full(1, np.nan), np.full(1, np.nan)]
        has_t = bool(np.isfinite(cols[3]).any())
        cols[3] = np.nan_to_num(cols[3], nan=0.0)
        series = list(self._handle.series)
        if series[3].get("show", True) != has_t:
            series[3] = {**series[3], "show": has_t}
            self._handle.series = tuple(series)
        self._handle.data = tuple(cols)


class PlanPanel(StepPanel):
    step = 3
    title = "Plan poses"

    def build(self) -> None:
        gui = self._server.gui
        plan = self._session.settings("plan")
        with gui.add_folder("Candidate pool"):
            self._pool = WordDropdown.add(gui, "Pool", capitalized(POOL_LABELS), plan["pool"],
                                          hint="the rows the selection chooses from")
            self._margin = gui.add_number("Limit margin (deg)", float(plan["margin_deg"]), min=0.0, max=90.0,
                                          step=0.5, hint="leave out configurations this close to a joint limit")
            self._pool_info = gui.add_markdown("")
        with gui.add_folder("Selection"):
            methods = capitalized({m: planning.METHOD_LABELS[m] for m in planning.methods()})
            self._method = WordDropdown.add(gui, "Method", methods,
                                            plan["method"] if plan["method"] in methods else list(methods)[-1],
                                            hint="the search over subsets of the pool (book ch. 12)")
            self._measure = WordDropdown.add(gui, "Measure", capitalized(planning.MEASURE_LABELS), plan["measure"],
                                             hint="the observability index the search optimizes")
            self._m = gui.add_number("Poses to select (m)", int(plan["m"]), min=1, max=500, step=1)
            self._iterations = gui.add_number("Iterations", int(plan["iterations"]), min=1, max=1_000_000, step=1,
                                              hint="the proposals of annealing and pairwise exchange at most; the "
                                                   "subsets of random search; DETMAX stops by itself")
            self._seed = gui.add_number("Seed", int(plan["seed"]), min=0, max=2**31 - 1, step=1)
            for handle in (self._pool, self._margin, self._method, self._measure, self._m, self._iterations,
                           self._seed):
                handle.on_update(self.guarded(self._settings_changed))
            run = self.run_button("Run selection", icon=Icon.PLAYER_PLAY)
            run.on_click(self.guarded(self._run))
            self.job_controls("select", "Cancel selection")
        series = ({"label": "iteration"}, {"label": "current", "stroke": "#9dc3e6", "width": 1, "scale": "y"},
                  {"label": "best", "stroke": "#1f77b4", "width": 2, "scale": "y"},
                  {"label": "temperature", "stroke": "#c0504d", "width": 1, "dash": (4.0, 3.0), "scale": "T"})
        handle = gui.add_uplot(
            (np.zeros(1), np.full(1, np.nan), np.full(1, np.nan), np.zeros(1)), series,  # type: ignore[arg-type]
            title="cost and temperature", scales={"x": {"time": False}, "y": {"auto": True}, "T": {"auto": True}},
            axes=({}, {"scale": "y"}, {"scale": "T", "side": 1, "grid": {"show": False}}), aspect=1.5)
        self._plot = LivePlot(handle)
        self._result = gui.add_markdown("")

    def _settings_changed(self, _: Any) -> None:
        self._session.update_settings(
            "plan", pool=self._pool.code, margin_deg=float(self._margin.value), method=self._method.code,
            measure=self._measure.code, m=int(self._m.value), iterations=int(self._iterations.value),
            seed=int(self._seed.value))

    def _run(self, _: Any) -> None:
        session = self._session
        self._settings_changed(None)
        plan = session.settings("plan")
        model = session.settings("model")
        cell = session.cell
        rows = pool_rows(cell, plan["pool"], float(plan["margin_deg"]))
        plot = self._plot
        plot.reset()
        label = planning.METHOD_LABELS.get(plan["method"], plan["method"])

        def work(ctx: Any) -> Any:
            ctx.progress(0.0, "building the candidates' Jacobian", force=True)

            def tick(t: planning.Tick) -> None:
                plot.add(t)
                ctx.progress(min(t.iteration / max(t.total, 1), 0.99),
                             f"{label}: iteration {t.iteration}, best {plan['measure']} {sig(t.best)}")

            return planning.run_selection(cell, rows, convention=model["convention"], subset=model["subset"],
                                          m=int(plan["m"]), method=plan["method"], measure=plan["measure"],
                                          iterations=int(plan["iterations"]), seed=int(plan["seed"]), tick=tick,
                                          cancel=ctx.cancel)

        def done(sel: Any) -> str:
            record = planning.selection_record(sel, cell_path=str(session.cell_dir), pool=plan["pool"],
                                               margin_deg=float(plan["margin_deg"]))
            session.set_selection(record, sel)
            before, after = record["before"]["value"], record["after"]["value"]
            stopped = " (cancelled: the best set so far)" if record.get("cancelled") else ""
            return (f"selected {len(record['chosen_ids'])} poses{stopped}: {record['measure']} {sig(before)} → "
                    f"{sig(after)}")

        self.start_job("select", work, done, "configuration selection")

    def update(self, topics: frozenset[str], status: StepStatus) -> None:
        job = self._session.job
        running = job.running and job.name == "select"
        if topics & {"settings.plan", "cell", "cell-data", "init"}:
            plan = self._session.settings("plan")
            for dropdown, key in ((self._pool, "pool"), (self._method, "method"), (self._measure, "measure")):
                dropdown.show(plan[key])
            for handle, key in ((self._margin, "margin_deg"), (self._m, "m"), (self._iterations, "iterations"),
                                (self._seed, "seed")):
                if handle.value != plan[key]:
                    handle.value = plan[key]
            cell = self._session.cell
            n = len(pool_rows(cell, plan["pool"], float(plan["margin_deg"])))
            total = len(pool_rows(cell, plan["pool"], 0.0))
            self._pool_info.content = (f"**{n}** configurations in the pool ({POOL_LABELS[plan['pool']]}"
                                       + (f", {total - n} left out by the margin" if total > n else "") + ").")
        if topics & {"selection", "cell", "init"}:
            sel = self._session.selection
            if sel is None:
                self._result.content = "No selection yet."
                return
            if not running:
                self._plot.show_trace(sel)
            better = "lower" if sel.get("measure") == "cond" else "higher"
            ids = ", ".join(planning.chosen_ids(sel))
            pool = sel.get("pool") or {}
            filters = "; ".join(f"{f['name']}: {f['removed']} removed" for f in sel.get("filters") or []
                                if f.get("removed"))
            self._result.content = (
                f"**{planning.METHOD_LABELS.get(sel.get('method', ''), sel.get('method'))}**, "
                f"{sel.get('iterations')} iterations, seed {sel.get('seed')} ({sel.get('stop_reason')}).\n\n"
                f"**{sel.get('measure')}**: {sig((sel.get('before') or {}).get('value'))} for a random set → "
                f"**{sig((sel.get('after') or {}).get('value'))}** ({better} is better).\n\n"
                f"Chose {len(planning.chosen_ids(sel))} of {pool.get('searched')} feasible candidates"
                + (f" ({filters})" if filters else "") + f": {ids}")
