"""Stream a G-code job to a Marlin printer over pyserial, with job control.

    job = PrintJob("/dev/ttyACM0", profiles.load_printer("ultimaker2"), open("relief.gcode"),
                   on_event=print)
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

- ``Progress(line, total, layer, layer_count, percent, eta_s)`` — acknowledged job lines; percent
  by the file's own time estimates (``;TIME:``/``;TIME_ELAPSED:``) where it has them, else by bytes;
- ``TemperatureUpdate(hotend_c, hotend_target_c, bed_c, bed_target_c)`` (polled with M105);
- ``PrinterMessage(text)`` — what the printer said that is not protocol (echo:, errors, ...);
- ``StateChanged(state, reason, resume_line, resume_layer)`` — states: connecting, printing,
  pausing, paused (the head has stopped, parked if asked), cancelling, cancelled, done (the last
  move has been made: the job ends with M400), stopping/stopped (emergency stop: M112 repeated for
  up to 2 s until the printer says it halted), halted (the printer stopped itself: kill, heater
  fault), reset (the printer rebooted: ``reason`` says "printer reset — offer resume from layer
  N"), disconnected, failed (no reply: gave up). ``resume_line``/``resume_layer`` are set for
  reset, disconnected, halted and failed: the start of the layer holding the oldest line the
  printer may have acknowledged without executing (UM2: 8 slots + 16 planner blocks).

``job.traffic`` is the session's log (``(t_s, "->"|"<-"|"··", text)``: every line sent, every line
received, and what the host made of them: resends, timeouts), ``job.protocol.stats`` counts
resends and timeouts. Nothing here checks the file: run ``printer.preflight.check`` first.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Iterable, Optional

import serial

from printer import gcode
from printer import protocol as P

TERMINAL = ("done", "cancelled", "stopped", "halted", "reset", "disconnected", "failed")
# Lines the printer may hold without having executed them yet (UM2: 8 slots + 16 planner blocks):
# after a reset, resume from the layer where the oldest of those lies.
UNEXECUTED_MARGIN_LINES = 24
ESTOP_GRACE_S = 2.0


@dataclass(frozen=True)
class Progress:
    line: int
    total: int
    layer: int
    layer_count: int
    percent: float
    eta_s: Optional[float]


@dataclass(frozen=True)
class TemperatureUpdate:
    hotend_c: Optional[float]
    hotend_target_c: Optional[float]
    bed_c: Optional[float]
    bed_target_c: Optional[float]


@dataclass(frozen=True)
class PrinterMessage:
    text: str


@dataclass(frozen=True)
class StateChanged:
    state: str
    reason: str = ""
    resume_line: Optional[int] = None
    resume_layer: Optional[int] = None


class PrintJob:
    def __init__(
        self,
        port: str,
        profile,
        gcode_lines: Iterable[str],
        on_event: Optional[Callable] = None,
        *,
        timeout_s: float = 5.0,
        max_timeouts: int = 12,
        boot_wait_s: float = 3.0,
        poll_s: float = 2.0,
        max_in_flight: Optional[int] = None,
        park_lift_mm: float = 10.0,
    ):
        self.port = port
        self.profile = profile
        self.job = gcode_lines if isinstance(gcode_lines, gcode.Job) else gcode.read_job(gcode_lines)
        self.on_event = on_event or (lambda event: None)
        self.timeout_s = timeout_s
        self.max_timeouts = max_timeouts
        self.boot_wait_s = boot_wait_s
        self.poll_s = poll_s
        self.max_in_flight = max_in_flight
        self.park_lift_mm = park_lift_mm
        self.state = "new"
        self.reason = ""
        self.resume_line: Optional[int] = None
        self.resume_layer: Optional[int] = None
        self.traffic: deque = deque(maxlen=200_000)
        self._rx_partial = b""  # a reply line not complete yet, for the traffic log
        self.temperatures = TemperatureUpdate(None, None, None, None)
        self.acked_index = -1  # highest job line the printer acknowledged
        self.protocol: Optional[P.Protocol] = None
        self.started_s: Optional[float] = None
        self.finished_s: Optional[float] = None
        self._next = 0  # next job line to hand to the protocol
        self._controls: queue.Queue = queue.Queue()
        self._thread: Optional[threading.Thread] = None
        self._serial = None
        self._write_lock = threading.Lock()
        self._finished = threading.Event()
        self._parked_state: Optional[gcode.MachineState] = None
        self._prelude: list = []
        self._end_state: Optional[str] = None  # state to enter once the protocol is idle
        self._estop_confirmed: Optional[str] = None
        self._estop_reason = ""
        self._estop_deadline_s = 0.0
        self._estop_next_s = 0.0

    # -- the API (any thread) -----------------------------------------------------------------------

    def start(self, from_line: int = 0) -> None:
        """Open the port (the printer resets), wait for ``start``, stream from ``from_line``."""
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("the job is running already")
        self._next = from_line
        self._first_line = from_line  # "done" counts the lines sent, not the file's
        self._final_sync = False
        self.acked_index = from_line - 1
        self._finished.clear()
        self._thread = threading.Thread(target=self._run, name="print-job", daemon=True)
        self._thread.start()

    def pause(self, park: bool = True) -> None:
        self._controls.put(("pause", park))

    def resume(self) -> None:
        self._controls.put(("resume", None))

    def cancel(self) -> None:
        self._controls.put(("cancel", None))

    def send_manual(self, line: str) -> None:
        self._controls.put(("manual", gcode.strip(line)))

    def emergency_stop(self) -> None:
        """M112 goes out now, ahead of anything queued, from the calling thread."""
        with self._write_lock:
            ser = self._serial
            if ser is not None:
                try:
                    ser.write(b"M112\n")
                    ser.flush()
                    self._log("->", "M112")
                except (serial.SerialException, OSError):
                    pass
        self._controls.put(("estop", None))

    def resume_from(self, line: Optional[int] = None, layer: Optional[int] = None, port: Optional[str] = None) -> None:
        """After a reset or disconnect: reconnect (``port``, default the same), re-home XY, restore
        temperatures, Z, E, modes and position as the file has them at that point, continue from
        job line ``line`` (0-based index into the job's commands) or the start of ``layer``."""
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout=10)
        if line is None:
            line = self.job.layer_start(layer) if layer is not None else (self.resume_line or 0)
        self.port = port or self.port
        st = gcode.state_after(jl.command for jl in self.job.lines[:line])
        self._prelude = _resume_sequence(st, self.profile, self.park_lift_mm)
        self.start(from_line=line)

    def wait(self, timeout_s: Optional[float] = None) -> str:
        self._finished.wait(timeout_s)
        return self.state

    @property
    def total(self) -> int:
        return len(self.job.lines)

    # -- the worker ---------------------------------------------------------------------------------

    def _emit(self, event) -> None:
        try:
            self.on_event(event)
        except Exception as err:  # a broken callback must not stop the printer's feed
            self._log("!!", f"on_event failed: {type(err).__name__}: {err}")

    def _set_state(self, state: str, reason: str = "") -> None:
        self.state, self.reason = state, reason
        if state in ("reset", "disconnected", "failed", "halted"):
            self.resume_line, self.resume_layer = self._resume_point()
        else:
            self.resume_line = self.resume_layer = None
        self._emit(StateChanged(state, reason, self.resume_line, self.resume_layer))

    def _resume_point(self):
        if not self.job.lines:
            return 0, 0
        i = max(min(self.acked_index - UNEXECUTED_MARGIN_LINES, len(self.job.lines) - 1), 0)
        layer = self.job.lines[i].layer
        return (self.job.layer_start(layer) if layer >= 0 else 0), max(layer, 0)

    def _log(self, direction: str, text: str) -> None:
        self.traffic.append((time.monotonic(), direction, text))

    def _run(self) -> None:
        try:
            self._session()
        except Exception as err:  # an internal fault: stop feeding, say what happened
            self._set_state("failed", f"internal error: {type(err).__name__}: {err}")
        finally:
            with self._write_lock:
                if self._serial is not None:
                    try:
                        self._serial.close()
                    except Exception:
                        pass
                    self._serial = None
            self.finished_s = time.monotonic()
            self._finished.set()

    def _session(self) -> None:
        self._set_state("connecting", f"opening {self.port}")
        proto = P.Protocol(
            self.profile.link.rx_buffer_bytes,
            self.profile.link.command_slots,
            baud=self.profile.link.baud,
            max_in_flight=self.max_in_flight,
            timeout_s=self.timeout_s,
            max_timeouts=self.max_timeouts,
            resend_ok=True if self.profile.link.dialect == "um2" else None,  # Marlin 2: 2.0.x sends none
            # Marlin 2 runs a line that reaches it without its N (the tail of a line cut by the
            # buffer flush after an error) unchecked; the UM2 drops it for its `*`. On a link that
            # has corrupted a line once, one line in flight leaves nothing on the wire to be cut.
            fallback_resends=1 if self.profile.link.dialect == "marlin2" else 8,
        )
        self.protocol = proto
        try:
            ser = serial.serial_for_url(self.port, baudrate=self.profile.link.baud, timeout=0.005, write_timeout=10)
        except (serial.SerialException, OSError, ValueError) as err:
            self._set_state("failed", f"cannot open the port ({err}); is the printer connected, "
                                      "and is no other program (Cura, OctoPrint) using it?")
            return
        with self._write_lock:
            self._serial = ser
        # Opening the port resets a USB printer: wait for its `start` (boards without that reset
        # never send one: go on after boot_wait_s).
        deadline = time.monotonic() + self.boot_wait_s
        booted = False
        while time.monotonic() < deadline and not booted:
            data = self._read(ser)
            if data is None:
                return
            for ev in proto.receive_data(data, time.monotonic()):
                booted = booted or isinstance(ev, P.PrinterReset)
            self._drain_controls_while_connecting()
            if self.state in TERMINAL:
                return
        proto.begin(time.monotonic())
        for command in self._prelude:
            proto.queue(command, None)
        self._prelude = []
        self.started_s = time.monotonic()
        self._set_state("printing")
        next_poll = time.monotonic() + self.poll_s
        while True:
            now = time.monotonic()
            self._handle_controls(proto)
            if self.state in TERMINAL:
                return
            if self.state == "stopping":
                if self._estop_confirmed or now >= self._estop_deadline_s:
                    said = f"; the printer: {self._estop_confirmed}" if self._estop_confirmed else ""
                    self._set_state("stopped", self._estop_reason + said)
                    return
                if now >= self._estop_next_s:
                    self._estop_next_s = now + 0.25
                    if not self._write(ser, b"M112\n"):
                        return
            if self.state == "printing":
                while proto.queued < 4 and self._next < self.total:
                    jl = self.job.lines[self._next]
                    proto.queue(jl.command, self._next)
                    self._next += 1
                if self._next >= self.total and not self._final_sync:
                    # the UM2 acknowledges moves when it stores them: "done" waits for M400's ok,
                    # which comes when the last move has been made
                    proto.queue("M400", None)
                    self._final_sync = True
            if now >= next_poll and self.state not in ("connecting",):
                next_poll = now + self.poll_s
                if not any(c == "M105" for c, _ in proto._pending):
                    proto.queue("M105", None)
            data = proto.data_to_send(now)
            if data:
                if not self._write(ser, data):
                    return
            chunk = self._read(ser)
            if chunk is None:
                return
            now = time.monotonic()
            events = proto.receive_data(chunk, now) if chunk else []
            events += proto.tick(now)
            for ev in events:
                self._on_protocol_event(ev)
                if self.state in TERMINAL:
                    return
            if proto.idle:
                if self.state == "printing" and self._next >= self.total:
                    self._set_state("done", f"{self.total - self._first_line} lines in {time.monotonic() - self.started_s:.1f} s")
                    return
                if self.state == "pausing":
                    self._set_state("paused", "parked" if self._parked_state is not None else "")
                if self.state == "cancelling":
                    self._set_state("cancelled", self._end_state or "")
                    return

    def _read(self, ser) -> Optional[bytes]:
        try:
            waiting = ser.in_waiting
            data = ser.read(max(waiting, 1))
        except (serial.SerialException, OSError) as err:
            self._set_state("disconnected", f"the printer went away ({err}); reconnect and resume")
            return None
        self._rx_partial += data
        *lines, self._rx_partial = self._rx_partial.split(b"\n")
        for line in lines:
            self._log("<-", line.rstrip(b"\r").decode("ascii", "backslashreplace"))
        return data

    def _write(self, ser, data: bytes) -> bool:
        try:
            with self._write_lock:
                ser.write(data)
            for line in data.decode("ascii", "replace").splitlines():
                self._log("->", line)
            return True
        except (serial.SerialException, OSError) as err:
            self._set_state("disconnected", f"writing to the printer failed ({err}); reconnect and resume")
            return False

    def _drain_controls_while_connecting(self) -> None:
        while True:
            try:
                kind, _ = self._controls.get_nowait()
            except queue.Empty:
                return
            if kind in ("cancel", "estop"):
                self._set_state("cancelled" if kind == "cancel" else "stopped", "before the job started")

    def _on_protocol_event(self, ev) -> None:
        if isinstance(ev, P.Acked):
            if isinstance(ev.tag, int) and ev.tag > self.acked_index:
                self.acked_index = ev.tag
                self._emit(self._progress())
        elif isinstance(ev, P.Temperatures):
            t = self.temperatures
            self.temperatures = TemperatureUpdate(
                ev.hotend_c if ev.hotend_c is not None else t.hotend_c,
                ev.hotend_target_c if ev.hotend_target_c is not None else t.hotend_target_c,
                ev.bed_c if ev.bed_c is not None else t.bed_c,
                ev.bed_target_c if ev.bed_target_c is not None else t.bed_target_c,
            )
            self._emit(self.temperatures)
        elif isinstance(ev, P.PrinterReset):
            _, layer = self._resume_point()
            self._set_state("reset", f"printer reset — offer resume from layer {layer}")
        elif isinstance(ev, P.PrinterHalted):
            self._emit(PrinterMessage(ev.text))
            if self.state == "stopping":
                self._estop_confirmed = ev.text
            else:
                self._set_state("halted", f"the printer stopped itself: {ev.text}")
        elif isinstance(ev, P.LinkLost):
            self._set_state("failed", ev.text)
        elif isinstance(ev, P.HostAction):
            if ev.action.startswith("pause"):
                self._controls.put(("pause", False))
            elif ev.action.startswith("resume"):
                self._controls.put(("resume", None))
            elif ev.action.startswith("cancel"):
                self._controls.put(("cancel", None))
        elif isinstance(ev, (P.Message, P.Busy)):
            self._emit(PrinterMessage(ev.text))
        elif isinstance(ev, P.FallbackToSingleLine):
            self._emit(PrinterMessage(ev.text))
        if isinstance(ev, (P.ResendRequested, P.Timeout, P.FallbackToSingleLine)):
            self._log("··", repr(ev))  # what the host made of the replies logged above

    def _progress(self) -> Progress:
        i = self.acked_index
        lines = self.job.lines
        jl = lines[i]
        if self.job.total_s and jl.elapsed_s is not None:
            fraction = min(jl.elapsed_s / self.job.total_s, 1.0)
        else:
            fraction = (jl.offset_bytes + len(jl.command) + 1) / max(self.job.size_bytes, 1)
        if i == len(lines) - 1:
            fraction = 1.0
        elapsed = time.monotonic() - (self.started_s or time.monotonic())
        eta = elapsed * (1 - fraction) / fraction if fraction > 0.005 else None
        return Progress(i + 1, len(lines), jl.layer, self.job.layer_count, 100.0 * fraction, eta)

    def _handle_controls(self, proto: P.Protocol) -> None:
        while True:
            try:
                kind, arg = self._controls.get_nowait()
            except queue.Empty:
                return
            if kind == "manual":
                if arg:
                    proto.queue(arg, None)
            elif kind == "pause" and self.state == "printing":
                self._take_back(proto.clear_queue())
                st = gcode.state_after(jl.command for jl in self.job.lines[: self._next])
                if arg:
                    self._parked_state = st
                    for command in _park_sequence(st, self.profile, self.park_lift_mm):
                        proto.queue(command, None)
                else:
                    self._parked_state = None
                proto.queue("M400", None)  # its ok comes when the head has stopped: then "paused"
                self._set_state("pausing")
            elif kind == "resume" and self.state in ("paused", "pausing"):
                if self._parked_state is not None:
                    for command in _unpark_sequence(self._parked_state, self.profile):
                        proto.queue(command, None)
                    self._parked_state = None
                self._set_state("printing")
            elif kind == "cancel" and self.state in ("printing", "pausing", "paused"):
                self._take_back(proto.abandon())
                self._next = self.total
                st = gcode.state_after(jl.command for jl in self.job.lines[: max(self.acked_index + 1, 0)])
                for command in _cancel_sequence(st, self.profile, self.park_lift_mm):
                    proto.queue(command, None)
                self._end_state = "heaters off"
                self._set_state("cancelling")
            elif kind == "estop" and self.state != "stopping":
                proto.abandon()
                self._next = self.total
                reason = "emergency stop: M112 sent"
                if self.profile.link.dialect == "um2":
                    # The UM2 firmware has no M112: resetting the board (DTR) is what stops it.
                    reason += "; the UM2 firmware ignores M112, so the board was reset" if self._pulse_dtr() else (
                        "; the UM2 firmware ignores M112 and this port cannot reset the board: "
                        "switch the printer off if it still moves or heats")
                    for command in ("M104 S0", "M140 S0"):
                        proto.queue(command, None)
                self._estop_reason = reason
                # Marlin reads M112 only when it reads serial at all (not while its queue is full):
                # keep repeating it for a moment until the printer says it halted.
                self._estop_deadline_s = time.monotonic() + ESTOP_GRACE_S
                self._estop_next_s = time.monotonic() + 0.25
                self._set_state("stopping", reason)

    def _take_back(self, dropped: list) -> None:
        tags = [tag for _, tag in dropped if isinstance(tag, int)]
        if tags:
            self._next = min(min(tags), self._next)

    def _pulse_dtr(self) -> bool:
        try:
            with self._write_lock:
                self._serial.dtr = False
                time.sleep(0.1)
                self._serial.dtr = True
            return True
        except Exception:
            return False


