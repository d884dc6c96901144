"""The Identify step: run calib.identify.calibrate_cell in a job (progress, cancel), then the convergence
report, the parameter tables (nominal, start, identified, change from nominal, std; held parameters by
reason) and the correlation warnings."""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

from viser import Icon

from app.analysis import identification_cell
from app.charts import figure
from app.exclusions import annotate
from app.handeye_step import saved_handeye, start_words
from app.status import StepStatus
from app.wizard._base import LazyPlotly, StepPanel
from app.wizard._choices import WordDropdown, capitalized
from calib.identify import LOSSES, calibrate_cell, run_to_json
from calib.report._context import held_groups
from calib.report._format import deg, display_unit, in_unit, mm, sig  # the report's display formatters
from calib.report._plots import cost_figure

DATA_LABELS = {"auto": "selected poses if measured, else all", "selection": "selected poses only",
               "all": "all measured calibration rows"}
#: The prior on deviations from nominal (calib.identify.Prior): a multiple of the manufacturing tolerances.
PRIOR_LABELS = {"none": "no prior", "3": "3 x the tolerances", "1": "1 x the tolerances (1 mm, 0.1 deg)",
                "0.3": "0.3 x the tolerances (holds the model closest to nominal)"}
#: The least-squares losses of calib.identify in words.
LOSS_WORDS = {"linear": "Least squares (Levenberg-Marquardt)", "soft_l1": "Robust: soft L1", "huber": "Robust: Huber",
              "cauchy": "Robust: Cauchy"}
assert set(LOSS_WORDS) == set(LOSSES), "calib.identify's losses changed"
#: SI unit of a parameter -> (what it is, decimals shown in its display unit: 0.001 mm, 0.0001 deg).
PARAMETER_KINDS = {"m": ("length", 3), "rad": ("angle", 4), "1": ("direction component", 6)}
#: Solver stages of calibrate_cell, and the share of the progress bar each takes.
STAGES = {"before": (0.0, 0.15), "after": (0.15, 0.6)}


