"""The Verify step: the cell's accuracy target (a number input saved in cell.json), per-pose error bar chart
and histogram of the held-out poses, per-axis before/after table, cross-validation for small data sets;
picking a pose (the View panel's list, the worst-pose button, or a click on a bar of the per-pose chart)
drives the robot there.

viser's plotly element reports no clicks, so with the HTTP API running the per-pose chart is the API's
clickable page (GET /chart/per-pose, app/charts.py) in an iframe; without it (panels built in tests) it
is a plain plotly element of the same figure.
"""

from __future__ import annotations

import html
from typing import Any

from viser import Icon

from app.charts import PER_POSE_HEIGHT, PER_POSE_TITLE, figure, per_pose_chart
from app.status import StepStatus
from app.steps import step_ref
from app.wizard._base import LazyPlotly, StepPanel
from app.wizard.identify import PRIOR_LABELS, start_identification
from calib.identify import SUBSETS, accuracy_target, fit_label
from calib.report._format import deg, mm  # the report's display formatters
from calib.report._plots import histogram_figure

AXES = (("x", "mm"), ("y", "mm"), ("z", "mm"), ("alpha", "deg"), ("beta", "deg"), ("gamma", "deg"))
CHART_FRAME_HEIGHT = PER_POSE_HEIGHT + 30  # px: the figure and a line for the page's stale note