# -- the G-code of job control ------------------------------------------------------------------------


def _f(value: float) -> str:
    return f"{value:.3f}".rstrip("0").rstrip(".")


def _park_sequence(st: gcode.MachineState, profile, lift_mm: float) -> list:
    """Retract, lift, move clear to the back-left corner."""
    r = profile.retraction
    lift = max(min(lift_mm, profile.machine.height_mm - st.z), 0.0)
    out = ["G91"]
    if r.length_mm > 0:
        out.append(f"G1 E-{_f(r.length_mm)} F{_f(r.speed_mm_s * 60)}")
    if lift > 0:
        out.append(f"G1 Z{_f(lift)} F{_f(profile.speeds.z_mm_s * 60)}")
    x0, y1 = _park_xy(profile)
    out += ["G90", f"G1 X{_f(x0)} Y{_f(y1)} F{_f(profile.speeds.travel_mm_s * 60)}"]
    return out


def _park_xy(profile):
    m = profile.machine
    if getattr(m, "origin_at_center", False):
        return -m.width_mm / 2 + 1, m.depth_mm / 2 - 1
    return 1.0, m.depth_mm - 1.0


def _restore_modes(st: gcode.MachineState) -> list:
    return ["G90" if st.absolute_xyz else "G91", "M82" if st.absolute_e else "M83", f"G1 F{_f(st.f)}"]


