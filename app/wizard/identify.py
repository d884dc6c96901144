"""The Identify step: run calib.identify.calibrate_cell in a job (progress, cancel) with the chosen method
(or, on an image cell, one-stage robot and camera calibration from the image points: app.identify_choices),
then the method used and why, one-stage against two-stage and the refined camera, the convergence report,
the parameter tables (nominal, start, identified, change from nominal, std; held parameters by reason) and
the correlation warnings."""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

from viser import Icon

from app.analysis import identification_cell
from app.charts import figure
from app.exclusions import annotate
from app.handeye_step import saved_handeye, start_words
from app.identify_choices import (
    APPROACH_LABELS,
    METHOD_LABELS,
    REFINE_LABELS,
    camera_rows,
    is_one_stage,
    method_text,
    one_stage_comparison,
    run_one_stage,
)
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
        self._approach = WordDropdown.add(gui, "Approach", capitalized(APPROACH_LABELS), settings["approach"],
                                          hint="an image cell: measure its poses first (two-stage), or calibrate "
                                               "the robot and the camera together from the image points")
        self._refine = WordDropdown.add(gui, "Refine camera", capitalized(REFINE_LABELS), settings["refine_camera"],
                                        hint="which camera parameters the one-stage fit refines with the robot's")
        self._method = WordDropdown.add(gui, "Identification method", {c: c for c in METHOD_LABELS}, settings["method"],
                                        hint="how the robot's parameters are found (book chapters 5 and 6): "
                                             + "; ".join(METHOD_LABELS.values()))
        self._method_help = gui.add_markdown("")
        for dropdown in (self._data, self._loss, self._prior, self._approach, self._refine, self._method):
            dropdown.on_update(self.guarded(self._changed))
        self._start = gui.add_markdown("")
        run = self.run_button("Identify", icon=Icon.PLAYER_PLAY)
        run.on_click(self.guarded(self._run))
        self.job_controls("identify", "Cancel identification")
        self._method_used = gui.add_markdown("")
        self._one_stage = gui.add_html("")
        self._convergence = gui.add_markdown("")
        self._cost = LazyPlotly(self._server, self._folder, aspect=1.8)
        self._warnings = gui.add_markdown("")
        with gui.add_folder("Parameters", expand_by_default=True):
            self._table = gui.add_html("")

    def _changed(self, _: Any) -> None:
        self._session.update_settings("identify", data=self._data.code, loss=self._loss.code,
                                      prior=self._prior.code, method=self._method.code, approach=self._approach.code,
                                      refine_camera=self._refine.code)

    def _run(self, _: Any) -> None:
        start_identification(self)

    def update(self, topics: frozenset[str], status: StepStatus) -> None:
        if topics & {"settings.identify", "init", "cell"}:
            settings = self._session.settings("identify")
            for dropdown, key in ((self._data, "data"), (self._loss, "loss"), (self._prior, "prior"),
                                  (self._method, "method"), (self._approach, "approach"),
                                  (self._refine, "refine_camera")):
                dropdown.show(settings[key])
            images = self._session.cell.kind == "image"
            one_stage = is_one_stage(self._session.cell, settings)
            self._approach.handle.visible = images
            self._refine.handle.visible = one_stage
            # One-stage fits the image points: the pose fit's data, loss, prior and method do not apply.
            for dropdown in (self._data, self._loss, self._prior, self._method):
                dropdown.handle.visible = not one_stage
            self._method_help.visible = not one_stage
            self._start.visible = not one_stage  # one-stage starts from its own two-stage answer
            self._method_help.content = f"*{METHOD_LABELS[self._method.code]}.*"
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
            self._method_used.content = ""
            self._one_stage.content = ""
            self._warnings.content = ""
            self._table.content = ""
            self._cost.show(None)
            return
        self._method_used.content = method_text(result)
        self._one_stage.content = one_stage_html(result) if result.get("method") == "one-stage" else ""
        conv = result.get("convergence") or {}
        cal = result.get("calibration") or {}
        obs = result.get("observability") or {}
        loss = result.get("loss")  # a one-stage fit of image points has none to choose
        data = (result.get("data") or {}).get("label", f"{cal.get('n')} calibration poses")
        initial = result.get("initial_base_tool") or {}
        started = (f" BASE and TOOL started from the {initial.get('method')}." if initial.get("source") == "handeye"
                   else "")
        self._convergence.content = (
            f"**{str(result.get('model', '')).upper()}**, subset *{result.get('subset')}*, "
            f"{f'{LOSS_WORDS.get(str(loss), loss)}, ' if loss else ''}"
            f"from {data}.{started}\n\n"
            f"{'Converged' if result.get('converged') else 'Did not converge'} in **{result.get('iterations')}** "
            f"iterations: {str(conv.get('reason')).removeprefix('converged: ')}.\n\n"
            f"{calibration_rms_text(result)} Rank {obs.get('rank')} of {obs.get('n_parameters')}, "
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


def calibration_rms_text(result: dict[str, Any]) -> str:
    """The calibration rows' RMS before and after, in words: poses, and for one-stage the image points."""
    cal = result.get("calibration") or {}
    before = cal.get("before") or {}
    if result.get("method") == "one-stage":
        return (f"Calibration RMS: image points {sig(before.get('rms_px'))} → **{sig(cal.get('rms_px'))} px** "
                f"(nominal robot with the camera's mount fitted → identified); poses by PnP through the refined "
                f"camera **{mm(cal.get('position_rms_m'))} mm**, **{deg(cal.get('orientation_rms_rad'))}°**.")
    return (f"Calibration RMS: position {mm(before.get('position_rms_m'))} → **{mm(cal.get('position_rms_m'))} mm**, "
            f"orientation {deg(before.get('orientation_rms_rad'))} → **{deg(cal.get('orientation_rms_rad'))}°** "
            "(nominal with base and tool fitted → identified).")


def one_stage_html(result: dict[str, Any]) -> str:
    """One-stage against two-stage on the held-out views (pixel and pose RMS), and the refined camera with its
    std, as HTML tables for the panel."""
    cell = "padding:1px 4px;text-align:right;white-space:nowrap"
    table = "border-collapse:collapse;width:100%;margin:4px 0;font-variant-numeric:tabular-nums"
    parts = []
    rows = one_stage_comparison(result)
    if rows:
        n = (result.get("verification") or {}).get("n")
        body = "".join(f"<tr><td style='{cell};text-align:left'>{r['method']}</td><td style='{cell}'>"
                       f"{sig(r['rms_px'])}</td><td style='{cell}'>{mm(r['position_rms_m'])}</td>"
                       f"<td style='{cell}'>{deg(r['orientation_rms_rad'])}</td></tr>" for r in rows)
        parts.append(f"<p style='margin:0'><b>Held-out views ({n})</b>: one-stage against two-stage</p>"
                     f"<table class='robocal-one-stage' style='{table}'><thead><tr><th style='{cell};text-align:left'>"
                     f"RMS</th><th style='{cell}'>image, px</th><th style='{cell}'>position, mm</th>"
                     f"<th style='{cell}'>orientation, °</th></tr></thead><tbody>{body}</tbody></table>")
    else:
        parts.append("<p style='margin:0'>No verification views: one-stage is not compared with two-stage.</p>")
    cam = camera_rows(result)
    if cam:
        body = "".join(f"<tr><td style='{cell};text-align:left'>{c['name']}</td><td style='{cell}'>{c['prior']:.3f}"
                       f"</td><td style='{cell}'>{c['refined']:.3f}</td><td style='{cell}'>"
                       f"{'held' if c['std'] is None else format(c['std'], '.3f')}</td></tr>" for c in cam)
        parts.append(f"<p style='margin:4px 0 0 0'><b>Camera</b> (refined: "
                     f"{html.escape(str((result.get('camera') or {}).get('mode')))})</p>"
                     f"<table class='robocal-camera' style='{table}'><thead><tr><th style='{cell};text-align:left'>px"
                     f"</th><th style='{cell}'>prior</th><th style='{cell}'>refined</th><th style='{cell}'>std</th>"
                     f"</tr></thead><tbody>{body}</tbody></table>")
    return f"<div style='font-size:0.75rem;line-height:1.3'>{''.join(parts)}</div>"


def prior_strength(setting: str) -> float | None:
    """The prior strength of the Identify step's setting ("none", "3", ...)."""
    return None if setting == "none" else float(setting)


def start_identification(panel: StepPanel) -> None:
    """Identify with the session's settings (Model step's convention and subset, Identify step's data, loss,
    prior and method; on an image cell set to one-stage, the camera refinement) as a job of `panel`'s step."""
    session = panel._session
    model = session.settings("model")
    settings = session.settings("identify")
    if is_one_stage(session.cell, settings):
        _start_one_stage(panel, model, settings)
        return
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
                             cancel=ctx.cancel, handeye=handeye,
                             method=settings["method"])
        result = annotate(run_to_json(run, cell_path=cell_path), Path(cell_path))
        result["data"]["label"] = label
        return result

    panel.start_job("identify", work, lambda result: _recorded(session, result, label), "identification")


