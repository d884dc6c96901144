"""Long jobs (selection, identification, acquisition, reports) off the UI thread.

Each job runs in a worker thread of its own; viser's callbacks only start it and return, so the view
never freezes. A job reports progress through :meth:`JobContext.progress` (throttled into the
session, which every client sees) and stops when its `cancel` event is set: calib's long functions take
that event (`calibrate_cell(cancel=...)`, the selection searches). One job runs at a time: the session
has one cell and one set of results, and a second job would race the first for them.

Outcomes: a :class:`calib.errors.CalibrationError` (bad input, a failed fit, a cancellation) becomes a
plain message in the step's panel and a notification; any other exception is logged with its
traceback on the server and shown as "internal error" in words. The session keeps working either way.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from app.state import JobStatus, Session, now_iso
from calib.errors import CalibrationError
from calib.identify import Cancelled

log = logging.getLogger(__name__)

#: Progress ticks reach the session (and so every browser) at most this often, s.
PROGRESS_INTERVAL_S = 0.1


class JobBusy(RuntimeError):
    """Another job is running; the message names it."""


@dataclass
class JobContext:
    """Handed to a job's work function."""

    name: str
    cancel: threading.Event
    _runner: JobRunner = field(repr=False)
    _last: float = 0.0
    outcome: Outcome | None = None  # set when the job has ended

    def progress(self, fraction: float, message: str = "", *, force: bool = False) -> None:
        """Report progress in [0, 1] with a message; cheap to call often (throttled)."""
        now = time.monotonic()
        if not force and now - self._last < PROGRESS_INTERVAL_S:
            return
        self._last = now
        self._runner._progress(self, min(max(float(fraction), 0.0), 1.0), message)

    def check(self) -> None:
        """Raise Cancelled when the user pressed Cancel."""
        if self.cancel.is_set():
            raise Cancelled(f"{self.name} cancelled")


@dataclass(frozen=True)
class Outcome:
    """How a job ended: state "done", "failed" or "cancelled", and the message shown."""

    name: str
    state: str
    message: str
    step: int


class JobRunner:
    """Starts jobs in worker threads and keeps the session's job status."""

    def __init__(self, session: Session) -> None:
        self._session = session
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._context: JobContext | None = None
        self._active = False
        self._listeners: list[Callable[[Outcome], None]] = []

    def on_finish(self, listener: Callable[[Outcome], None]) -> None:
        """Call `listener(outcome)` when a job ends (for notifications)."""
        self._listeners.append(listener)

    @property
    def busy(self) -> bool:
        with self._lock:
            return self._active

    def start(self, name: str, work: Callable[[JobContext], Any], *, step: int,
              on_done: Callable[[Any], str] | None = None, label: str | None = None,
              report_failure: bool = True) -> JobContext:
        """Run `work(ctx)` in a new thread; then `on_done(result)` (in that thread) returns the message.

        Args:
            name: the job's name ("select", "identify", ...).
            work: the long computation; it should call ctx.progress and pass ctx.cancel to calib.
            step: the wizard step the job belongs to (its panel shows the outcome).
            on_done: stores the result in the session; returns the success message.
            label: the job in words, for messages ("configuration selection").
            report_failure: False when the caller reports a failure itself (an HTTP API call answers it): a
                failed or cancelled job then leaves the session's job status and step message as they were
                and the listeners do not hear of it, so no browser keeps another client's failure. Read
                it from the returned context's `outcome` once the job has ended.

        Raises:
            JobBusy: another job is running.
        """
        label = label or name
        with self._lock:  # never held while the session notifies (observers ask `busy`)
            if self._active:
                assert self._context is not None
                raise JobBusy(f"'{self._context.name}' is still running; wait for it or cancel it first")
            ctx = JobContext(name, threading.Event(), self)
            self._context = ctx
            self._active = True
            previous = None if report_failure else self._session.job
            thread = self._thread = threading.Thread(target=self._run, args=(ctx, work, step, on_done, label,
                                                                             previous),
                                                     name=f"robocal-job-{name}", daemon=True)
        self._session.set_job(JobStatus(name, "running", 0.0, f"{label}: starting", now_iso(), ""))
        thread.start()
        return ctx

    def cancel(self) -> bool:
        """Ask the running job to stop; False when nothing runs."""
        with self._lock:
            if self._context is None or not self._active:
                return False
            self._context.cancel.set()
            return True

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the running job to end (tests, shutdown); True when none is left running."""
        with self._lock:
            thread = self._thread
        if thread is None:
            return True
        thread.join(timeout)
        return not thread.is_alive()

    # ------------------------------------------------------------------------------------------

    def _progress(self, ctx: JobContext, fraction: float, message: str) -> None:
        job = self._session.job
        if job.name != ctx.name or not job.running:
            return
        job.fraction, job.message = fraction, message or job.message
        self._session.set_job(job, persist=False)

    def _run(self, ctx: JobContext, work: Callable[[JobContext], Any], step: int,
             on_done: Callable[[Any], str] | None, label: str, previous: JobStatus | None) -> None:
        try:
            # A job that returns is applied even when cancel was pressed: the searches answer a cancel with
            # the best set found so far, and a job that should stop raises Cancelled itself.
            result = work(ctx)
            message = on_done(result) if on_done is not None else f"{label} finished"
            state, level = "done", "info"
        except Cancelled:
            state, level, message = "cancelled", "warning", f"{label} was cancelled; nothing was changed"
        except CalibrationError as exc:
            state, level, message = "failed", "error", f"{label} failed: {exc}"
        except Exception as exc:  # a bug: keep the session alive, say so in words, log the traceback
            log.exception("job %s failed", ctx.name)
            state, level = "failed", "error"
            message = (f"{label} failed with an internal error ({type(exc).__name__}: {exc}); the session is "
                       "unchanged. Please report this with the server log.")
        outcome = ctx.outcome = Outcome(ctx.name, state, message, step)
        if previous is not None and state != "done":  # the caller reports it: the session stays as it was
            job, reported = previous, False
        else:
            job, reported = self._session.job, True
            job.state, job.message, job.finished = state, message, now_iso()
            if state == "done":
                job.fraction = 1.0
        self._session.set_job(job)
        # Free the slot only once the outcome is recorded: a job started sooner would have its status
        # overwritten by this one's.
        with self._lock:
            self._active = False
        if not reported:
            log.info("%s (reported to the caller)", message)
            return
        self._session.set_message(step, level, message)  # its notification sees the runner free
        for listener in list(self._listeners):
            try:
                listener(outcome)
            except Exception:
                log.exception("job listener failed")
