"""What every wizard step panel shares: its folder, the status light, the message, guarded callbacks.

A panel takes `(server, ctx)`, builds its widgets inside its own folder in `build()`, keeps the handles
private, and updates them in `update(topics, status)` when the session changes. Callbacks stay thin:
read the handles, call a calib/app function (long ones through `ctx.jobs`), and let the session tell
every panel what changed. A callback never raises into viser: :meth:`StepPanel.guarded` turns a
:class:`calib.errors.CalibrationError` into the step's message and a notification, and anything else
into an "internal error" message (with the traceback in the server log only).
"""

from __future__ import annotations

import html
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from viser import Icon

from app.jobs import JobBusy, JobContext, JobRunner
from app.status import StepStatus
from app.steps import step_number
from calib.errors import CalibrationError

if TYPE_CHECKING:
    import viser

    from app.scene import SceneView
    from app.state import Session

log = logging.getLogger(__name__)

LIGHT = {"green": ("#2f9e44", "#ebfbee"), "amber": ("#e8890c", "#fff4e6"), "red": ("#e03131", "#fff5f5"),
         "grey": ("#adb5bd", "#f1f3f5")}
LEVEL_WORDS = {"green": "good", "amber": "attention", "red": "cannot run yet", "grey": "not needed"}


def light_html(level: str, text: str, heading: str | None = None) -> str:
    """A coloured status light with its text (plain words), as HTML for viser's add_html.

    `heading` replaces the level's word ("Problem" for a failure). Long words (paths) wrap inside the panel.
    """
    dot, background = LIGHT.get(level, ("#868e96", "#f1f3f5"))
    heading = heading or LEVEL_WORDS.get(level, level).capitalize()
    return (f'<div class="robocal-status robocal-{level}" style="display:flex;gap:8px;align-items:flex-start;'
            f'padding:6px 8px;margin:2px 0 6px 0;border-radius:6px;background:{background};font-size:0.82rem;'
            f'line-height:1.35;color:#212529"><span style="flex:none;width:12px;height:12px;border-radius:50%;'
            f'margin-top:2px;background:{dot}" title="{LEVEL_WORDS.get(level, level)}"></span>'
            f'<span style="min-width:0;overflow-wrap:anywhere"><b>{html.escape(heading)}.</b> '
            f'{html.escape(text)}</span></div>')


def notify(server: viser.ViserServer, title: str, body: str, *, level: str = "info",
           client: viser.ClientHandle | None = None) -> None:
    """A notification for one client, or for every connected client (the session is shared)."""
    color: Literal["red", "yellow", "blue"] = "red" if level == "error" else "yellow" if level == "warning" else "blue"
    clients = [client] if client is not None else list(server.get_clients().values())
    for c in clients:
        try:
            c.add_notification(title, body, auto_close_seconds=None if level == "error" else 4.0, color=color)
        except Exception:  # a client that just disconnected
            log.debug("notification to a client failed", exc_info=True)


@dataclass
class Context:
    """What the panels share: the session, the job runner and the 3-D scene."""

    session: Session
    jobs: JobRunner
    scene: SceneView
    api_url: str = ""  # http://host:port of the HTTP API
    api_query: str = ""  # "?token=..." when a token is required
    scene_html: Callable[[], str] | None = None
    select_pose: Callable[[int], None] = lambda row: None  # drives the robot there (set by the wizard)