class IdentifyPanel(StepPanel):
    title = "Identify"

    def build(self) -> None:
        gui = self._server.gui
        settings = self._session.settings("identify")
        self._data = WordDropdown.add(gui, "Data", capitalized(DATA_LABELS), settings["data"],
                                      hint="the measured rows the fit uses")
        self._loss = WordDropdown.add(gui, "Loss", LOSS_WORDS, settings["loss"],
                                      hint="the robust losses (trust-region solver) weigh large residuals down")
        self._prior = WordDropdown.add(gui, "Prior", capitalized(PRIOR_LABELS), settings["prior"],
                                       hint="a prior on deviations from the nominal robot (a MAP fit)")
        self._data.on_update(self.guarded(self._changed))
        self._loss.on_update(self.guarded(self._changed))
        self._prior.on_update(self.guarded(self._changed))
        self._start = gui.add_markdown("")
        run = self.run_button("Identify", icon=Icon.PLAYER_PLAY)
        run.on_click(self.guarded(self._run))
        self.job_controls("identify", "Cancel identification")
        self._convergence = gui.add_markdown("")
        self._cost = LazyPlotly(self._server, self._folder, aspect=1.8)
        self._warnings = gui.add_markdown("")
        with gui.add_folder("Parameters", expand_by_default=True):
            self._table = gui.add_html("")

    def _changed(self, _: Any) -> None:
        self._session.update_settings("identify", data=self._data.code, loss=self._loss.code,
                                      prior=self._prior.code)

    def _run(self, _: Any) -> None:
        start_identification(self)

    def update(self, topics: frozenset[str], status: StepStatus) -> None:
        if topics & {"settings.identify", "init"}:
            settings = self._session.settings("identify")
            for dropdown, key in ((self._data, "data"), (self._loss, "loss"), (self._prior, "prior")):
                dropdown.show(settings[key])
        if topics & {"handeye", "cell", "init"}:
            handeye = saved_handeye(self._session.cell_dir) if self._session.cell.kind == "pose" else None
            self._start.content = ("BASE and TOOL start from a closed-form fit of the data." if handeye is None else
                                   f"BASE and TOOL start from {start_words(handeye)}, the cell's handeye.json.")
        if not topics & {"result", "cell", "init"}:
            return
        self._show_result()

    def _show_result(self) -> None:
        result = self._session.result
        if result is None:
            self._convergence.content = "No identification yet."
            self._warnings.content = ""
            self._table.content = ""
            self._cost.show(None)
            return
        conv = result.get("convergence") or {}
        cal = result.get("calibration") or {}
        before = cal.get("before") or {}
        obs = result.get("observability") or {}
        data = (result.get("data") or {}).get("label", f"{cal.get('n')} calibration poses")
        initial = result.get("initial_base_tool") or {}
        started = (f" BASE and TOOL started from the {initial.get('method')}." if initial.get("source") == "handeye"
                   else "")
        self._convergence.content = (
            f"**{str(result.get('model', '')).upper()}**, subset *{result.get('subset')}*, "
            f"{LOSS_WORDS.get(str(result.get('loss')), result.get('loss'))}, "
            f"from {data}.{started}\n\n"
            f"{'Converged' if result.get('converged') else 'Did not converge'} in **{result.get('iterations')}** "
            f"iterations: {str(conv.get('reason')).removeprefix('converged: ')}.\n\n"
            f"Calibration RMS: position {mm(before.get('position_rms_m'))} → **{mm(cal.get('position_rms_m'))} mm**, "
            f"orientation {deg(before.get('orientation_rms_rad'))} → **{deg(cal.get('orientation_rms_rad'))}°** "
            f"(nominal with base and tool fitted → identified). Rank {obs.get('rank')} of {obs.get('n_parameters')}, "
            f"cond {sig(obs.get('cond'))}.\n\n{noise_text(result)}")
        spec = cost_figure(conv.get("cost_history") or [])
        self._cost.show(figure(spec, title="Convergence: cost per iteration", height=190))
        notes = [f"- {w}" for w in result.get("warnings", [])]
        notes += [f"- outlier pose **{o['id']}**: chi² {o['chi2']:.1f} > {o['threshold']:.1f}; check it"
                  for o in result.get("outliers", [])]
        self._warnings.content = ("**Warnings**\n\n" + "\n".join(notes)) if notes else "No warnings."
        self._table.content = parameter_tables(result.get("parameters", []), result.get("held_parameters"))


def parameter_tables(parameters: list[dict[str, Any]], held: dict[str, str] | None) -> str:
    """The identified parameters as HTML tables sized for the panel, one per unit (the unit in the header,
    fixed decimals), then the held parameters grouped by their reason (run_to_json's `parameters` and
    `held_parameters`)."""
    cell = "padding:1px 2px;text-align:right;white-space:nowrap"
    header = "padding:1px 2px;text-align:right;vertical-align:bottom;font-weight:600"  # headers wrap
    parts = ["<p style='margin:0 0 4px 0'>Identified in the aligned measurement frame. <i>Start</i> is nominal "
             "with the base and tool fitted; <i>change from nominal</i> is identified − nominal; <i>std</i> is one "
             "standard deviation.</p>"]
    for unit, (kind, decimals) in PARAMETER_KINDS.items():
        rows = [p for p in parameters if p.get("free") and p.get("unit") == unit]
        if not rows:
            continue
        head = "".join(f"<th style='{header}'>{h}</th>" for h in
                       ("nominal", "start", "identified", "change from nominal", "std"))
        body = "".join(
            f"<tr><td style='{cell};text-align:left'>{html.escape(p['name'])}</td>"
            + "".join(f"<td style='{cell}'>{_fixed(p.get(k), unit, decimals)}</td>"
                      for k in ("nominal", "start", "identified", "delta", "std")) + "</tr>" for p in rows)
        parts.append(f"<table style='border-collapse:collapse;width:100%;margin:4px 0;"
                     f"font-variant-numeric:tabular-nums'><thead><tr style='border-bottom:1px solid #ced4da'>"
                     f"<th style='{header};text-align:left'>{kind}, "
                     f"{display_unit(unit) or 'unitless'}</th>{head}</tr></thead><tbody>{body}</tbody></table>")
    groups = held_groups(held or {p["name"]: p.get("held_because", "held") for p in parameters if not p.get("free")})
    if groups:
        parts.append(f"<p style='margin:6px 0 2px 0'><b>Held at their start value</b> "
                     f"({sum(len(g['names']) for g in groups)}; no std):</p><ul style='margin:0;padding-left:16px'>"
                     + "".join(f"<li>{html.escape(g['reason'])}: {html.escape(', '.join(g['names']))}</li>"
                               for g in groups) + "</ul>")
    return f"<div style='font-size:0.7rem;line-height:1.3'>{''.join(parts)}</div>"


