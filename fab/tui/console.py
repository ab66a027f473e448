"""The printer console's own connection while no job prints: temperatures polled, commands typed or
sent by keys (jog, home, heat), the replies in a traffic log like ``PrintJob.traffic``.

It stands on the sans-I/O ``printer.protocol.Protocol`` alone, as ``printer.stream.PrintJob`` does,
and reports with PrintJob's own event classes, so the Print step shows both the same way. A print
does not run over this connection: the Print step closes it and hands the port to a PrintJob, whose
opening the port resets the printer as a USB print always starts (Cura does the same); the job's
G-code heats as it says.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from typing import Callable, Optional

import serial

from printer import protocol
from printer.job import PrinterMessage, StateChanged

BOOT_WAIT_S = 3.0


class Console:
    """``Console(port, profile, on_event).start()``; ``send(line)``; ``close()``. States:
    connecting, ready, closed, failed, disconnected (as ``StateChanged`` events)."""

    def __init__(self, port: str, profile, on_event: Optional[Callable] = None, *, poll_s: float = 2.0,
                 boot_wait_s: float = BOOT_WAIT_S, timeout_s: float = 5.0):
        self.port = port
        self.profile = profile
        self.on_event = on_event or (lambda event: None)
        self.poll_s = poll_s
        self.boot_wait_s = boot_wait_s
        self.timeout_s = timeout_s
        self.state = "new"
        self.traffic: deque = deque(maxlen=20_000)
        self.temperatures = protocol.Temperatures(None, None, None, None)
        self.position: Optional[protocol.Position] = None
        self._commands: queue.Queue = queue.Queue()
        self._closing = threading.Event()
        self._closed = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._rx_partial = b""

    # -- any thread -----------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="printer-console", daemon=True)
        self._thread.start()

    def send(self, line: str) -> None:
        self._commands.put(line)

    def close(self, timeout_s: float = 5.0) -> None:
        """Let go of the port (what is queued and not sent yet is dropped)."""
        self._closing.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- the connection's thread ---------------------------------------------------------------
    def _emit(self, event) -> None:
        try:
            self.on_event(event)
        except Exception as err:  # the UI's trouble must not take the connection down
            self._log("!!", f"on_event failed: {type(err).__name__}: {err}")

    def _set_state(self, state: str, reason: str = "") -> None:
        self.state = state
        self._emit(StateChanged(state, reason))

    def _log(self, direction: str, text: str) -> None:
        self.traffic.append((time.monotonic(), direction, text))

    def _run(self) -> None:
        try:
            self._session()
        except Exception as err:
            self._set_state("failed", f"internal error: {type(err).__name__}: {err}")
        finally:
            self._closed.set()

    def _session(self) -> None:
        link = self.profile.link
        self._set_state("connecting", f"opening {self.port}")
        try:
            ser = serial.serial_for_url(self.port, baudrate=link.baud, timeout=0.02, write_timeout=5)
        except (serial.SerialException, OSError, ValueError) as err:
            self._set_state("failed", f"cannot open {self.port} ({err}); is the printer connected, "
                                      "and is no other program using it?")
            return
        proto = protocol.Protocol(link.rx_buffer_bytes, link.command_slots, baud=link.baud, timeout_s=self.timeout_s,
                           resend_ok=True if link.dialect == "um2" else None, max_in_flight=1)
        try:
            deadline = time.monotonic() + self.boot_wait_s
            booted = False
            while time.monotonic() < deadline and not booted and not self._closing.is_set():
                data = self._read(ser)
                if data is None:
                    return
                booted = any(isinstance(ev, protocol.PrinterReset) for ev in proto.receive_data(data, time.monotonic()))
            proto.begin(time.monotonic())
            # Marlin 2 reports temperatures by itself (M155); the UM2's firmware only answers M105
            auto_report = link.dialect == "marlin2"
            if auto_report:
                proto.queue(f"M155 S{max(1, round(self.poll_s))}", "auto-report")
            self._set_state("ready", f"connected to {self.port}")
            next_poll = 0.0
            while not self._closing.is_set():
                now = time.monotonic()
                while True:
                    try:
                        line = self._commands.get_nowait()
                    except queue.Empty:
                        break
                    proto.queue(line, "manual")
                if now >= next_poll:
                    next_poll = now + self.poll_s * (5 if auto_report else 1)  # a probe now and then
                    if proto.queued == 0 and proto.in_flight == 0:
                        proto.queue("M105", "poll")
                data = proto.data_to_send(now)
                if data and not self._write(ser, data):
                    return
                chunk = self._read(ser)
                if chunk is None:
                    return
                now = time.monotonic()
                for ev in (proto.receive_data(chunk, now) if chunk else []) + proto.tick(now):
                    if not self._on_protocol_event(ev, proto):
                        return
            self._set_state("closed", "")
        finally:
            try:
                ser.close()
            except Exception:
                pass

    def _on_protocol_event(self, ev, proto) -> bool:
        """False when the connection is over."""
        if isinstance(ev, protocol.Temperatures):
            t = self.temperatures
            self.temperatures = protocol.Temperatures(
                ev.hotend_c if ev.hotend_c is not None else t.hotend_c,
                ev.hotend_target_c if ev.hotend_target_c is not None else t.hotend_target_c,
                ev.bed_c if ev.bed_c is not None else t.bed_c,
                ev.bed_target_c if ev.bed_target_c is not None else t.bed_target_c)
            self._emit(self.temperatures)
        elif isinstance(ev, protocol.Position):
            self.position = ev
            self._emit(ev)
        elif isinstance(ev, protocol.PrinterReset):
            proto.begin(time.monotonic())  # it rebooted: start numbering again
            self._emit(PrinterMessage("the printer reset"))
        elif isinstance(ev, protocol.PrinterHalted):
            self._emit(PrinterMessage(ev.text))
            self._set_state("halted", f"the printer stopped itself: {ev.text}")
            return False
        elif isinstance(ev, protocol.LinkLost):
            self._set_state("failed", ev.text)
            return False
        return True

    def _read(self, ser) -> Optional[bytes]:
        try:
            data = ser.read(max(ser.in_waiting, 1))
        except (serial.SerialException, OSError) as err:
            self._set_state("disconnected", f"the printer went away ({err})")
            return None
        self._rx_partial += data
        *lines, self._rx_partial = self._rx_partial.split(b"\n")
        for line in lines:
            self._log("<-", line.rstrip(b"\r").decode("ascii", "backslashreplace"))
        return data

    def _write(self, ser, data: bytes) -> bool:
        try:
            ser.write(data)
        except (serial.SerialException, OSError) as err:
            self._set_state("disconnected", f"writing to the printer failed ({err})")
            return False
        for line in data.decode("ascii", "replace").splitlines():
            self._log("->", line)
        return True


# -- what the console's keys send (G-code as data, one table) -----------------------------------------

def jog(axis: str, distance_mm: float, profile) -> list[str]:
    """Move one axis by ``distance_mm`` relative to where it is, at the profile's speed."""
    speeds = profile.speeds
    feed = (speeds.z_mm_s if axis == "Z" else speeds.travel_mm_s) * 60
    return ["G91", f"G1 {axis}{distance_mm:g} F{feed:g}", "G90"]


def home(axes: str = "") -> list[str]:
    return [f"G28 {' '.join(f'{a}0' for a in axes)}".strip()]


def extrude(length_mm: float, profile) -> list[str]:
    """Push (positive) or pull back (negative) filament; the firmware refuses it with a cold nozzle."""
    feed = (profile.retraction.speed_mm_s if length_mm < 0 else 2.0) * 60
    return ["M83", f"G1 E{length_mm:g} F{feed:g}", "M82"]


def preheat(hotend_c: float, bed_c: float) -> list[str]:
    return [f"M104 S{hotend_c:g}", f"M140 S{bed_c:g}"]


def cooldown() -> list[str]:
    return ["M104 S0", "M140 S0", "M107"]


def fan(percent: float) -> list[str]:
    return ["M107"] if percent <= 0 else [f"M106 S{round(255 * min(percent, 100) / 100)}"]


MOTORS_OFF = ["M84"]
