"""The printer console's connection while no job prints: temperatures polled, commands typed or
sent by keys (jog, home, heat), the replies in the traffic log.

``ConsoleControl`` is its sans-I/O state machine (``printer.job.JobControl``'s interface, so that
``printer.stream.PrintJob``'s one serial loop runs it too); ``Console`` is that loop with it. It
reports with the job's own event classes, so the Print step shows both the same way. A print does
not run over this connection: the Print step closes it and hands the port to the print's job server,
whose opening the port resets the printer as a USB print always starts (Cura does the same); the
job's G-code heats as it says.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

from printer import gcode, protocol
from printer.job import EmergencyStop, Manual, PrinterMessage, StateChanged, TrafficLine, merged_temperatures
from printer.stream import PrintJob

BOOT_WAIT_S = 3.0


class Close:
    """Let go of the port (what is queued and not sent yet is dropped)."""


@dataclass(frozen=True)
class ConsoleSettings:
    poll_s: float = 2.0  # M105 this often (Marlin 2: M155 auto-reports at this interval)
    boot_wait_s: float = BOOT_WAIT_S  # boards that do not reset on open never say `start`
    timeout_s: float = 5.0


class ConsoleControl:
    """States: new → connecting → ready → closed; failed, disconnected, halted end it too. Inputs:
    ``open``, ``receive_data``, ``tick``, ``command`` (``Manual``, ``Close``, ``EmergencyStop``),
    ``port_lost``, ``fail``; out: ``StateChanged``, ``Temperatures``, ``Position``,
    ``PrinterMessage``, ``TrafficLine``."""

    TERMINAL = ("closed", "failed", "disconnected", "halted")

    def __init__(self, profile, **settings):
        self.profile = profile
        self.settings = ConsoleSettings(**settings)
        self.file = gcode.read_job([])
        self.state = "new"
        self.reason = ""
        self.resume_line = self.resume_layer = None
        self.acked_index = -1
        self.started_s: Optional[float] = None
        self.temperatures = protocol.Temperatures(None, None, None, None)
        self.position: Optional[protocol.Position] = None
        self.protocol: Optional[protocol.Protocol] = None
        self.wants_board_reset = False  # an emergency stop here is M112 alone
        self._port = ""
        self._boot_deadline_s = 0.0
        self._next_poll_s = 0.0
        link = profile.link
        self._auto_report = link.dialect == "marlin2"  # the UM2's firmware only answers M105

    total = 0

    def _to(self, state: str, reason: str = "") -> list:
        self.state, self.reason = state, reason
        return [StateChanged(state, reason)]

    # -- inputs ---------------------------------------------------------------------------------
    def open(self, port: str, now_s: float, from_line: int = 0) -> list:
        link = self.profile.link
        self._port = port
        self.protocol = protocol.Protocol(
            link.rx_buffer_bytes, link.command_slots, baud=link.baud, timeout_s=self.settings.timeout_s,
            resend_ok=True if link.dialect == "um2" else None, max_in_flight=1, echo_lines=True)
        self._boot_deadline_s = now_s + self.settings.boot_wait_s
        return self._to("connecting", f"opening {port}")

    def tick(self, now_s: float) -> list:
        if self.state == "connecting" and now_s >= self._boot_deadline_s:
            return self._ready(now_s)
        return []

    def data_to_send(self, now_s: float) -> bytes:
        if self.state != "ready":
            return b""
        proto = self.protocol
        if now_s >= self._next_poll_s:
            self._next_poll_s = now_s + self.settings.poll_s * (5 if self._auto_report else 1)  # a probe now and then
            if proto.queued == 0 and proto.in_flight == 0:
                proto.queue("M105", "poll")
        return proto.data_to_send(now_s)

    def receive_data(self, data: bytes, now_s: float) -> list:
        if self.protocol is None or self.state in self.TERMINAL:
            return []
        out: list = []
        for ev in self.protocol.receive_data(data, now_s) + self.protocol.tick(now_s):
            out += self._on_protocol_event(ev, now_s)
            if self.state in self.TERMINAL:
                break
        return out

    def command(self, command, now_s: float) -> list:
        if isinstance(command, Close):
            return self._to("closed") if self.state not in self.TERMINAL else []
        if isinstance(command, Manual) and self.state == "ready":
            line = gcode.strip(command.line)
            if line:
                self.protocol.queue(line, "manual")
        return []  # EmergencyStop: the M112 has gone out already; the printer's halt follows

    def port_lost(self, reason: str, now_s: float) -> list:
        return self._to("disconnected", reason) if self.state not in self.TERMINAL else []

    def fail(self, reason: str, now_s: float) -> list:
        if "cannot open the port" in reason:
            reason = reason.replace("the port", self._port, 1)
        return self._to("failed", reason) if self.state not in self.TERMINAL else []

    # -- the machinery --------------------------------------------------------------------------
    def _ready(self, now_s: float) -> list:
        self.protocol.begin(now_s)
        if self._auto_report:
            self.protocol.queue(f"M155 S{max(1, round(self.settings.poll_s))}", "auto-report")
        self.started_s = now_s
        self._next_poll_s = 0.0
        return self._to("ready", f"connected to {self._port}")

    def _on_protocol_event(self, ev, now_s: float) -> list:
        if isinstance(ev, protocol.Received):
            return [TrafficLine("<-", ev.text)]
        if self.state == "connecting":
            return self._ready(now_s) if isinstance(ev, protocol.PrinterReset) else []  # its boot banner
        if isinstance(ev, protocol.Temperatures):
            self.temperatures = merged_temperatures(self.temperatures, ev)
            return [self.temperatures]
        if isinstance(ev, protocol.Position):
            self.position = ev
            return [ev]
        if isinstance(ev, protocol.PrinterReset):
            self.protocol.begin(now_s)  # it rebooted: start numbering again
            return [PrinterMessage("the printer reset")]
        if isinstance(ev, protocol.PrinterHalted):
            return [PrinterMessage(ev.text)] + self._to("halted", f"the printer stopped itself: {ev.text}")
        if isinstance(ev, protocol.LinkLost):
            return self._to("failed", ev.text)
        return []


class Console(PrintJob):
    """``Console(port, profile, on_event).start()``; ``send(line)``; ``close()``: PrintJob's serial
    loop with a ``ConsoleControl`` (one serial loop in the project)."""

    def __init__(self, port: str, profile, on_event: Optional[Callable] = None, **settings):
        super().__init__(port, profile, [], on_event, control=ConsoleControl(profile, **settings))

    position = property(lambda self: self.control.position)

    def send(self, line: str) -> None:
        self.send_manual(line)

    def close(self, timeout_s: float = 5.0) -> None:
        self._controls.put(Close())
        if self._thread is not None:
            self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()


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
