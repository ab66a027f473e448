"""A print job as a state machine without I/O, threads or a clock of its own (like the protocol it
drives, ``printer.protocol``).

    control = JobControl(lines, profile)                  # G-code lines, or a gcode.Job
    events = control.open("/dev/ttyACM0", now_s)         # the port is open: wait for `start`
    wire.write(control.data_to_send(now_s))               # job lines, polls, retransmissions
    events += control.receive_data(wire.read(), now_s)    # what the printer said
    events += control.command(Pause(park=True), now_s)    # Pause, Resume, Cancel, EmergencyStop, Manual
    events += control.tick(now_s)                         # the boot wait, the emergency stop's grace
    events += control.transport_failed("unplugged", True, now_s)  # the port failed (False: never opened)

It feeds the file's lines to its ``Protocol`` a few at a time, polls temperatures, turns protocol
events into job events and queues the park, cancel and resume sequences (``printer.sequences``).
Events out: ``StateChanged``, ``JobProgress``, ``Temperatures``, ``PrinterMessage`` and
``TrafficLine`` (for the session's log, not for the operator).

Every state and every way between them is one row of ``TRANSITIONS``; an input that a state has no
row for is ignored in it (a pause while paused, a line typed while connecting). A job the printer
stopped (it halted itself, the link failed) first makes the printer safe, in ``SECURING`` (heaters
off, head lifted, at most ``secure_wait_s``), and its final reason says whether the printer did it
or what the operator must do. A cancel during M109/M190 sends M108 (Marlin 2) or says how long the
wait will be (the UM2 has no M108); an emergency stop says it stopped only when the printer halted,
reset or fell silent. Before the file's first extrusion the feed waits for a temperature report
that follows every line before it (a cold hot end stops the job there, nothing extruded); the
firmware's ``cold extrusion prevented`` during the print stops it as a halt does (made safe, resume
offered). Layers and lines in reasons count from 1.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable, NamedTuple, Optional

from printer import gcode, sequences
from printer.protocol import (Acked, Busy, FallbackToSingleLine, Garbage, HostAction, LinkLost, Message, Position,
                              PrinterHalted, PrinterReset, Protocol, Received, ResendRequested, Temperatures,
                              Timeout)

ACTIVE = ("printing", "pausing", "paused", "cancelling")  # lines go to the printer
# A job that stopped on a printer that may still answer makes it safe first (heaters off, head
# lifted), then ends "halted" (the printer stopped itself) or "failed" (the link failed).
SECURING = ("halting", "failing")
TERMINAL = ("done", "cancelled", "stopped", "halted", "reset", "disconnected", "failed")
RESUMABLE = ("reset", "disconnected", "failed", "halted")  # these offer a line to resume from
SECURE_WAIT_S = 15.0  # the safe sequence's oks are awaited this long after a stop
# ... and longer, up to this, while the printer reports a heating wait it held before the stop (a stopped
# UM2 still runs the M190/M109 it had read, and cannot break one off): its heaters-off comes after it
SECURE_HEATING_WAIT_S = 900.0
# Heater faults are hardware faults: no resume is offered after one, and the operator is told what to check.
HEATER_FAULTS = ("thermal runaway", "mintemp", "maxtemp", "heating failed")
HEATER_FAULT_ADVICE = ("a heater fault is a hardware fault, so no resume is offered: check the thermistor and "
                       "heater cartridge wiring and connectors, that the heater block is tight and the part-cooling "
                       "fan does not blow on it, then start the print again")
M108_REPEAT_S = 1.0  # a cancel's M108 again while a heating wait still holds the printer
HEAT_RATE_GUESS_C_S = 2.0  # the heating rate assumed before two temperature reports have come
ESTOP_GRACE_S = 2.0  # M112 is repeated this long until the printer says it halted
ESTOP_REPEAT_S = 0.25
FEED_AHEAD_LINES = 4  # job lines queued in the protocol beyond what is on the wire
HEATED_WITHIN_C = 10.0  # the first extrusion waits for a report this close to the file's hot-end target
HEAT_CHECK_REPORTS = 3  # cold reports in a row before the job stops there (one may be garbled)
COLD_EXTRUSION = "cold extrusion prevented"  # Marlin's words when it skips a move's E part
_HEAT_CHECK = "heat check"  # the tag of the M105 sent before the first extrusion

# -- events out -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class JobProgress:
    """Job lines the printer acknowledged; percent by the file's own time estimates (``;TIME:`` and
    ``;TIME_ELAPSED:``) where it has them, else by bytes."""

    line: int
    total: int
    layer: int
    layer_count: int
    percent: float
    eta_s: Optional[float]


class PrinterMessage(NamedTuple):
    """What the printer said that is not protocol (echo:, errors that do not halt it, busy, ...)."""

    text: str


@dataclass(frozen=True)
class StateChanged:
    state: str
    reason: str = ""
    resume_line: Optional[int] = None
    resume_layer: Optional[int] = None


class TrafficLine(NamedTuple):
    """For the session's log, not the operator: ``"<-"`` a line received, ``"··"`` what the host
    made of it (resends, timeouts)."""

    direction: str
    text: str


# -- commands in: what the operator (or the printer's own menu) asks ------------------------------------


@dataclass(frozen=True)
class Pause:
    park: bool = True  # retract, lift and move clear; else only stop feeding


class Resume:
    """Go on after a pause (back over the part first if it was parked)."""


class Cancel:
    """Heaters off, lift, motors off: the job ends "cancelled"."""


@dataclass(frozen=True)
class EmergencyStop:
    """M112 has gone out already (the transport writes it at once). ``board_reset``: whether the
    transport reset the board through DTR (the UM2 firmware has no M112), None if it was not asked."""

    board_reset: Optional[bool] = None


@dataclass(frozen=True)
class Manual:
    line: str  # the operator's own line, queued in order with the job


_INPUT_OF = {Pause: "pause", Resume: "resume", Cancel: "cancel", EmergencyStop: "estop", Manual: "manual"}

# -- the table --------------------------------------------------------------------------------------

# (state, input) -> (next state, action). The action (a JobControl method, given the time and the
# input's argument) does the work and returns the reason shown with the new state.
TRANSITIONS = {
    # (state, input):                         (next state, action)
    ("new", "open"):                           ("connecting", "_connect"),

    ("connecting", "printer reset"):           ("printing", "_begin"),          # its `start` after the port opened
    ("connecting", "boot wait over"):          ("printing", "_begin"),          # boards that do not reset on open
    ("connecting", "cancel"):                  ("cancelled", "_before_start"),
    ("connecting", "estop"):                   ("stopped", "_before_start"),
    ("connecting", "port lost"):               ("disconnected", "_say"),
    ("connecting", "error"):                   ("failed", "_say"),

    ("printing", "all acknowledged"):          ("done", "_finished"),           # every line sent, the final M400 too
    ("printing", "pause"):                     ("pausing", "_pause"),
    ("printing", "cancel"):                    ("cancelling", "_cancel"),
    ("printing", "estop"):                     ("stopping", "_estop"),
    ("printing", "manual"):                    ("printing", "_manual"),
    ("printing", "printer reset"):             ("reset", "_printer_reset"),
    ("printing", "printer halted"):            ("halting", "_printer_halted"),
    ("printing", "cold extrusion"):            ("halting", "_cold_extrusion"),  # the firmware skips E: no plastic
    ("printing", "too cold"):                  ("failing", "_too_cold"),        # the check before the first extrusion
    ("printing", "link lost"):                 ("failing", "_link_lost"),
    ("printing", "port lost"):                 ("disconnected", "_port_lost"),
    ("printing", "error"):                     ("failed", "_say"),

    ("pausing", "all acknowledged"):           ("paused", "_paused"),           # the pause's M400: the head stopped
    ("pausing", "resume"):                     ("printing", "_resume"),
    ("pausing", "cancel"):                     ("cancelling", "_cancel"),
    ("pausing", "estop"):                      ("stopping", "_estop"),
    ("pausing", "manual"):                     ("pausing", "_manual"),
    ("pausing", "printer reset"):              ("reset", "_printer_reset"),
    ("pausing", "printer halted"):             ("halting", "_printer_halted"),
    ("pausing", "cold extrusion"):             ("halting", "_cold_extrusion"),
    ("pausing", "link lost"):                  ("failing", "_link_lost"),
    ("pausing", "port lost"):                  ("disconnected", "_port_lost"),
    ("pausing", "error"):                      ("failed", "_say"),

    ("paused", "resume"):                      ("printing", "_resume"),
    ("paused", "cancel"):                      ("cancelling", "_cancel"),
    ("paused", "estop"):                       ("stopping", "_estop"),
    ("paused", "manual"):                      ("paused", "_manual"),
    ("paused", "printer reset"):               ("reset", "_printer_reset"),
    ("paused", "printer halted"):              ("halting", "_printer_halted"),
    ("paused", "link lost"):                   ("failing", "_link_lost"),
    ("paused", "port lost"):                   ("disconnected", "_port_lost"),
    ("paused", "error"):                       ("failed", "_say"),

    ("cancelling", "all acknowledged"):        ("cancelled", "_cancelled"),
    ("cancelling", "estop"):                   ("stopping", "_estop"),
    ("cancelling", "manual"):                  ("cancelling", "_manual"),
    ("cancelling", "printer reset"):           ("reset", "_printer_reset"),
    ("cancelling", "printer halted"):          ("halting", "_printer_halted"),
    ("cancelling", "link lost"):               ("failing", "_link_lost"),
    ("cancelling", "port lost"):               ("disconnected", "_port_lost"),
    ("cancelling", "error"):                   ("failed", "_say"),

    ("stopping", "printer halted"):            ("stopped", "_stop_confirmed"),
    ("stopping", "printer reset"):             ("stopped", "_stop_confirmed"),  # the UM2's board reset
    ("stopping", "grace over"):                ("stopped", "_stop_unconfirmed"),  # ESTOP_GRACE_S without a word
    ("stopping", "manual"):                    ("stopping", "_manual"),
    ("stopping", "link lost"):                 ("failed", "_say"),
    ("stopping", "port lost"):                 ("disconnected", "_port_lost"),

    # a stopped job on a printer that may still answer: heaters off, head lifted, then say which
    ("halting", "all acknowledged"):           ("halted", "_secured"),
    ("halting", "secure wait over"):           ("halted", "_not_secured"),
    ("halting", "link lost"):                  ("halted", "_not_secured"),
    ("halting", "printer reset"):              ("halted", "_secured_by_reset"),
    ("halting", "port lost"):                  ("disconnected", "_port_lost"),
    ("halting", "estop"):                      ("stopping", "_estop"),
    ("failing", "all acknowledged"):           ("failed", "_secured"),
    ("failing", "secure wait over"):           ("failed", "_not_secured"),
    ("failing", "link lost"):                  ("failed", "_not_secured"),
    ("failing", "printer reset"):              ("failed", "_secured_by_reset"),
    ("failing", "port lost"):                  ("disconnected", "_port_lost"),
    ("failing", "estop"):                      ("stopping", "_estop"),
    ("stopping", "error"):                     ("failed", "_say"),

    # an ended job only opens again (resume from a line, or print again)
    ("done", "open"):                          ("connecting", "_connect"),
    ("cancelled", "open"):                     ("connecting", "_connect"),
    ("stopped", "open"):                       ("connecting", "_connect"),
    ("halted", "open"):                        ("connecting", "_connect"),
    ("reset", "open"):                         ("connecting", "_connect"),
    ("disconnected", "open"):                  ("connecting", "_connect"),
    ("failed", "open"):                        ("connecting", "_connect"),
}


@dataclass(frozen=True)
class JobSettings:
    timeout_s: float = 5.0  # no reply this long while lines are in flight: probe
    max_timeouts: int = 12  # silent probes in a row before the link counts as lost
    boot_wait_s: float = 3.0  # boards that do not reset on open never say `start`
    poll_s: float = 2.0  # M105 this often
    max_in_flight: Optional[int] = None  # 1: one line at a time (default: the printer's slots)
    park_lift_mm: float = 10.0  # Z lift of a park, a cancel and a resume
    secure_wait_s: float = SECURE_WAIT_S  # after a stop, the safe sequence's oks are awaited this long


class JobControl:
    """See the module docstring. Times are seconds on the caller's monotonic clock; ``settings``
    are ``JobSettings``'s fields."""

    def __init__(self, file: gcode.Job | Iterable[str], profile, **settings):
        self.file = file if isinstance(file, gcode.Job) else gcode.read_job(file)
        self.profile = profile
        self.settings = JobSettings(**settings)
        # Lines the printer may hold without having executed them (its command slots and planner
        # blocks): a resume starts at the layer where the oldest of those lies.
        self.unexecuted_margin_lines = profile.link.command_slots + profile.link.planner_blocks
        self.state = "new"
        self.reason = ""
        self.resume_line: Optional[int] = None
        self.resume_layer: Optional[int] = None
        self.temperatures = Temperatures(None, None, None, None)
        self.acked_index = -1  # highest job line the printer acknowledged
        self.protocol: Optional[Protocol] = None
        self.started_s: Optional[float] = None
        self._next = 0  # next job line to hand to the protocol
        self._first_line = 0  # where this session started streaming
        self._final_sync_queued = False
        self._prelude: list = []  # commands before the file goes on (after a reset)
        self._parked_state: Optional[gcode.MachineState] = None
        self._boot_deadline_s = 0.0
        self._next_poll_s = 0.0
        self._estop_deadline_s = 0.0
        self._estop_next_s = 0.0
        self._estop_heard = False  # the printer said something after the M112 (so it had not stopped)
        self._secure_deadline_s = 0.0
        self._secure_started_s = 0.0
        self._secure_why = ""  # the reason of the stop that the safe sequence follows
        self._acked_steps: set = set()  # which of the safe sequence's steps the printer acknowledged
        self._secure_steps: list = []
        self._moves_refused = False  # the firmware said it is stopped (UM2): it ignores moves
        self._heat_samples: list = []  # (t_s, hotend_c, bed_c) of the last two reports
        self._hardware_fault = False  # a heater fault (or a file that extrudes cold): no resume is offered
        self._first_extrusion: Optional[int] = None  # the job line the heat check stands before (None: passed)
        self._last_push: Optional[int] = None  # the file's last line that pushes filament
        self._heat_check_queued = False
        self._cold_reports = 0
        self._m108_next_s = 0.0  # while a cancel waits on M109/M190 (Marlin 2): M108 again then
        self._heat_report_s = -1e9  # when the printer last printed a heating wait's report
        self._last_error: Optional[str] = None

    @property
    def total(self) -> int:
        return len(self.file.lines)

    @property
    def wants_board_reset(self) -> bool:
        """An emergency stop now needs the board reset by the transport (the UM2 has no M112)."""
        return self.profile.link.dialect == "um2" and self.state in ACTIVE + SECURING

    def next_deadline_s(self) -> Optional[float]:
        """When ``tick`` or ``data_to_send`` next has something to do by itself (None: only on input)."""
        times = [self.protocol.next_deadline_s()] if self.protocol is not None else []
        if self.state == "connecting":
            times.append(self._boot_deadline_s)
        if self.state in ACTIVE + ("stopping",):
            times.append(self._next_poll_s)
        if self.state == "stopping":
            times += [self._estop_next_s, self._estop_deadline_s]
        if self.state in SECURING:
            times.append(self._secure_deadline_s)
        times = [t for t in times if t is not None]
        return min(times) if times else None

    # -- inputs ------------------------------------------------------------------------------------------

    def open(self, port: str, now_s: float, from_line: int = 0) -> list:
        """The transport is opening ``port``: a new session that streams from job line ``from_line``."""
        return self._fire("open", now_s, (port, from_line))

    def resume_from(self, line: Optional[int] = None, layer: Optional[int] = None) -> int:
        """Plan the way back for the next ``open``: re-home XY, restore temperatures, Z, E, modes and
        position as the file has them at job line ``line`` (0-based) or at the start of ``layer``
        (default: the resume point offered). Returns the line to open from."""
        if line is None:
            line = self.file.layer_start(layer) if layer is not None else (self.resume_line or 0)
        st = self._state_at(line)
        self._prelude = sequences.resume_after_reset(st, self.profile, self.settings.park_lift_mm)
        return line

    def command(self, command, now_s: float) -> list:
        return self._fire(_INPUT_OF[type(command)], now_s, command)

    def port_lost(self, reason: str, now_s: float) -> list:
        return self._fire("port lost", now_s, reason)

    def fail(self, reason: str, now_s: float) -> list:
        return self._fire("error", now_s, reason)

    def transport_failed(self, error: str, opened: bool, now_s: float) -> list:
        """The port could not be opened (``opened`` False), or failed while open (the cable came out)."""
        if not opened:
            return self.fail(f"cannot open the port ({error}); is the printer connected, and is no other program "
                             "(Cura, OctoPrint) using it?", now_s)
        return self.port_lost(f"the printer went away ({error}); reconnect and resume", now_s)

    def tick(self, now_s: float) -> list:
        if self.state == "connecting" and now_s >= self._boot_deadline_s:
            return self._fire("boot wait over", now_s)
        if self.state == "stopping" and now_s >= self._estop_deadline_s:
            return self._fire("grace over", now_s)
        if self.state in SECURING and now_s >= self._secure_deadline_s:
            if now_s - self._heat_report_s < 2.5 and now_s - self._secure_started_s < SECURE_HEATING_WAIT_S:
                self._secure_deadline_s = now_s + 2.5  # still in a heating wait: the heaters-off is behind it
                return []
            return self._fire("secure wait over", now_s)
        if self.state == "stopping" and now_s >= self._estop_next_s:
            # Marlin reads M112 only when it reads serial at all (not while its queue is full)
            self._estop_next_s = now_s + ESTOP_REPEAT_S
            self.protocol.send_immediately("M112")
        return []

    def data_to_send(self, now_s: float) -> bytes:
        if self.state == "printing":
            self._feed()
        if self.state in ACTIVE + ("stopping",) + SECURING and now_s >= self._next_poll_s:
            self._next_poll_s = now_s + self.settings.poll_s
            if not self.protocol.is_queued("M105"):
                self.protocol.queue("M105", None)
        return self.protocol.data_to_send(now_s) if self.protocol is not None else b""

    def receive_data(self, data: bytes, now_s: float) -> list:
        if self.protocol is None or self.state in TERMINAL:
            return []
        out: list = []
        for event in self.protocol.receive_data(data, now_s) + self.protocol.tick(now_s):
            out += self._on_protocol_event(event, now_s)
            if self.state in TERMINAL:
                return out
        if self.protocol.idle and not (self.state == "printing" and self._next < self.total):
            out += self._fire("all acknowledged", now_s)
        return out

    # -- the machinery -----------------------------------------------------------------------------------

    def _fire(self, what: str, now_s: float, arg=None) -> list:
        row = TRANSITIONS.get((self.state, what))
        if row is None:
            return []
        state, action = row
        reason = getattr(self, action)(now_s, arg)
        if state == self.state:
            return []
        self.state, self.reason = state, reason or ""
        if state in RESUMABLE and not self._hardware_fault:
            self.resume_line, self.resume_layer = self.resume_point()
        else:
            self.resume_line = self.resume_layer = None
        return [StateChanged(state, self.reason, self.resume_line, self.resume_layer)]

    def _on_protocol_event(self, ev, now_s: float) -> list:
        if self.state == "connecting" and not isinstance(ev, (Received, PrinterReset)):
            return []  # the boot banner: only its `start` matters
        if self.state == "stopping" and isinstance(ev, Received):
            self._estop_heard = True
        return getattr(self, _ON_EVENT[type(ev)])(ev, now_s)

    def _on_received(self, ev: Received, now_s) -> list:
        if _WAIT_REPORT.search(ev.text):
            self._heat_report_s = now_s
        return [TrafficLine("<-", ev.text)]

    def _on_acked(self, ev: Acked, now_s) -> list:
        if ev.tag == _HEAT_CHECK and self.state == "printing":
            return self._heat_checked(now_s)
        if isinstance(ev.tag, str) and self.state in SECURING:
            self._acked_steps.add(ev.tag)  # a step of the safe sequence
            return []
        if not (isinstance(ev.tag, int) and ev.tag > self.acked_index):
            return []  # the protocol's own lines, the job's sequences, a late ok
        self.acked_index = ev.tag
        return [self._progress(now_s)]

    def _on_temperatures(self, ev: Temperatures, now_s) -> list:
        self.temperatures = merged_temperatures(self.temperatures, ev)
        self._heat_samples = (self._heat_samples + [(now_s, self.temperatures.hotend_c, self.temperatures.bed_c)])[-2:]
        if self.state == "cancelling" and self._m108_next_s and now_s >= self._m108_next_s \
                and now_s - self._heat_report_s < 1.5:
            self.protocol.send_now("M108")  # a second wait queued behind the first (M190 then M109)
            self._m108_next_s = now_s + M108_REPEAT_S
        return [self.temperatures]

    def _on_reset(self, ev: PrinterReset, now_s) -> list:
        return self._fire("printer reset", now_s)

    def _on_halted(self, ev: PrinterHalted, now_s) -> list:
        return [PrinterMessage(ev.text)] + self._fire("printer halted", now_s, ev.text)

    def _on_link_lost(self, ev: LinkLost, now_s) -> list:
        return self._fire("link lost", now_s, ev.text)

    def _on_host_action(self, ev: HostAction, now_s) -> list:
        """The printer's own menu asked to pause, resume or cancel."""
        command = _HOST_ACTIONS.get(ev.action.split(" ", 1)[0].lower())
        return self.command(command, now_s) if command is not None else []

    def _on_message(self, ev, now_s) -> list:
        if COLD_EXTRUSION in ev.text.lower() and self.state in ("printing", "pausing") and not self._cold_by_design():
            return [PrinterMessage(ev.text)] + self._fire("cold extrusion", now_s, ev.text)
        if ev.text.lower().startswith("error:"):
            self._last_error = ev.text  # the cause a halt that follows may not repeat
        if self.state in SECURING and "stopped due to errors" in ev.text.lower():
            self._moves_refused = True  # the UM2 while stopped: moves are acknowledged and ignored
        return [PrinterMessage(ev.text)]

    def _on_fallback(self, ev: FallbackToSingleLine, now_s) -> list:
        return [PrinterMessage(ev.text), TrafficLine("··", repr(ev))]

    def _on_link_trouble(self, ev, now_s) -> list:
        return [TrafficLine("··", repr(ev))]  # what the host made of the replies just logged

    def _on_nothing(self, ev, now_s) -> list:
        return []

    def _feed(self) -> None:
        proto = self.protocol
        while proto.queued < FEED_AHEAD_LINES and self._next < self.total:
            if self._next == self._first_extrusion:
                # Before the first extrusion: a temperature report that comes after every line before it
                # has run (its M105 runs after them) must show the hot end hot.
                if not self._heat_check_queued:
                    proto.queue("M105", _HEAT_CHECK)
                    self._heat_check_queued = True
                return
            proto.queue(self.file.lines[self._next].command, self._next)
            self._next += 1
        if self._next >= self.total and not self._final_sync_queued:
            # the UM2 acknowledges moves when it stores them: "done" waits for M400's ok, which
            # comes when the last move has been made
            proto.queue("M400", None)
            self._final_sync_queued = True

    def _take_back(self, dropped: list) -> None:
        """Job lines the protocol had not sent go out again later (after a resume)."""
        lines = [tag for _, tag in dropped if isinstance(tag, int)]
        if any(tag == _HEAT_CHECK for _, tag in dropped):
            self._heat_check_queued = False  # asked again when the feed goes on
        if lines:
            self._next = min(min(lines), self._next)
            self._final_sync_queued = False

    def _state_at(self, index: int) -> gcode.MachineState:
        """The machine state the file has reached before job line ``index``, by the firmware's rules."""
        dialect = self.profile.link.dialect
        start = gcode.MachineState(marlin1=dialect == "um2", e_apart=dialect == "prusa")
        return gcode.state_after((jl.command for jl in self.file.lines[: max(index, 0)]), start)

    def resume_point(self) -> tuple:
        """Where a resume would go on if the job stopped now, (job line, layer), both 0-based: the oldest job line the printer may have acknowledged without executing it, and its layer.
        A resume goes on there, within the layer: it lays again at most the lines the printer can
        hold (``unexecuted_margin_lines``), where going back to the layer's start would lay the whole
        layer's part over itself again."""
        if not self.file.lines:
            return 0, 0
        i = max(min(self.acked_index - self.unexecuted_margin_lines, self.total - 1), 0)
        return i, max(self.file.lines[i].layer, 0)

    def _progress(self, now_s: float) -> JobProgress:
        i = self.acked_index
        jl = self.file.lines[i]
        fraction = self.file.fraction_done(i)
        elapsed_s = now_s - (self.started_s if self.started_s is not None else now_s)
        eta_s = elapsed_s * (1 - fraction) / fraction if fraction > 0.005 else None
        return JobProgress(i + 1, self.total, jl.layer, self.file.layer_count, 100.0 * fraction, eta_s)

    # -- actions (see TRANSITIONS): each returns the reason shown with the new state ------------------------

    def _say(self, now_s, reason):
        return reason

    def _connect(self, now_s, arg):
        port, from_line = arg
        link = self.profile.link
        self.protocol = Protocol(
            link.rx_buffer_bytes, link.command_slots, baud=link.baud, max_in_flight=self.settings.max_in_flight,
            timeout_s=self.settings.timeout_s, max_timeouts=self.settings.max_timeouts,
            resend_ok=True if link.dialect in ("um2", "prusa") else None,  # Marlin 2: 2.0.x sends none
            # Marlin 2 runs a line that reaches it without its N (the tail of a line cut by the
            # buffer flush after an error) unchecked; the UM2 and Prusa drop it for its `*`. On a link that
            # has corrupted a line once, one line in flight leaves nothing on the wire to be cut.
            fallback_resends=1 if link.dialect == "marlin2" else 8,
            echo_lines=True,
        )
        self._next = from_line
        self._first_line = from_line  # "done" counts the lines sent, not the file's
        self.acked_index = from_line - 1
        self._final_sync_queued = False
        self._parked_state = None
        self._hardware_fault = False
        self._first_extrusion, self._last_push = self._e_moves(from_line)
        self._heat_check_queued = False
        self._cold_reports = 0
        self._m108_next_s = 0.0
        self._boot_deadline_s = now_s + self.settings.boot_wait_s
        return f"opening {port}"

    def _begin(self, now_s, arg):
        self.protocol.begin(now_s)
        for command in self._prelude:
            self.protocol.queue(command, None)
        self._prelude = []
        self.started_s = now_s
        self._next_poll_s = now_s + self.settings.poll_s
        return ""

    def _before_start(self, now_s, arg):
        return "before the job started"

    def _finished(self, now_s, arg):
        return f"{self.total - self._first_line} lines in {now_s - self.started_s:.1f} s"

    def _manual(self, now_s, command: Manual):
        line = gcode.strip(command.line)
        if line:
            self.protocol.queue(line, None)

    def _pause(self, now_s, command: Pause):
        self._take_back(self.protocol.clear_queue())
        st = self._state_at(self._next)
        self._parked_state = st if command.park else None
        if command.park:
            for line in sequences.park(st, self.profile, self.settings.park_lift_mm):
                self.protocol.queue(line, None)
        self.protocol.queue("M400", None)  # its ok comes when the head has stopped: then "paused"
        return ""

    def _paused(self, now_s, arg):
        return "parked" if self._parked_state is not None else ""

    def _resume(self, now_s, arg):
        if self._parked_state is not None:
            for line in sequences.unpark(self._parked_state, self.profile):
                self.protocol.queue(line, None)
            self._parked_state = None
        return ""

    def _cancel(self, now_s, arg):
        self.protocol.abandon()
        self._next = self.total
        self._final_sync_queued = True
        for line in sequences.cancel(self._state_at(self.acked_index + 1), self.profile, self.settings.park_lift_mm):
            self.protocol.queue(line, None)
        return self._break_heating_wait(now_s)

    def _break_heating_wait(self, now_s) -> str:
        """A cancel while M109/M190 waits: the heaters-off queued behind it would wait for the target."""
        waiting = self._heating_wait(now_s)
        if waiting is None:
            return ""
        eta = self._heat_eta_s(waiting)
        wait = f"about {eta:.0f} s" if eta is not None else "until it reaches its target"
        if self.profile.link.dialect != "marlin2":  # Marlin 1.0 and Prusa-Firmware have no M108
            name = "UM2" if self.profile.link.dialect == "um2" else "Prusa"
            return (f"the {name} firmware cannot break off {waiting} (it has no M108): the heaters go off when it "
                    f"has reached the target, {wait} from now")
        self.protocol.send_now("M108")  # Marlin 2's emergency parser ends the wait at once
        self._m108_next_s = now_s + M108_REPEAT_S
        return (f"M108 sent to break off {waiting}; a firmware built without EMERGENCY_PARSER finishes the "
                f"wait first ({wait})")

    def _heating_wait(self, now_s) -> Optional[str]:
        """The M109/M190 the printer waits in: its wait reports came lately (``W:``; the UM2's
        ``E:0``), and of the waits sent lately the first whose target the reports say is not reached.
        (Which line is oldest in flight cannot say: the UM2 acknowledges moves before the M109.)"""
        if now_s - self._heat_report_s > 2.5:
            return None
        t = self.temperatures
        start = max(self._first_line, self.acked_index - 2 * self.unexecuted_margin_lines)
        sent = [jl.command for jl in self.file.lines[start: self._next] if gcode.code(jl.command) in ("M109", "M190")]
        for command in sent:
            target_c = gcode.words(command).get("S", gcode.words(command).get("R", 0.0))
            now_c = t.hotend_c if gcode.code(command) == "M109" else t.bed_c
            if now_c is not None and now_c < target_c - 2.0:
                return command
        return None  # at the target: what is left of the wait is its residency (seconds)

    def _heat_eta_s(self, waiting: str) -> Optional[float]:
        """Seconds until the heater that ``waiting`` (M109/M190) waits for reaches its target, at the
        rate of the last two reports (or a guess)."""
        target_c = gcode.words(waiting).get("S", gcode.words(waiting).get("R"))
        i = 1 if gcode.code(waiting) == "M109" else 2
        if target_c is None or not self._heat_samples or self._heat_samples[-1][i] is None:
            return None
        rate = HEAT_RATE_GUESS_C_S
        if len(self._heat_samples) == 2 and self._heat_samples[0][i] is not None:
            (t0, *c0), (t1, *c1) = self._heat_samples
            if t1 > t0 and c1[i - 1] > c0[i - 1]:
                rate = (c1[i - 1] - c0[i - 1]) / (t1 - t0)
        return max(target_c - self._heat_samples[-1][i], 0.0) / rate

    def _cancelled(self, now_s, arg):
        return "heaters off, head lifted"

    def _estop(self, now_s, command: EmergencyStop):
        self.protocol.abandon()
        self._next = self.total
        self._final_sync_queued = True
        reason = "emergency stop: M112 sent"
        if self.profile.link.dialect == "um2":
            reason += ("; the UM2 firmware ignores M112, so the board was reset" if command.board_reset else
                       "; the UM2 firmware ignores M112 and this port cannot reset the board: "
                       "switch the printer off if it still moves or heats")
            for line in ("M104 S0", "M140 S0"):
                self.protocol.queue(line, None)
        self._estop_deadline_s = now_s + ESTOP_GRACE_S
        self._estop_next_s = now_s + ESTOP_REPEAT_S
        self._estop_heard = False
        return reason

    def _stop_confirmed(self, now_s, text):
        return self.reason + (f"; the printer: {text}" if text else "; the printer restarted")

    def _stop_unconfirmed(self, now_s, arg):
        if self._estop_heard:
            return (self.reason + f"; the printer kept answering for {ESTOP_GRACE_S:.0f} s and never said it "
                    "stopped: it may still be heating and moving — switch it off at its power switch")
        return self.reason + f"; the printer stopped answering ({ESTOP_GRACE_S:.0f} s without a word)"

    def _printer_reset(self, now_s, arg):
        line, layer = self.resume_point()
        return f"printer reset — offer resume at line {line + 1}, layer {layer + 1}"

    def _printer_halted(self, now_s, text):
        said = f"{self._last_error}; {text}" if self._last_error else text
        advice = next((a for words, a in _HALT_ADVICE if any(w in said.lower() for w in words)), None)
        reason = f"the printer stopped itself: {said}" + (f" — {advice}" if advice else "")
        if any(k in said.lower() for k in HEATER_FAULTS):
            self._hardware_fault = True
            reason += f"; {HEATER_FAULT_ADVICE}"
        return self._secure(now_s, reason)

    def _cold_extrusion(self, now_s, text):
        t = self.temperatures.hotend_c
        at = f"the hot end was last reported at {t:.0f} °C, " if t is not None else ""
        line, layer = self.resume_point()
        reason = (f"the printer refused to extrude ({text.strip()}): {at}under its minimum of "
                  f"{self.profile.limits.min_extrude_c:.0f} °C, so the moves it ran from about line {line + 1} "
                  f"(layer {layer + 1}) on, of the {self.acked_index + 1} lines it acknowledged, laid no plastic — "
                  "check that the hot end heats (its heater and sensor cables, the file's M104/M109) and "
                  f"that nothing turned it off, then resume from layer {layer + 1}")
        return self._secure(now_s, reason)

    def _e_moves(self, from_line: int):
        """The first job line at or after ``from_line`` that moves the extruder (the firmware refuses
        any E move below its minimum temperature), and the last that pushes filament (None, None)."""
        st = self._state_at(from_line)
        first = last_push = None
        for i in range(from_line, self.total):
            command = self.file.lines[i].command
            after = st.after(command)
            if after.e != st.e and gcode.code(command) in ("G0", "G1", "G2", "G3"):
                first = i if first is None else first
                last_push = i if after.e > st.e else last_push
            st = after
        return first, last_push

    def _cold_by_design(self) -> bool:
        """The refusal is of a move the file meant to make cold: it has turned the hot end off (below
        the minimum) by the lines acknowledged, and pushes no more filament after them (its end code
        retracting as the nozzle cools). A heater turned down mid-print with more to extrude is not."""
        st = self._state_at(self.acked_index + 1)
        done_pushing = self._last_push is None or self._last_push <= self.acked_index
        return st.hotend_c < self.profile.limits.min_extrude_c and done_pushing

    def _heat_checked(self, now_s) -> list:
        """The report after every line before the first extrusion: go on, or stop before any plastic
        is pushed through a cold nozzle."""
        i, self._first_extrusion = self._first_extrusion, None
        target_c = self._state_at(i).hotend_c
        minimum_c = self.profile.limits.min_extrude_c
        need_c = max(target_c - HEATED_WITHIN_C, minimum_c) if target_c > 0 else minimum_c
        now_c = self.temperatures.hotend_c
        if now_c is None or now_c >= need_c:
            return []
        self._cold_reports += 1
        if self._cold_reports < HEAT_CHECK_REPORTS:  # ask again: one garbled reply stops no job
            self._first_extrusion, self._heat_check_queued = i, False
            return []
        self._hardware_fault = True  # not worth a resume: nothing was extruded
        return self._fire("too cold", now_s, (i, now_c, target_c))

    def _too_cold(self, now_s, arg):
        i, now_c, target_c = arg
        jl = self.file.lines[i]
        waits = any(gcode.code(x.command) == "M109" for x in self.file.lines[:i])
        minimum_c = self.profile.limits.min_extrude_c
        if target_c <= 0:
            why = (f"the file sets no hot-end temperature before it (the printer refuses to extrude below "
                   f"{minimum_c:.0f} °C): heat the hot end first (M109 S<the material's temperature>)")
        elif waits:
            why = (f"the file's M109 waited for {target_c:.0f} °C and the hot end did not get there: check its heater "
                   "and its sensor cable")
        else:
            why = (f"the file sets {target_c:.0f} °C but nothing before it waits for the heat: "
                   f"add M109 S{target_c:.0f} before that line")
        reason = (f"not extruding: line {jl.file_line} is the file's first extrusion and the hot end is at "
                  f"{now_c:.0f} °C — {why}; nothing was extruded")
        return self._secure(now_s, reason)

    def _link_lost(self, now_s, text):
        return self._secure(now_s, text)

    def _port_lost(self, now_s, reason):
        return (f"{reason}; until then the printer may still be heating and running the lines it holds: "
                "switch it off if you do not reconnect soon")

    def _secure(self, now_s, why: str) -> str:
        """Whatever stopped the job, a printer that still answers gets its heaters off and its head
        lifted off the part; halting errors no longer stop the sending (the UM2 answers while
        "stopped"; a killed Marlin answers nothing, and the wait for it is bounded)."""
        self._secure_why = why
        self._acked_steps = set()
        self._moves_refused = False
        self._next = self.total
        self._final_sync_queued = True
        self._secure_steps = sequences.make_safe(self._state_at(self.acked_index + 1), self.profile,
                                                 self.settings.park_lift_mm)
        self.protocol.clear_queue()
        if self.protocol.state != "lost":
            self.protocol.go_on_after_halt()  # its numbering goes on: oks still due are the old lines'
        else:
            self.protocol.halts = False
            self.protocol.begin(now_s)  # the link failed: numbering afresh (M110) reaches a printer that lost track
        for line in self._secure_steps:
            self.protocol.queue(line, line)
        self._secure_deadline_s = now_s + self.settings.secure_wait_s
        self._secure_started_s = now_s
        return f"{why}; turning the heaters off and lifting the head"

    def _secured(self, now_s, arg):
        heaters = {"M104 S0", "M140 S0"} <= self._acked_steps
        lift = next((c for c in self._secure_steps if c.startswith("G1 Z")), None)
        said = "the printer answered: " + ("heaters off" if heaters else "heaters may still be on")
        if lift is None:
            said += "; the head is at the top already"
        elif self._moves_refused:
            said += "; its firmware is stopped and ignores moves, so the head stays on the part: keep clear of it"
        elif lift in self._acked_steps:
            said += f", head lifted {lift.split()[1][1:]} mm"
        return f"{self._secure_why}; {said}"

    def _not_secured(self, now_s, arg):
        return (f"{self._secure_why}; the printer no longer answers, so its heaters could not be turned off from "
                "here (Marlin turns them off when it halts itself, but that cannot be confirmed): switch the "
                "printer off at its power switch and let it cool, then check the cable and the port")

    def _secured_by_reset(self, now_s, arg):
        return f"{self._secure_why}; the printer restarted, which turns its heaters off"