class StepPanel:
    """Base class of the wizard's step panels (one per step, in the notes' order)."""

    title: ClassVar[str]  # one of app.steps.STEPS
    step: ClassVar[int]  # its number, from the title (the numbering changes when a step is added)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.step = step_number(cls.title)

    def __init__(self, server: viser.ViserServer, ctx: Context) -> None:
        self._server = server
        self._ctx = ctx
        self._session = ctx.session
        self._run_buttons: list[Any] = []
        self._job_controls: tuple[str, Any, Any] | None = None  # (job name, cancel button, progress bar)
        self._folder = server.gui.add_folder(f"{self.step}. {self.title}", visible=False)
        with self._folder:
            self._light = server.gui.add_html(light_html("amber", "..."))
            self._message = server.gui.add_html("", visible=False)
            self.build()

    # To be provided by each step.
    def build(self) -> None:
        raise NotImplementedError

    def update(self, topics: frozenset[str], status: StepStatus) -> None:
        """Bring the widgets up to date with the session (topics name what changed)."""

    # ------------------------------------------------------------------------------------------

    @property
    def visible(self) -> bool:
        return self._folder.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self._folder.visible = value

    def refresh(self, topics: frozenset[str], status: StepStatus) -> None:
        msg = self._session.message(self.step)
        error = msg if msg is not None and msg.level == "error" else None
        note = msg if msg is not None and msg.level == "warning" else None
        # A failure is the step's only word until the step runs again (the light beside it must not stay
        # green); successes are notifications; a note goes below the light.
        self._light.content = (light_html("red", error.text, heading="Problem") if error is not None
                               else light_html(status.level, status.text))
        self._message.visible = note is not None
        if note is not None:
            self._message.content = (f'<div style="font-size:0.82rem;line-height:1.35;overflow-wrap:anywhere;'
                                     f'padding:0 8px 6px 8px"><b>Note:</b> {html.escape(note.text)}</div>')
        busy = self._ctx.jobs.busy
        for button in self._run_buttons:
            button.disabled = busy or not status.can_run
        if self._job_controls is not None:
            name, cancel, bar = self._job_controls
            job = self._session.job
            cancel.visible = bar.visible = running = job.running and job.name == name
            if running:
                bar.value = round(100 * job.fraction, 1)
        self.update(topics, status)

    def run_button(self, label: str, **kwargs: Any) -> Any:
        """A button that runs the step: disabled while its inputs are missing or a job runs."""
        button = self._server.gui.add_button(label, **kwargs)
        self._run_buttons.append(button)
        return button

    def job_controls(self, job: str, cancel_label: str) -> None:
        """A cancel button and a progress bar, shown while the step's job `job` runs."""
        gui = self._server.gui
        cancel = gui.add_button(cancel_label, icon=Icon.PLAYER_STOP, color="red", visible=False)
        cancel.on_click(self.guarded(self._cancel_job))
        self._job_controls = (job, cancel, gui.add_progress_bar(0.0, visible=False, animated=True))

    def _cancel_job(self, _: Any) -> None:
        self._ctx.jobs.cancel()

    def guarded(self, fn: Callable[[Any], None]) -> Callable[[Any], None]:
        """`fn` as a viser callback that reports failures in words and never raises."""

        def callback(event: Any) -> None:
            client = getattr(event, "client", None)
            try:
                fn(event)
            except (CalibrationError, JobBusy) as exc:
                self._session.set_message(self.step, "error", str(exc))
                notify(self._server, f"Step {self.step}: {self.title}", str(exc), level="error", client=client)
            except Exception as exc:
                log.exception("step %d callback failed", self.step)
                text = (f"internal error ({type(exc).__name__}: {exc}); the session is unchanged. Please report "
                        "this with the server log.")
                self._session.set_message(self.step, "error", text)
                notify(self._server, f"Step {self.step}: {self.title}", text, level="error", client=client)

        return callback

    def start_job(self, name: str, work: Callable[[JobContext], Any], on_done: Callable[[Any], str],
                  label: str) -> JobContext:
        """Run `work` as a job of this step (see JobRunner.start); clears the step's old message."""
        self._session.clear_message(self.step)
        return self._ctx.jobs.start(name, work, step=self.step, on_done=on_done, label=label)


class LazyPlotly:
    """A plotly chart in a panel, created only when it first has a figure: plotly.js (3 MB) then reaches the
    browsers only once a step has something to plot, which keeps the first page load light.

    Build it inside the panel's folder (it keeps that folder and its place in the order).
    """

    def __init__(self, server: viser.ViserServer, container: Any, *, aspect: float) -> None:
        self._server = server
        self._container = container
        self._aspect = aspect
        self._place = server.gui.add_markdown("", visible=False)  # holds the chart's place in the panel
        self._handle: Any = None

    def show(self, fig: Any | None) -> None:
        """Draw `fig` (a plotly Figure), or hide the chart when None."""
        if fig is None:
            if self._handle is not None:
                self._handle.visible = False
            return
        if self._handle is None:
            with self._container:
                self._handle = self._server.gui.add_plotly(fig, aspect=self._aspect, order=self._place.order)
        else:
            self._handle.figure = fig
            self._handle.visible = True