def _fixed(value: Any, unit: str, decimals: int) -> str:
    """`value` in its display unit with `decimals` decimals; a value that rounds to zero shows as 0.000, not -0.000."""
    text = in_unit(value, unit, decimals)
    return text.removeprefix("-") if text.strip("-0.") == "" else text


def prior_strength(setting: str) -> float | None:
    """The prior strength of the Identify step's setting ("none", "3", ...)."""
    return None if setting == "none" else float(setting)


def start_identification(panel: StepPanel) -> None:
    """Identify with the session's settings (Model step's convention and subset, Identify step's data,
    loss and prior) as a job of `panel`'s step."""
    session = panel._session
    model = session.settings("model")
    settings = session.settings("identify")
    data_cell, label = identification_cell(session.cell, session.selection, settings["data"])
    cell_path = str(session.cell_dir)
    handeye = saved_handeye(session.cell_dir) if data_cell.kind == "pose" else None

    def work(ctx: Any) -> dict[str, Any]:
        def progress(stage: str, p: Any) -> None:
            if stage.startswith("cv:"):
                frac = 0.6 + 0.4 * p.iteration / max(p.max_iterations, 1)
                ctx.progress(frac, f"cross-validation of {stage[3:]}: fold {p.iteration} of {p.max_iterations}")
                return
            lo, width = STAGES.get(stage, (0.0, 0.6))
            ctx.progress(lo + width * min(p.iteration / 12.0, 1.0),
                         f"{stage} fit: iteration {p.iteration}, cost {p.cost:.4g}")

        ctx.progress(0.0, f"identifying from {label}", force=True)
        run = calibrate_cell(data_cell, convention=model["convention"], subset=model["subset"],
                             loss=settings["loss"], prior=prior_strength(settings["prior"]), progress=progress,
                             cancel=ctx.cancel, handeye=handeye)
        result = annotate(run_to_json(run, cell_path=cell_path), Path(cell_path))
        result["data"]["label"] = label
        return result

    def done(result: dict[str, Any]) -> str:
        session.set_result(result)
        ver = result.get("verification") or {}
        text = f"identified from {label}: converged in {result['iterations']} iterations"
        if ver.get("n"):
            text += (f"; verification RMS {mm(ver['before']['position_rms_m'])} mm before, "
                     f"{mm(ver['after']['position_rms_m'])} mm after")
        return text

    panel.start_job("identify", work, done, "identification")


def noise_text(result: dict[str, Any]) -> str:
    """The measurement noise the fit weighted by (declared and tested, or estimated) and the prior, in words."""
    noise = result.get("noise") or {}
    lines = []
    for c in noise.get("components", []):
        value = f"{mm(c['sigma'])} mm" if c["unit"] == "m" else f"{deg(c['sigma'])}°"
        if noise.get("source") == "declared":
            test = c.get("test") or {}
            factor = sig(test.get("variance_factor"))
            agree = "" if not test else (" (the residuals agree)" if test.get("passed") else
                                         f" (**the residuals disagree**: variance factor {factor})")
            lines.append(f"{c['name']} noise {value} declared{agree}")
        else:
            std = c.get("sigma_std")
            spread = "" if std is None else (f" ± {mm(std)} mm" if c["unit"] == "m" else f" ± {deg(std)}°")
            lines.append(f"{c['name']} noise {value}{spread} estimated from the residuals")
    prior = result.get("prior")
    lines.append("no prior" if not prior else f"prior: {prior['strength']:g} × the manufacturing tolerances")
    return "Noise: " + "; ".join(lines) + "."
