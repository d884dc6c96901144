"""The Hand/eye step: solve the camera mount of the open cell (book ch. 8 and 10; app.handeye_step does the work,
calib.handeye the solving), judge it, and save handeye.json into the cell for the Identify step.

It shows the degeneracy check in plain words, the answer (the two unknowns named by frame) with its std in mm and
degrees and its distance from the nominal mount, the per-pose residuals as a bar chart, the methods side by side
with their distance from the chosen answer and the flag when one disagrees beyond the noise, the rows left out and
why, and what more poses would give. The 3-D view draws the solved frames with their 3-sigma ellipsoids (layer
"Hand/eye solution"). A refusal (degenerate or inverted poses) is the step's failure: red, with the reason.
"""

from __future__ import annotations

import html
from typing import Any

import numpy as np
from viser import Icon

from app import handeye_step as he
from app.charts import figure
from app.status import StepStatus
from app.steps import step_ref
from app.wizard._base import LazyPlotly, StepPanel, notify
from app.wizard._choices import WordDropdown
from calib import se3
from calib.handeye import METHODS, transform_distance
from calib.handeye._solve import DISAGREE_SIGMA

METHOD_WORDS = {"refined": "Refined A X = Y B, weighted (default)", "all": "All methods side by side",
                "book-linear": "Book: quaternion linear (ch. 8)", "book-nonlinear": "Book: nonlinear one-stage (ch. 8)",
                "book-position": "Book: nonlinear, positions only (ch. 8)",
                "book-axyb": "Book: linear A X = Y B (ch. 10)", "tsai": "OpenCV: Tsai", "park": "OpenCV: Park",
                "horaud": "OpenCV: Horaud", "andreff": "OpenCV: Andreff", "daniilidis": "OpenCV: Daniilidis",
                "shah": "OpenCV: Shah (A X = Y B)", "li": "OpenCV: Li (A X = Y B)"}
assert set(METHOD_WORDS) == {*METHODS, "all"}, "calib.handeye's methods changed"

_CELL = "padding:1px 3px;text-align:right"
_HEAD = "padding:1px 3px;text-align:right;font-weight:600"
_TABLE = "border-collapse:collapse;width:100%;margin:4px 0;font-variant-numeric:tabular-nums"
_SMALL = "font-size:0.75rem;line-height:1.35;overflow-wrap:anywhere"


def _table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th style='{_HEAD}{';text-align:left' if k == 0 else ''}'>{h}</th>" for k, h in enumerate(header))
    body = "".join("<tr>" + "".join(f"<td style='{_CELL}{';text-align:left' if k == 0 else ''}'>{c}</td>"
                                    for k, c in enumerate(r)) + "</tr>" for r in rows)
    return (f"<table style='{_TABLE}'><thead><tr style='border-bottom:1px solid #ced4da'>{head}</tr></thead>"
            f"<tbody>{body}</tbody></table>")


def _triple(values: Any, scale: float, digits: int) -> str:
    return ", ".join(f"{scale * float(v):.{digits}f}" for v in values)