def _unpark_sequence(st: gcode.MachineState, profile) -> list:
    """Back over the part, down to its Z, un-retract, the file's modes and feed rate again."""
    r = profile.retraction
    out = ["G90", f"G1 X{_f(st.x)} Y{_f(st.y)} F{_f(profile.speeds.travel_mm_s * 60)}",
           f"G1 Z{_f(st.z)} F{_f(profile.speeds.z_mm_s * 60)}"]
    if r.length_mm > 0:
        out += ["G91", f"G1 E{_f(r.length_mm)} F{_f(r.speed_mm_s * 60)}"]
    out += ["G90", f"G92 E{_f(st.e)}"]
    return out + _restore_modes(st)


def _cancel_sequence(st: gcode.MachineState, profile, lift_mm: float) -> list:
    lift = max(min(lift_mm, profile.machine.height_mm - st.z), 0.0)
    out = ["M104 S0", "M140 S0", "M107", "G91"]
    if lift > 0:
        out.append(f"G1 Z{_f(lift)} F{_f(profile.speeds.z_mm_s * 60)}")
    return out + ["G90", "M84"]


def _resume_sequence(st: gcode.MachineState, profile, lift_mm: float) -> list:
    """After a reset: the printer's position is lost but Z has not moved. Heat, take Z as it was,
    lift clear, home XY only (homing Z could drive into the part), wait for heat, go back."""
    out = []
    if st.bed_c > 0:
        out.append(f"M140 S{_f(st.bed_c)}")
    if st.hotend_c > 0:
        out.append(f"M104 S{_f(st.hotend_c)}")
    lift = max(min(lift_mm, profile.machine.height_mm - st.z), 0.0)
    out += [f"G92 Z{_f(st.z)}", "G91", f"G1 Z{_f(lift)} F{_f(profile.speeds.z_mm_s * 60)}", "G90", "G28 X0 Y0"]
    if st.bed_c > 0:
        out.append(f"M190 S{_f(st.bed_c)}")
    if st.hotend_c > 0:
        out.append(f"M109 S{_f(st.hotend_c)}")
    out += [f"G1 X{_f(st.x)} Y{_f(st.y)} F{_f(profile.speeds.travel_mm_s * 60)}",
            f"G1 Z{_f(st.z)} F{_f(profile.speeds.z_mm_s * 60)}", f"G92 E{_f(st.e)}"]
    if st.fan > 0:
        out.append(f"M106 S{_f(st.fan)}")
    return out + _restore_modes(st)
