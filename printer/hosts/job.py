"""A job handed to a print host: upload, start, follow, cancel — with ``PrintJob``'s events.

The host streams the file to the printer itself; fab asks it for the job's state every ``poll_s``
and turns the host's byte position into fab's line, layer and percent, from the same parsed file.
"""

from __future__ import annotations

import bisect
import queue
import threading
import time
from dataclasses import dataclass
from typing import Callable, Optional

from fab.errors import FabError
from printer import gcode
from printer.job import JobProgress, StateChanged
from printer.protocol import Temperatures

TERMINAL = ("done", "cancelled", "failed")


@dataclass(frozen=True)
class HostStatus:
    """What a host says of its printer and job. ``state``: idle, printing, paused, done,
    cancelled, failed (``message`` says why); ``file_position_bytes`` into the job's file."""

    state: str
    file_name: Optional[str] = None
    file_position_bytes: Optional[int] = None
    print_time_s: Optional[float] = None
    time_left_s: Optional[float] = None
    hotend_c: Optional[float] = None
    hotend_target_c: Optional[float] = None
    bed_c: Optional[float] = None
    bed_target_c: Optional[float] = None
    message: str = ""


class HostJob:
    """``client`` has submit(name, data) (upload and start), status(name) -> HostStatus and
    cancel(); each raises ``HostError`` with one line for the operator."""

    def __init__(self, client, name: str, data: bytes, on_event: Optional[Callable] = None, *,
                 poll_s: float = 0.5, start_timeout_s: float = 60.0):
        self.client = client
        self.name = name
        self.data = data
        self.job = gcode.read_job(data.decode("utf-8", "replace").splitlines(keepends=True))
        self._offsets = [jl.offset_bytes for jl in self.job.lines]
        self.on_event = on_event or (lambda event: None)
        self.poll_s = poll_s
        self.start_timeout_s = start_timeout_s
        self.state = "new"
        self.reason = ""
        self.acked_index = -1
        self.resume_layer = None
        self.temperatures = Temperatures(None, None, None, None)
        self._controls: queue.Queue = queue.Queue()
        self._finished = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.started_s: Optional[float] = None

    @property
    def total(self) -> int:
        return len(self.job.lines)

    @property
    def traffic(self):
        return self.client.http.traffic

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="host-job", daemon=True)
        self._thread.start()

    def cancel(self) -> None:
        self._controls.put("cancel")

    def emergency_stop(self) -> None:  # a host has no faster way than its own cancel
        self._controls.put("cancel")

    def wait(self, timeout_s: Optional[float] = None) -> str:
        self._finished.wait(timeout_s)
        return self.state

    @property
    def finished(self) -> bool:
        return self._finished.is_set()

    def _emit(self, event) -> None:
        try:
            self.on_event(event)
        except Exception:
            pass

    def _set_state(self, state: str, reason: str = "") -> None:
        self.state, self.reason = state, reason
        self._emit(StateChanged(state, reason))

    def _run(self) -> None:
        try:
            self._session()
        except FabError as err:
            self._set_state("failed", err.problem)
        except Exception as err:  # an internal fault: say what happened
            self._set_state("failed", f"internal error: {type(err).__name__}: {err}")
        finally:
            self._finished.set()

    def _session(self) -> None:
        self._set_state("connecting", f"uploading {self.name} ({len(self.data)} bytes)")
        self.client.submit(self.name, self.data)
        self.started_s = time.monotonic()
        self._set_state("printing")
        cancelling = False
        seen_printing = False
        while True:
            if not cancelling and self._cancel_requested():
                self.client.cancel()
                cancelling = True
                self._set_state("cancelling")
            st = self.client.status(self.name)
            self._follow(st)
            if st.state in ("printing", "paused"):
                seen_printing = True
                if st.state == "paused" and self.state == "printing":
                    self._set_state("paused", st.message or "paused on the host")
                elif st.state == "printing" and self.state == "paused":
                    self._set_state("printing")
            elif st.state == "done" or (st.state == "idle" and seen_printing and not cancelling
                                        and self.acked_index >= self.total - 1):
                self.acked_index = self.total - 1
                self._emit(self._progress(st))
                self._set_state("done", f"{self.total} lines in {time.monotonic() - self.started_s:.1f} s")
                return
            elif st.state == "failed":
                self._set_state("failed", st.message or "the host stopped the job")
                return
            elif st.state == "cancelled" or (st.state == "idle" and (seen_printing or cancelling)):
                self._set_state("cancelled", "cancelled through the host" if cancelling
                                else "the job was stopped on the host")
                return
            elif time.monotonic() - self.started_s > self.start_timeout_s:
                self._set_state("failed", f"the host did not start the job within {self.start_timeout_s:g} s")
                return
            time.sleep(self.poll_s)

    def _cancel_requested(self) -> bool:
        asked = False
        while True:
            try:
                asked = self._controls.get_nowait() == "cancel" or asked
            except queue.Empty:
                return asked

    def _follow(self, st: HostStatus) -> None:
        t = Temperatures(st.hotend_c, st.hotend_target_c, st.bed_c, st.bed_target_c)
        if t != self.temperatures and st.hotend_c is not None:
            self.temperatures = t
            self._emit(t)
        if st.file_position_bytes is not None and self.job.lines:
            i = bisect.bisect_right(self._offsets, st.file_position_bytes) - 1
            if i > self.acked_index:
                self.acked_index = min(i, self.total - 1)
                self._emit(self._progress(st))

    def _progress(self, st: HostStatus) -> JobProgress:
        """As ``PrintJob`` says it: percent by the file's own time estimates where it has them."""
        i = max(self.acked_index, 0)
        jl = self.job.lines[i]
        fraction = self.job.fraction_done(i)
        eta = st.time_left_s
        if eta is None and fraction > 0.005:
            elapsed = time.monotonic() - (self.started_s or time.monotonic())
            eta = elapsed * (1 - fraction) / fraction
        return JobProgress(i + 1, self.total, jl.layer, self.job.layer_count, 100.0 * fraction, eta)