class HandEyePanel(StepPanel):
    title = "Hand/eye"

    def build(self) -> None:
        gui = self._server.gui
        settings = self._session.settings("handeye")
        self._intro = gui.add_markdown("")
        self._flange = WordDropdown.add(gui, "Flange poses", he.FLANGE_WORDS, settings["flange"],
                                        hint="the robot whose forward kinematics gives T_base_flange at each row")
        self._method = WordDropdown.add(gui, "Method", METHOD_WORDS, settings["method"],
                                        hint="as `robocal handeye --method`; the std always comes from the weighted "
                                             "refinement")
        self._flange.on_update(self.guarded(self._changed))
        self._method.on_update(self.guarded(self._changed))
        run = self.run_button("Solve the camera mount", icon=Icon.PLAYER_PLAY)
        run.on_click(self.guarded(self._run))
        self.job_controls("handeye", "Cancel hand/eye")
        self._check = gui.add_html("")
        self._answer = gui.add_html("")
        self._save = self.run_button("Save handeye.json into the cell", icon=Icon.DEVICE_FLOPPY,
                                     hint="the previous handeye.json is kept as handeye.previous-N.json")
        self._save.on_click(self.guarded(self._save_handeye))
        self._residuals = LazyPlotly(self._server, self._folder, aspect=1.8)
        with gui.add_folder("Methods side by side", expand_by_default=True):
            self._methods = gui.add_html("")
        with gui.add_folder("Rows left out, more poses", expand_by_default=True):
            self._more = gui.add_html("")

    def _changed(self, _: Any) -> None:
        self._session.update_settings("handeye", flange=self._flange.code, method=self._method.code)

    def _run(self, _: Any) -> None:
        session = self._session
        cell, result = session.cell, session.result
        flange, method = self._flange.code, self._method.code

        def work(ctx: Any) -> dict[str, Any]:
            return he.solve(cell, flange=flange, result=result, method=method, progress=ctx.progress,
                            cancelled=ctx.cancel.is_set)

        def done(doc: dict[str, Any]) -> str:
            session.set_handeye(doc)
            return (f"solved {doc['setup']} from {doc['n_poses']} poses ({doc['method']}); check it, then save "
                    "handeye.json")

        self.start_job("handeye", work, done, f"hand/eye ({METHOD_WORDS[method]})")

    def _save_handeye(self, event: Any) -> None:
        doc = self._session.save_handeye()
        saved = doc["saved"]
        kept = f" (the previous one kept as {saved['backup']})" if saved.get("backup") else ""
        self._session.clear_message(self.step)
        notify(self._server, f"Step {self.step}: {self.title}",
               f"saved {saved['file']} into the cell{kept}; {step_ref('Identify')} starts BASE and TOOL from it",
               client=getattr(event, "client", None))

    # ------------------------------------------------------------------------------------------
    # Showing.

    def update(self, topics: frozenset[str], status: StepStatus) -> None:
        session = self._session
        doc = session.handeye
        self._save.disabled = self._save.disabled or doc is None or bool(doc.get("saved"))
        if topics & {"settings.handeye", "init"}:
            settings = session.settings("handeye")
            self._flange.show(settings["flange"])
            self._method.show(settings["method"])
        if not topics & {"cell", "cell-data", "handeye", "result", "accuracy-target", "message", "init"}:
            return
        cell = session.cell
        source = ("each image's board pose by PnP with the cell's camera.json (" + step_ref("Camera") + " can "
                  "calibrate it)" if cell.kind == "image" else "the cell's measured camera poses")
        self._intro.content = (
            "Solves where the camera sits (A X = Y B, book ch. 8 and 10) from the flange poses and " + source
            + "; the setup follows the cell's mount (a hand camera is eye-in-hand, a fixed one eye-to-hand). "
            f"Saving writes handeye.json into the cell; {step_ref('Identify')} then starts BASE and TOOL from it.")
        message = session.message(self.step)
        failed = message is not None and message.level == "error"
        if doc is None:
            self._check.content = f"<p style='{_SMALL}'>No hand/eye solution yet.</p>"
            self._answer.content = self._methods.content = self._more.content = ""
            self._residuals.show(None)
            return
        self._check.content = _check_html(doc, failed)
        self._answer.content = _answer_html(doc, he.nominal_hand_frame(cell))
        self._residuals.show(figure(he.residual_figure(doc), title="Residual of each pose", height=230))
        self._methods.content = _methods_html(doc)
        self._more.content = _more_html(doc)


def _check_html(doc: dict[str, Any], failed: bool) -> str:
    """The degeneracy check in words (its status, warnings and the target-size test)."""
    d = doc["degeneracy"]
    parts = []
    if failed:
        parts.append("<b>The last solve failed</b> (the reason is above); below is the previous solution.")
    parts.append(f"<b>Poses:</b> {html.escape(str(d['status']).split(';')[0])}.")
    parts += [f"&bull; {html.escape(w)}" for w in d.get("warnings") or []]
    scale, std = d.get("camera_translation_scale"), d.get("camera_translation_scale_std")
    if scale is not None and std is not None:
        parts.append(f"Target size check: the camera's translations are {scale:.4f} ± {std:.4f} times what the robot's "
                     "motions make them (1 for the right board square or marker size).")
    if d.get("position_only_reason"):
        parts.append(f"The positions-only method cannot be used: {html.escape(d['position_only_reason'])}.")
    return "".join(f"<p style='{_SMALL};margin:2px 0'>{p}</p>" for p in parts)


