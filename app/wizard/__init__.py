"""The guided calibration wizard: one panel per step, in the order of the notes' section 5.

    Cell -> Camera -> Hand/eye -> Model -> Plan poses -> Measure -> Identify -> Verify -> Compensate ->
    Report and export

(app.steps.STEPS; code names a step by its title, app.steps.step_number gives its number).

:class:`Wizard` builds the header (the step list: one button per step, coloured by its status light, that
opens the step; the job line),
the step panels (only the current one is shown) and the View panel, and forwards every session
change to them. Everything is built on `server.gui`, so every connected browser sees the same wizard.
"""

from __future__ import annotations

import html
from typing import TYPE_CHECKING

from viser import Icon

from app.status import step_statuses
from app.steps import STEPS
from app.wizard._base import LEVEL_WORDS, LIGHT, Context, StepPanel, notify
from app.wizard.camera import CameraPanel
from app.wizard.cell import CellPanel
from app.wizard.compensate import CompensatePanel
from app.wizard.handeye import HandEyePanel
from app.wizard.identify import IdentifyPanel
from app.wizard.measure import MeasurePanel
from app.wizard.model import ModelPanel
from app.wizard.plan import PlanPanel
from app.wizard.report import ReportPanel
from app.wizard.verify import VerifyPanel
from app.wizard.view import ViewPanel

if TYPE_CHECKING:
    import viser

    from app.jobs import Outcome

PANELS: tuple[type[StepPanel], ...] = (CellPanel, CameraPanel, HandEyePanel, ModelPanel, PlanPanel, MeasurePanel,
                                       IdentifyPanel, VerifyPanel, CompensatePanel, ReportPanel)
assert tuple(p.title for p in PANELS) == STEPS
ALL_TOPICS = frozenset({"init", "cell", "cell-data", "step", "settings", "settings.model", "settings.plan",
                        "settings.identify", "settings.camera", "settings.handeye", "settings.compensate",
                        "identifiability", "selection", "measure", "camera", "handeye", "compensation",
                        "result", "accuracy-target", "job", "message", "cell-title", "workspace"})

#: The step list's icons: each light's meaning in a shape too; the current step has a chevron.
STEP_ICONS = {"green": Icon.CIRCLE_CHECK, "amber": Icon.ALERT_TRIANGLE, "red": Icon.CIRCLE_X,
              "grey": Icon.CIRCLE_MINUS}


#: The other steps' buttons are the light's colour this much mixed into white; the current step's is the full colour.
STEP_TINT = 0.35


def _rgb(hex_colour: str, amount: float = 1.0) -> tuple[int, int, int]:
    """"#rrggbb" as RGB, mixed `amount` into white (1: the colour itself)."""
    r, g, b = (round(255 - amount * (255 - int(hex_colour[i:i + 2], 16))) for i in (1, 3, 5))
    return r, g, b


class Wizard:
    """The header, the step panels and the View panel, following the session."""

    def __init__(self, server: viser.ViserServer, ctx: Context) -> None:
        self._server = server
        self._ctx = ctx
        session = ctx.session
        gui = server.gui
        self._title = gui.add_markdown("")
        # viser's HTML and markdown report no clicks: the step list is a column of buttons.
        self._steps = [gui.add_button(f"{k}. {name}") for k, name in enumerate(STEPS, start=1)]
        for k, button in enumerate(self._steps, start=1):
            button.on_click(lambda _, k=k: session.set_step(k))
        self._job = gui.add_html("", visible=False)
        self._cancel = gui.add_button("Cancel job", icon=Icon.PLAYER_STOP, color="red", visible=False)
        self._cancel.on_click(lambda _: self._cancel_job())
        self._statuses = step_statuses(session)
        self._panels = [cls(server, ctx) for cls in PANELS]
        self._view = ViewPanel(server, ctx)
        ctx.select_pose = self._view.select
        session.subscribe(self.refresh)
        ctx.jobs.on_finish(self._finished)
        self.refresh(ALL_TOPICS)

    def refresh(self, topics: frozenset[str]) -> None:
        session = self._ctx.session
        job = session.job
        running = job.running
        self._cancel.visible = running
        self._job.visible = bool(job.name) and (running or job.state in ("failed", "interrupted", "cancelled"))
        if self._job.visible:
            color = {"running": "#1c7ed6", "failed": "#e03131", "interrupted": "#e8890c"}.get(job.state, "#495057")
            pct = f" {100 * job.fraction:.0f} %" if running else ""
            self._job.content = (f'<div style="font-size:0.8rem;color:{color};margin:2px 0;overflow-wrap:anywhere">'
                                 f'Job <b>'
                                 f"{html.escape(job.name)}</b>: {html.escape(job.state)}{pct}: "
                                 f"{html.escape(job.message)}</div>")
        if topics == {"job-progress"}:  # progress ticks: only the current step's bars
            k = session.step
            self._panels[k - 1].update(topics, self._statuses[k])
            return
        self._statuses = statuses = step_statuses(session)
        step = session.step
        cell = session.cell
        self._title.content = f"**robocal** · {html.escape(cell.name)}"
        for k, button in enumerate(self._steps, start=1):
            message = session.message(k)  # a failure shows red here as on the step's own light
            failed = message is not None and message.level == "error"
            level, text = ("red", message.text) if failed and message is not None else \
                (statuses[k].level, statuses[k].text)
            button.color = _rgb(LIGHT[level][0], 1.0 if k == step else STEP_TINT)
            button.icon = Icon.CHEVRON_RIGHT if k == step else STEP_ICONS[level]
            button.hint = f"{'Problem' if failed else LEVEL_WORDS[level].capitalize()}: {text}"
        for k, panel in enumerate(self._panels, start=1):
            panel.visible = k == step
            panel.refresh(topics, statuses[k])
        self._view.refresh(topics)

    def _cancel_job(self) -> None:
        self._ctx.jobs.cancel()

    def _finished(self, outcome: Outcome) -> None:
        if outcome.name == "export" and outcome.state == "done":
            return  # the browser shows the received file itself
        level = {"done": "info", "cancelled": "warning", "failed": "error"}.get(outcome.state, "info")
        title = f"Step {outcome.step}: {STEPS[outcome.step - 1]}"
        notify(self._server, title, outcome.message, level=level)

