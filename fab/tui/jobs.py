"""Long work in thread workers: progress into the UI, cancel out of it."""

from __future__ import annotations

import time
from typing import Callable, Optional

from textual.worker import get_current_worker


class Cancelled(Exception):
    """Raised inside a worker's progress callback once the person cancelled the job."""


def worker_progress(app, show: Callable[[str, Optional[float]], None], min_interval_s: float = 0.05):
    """A ``fab.progress.Progress`` for the current thread worker.

    Forwards events to ``show`` on the UI thread (a new stage always, fractions at most every
    ``min_interval_s``) and turns a cancelled worker into ``Cancelled`` at the next event, so every
    pipeline function that reports progress can be stopped.
    """
    worker = get_current_worker()
    last = {"stage": None, "t": 0.0}

    def progress(stage: str, fraction: Optional[float] = None) -> None:
        if worker.is_cancelled:
            raise Cancelled(stage)
        now = time.monotonic()
        if stage != last["stage"] or fraction is None or fraction >= 1.0 or now - last["t"] >= min_interval_s:
            last["stage"], last["t"] = stage, now
            app.call_from_thread(show, stage, fraction)

    return progress