def _start_one_stage(panel: StepPanel, model: dict[str, Any], settings: dict[str, Any]) -> None:
    session = panel._session
    cell = session.cell
    label = f"the image points of {cell.split_counts()['calibration']} calibration views"

    def work(ctx: Any) -> dict[str, Any]:
        def progress(stage: str, iteration: int, cost: float) -> None:
            lo, width = STAGES.get(stage, (0.0, 0.6))
            ctx.progress(lo + width * min(iteration / 12.0, 1.0),
                         f"one-stage {stage} fit: iteration {iteration}, cost {cost:.4g}")

        ctx.progress(0.0, f"detecting the board and calibrating from {label}", force=True)
        result = run_one_stage(cell, convention=model["convention"], level=model["subset"],
                               refine_camera=settings["refine_camera"], progress=progress, cancel=ctx.cancel)
        result["data"]["label"] = label
        return result

    panel.start_job("identify", work, lambda result: _recorded(session, result, label), "one-stage calibration")


def _recorded(session: Any, result: dict[str, Any], label: str) -> str:
    """Record `result` (identification.json, what Verify and Report read) and say how it went."""
    session.set_result(result)
    ver = result.get("verification") or {}
    text = f"identified from {label}: converged in {result['iterations']} iterations"
    if ver.get("n"):
        text += (f"; verification RMS {mm(ver['before']['position_rms_m'])} mm before, "
                 f"{mm(ver['after']['position_rms_m'])} mm after")
    return text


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