def _answer_html(doc: dict[str, Any], nominal: Any) -> str:
    """The two unknowns, their std (1 sigma) and the hand-side one's distance from the nominal mount."""
    x_name, y_name = he.unknown_names(doc)
    rows = []
    for name in (x_name, y_name):
        T = np.asarray(doc[name], dtype=float)
        std = doc["uncertainty"][name]
        rows.append([f"<b>{name}</b>", f"({_triple(T[:3, 3], 1e3, 2)})",
                     f"({_triple(np.rad2deg(se3.rotation_log(T[:3, :3])), 1.0, 3)})"])
        rows.append(["&nbsp;&nbsp;std", f"({_triple(std['position_std_m'], 1e3, 3)})",
                     f"({_triple(np.rad2deg(std['orientation_std_rad']), 1.0, 4)})"])
    res, unc = doc["residuals"], doc["uncertainty"]
    lines = [f"<b>Answer</b> ({html.escape(doc['method'])}, {doc['n_poses']} poses, {doc['setup']}; flange poses from "
             f"the {html.escape(str((doc.get('source') or {}).get('flange_poses', 'robot model')))}):",
             _table(["", "t (mm)", "θu (deg)"], rows),
             f"Residuals: {1e3 * res['position_rms_m']:.3f} mm, {np.rad2deg(res['orientation_rms_rad']):.4f} deg RMS; "
             f"noise {html.escape(str(unc['noise_source']))}."]
    if nominal is not None:
        p, r = transform_distance(np.asarray(doc[x_name], dtype=float), nominal)
        lines.append(f"{x_name} is {1e3 * p:.2f} mm and {np.rad2deg(r):.3f} deg from the nominal one (cell.json "
                     "planning).")
    saved = doc.get("saved")
    lines.append(f"Saved as the cell's <b>{saved['file']}</b>." if saved else "<b>Not saved</b> into the cell yet.")
    return "".join(f"<div style='{_SMALL};margin:2px 0'>{x}</div>" for x in lines)


def _methods_html(doc: dict[str, Any]) -> str:
    """Every method's distance from the chosen answer, with the flag when it lies beyond the noise."""
    methods = doc.get("methods")
    if not methods:
        return (f"<p style='{_SMALL}'>Choose the method <i>{METHOD_WORDS['all']}</i> and solve again to compare "
                "every method (the book's and OpenCV's) with this answer.</p>")
    x_name, y_name = he.unknown_names(doc)
    rows = []
    for method, entry in methods.items():
        if "error" in entry:
            rows.append([html.escape(method), "no answer", "", html.escape(str(entry["error"]))[:80]])
            continue
        d = entry["distance"]
        sigma = f"{d['max_sigma']:.1f}"
        rows.append([html.escape(method) + (" (chosen)" if method == doc["method"] else ""),
                     f"{1e3 * d[x_name]['position_m']:.3f} / {np.rad2deg(d[x_name]['orientation_rad']):.4f}",
                     f"{1e3 * d[y_name]['position_m']:.3f} / {np.rad2deg(d[y_name]['orientation_rad']):.4f}",
                     f"<b style='color:#e03131'>{sigma} ✗</b>" if d["disagrees"] else sigma])
    off = he.disagreeing(doc)
    note = (f"<b style='color:#e03131'>✗</b> {len(off)} of {len(methods)} methods lie beyond the noise (more than "
            f"{DISAGREE_SIGMA:g} predicted std) from the chosen "
            "answer: the closed forms ignore the poses' covariances, so some distance is expected; a large one "
            "from every method points at bad poses." if off else "Every method agrees within the noise.")
    return (f"<div style='{_SMALL}'>Distance from the chosen answer (mm / deg; σ: the largest in predicted std):"
            f"{_table(['method', x_name, y_name, 'σ'], rows)}{note}</div>")


def _more_html(doc: dict[str, Any]) -> str:
    """The rows left out with the reason, and what more poses would give (calib.handeye.more_poses)."""
    parts = []
    left = (doc.get("source") or {}).get("left_out") or []
    parts.append("No row left out." if not left else "<b>Left out:</b> " + "; ".join(
        f"{html.escape(r['id'])}: {html.escape(r['reason'])}" for r in left) + ".")
    mp = doc.get("more_poses")
    if mp is not None:
        x_name, y_name = he.unknown_names(doc)
        n = mp["n_poses"]

        def words(label: str, s: dict[str, float]) -> list[str]:
            return [label, *(f"{1e3 * s[f'{name}.position_m']:.3f} mm, {np.rad2deg(s[f'{name}.orientation_rad']):.4f}°"
                             for name in (x_name, y_name))]

        wide = f"{np.rad2deg(mp['wider_spread_rad']):.0f}°"
        parts.append("<b>More poses:</b> the predicted std (norm over the axes) of each unknown:")
        parts.append(_table(["poses", x_name, y_name], [
            words(f"now ({n})", mp["now"]), words(f"{2 * n}, same spread", mp["twice_the_poses_same_spread"]),
            words(f"{n}, turned up to {wide}", mp["same_count_wider_spread"]),
            words(f"{2 * n}, turned up to {wide}", mp["twice_the_poses_wider_spread"])]))
    return "".join(f"<div style='{_SMALL};margin:2px 0'>{p}</div>" for p in parts)