class VerifyPanel(StepPanel):
    title = "Verify"

    def build(self) -> None:
        gui = self._server.gui
        self._target = gui.add_number("Accuracy target (mm)", self._target_mm(), min=0.0, max=1000.0, step=0.001,
                                      hint="the held-out position RMS the calibration must reach; the verdict and "
                                           "the report say pass or fail against it (0: no target). Saved in "
                                           "cell.json.")
        self._target.on_update(self.guarded(self._target_changed))
        self._summary = gui.add_markdown("")
        worst = gui.add_button("Show worst pose", icon=Icon.TARGET)
        worst.on_click(self.guarded(self._show_worst))
        self._chart: Any = None  # the clickable chart: an iframe of the API's page
        self._per_pose: LazyPlotly | None = None  # or, when there is no API, a plain plotly element
        if self._ctx.api_url:
            src = f"{self._ctx.api_url}/chart/per-pose{self._ctx.api_query}"
            self._chart_hint = gui.add_markdown("*Click a bar to show that pose.*", visible=False)
            # The content never changes after this: React would reload the frame if it did.
            self._chart = gui.add_html(
                f'<iframe src="{html.escape(src, quote=True)}" title="{PER_POSE_TITLE}" class="robocal-per-pose" '
                f'style="display:block;width:100%;height:{CHART_FRAME_HEIGHT}px;border:0" loading="lazy"></iframe>',
                visible=False)
        else:
            self._per_pose = LazyPlotly(self._server, self._folder, aspect=1.1)
        self._excluded = gui.add_markdown("")
        self._histogram = LazyPlotly(self._server, self._folder, aspect=1.5)
        self._axes = gui.add_markdown("")
        self._cv = gui.add_markdown("")
        self._use_recommended = gui.add_button("Use the recommended fit", icon=Icon.PLAYER_PLAY, visible=False,
                                               hint="identify again with the subset and prior cross-validation "
                                                    "recommends")
        self._use_recommended.on_click(self.guarded(self._identify_recommended))
        self._recommended: tuple[str, str] | None = None  # (subset, prior setting) of the recommended fit

    def _target_mm(self) -> float:
        position_m, _ = accuracy_target(self._session.cell.config)
        return 0.0 if position_m is None else round(position_m * 1e3, 6)

    def _target_changed(self, _: Any) -> None:
        value = float(self._target.value or 0.0)
        if value == self._target_mm():  # the panel showing the session's own value
            return
        self._session.set_accuracy_target(value / 1e3 if value > 0 else None)

    def _identify_recommended(self, _: Any) -> None:
        """Switch the Model step's subset and the Identify step's prior to the recommended fit, and identify."""
        if self._recommended is None:
            return
        subset, prior = self._recommended
        self._session.update_settings("model", subset=subset)
        self._session.update_settings("identify", prior=prior)
        start_identification(self)

    def _after(self) -> list[dict[str, Any]]:
        result = self._session.result or {}
        return list(((result.get("verification") or {}).get("per_pose") or {}).get("after") or [])

    def _show_worst(self, _: Any) -> None:
        after = self._after()
        if not after:
            return
        worst = max(after, key=lambda r: r.get("position_m") or 0.0)
        cell = self._session.cell
        if worst["id"] in cell.ids:
            self._ctx.select_pose(cell.ids.index(worst["id"]))  # the View panel's list and text follow

    def _show_per_pose(self, before: list[dict[str, Any]], after: list[dict[str, Any]]) -> None:
        """Show the per-pose chart, or hide it without verification rows (the iframe's page fetches the
        figure itself)."""
        if self._chart is not None:
            self._chart.visible = self._chart_hint.visible = bool(after)
        elif self._per_pose is not None:
            self._per_pose.show(per_pose_chart(before, after))

    def _show_excluded(self) -> None:
        """The excluded and reweighted rows: weight, and the error under the result (when it knows the row)."""
        weights = self._session.exclusions()["weights"]
        if not weights:
            self._excluded.content = ""
            return
        cell = self._session.cell
        known = {r.get("id"): r for r in ((self._session.result or {}).get("data") or {}).get("weighted_rows") or []}
        rows = ["| row | split | weight | \\|d\\| under the result (mm) |", "|---|---|---:|---:|"]
        for rid, weight in weights.items():
            shown = "excluded" if weight == 0 else f"{weight:g}"
            error = known.get(rid, {}).get("position_m")
            text = mm(error) if error is not None else "identify again" if rid not in known else "in the fit"
            rows.append(f"| {rid} | {cell.splits[cell.row_of[rid]]} | {shown} | {text} |")
        self._excluded.content = ("**Excluded and reweighted rows** (not in the figures above when excluded; select "
                                  "a pose and use the View panel's controls, or the chart's button, to change "
                                  "them):\n\n" + "\n".join(rows))

    def update(self, topics: frozenset[str], status: StepStatus) -> None:
        if topics & {"accuracy-target", "cell", "init"}:
            self._target.value = self._target_mm()
        if topics & {"cell-data", "result", "cell", "init"}:
            self._show_excluded()
        if not topics & {"result", "cell", "cell-data", "init"}:
            return
        result = self._session.result
        ver = (result or {}).get("verification") or {}
        per_pose = ver.get("per_pose") or {}
        after, before = per_pose.get("after") or [], per_pose.get("before") or []
        if result is None or not ver.get("n"):
            self._summary.content = "No verification yet." if result is None else \
                "No verification rows in this cell: see the cross-validation below."
            self._show_per_pose([], [])
            self._histogram.show(None)
            self._axes.content = ""
        else:
            b, a = ver["before"], ver["after"]
            stale = ("**The measurements or the excluded rows changed since this identification: identify again "
                     f"({step_ref('Identify')}).**\n\n") if self._session.result_stale else ""
            self._summary.content = stale + (
                f"Forward verification on **{ver['n']}** held-out poses, nominal (base and tool fitted) vs "
                f"calibrated:\n\n| | before | after |\n|---|---:|---:|\n"
                f"| position RMS (mm) | {mm(b['position_rms_m'])} | **{mm(a['position_rms_m'])}** |\n"
                f"| position max (mm) | {mm(b['position_max_m'])} | {mm(a['position_max_m'])} |\n"
                f"| orientation RMS (deg) | {deg(b.get('orientation_rms_rad'))} | "
                f"**{deg(a.get('orientation_rms_rad'))}** |\n"
                f"| orientation max (deg) | {deg(b.get('orientation_max_rad'))} | "
                f"{deg(a.get('orientation_max_rad'))} |")
            self._show_per_pose(before, after)
            spec = histogram_figure(before, after)
            self._histogram.show(figure(spec, title="Distribution of |d|", height=220))
            rows = ["| axis | mean before | mean after | max before | max after |", "|---|---:|---:|---:|---:|"]
            pb, pa = b.get("per_axis") or {}, a.get("per_axis") or {}
            for axis, unit in AXES:
                if axis not in pa:
                    continue
                fmt = mm if unit == "mm" else deg
                rows.append(f"| {axis} ({unit}) | {fmt(pb[axis]['mean_abs'])} | {fmt(pa[axis]['mean_abs'])} | "
                            f"{fmt(pb[axis]['max_abs'])} | {fmt(pa[axis]['max_abs'])} |")
            self._axes.content = "**Per axis** (|error|; ZYX angles α, β, γ):\n\n" + "\n".join(rows)
        cv = (result or {}).get("cross_validation")
        self._recommended = None
        self._use_recommended.visible = False
        if not cv:
            self._cv.content = ""
            return
        rows = ["| fit | parameters | held-out RMS (mm) | in-sample RMS (mm) |", "|---|---:|---:|---:|"]
        used = fit_label(result or {})
        for r in cv.get("results", []):
            label = r.get("label") or r["subset"]
            shown = f"**{label}** (used)" if label == used else label
            rows.append(f"| {shown} | {r['n_parameters']} | {mm(r['held_out']['position_rms_m'])} | "
                        f"{mm(r['in_sample']['position_rms_m'])} |")
        flags = "".join(f"\n- {f}" for f in cv.get("overfitting", []))
        recommended = cv.get("recommended_label") or cv.get("recommended")
        self._cv.content = (f"**Cross-validation** ({cv['results'][0].get('folds')} folds over the calibration "
                            "poses: each predicted by a fit without it):\n\n"
                            + "\n".join(rows) + f"\n\nRecommended: **{recommended}** ({cv.get('reason')})."
                            + flags)
        strength = cv.get("recommended_prior_strength")
        prior = "none" if strength is None else f"{strength:g}"
        if recommended != used and cv.get("recommended") in SUBSETS and prior in PRIOR_LABELS:
            self._recommended = (str(cv["recommended"]), prior)
            self._use_recommended.label = f"Use the recommended fit ({recommended})"
            self._use_recommended.visible = True
