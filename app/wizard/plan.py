"""The Plan poses step: the candidate pool and its filters, then the configuration selection (book ch. 12)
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
SERIES_NAMES = ("iteration", "current", "best", "temperature")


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
        self._measure = ""

    def reset(self, measure: str) -> None:
        with self._lock:
            self._cols = ([], [], [], [])
            self._last = 0.0
        self._label_axes(measure)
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
        self._label_axes(str(selection.get("measure") or ""))
        self._push()

    def _label_axes(self, measure: str) -> None:
        if measure == self._measure:
            return
        self._measure = measure
        axes = list(self._handle.axes or ({}, {}, {}))
        axes[1] = {**axes[1], "label": measure_word(measure)}
        self._handle.axes = tuple(axes)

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
        # The series stay as they are while the data streams in (a new series list rebuilds the chart in
        # every browser, which then missed the data that followed); the live legend gives the values under
        # the cursor, and the result line below the chart the final ones.
        series = list(self._handle.series)
        if series[3].get("show", True) != has_t:
            series[3] = {**series[3], "show": has_t}
            self._handle.series = tuple(series)
        self._handle.data = tuple(cols)


def measure_word(measure: str) -> str:
    """The measure's name without its "(lower is better)" (short enough for an axis title)."""
    return planning.MEASURE_LABELS.get(measure, measure).split(" (")[0]


def budget_advice(selection: dict[str, Any]) -> str:
    """Whether a search that the iteration budget stopped was done anyway, and what a larger budget would buy
    (from the trace's best value over the last half of the run); empty when the search stopped by itself."""
    reason = str(selection.get("stop_reason") or "")
    if "stopped at" not in reason or selection.get("cancelled"):
        return ""
    cols = planning.trace_columns(selection)
    best = np.asarray(cols["best"], dtype=np.float64)
    iteration = np.asarray(cols["iteration"], dtype=np.float64)
    ok = np.isfinite(best) & np.isfinite(iteration)
    best, iteration = best[ok], iteration[ok]
    measure = str(selection.get("measure") or "measure")
    if best.size < 2:
        return "The iteration budget ended the search."
    # The best value at the last point at or before half the run (the first point if none is).
    mid = float(best[max(int(np.searchsorted(iteration, iteration[-1] / 2.0, side="right")) - 1, 0)])
    gain = (mid - best[-1] if measure == "cond" else best[-1] - mid) / max(abs(mid), 1e-300)
    measure = measure_word(measure)
    if gain < 1e-3:
        return (f"The iteration budget ended the search, but the best {measure} did not improve over the last half "
                f"of the run: that is fine, and a larger budget would likely buy little.")
    return (f"The iteration budget ended the search while the best {measure} was still improving ({100 * gain:.1f} % "
            f"over the last half of the run): a larger budget (say {2 * int(selection.get('iterations') or 0)} "
            f"iterations) would likely improve it further.")


class PlanPanel(StepPanel):
    title = "Plan poses"

    def build(self) -> None:
        gui = self._server.gui
        plan = self._session.settings("plan")
        with gui.add_folder("Candidate pool"):
            self._pool = WordDropdown.add(gui, "Pool", capitalized(POOL_LABELS), plan["pool"],
                                          hint="the rows the selection chooses from")
            self._margin = gui.add_number("Limit margin (deg, mm)", float(plan["margin_deg"]), min=0.0,
                                          max=90.0, step=0.5,
                                          hint="leave out configurations this close to a joint limit: degrees for "
                                               "a revolute joint, mm for a prismatic one; the Measure step flags "
                                                    "the same")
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
            title="measure and temperature", scales={"x": {"time": False}, "y": {"auto": True}, "T": {"auto": True}},
            axes=({"label": "iteration"}, {"scale": "y", "label": "measure"},
                  {"scale": "T", "side": 1, "grid": {"show": False}, "label": "temperature"}),
            legend={"live": True}, aspect=1.5)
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
        plot.reset(plan["measure"])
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
            advice = budget_advice(sel)
            self._result.content = (
                f"**{planning.METHOD_LABELS.get(sel.get('method', ''), sel.get('method'))}**, "
                f"{sel.get('iterations')} iterations, seed {sel.get('seed')}: {sel.get('stop_reason')}."
                + (f" {advice}" if advice else "") + "\n\n"
                f"**{measure_word(str(sel.get('measure')))}**: {sig((sel.get('before') or {}).get('value'))} for a "
                f"random set → "
                f"**{sig((sel.get('after') or {}).get('value'))}** ({better} is better).\n\n"
                f"Chose {len(planning.chosen_ids(sel))} of {pool_counts(sel)}: {ids}")


def pool_counts(selection: dict[str, Any]) -> str:
    """The candidates a selection searched, in words whose counts add up: "162 feasible candidates (164 in the
    pool; fixed camera removed 2: outside the image 2)"."""
    pool = selection.get("pool") or {}
    removed = [f for f in selection.get("filters") or [] if f.get("removed")]
    feasible = pool.get("feasible", pool.get("searched"))
    details = []
    if removed:
        details.append(f"{pool.get('candidates')} in the pool; " + "; ".join(
            f"{f['name']} removed {f['removed']}"
            + (": " + ", ".join(f"{r} {n}" for r, n in f["reasons"].items()) if f.get("reasons") else "")
            for f in removed))
    if pool.get("searched") not in (None, feasible):
        details.append(f"{pool['searched']} of them searched")
    return f"{feasible} feasible candidates" + (f" ({'; '.join(details)})" if details else "")