_ON_EVENT = {
    Received: "_on_received", Acked: "_on_acked", Temperatures: "_on_temperatures", PrinterReset: "_on_reset",
    PrinterHalted: "_on_halted", LinkLost: "_on_link_lost", HostAction: "_on_host_action", Message: "_on_message",
    Busy: "_on_message", FallbackToSingleLine: "_on_fallback", ResendRequested: "_on_link_trouble",
    Timeout: "_on_link_trouble", Position: "_on_nothing", Garbage: "_on_nothing",
}
# What the operator can do about a halt, by the printer's own words (the first that fits).
_HALT_ADVICE = (
    (("mintemp", "maxtemp"), "check the temperature sensor and its cable; once fixed, send M999 or reset "
                             "the printer"),
    (("endstop",), "check the endstop and its cable, then send M999"),
    (("kill()",), "reset the printer (switch it off and on) before printing again"),
    (("stopped due to errors",), "fix what it names, then send M999"),
)
_HOST_ACTIONS = {"pause": Pause(park=False), "paused": Pause(park=False), "resume": Resume(),
                 "resumed": Resume(), "cancel": Cancel()}


_WAIT_REPORT = re.compile(r"T:\s*-?[\d.]+.*(?:\bW:|\bE:0\b)")  # M109/M190 reports, both dialects


def merged_temperatures(old: Temperatures, new: Temperatures) -> Temperatures:
    """A report names only some heaters (M109's lines: the hot end): the others keep their values."""
    return Temperatures(*(b if b is not None else a for a, b in zip(
        (old.hotend_c, old.hotend_target_c, old.bed_c, old.bed_target_c),
        (new.hotend_c, new.hotend_target_c, new.bed_c, new.bed_target_c))))

