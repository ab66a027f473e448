"""What every step shares: a status line, a job line with progress, workers that can be cancelled."""

from __future__ import annotations

import functools
import logging
from typing import Callable

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.widgets import Input, Label, ProgressBar, Select, Switch
from textual.worker import Worker, WorkerState, get_current_worker

from fab.tui.errors import describe, on_screen
from fab.tui.jobs import Cancelled, worker_progress

log = logging.getLogger("fab.tui")
FIELDS = (Input, Select, Switch)  # where a key is the field's own and Esc only leaves it


def guarded(method):
    """A step's action or handler whose failure becomes the status line instead of ending the app."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except Exception as err:
            self.show_error(err)

    return wrapper


class JobLine(Horizontal):
    """The running job: its stage, a progress bar, and how to cancel it."""

    DEFAULT_CSS = """
    JobLine { height: 1; display: none; }
    JobLine.-busy { display: block; }
    JobLine #job-stage { width: 1fr; text-wrap: nowrap; text-overflow: ellipsis; }
    JobLine ProgressBar { width: auto; }
    JobLine ProgressBar Bar { width: 16; }
    """

    def compose(self) -> ComposeResult:
        yield Label("", id="job-stage")
        yield ProgressBar(total=None, show_eta=False, id="job-bar")

    def show(self, stage: str, fraction: float | None) -> None:
        self.add_class("-busy")
        self.query_one("#job-stage", Label).update(f"{stage} … (Esc cancels)")
        bar = self.query_one("#job-bar", ProgressBar)
        if fraction is None:
            bar.update(total=None)
        else:
            bar.update(total=100, progress=100 * min(max(fraction, 0.0), 1.0))

    def hide(self) -> None:
        self.remove_class("-busy")


class Step(Vertical):
    """A step's panel. Subclasses compose ``self.body()`` and get ``run_job`` and a status line."""

    DEFAULT_CSS = """
    Step { height: 1fr; }
    Step .step-body { height: 1fr; }
    Step #status { height: auto; max-height: 3; width: 1fr; padding: 0 1; }
    Step #status.-error { color: $text; background: $error 60%; }
    """

    # Esc leaves a field (text, dropdown, switch) and does nothing else there; elsewhere it cancels
    # the running job, and the footer shows "Esc Cancel" exactly when it would.
    BINDINGS = [Binding("escape", "leave_field", show=False), Binding("escape", "cancel_job", "Cancel")]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._latest: dict[str, Worker] = {}
        self._loud: set[str] = set()  # groups of the running jobs that the job line shows
        self.error_from: str | None = None

    def compose(self) -> ComposeResult:
        yield from self.body()
        yield JobLine()
        yield Label("", id="status")

    def body(self) -> ComposeResult:
        yield from ()

    # -- messages to the person -----------------------------------------------------------------
    def show_info(self, text: str) -> None:
        status = self.query_one("#status", Label)
        status.remove_class("-error")
        status.update(text)
        self.error_from = None

    def show_error(self, err: BaseException | str, *, source: str | None = None) -> None:
        """The error line; ``source`` names what it is about, so that it goes once that works
        (``clear_error(source)``)."""
        text = on_screen(err) if isinstance(err, str) else describe(err)
        status = self.query_one("#status", Label)
        status.add_class("-error")
        status.update(f"✖ {text}")
        self.error_from = source

    def clear_error(self, source: str) -> None:
        """The error about ``source`` is fixed: its line goes."""
        if self.error_from == source:
            self.show_info("")

    def field_errors(self) -> list[str]:
        """Why fields of this step hold no valid value (their typed text is committed first)."""
        from fab.tui.params import ParamPanel

        return [why for panel in self.query(ParamPanel) for why in panel.errors()]

    # -- long work ------------------------------------------------------------------------------
    def run_job(self, name: str, work: Callable, done: Callable | None = None, *, group: str | None = None,
                quiet: bool = False, failed: Callable | None = None) -> Worker:
        """Run ``work(progress)`` in a thread; ``done(result)`` on the UI thread when it returns.

        A newer job in the same group cancels the older one. Errors become the status line.
        """
        job_line = self.query_one(JobLine)

        def show(stage, fraction):
            if not quiet:
                job_line.show(stage, fraction)

        def body():
            me = get_current_worker()
            progress = worker_progress(self.app, show)
            try:
                result = work(progress)
            except Cancelled:
                self.app.call_from_thread(self._job_ended, me, name, None, "cancelled")
                return None
            except BaseException as err:  # shown as a line, logged in full
                self.app.call_from_thread(self._job_ended, me, name, failed, err)
                return None
            self.app.call_from_thread(self._job_ended, me, name, done, None, result)
            return result

        if not quiet:
            job_line.show(name, None)
        worker = self.run_worker(body, name=name, group=group or f"{self.id}-job", exclusive=True, thread=True,
                                 exit_on_error=False)
        self._latest[worker.group] = worker
        if not quiet:  # the footer's "esc Cancel" is for the jobs the job line shows
            self._loud.add(worker.group)
            self.refresh_bindings()
        return worker

    def _job_ended(self, worker, name, done, failure, result=None) -> None:
        if self._latest.get(worker.group) is not worker:
            return  # a newer job of the same kind replaced this one: its result is stale
        del self._latest[worker.group]
        if worker.group in self._loud:
            self._loud.discard(worker.group)
            self.refresh_bindings()
        if not self._latest:
            self.query_one(JobLine).hide()
        if failure == "cancelled" or worker.is_cancelled:
            self.show_info(f"{name}: cancelled")
            return
        if failure is not None:
            self.show_error(failure, source=worker.group)
            if done is not None:  # the job's own clean-up after a failure
                done(failure)
            return
        self.clear_error(worker.group)
        if done is not None:
            try:
                done(result)
            except Exception as err:
                self.show_error(err)

    def busy(self) -> bool:
        return bool(self._latest)

    def in_field(self) -> bool:
        return isinstance(self.app.focused, FIELDS)

    def check_action(self, action: str, parameters) -> bool | None:
        if action == "leave_field":
            return self.in_field()
        if action == "cancel_job":
            return bool(self._loud) and not self.in_field()
        return True

    def action_leave_field(self) -> None:
        """Esc in a field: out of it (a typed value is taken, as on Enter), so the step's keys work."""
        self.focus_home()

    def action_cancel_job(self) -> None:
        running = list(self._latest.values())
        for worker in running:
            worker.cancel()
        self._latest.clear()
        self._loud.clear()
        self.refresh_bindings()
        self.query_one(JobLine).hide()
        if running:
            self.show_info("cancelled")

    def debounce(self, delay_s: float, callback) -> None:
        """Call ``callback`` once typing has paused for ``delay_s`` (a newer call replaces this one)."""
        self.flush_debounce()

        def fire():
            self._debounced = None
            callback()

        self._debounced = self.set_timer(delay_s, fire)

    def flush_debounce(self) -> bool:
        """Drop a pending debounced call; True if there was one."""
        timer, self._debounced = getattr(self, "_debounced", None), None
        if timer is None:
            return False
        timer.stop()
        return True

    HOME = None  # selector of the widget that takes the focus when the person arrives here

    def focus_home(self) -> None:
        targets = self.query(self.HOME) if self.HOME else []
        target = targets.first() if targets else None
        if target is None:
            from textual.widgets import Input

            focusable = [w for w in self.query("*") if w.focusable and not isinstance(w, Input)]
            target = focusable[0] if focusable else None
        if target is not None:
            target.focus()

    def action_edit(self) -> None:
        from textual.widgets import Input

        fields = [w for w in self.query(Input) if w.focusable]
        if fields:
            fields[0].focus()

    # -- the way on -----------------------------------------------------------------------------
    def entered(self) -> None:
        """Called when the person arrives at this step."""

    def leave(self, go_on: Callable[[], None]) -> None:
        """Finish what this step owes the next one, then call ``go_on`` (default: at once)."""
        go_on()
