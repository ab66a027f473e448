"""Stream a G-code job to a Marlin printer over pyserial: the thin loop around ``printer.job``.

    job = PrintJob("/dev/ttyACM0", profiles.load_printer("ultimaker2"), open("relief.gcode"),
                   on_event=print, log_file=open("session.log", "w", buffering=1))
    job.start()              # returns at once; a worker thread owns the port
    job.pause(park=True)     # stop feeding; park: retract, lift, move clear
    job.resume()             # back to the parked-from position, modes and feed rate
    job.cancel()             # heaters off, lift, motors off
    job.emergency_stop()     # M112 written at once (UM2: no M112 — the board is reset through DTR)
    job.send_manual("M105")  # a line of the operator's, in order with the job
    job.resume_from(layer=12, port=None)  # after "reset"/"disconnected": re-home XY, heat, go on
    job.wait(timeout_s)      # the final state ("done", "cancelled", "reset", "halted", ...)

``port`` is anything ``serial.serial_for_url`` opens (a device path, a pty path, ``socket://``,
``rfc2217://``). All methods are safe to call from any thread (the TUI calls them from its own);
``on_event`` is called from the worker thread with one of:

- ``JobProgress(line, total, layer, layer_count, percent, eta_s)`` — acknowledged job lines;
- ``Temperatures(hotend_c, hotend_target_c, bed_c, bed_target_c)`` (polled with M105);
- ``PrinterMessage(text)`` — what the printer said that is not protocol (echo:, errors, ...);
- ``StateChanged(state, reason, resume_line, resume_layer)`` — states: connecting, printing,
  pausing, paused (the head has stopped, parked if asked), cancelling, cancelled, done (the last
  move has been made: the job ends with M400), stopping/stopped (emergency stop: M112 repeated for
  up to 2 s until the printer says it halted), halted (the printer stopped itself: kill, heater
  fault; first "halting": heaters off and the head lifted if the printer still answers, and the
  reason says whether it did), reset (the printer rebooted: ``reason`` says "printer reset — offer
  resume at line L, layer N", both counted from 1), disconnected, failed (no reply, or one line
  rejected again and again: gave up; first "failing", as "halting"). ``resume_line``/``resume_layer``
  are set for reset, disconnected, halted and failed (not after a heater fault: a hardware fault):
  the oldest line the printer may have acknowledged without executing (its command slots + planner
  blocks), within its layer.

The session's traffic (``t_s direction text``: ``->`` every line sent, ``<-`` every line received,
``··`` what the host made of them: resends, timeouts) goes to ``log_file`` as it happens, flushed
at least once a second, and its last ``TAIL_LINES`` stay in ``job.traffic`` (``(t_s, direction,
text)``) for a terminal view. ``job.protocol.stats`` counts resends and timeouts. Nothing here
checks the file: run ``printer.preflight.check`` first. The job itself — states, transitions,
what is queued when — is ``printer.job.JobControl``, without I/O.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections import deque
from typing import Callable, Iterable, Optional, TextIO

import serial

from printer.job import TERMINAL, Cancel, EmergencyStop, JobControl, Manual, Pause, Resume, TrafficLine
# the events on_event gets, for callers that import them from here
from printer.job import JobProgress, PrinterMessage, StateChanged  # noqa: F401
from printer.protocol import Temperatures  # noqa: F401

TAIL_LINES = 20_000
LOG_FLUSH_S = 1.0


class TrafficLog:
    """The session's traffic: each line to ``file`` as it happens (flushed at least every
    ``LOG_FLUSH_S``), the last ``TAIL_LINES`` in ``tail``. Callable from any thread."""

    def __init__(self, file: Optional[TextIO]):
        self.file = file
        self.tail: deque = deque(maxlen=TAIL_LINES)
        self._flushed_s = 0.0
        self._lock = threading.Lock()  # the emergency stop logs its M112 from the caller's thread

    def __call__(self, direction: str, text: str) -> None:
        with self._lock:
            now = time.monotonic()
            self.tail.append((now, direction, text))
            if self.file is not None:
                self.file.write(f"{now:.4f} {direction} {text}\n")
                if now - self._flushed_s >= LOG_FLUSH_S:
                    self._flushed_s = now
                    self.file.flush()

    def close(self) -> None:
        if self.file is not None:
            self.file.flush()


def _from_control(name: str):
    return property(lambda self: getattr(self.control, name), doc=f"``JobControl.{name}``")


class PrintJob:
    """See the module docstring; the keyword arguments are ``JobControl``'s. ``control``: another
    machine with JobControl's inputs and its ``TERMINAL`` states to run instead (the TUI's console)."""

    def __init__(self, port: str, profile, gcode_lines: Iterable[str], on_event: Optional[Callable] = None,
                 *, log_file: Optional[TextIO] = None, control=None, **control_options):
        self.port = port
        self.control = control if control is not None else JobControl(gcode_lines, profile, **control_options)
        self._terminal = getattr(self.control, "TERMINAL", TERMINAL)
        self.on_event = on_event or (lambda event: None)
        self._log = TrafficLog(log_file)
        self.traffic = self._log.tail
        self.finished_s: Optional[float] = None
        self._controls: queue.Queue = queue.Queue()
        self._thread: Optional[threading.Thread] = None
        self._serial = None
        self._write_lock = threading.Lock()
        self._finished = threading.Event()

    job, profile, protocol, state, reason, resume_line, resume_layer, acked_index, temperatures, started_s, total = (
        _from_control(name) for name in ("file", "profile", "protocol", "state", "reason", "resume_line",
                                         "resume_layer", "acked_index", "temperatures", "started_s", "total"))

    # -- the API (any thread) -----------------------------------------------------------------------

    def start(self, from_line: int = 0) -> None:
        """Open the port (the printer resets), wait for ``start``, stream from ``from_line``."""
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("the job is running already")
        self._finished.clear()
        self._thread = threading.Thread(target=self._run, args=(from_line,), name="print-job", daemon=True)
        self._thread.start()

    def pause(self, park: bool = True) -> None:
        self._controls.put(Pause(park))

    def resume(self) -> None:
        self._controls.put(Resume())

    def cancel(self) -> None:
        self._controls.put(Cancel())

    def send_manual(self, line: str) -> None:
        self._controls.put(Manual(line))

    def emergency_stop(self) -> None:
        """M112 goes out now, ahead of anything queued, from the calling thread."""
        with contextlib.suppress(serial.SerialException, OSError, AttributeError):  # not connected (any more):
            self._write(b"M112\n")  # the job's own stop still follows
        self._controls.put(EmergencyStop())

    def resume_from(self, line: Optional[int] = None, layer: Optional[int] = None, port: Optional[str] = None) -> None:
        """After a reset or disconnect: reconnect (``port``, default the same) and go on from job line
        ``line`` (0-based) or the start of ``layer`` (see ``JobControl.resume_from``)."""
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout=10)
        self.port = port or self.port
        self.start(from_line=self.control.resume_from(line, layer))

    def wait(self, timeout_s: Optional[float] = None) -> str:
        self._finished.wait(timeout_s)
        return self.state

    @property
    def finished(self) -> bool:
        return self._finished.is_set()

    # -- the loop (the worker thread) -----------------------------------------------------------------

    def _run(self, from_line: int) -> None:
        ctl = self.control
        try:
            self._handle(ctl.open(self.port, time.monotonic(), from_line))
            self._serial = serial.serial_for_url(self.port, baudrate=self.profile.link.baud, timeout=0.005,
                                                 write_timeout=10)
            self._loop()
        except (serial.SerialException, OSError, ValueError) as err:
            self._handle(ctl.transport_failed(str(err), self._serial is not None, time.monotonic()))
        except Exception as err:  # an internal fault: stop feeding, say what happened
            self._handle(ctl.fail(f"internal error: {type(err).__name__}: {err}", time.monotonic()))
        finally:
            self._close()

    def _loop(self) -> None:
        """Commands in, bytes out, bytes in, events out, until the job has ended (I/O errors end it)."""
        ctl, ser = self.control, self._serial
        while ctl.state not in self._terminal:
            events = []
            while not self._controls.empty():
                events += ctl.command(self._with_board_reset(self._controls.get()), time.monotonic())
            events += ctl.tick(time.monotonic())
            data = ctl.data_to_send(time.monotonic())
            if data:
                self._write(data)
            chunk = ser.read(max(ser.in_waiting, 1))
            self._handle(events + ctl.receive_data(chunk, time.monotonic()))

    def _with_board_reset(self, command):
        """The UM2 firmware has no M112: resetting the board (DTR) is what stops it."""
        if not (isinstance(command, EmergencyStop) and self.control.wants_board_reset):
            return command
        try:
            with self._write_lock:
                self._serial.dtr = False
                time.sleep(0.1)
                self._serial.dtr = True
            return EmergencyStop(board_reset=True)
        except (serial.SerialException, OSError, ValueError, AttributeError):
            return EmergencyStop(board_reset=False)

    def _handle(self, events: list) -> None:
        for event in events:
            if isinstance(event, TrafficLine):
                self._log(event.direction, event.text)
                continue
            try:
                self.on_event(event)
            except Exception as err:  # a broken callback must not stop the printer's feed
                self._log("!!", f"on_event failed: {type(err).__name__}: {err}")

    def _close(self) -> None:
        with self._write_lock:
            ser, self._serial = self._serial, None
        with contextlib.suppress(serial.SerialException, OSError):
            if ser is not None:
                ser.close()
        self._log.close()
        self.finished_s = time.monotonic()
        self._finished.set()

    def _write(self, data: bytes) -> None:
        with self._write_lock:
            self._serial.write(data)
            if data == b"M112\n":
                self._serial.flush()
        for line in data.decode("ascii", "replace").splitlines():
            self._log("->", line)
