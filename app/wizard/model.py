"""The Model step: convention and parameter subset, and the identifiability check before measuring."""

from __future__ import annotations

from typing import Any

from viser import Icon

from app.analysis import identifiability_check, model_choice
from app.charts import figure
from app.status import StepStatus
from app.wizard._base import LazyPlotly, StepPanel
from app.wizard._choices import WordDropdown
from calib.errors import CalibrationError
from calib.identify import SUBSETS
from calib.models import CONVENTIONS
from calib.report._format import sig  # the report's display formatters
from calib.report._plots import spectrum_figure

CONVENTION_LABELS = {"auto": "Auto (CPC, else URDF)", "cpc": "CPC", "mcpc": "MCPC", "hayati": "Hayati (modified D-H)",
                     "dh": "D-H", "urdf": "URDF joint origins"}
#: Code -> word of the parameter subsets (calib.identify.SUBSETS, then the user's own list).
SUBSET_WORDS = {"base-tool": "Base and tool frames only", "offsets-lengths": "Joint offsets and link lengths",
                "complete": "Complete (every independent parameter)", "custom": "Custom list of names"}
assert set(SUBSET_WORDS) == {*SUBSETS, "custom"}, "calib.identify's subsets changed"
SUBSET_HINT = ("base and tool only is what any controller accepts; offsets and lengths add the joint offsets and "
               "link lengths; custom takes comma-separated parameter names")


def choice_lines(choice: dict[str, Any]) -> list[str]:
    """Markdown paragraphs naming the model identification will use and why (`ModelChoice.as_dict`):
    this convention's limitation first, then the reason and the frames the converter placed."""
    lines = [f"**{w}**" for w in choice.get("warnings", [])]
    if choice.get("reason"):
        lines.append(f"Model: {choice['reason']}.")
    if choice.get("frame_choices"):
        lines.append("Frames placed by the converter:\n" + "\n".join(f"- {c}" for c in choice["frame_choices"]))
    return lines


class ModelPanel(StepPanel):
    title = "Model"

    def build(self) -> None:
        gui = self._server.gui
        settings = self._session.settings("model")
        conventions = {c: CONVENTION_LABELS[c] for c in ["auto", *CONVENTIONS] if c in CONVENTION_LABELS}
        self._convention = WordDropdown.add(gui, "Convention", conventions, settings["convention"],
                                            hint="the kinematic model identified")
        subset = settings["subset"]
        preset = subset if subset in SUBSETS else "custom"
        self._subset = WordDropdown.add(gui, "Parameters", SUBSET_WORDS, preset, hint=SUBSET_HINT)
        self._custom = gui.add_text("Custom names", subset if preset == "custom" else "", visible=preset == "custom",
                                    hint="comma-separated, e.g. base.x, link2.lx, tool.lz")
        self._convention.on_update(self.guarded(self._changed))
        self._subset.on_update(self.guarded(self._changed))
        self._custom.on_update(self.guarded(self._changed))
        check = self.run_button("Check identifiability", icon=Icon.ZOOM_CHECK)
        check.on_click(self.guarded(self._check))
        self._report = gui.add_markdown("")
        self._plot = LazyPlotly(self._server, self._folder, aspect=1.6)

    def _changed(self, _: Any) -> None:
        custom = self._subset.code == "custom"
        self._custom.visible = custom
        subset = self._custom.value.strip() if custom else self._subset.code
        if custom and not subset:
            return
        self._session.update_settings("model", convention=self._convention.code, subset=subset)

    def _check(self, _: Any) -> None:
        settings = self._session.settings("model")
        cell = self._session.cell
        session = self._session

        def work(ctx: Any) -> dict[str, Any]:
            ctx.progress(0.1, "building the identification Jacobian", force=True)
            return identifiability_check(cell, settings["convention"], settings["subset"])

        def done(check: dict[str, Any]) -> str:
            session.set_identifiability(check)
            return f"identifiability checked: {check['summary']}"

        self.start_job("check", work, done, "the identifiability check")

    def update(self, topics: frozenset[str], status: StepStatus) -> None:
        if topics & {"settings.model", "cell", "init"}:
            settings = self._session.settings("model")
            self._convention.show(settings["convention"])
            self._subset.show(settings["subset"] if settings["subset"] in SUBSETS else "custom")
        if not topics & {"identifiability", "cell", "init", "settings.model"}:
            return
        check = self._session.identifiability
        if check is None:
            intro = ("The check samples the cell's configurations (candidates included; nothing needs to be "
                     "measured yet) and runs the SVD rank test of the identification Jacobian at the nominal robot.")
            try:
                choice = model_choice(self._session.cell, self._session.settings("model")["convention"])
            except CalibrationError as exc:
                self._report.content = f"**{exc}**\n\n{intro}"
            else:
                self._report.content = "\n\n".join([*choice_lines(choice), intro])
            self._plot.show(None)
            return
        held = [f"- `{n}`: {why}" for n, why in check["held_numerically"].items()]
        choice = check.get("model_choice") or {}
        reasons = set(check["held_numerically"].values())
        unobs = [f"- {u}" for u in check["unobservable"] if u not in reasons]
        rule = ", ".join(check["held_by_rule"]) or "none"
        lines = [
            *choice_lines(choice),
            f"**{check['convention'].upper()}**, subset *{check['subset']}*: bound 4N − 2P + 6 = **{check['bound']}** "
            f"(N = {check['n_joints']}, P = {check['n_prismatic']}).",
            f"SVD rank test on {check['configurations']} configurations: rank **{check['rank']}** of "
            f"**{check['n_free']}** identified parameters; cond {sig(check['cond'])}, O1 {sig(check['O1'])} "
            f"(unit column scaling). At least **{check['min_poses']}** poses are needed.",
            f"Held by the convention's rule ({len(check['held_by_rule'])}): {rule}.",
        ]
        if held:
            lines.append("**Not separately observable (held at nominal):**\n" + "\n".join(held))
        if unobs:
            lines.append("**Unobservable combinations:**\n" + "\n".join(unobs))
        lines += [f"*{note}*" for note in check.get("notes", []) if note not in choice.get("warnings", [])]
        self._report.content = "\n\n".join(lines)
        spec = spectrum_figure(check["singular_values"], scaling="unit", rank=check["rank"])
        self._plot.show(figure(spec, title="Singular values (unit column scaling)", height=220))
