"""The host side of the Marlin serial protocol as a state machine without I/O (like h11).

Feed it what the printer sent, ask it what to send, tell it the time::

    proto = Protocol(rx_buffer_bytes=128, command_slots=8, baud=250000)
    proto.begin(now_s)                      # after the printer's `start`: M110, numbering from 1
    proto.queue("G28")                      # commands in order; ``tag`` comes back in Acked events
    wire.write(proto.data_to_send(now_s))   # framed lines that fit the printer's buffers now
    for event in proto.receive_data(wire.read(), now_s): ...
    for event in proto.tick(now_s): ...     # timeouts; call it a few times a second

What it does (facts in shared/reference/marlin-protocol.md):

- Frames every line as ``N<n> <command>*<xor>\\n``; ``begin()`` sends ``N0 M110 N0`` so the printer
  expects N1 next.
- Flow control by character counting: lines in flight never exceed the printer's receive buffer
  (``rx_buffer_bytes - 1`` usable, as on the AVR) nor its command slots; ``max_in_flight=1`` is the
  one-line-at-a-time fallback, which it also falls back to by itself when resends pile up.
- ``ok`` frees the oldest line in flight; ``ok N<n> P<p> B<b>`` (ADVANCED_OK) frees every line up to
  N. An ``ok T:...`` answers the oldest M105 not answered yet and proves that every line sent before
  that M105 has been acknowledged, so lost ``ok``s are written off there (that is how it
  resynchronises; the host polls M105 anyway for the temperatures).
- ``Resend: <n>`` after an ``Error:`` line (with or without a following ``ok``): rewinds once. The
  lines that were in flight behind the bad one each cause another error and ``Resend: <n>`` (or are
  flushed silently); those repeats are ignored, and nothing is resent until they have drained (or a
  short quiet time has passed), so the printer's buffer flush cannot eat the retransmission. The
  flush can cut a line still arriving: Marlin 2 runs its tail, which has lost its ``N``, unchecked
  (the UM2 drops it for its ``*``); no host that keeps lines in flight can rule that out, which is
  why ``fallback_resends`` (resends within ``fallback_window_lines`` before going to one line at a
  time) is 1 for Marlin 2 in ``printer.stream``. A line whose ``N`` was corrupted is lost without a
  Resend: the UM2 says ``No Line Number with checksum``, Marlin 2 echoes it as an unknown command
  with our checksum in it and an ``ok`` that is no line's; either way the host probes at once. An
  error about line n once n has gone out again is about the retransmission, never a repeat. A
  ``Resend:`` with no ``Error:`` before it (a duplicate, a glitch) is ignored; a request for a line
  not sent yet means nothing is missing; one far behind the window means the printer lost track.
- ``echo:busy:``, temperature reports (M105 replies, M155 auto-reports, the lines printed during
  M109/M190 in both dialects), M114 positions, ``wait``, ``//action:`` host actions.
- ``start`` (the printer was reset): everything in flight is void, nothing more is sent until
  ``begin()`` is called again; a ``PrinterReset`` event says so.
- ``Error:`` lines that say the firmware stopped itself (``HALTING_ERRORS``: halted, kill(),
  stopped due to errors, thermal runaway, MINTEMP/MAXTEMP, heating failed): ``PrinterHalted`` and
  nothing more is sent. Any other ``Error:`` is a ``Message`` and the print goes on; a ``Resend:``
  right after one is obeyed, whatever its wording.
- Unknown lines become ``Message`` events, undecodable ones ``Garbage``; nothing raises.
- Progress is lines acknowledged, not bytes received: no ``ok`` for ``timeout_s`` while lines are in
  flight sends a numbered ``M105`` probe (every Marlin answers it; a printer still waiting for a lost
  line answers with a Resend instead), whatever else the printer says (``wait``, ``echo:busy``,
  temperatures: a printer can talk and still be stuck). Only while a command that waits
  (``WAITING_COMMANDS``: M109, M190, G28, ...) is among the lines the printer can be holding (its
  slots and receive buffer; not "oldest in flight": the UM2 acknowledges the moves behind an M109 on
  receipt, and those oks are credited to the M109) does its talk count, for at most ``wait_limit_s``. The lines in flight stay counted until the probe's reply settles them (a
  slow printer still acks them), and after ``max_timeouts`` probes in a row without an ``ok`` it gives
  up with ``LinkLost``.
- An ``Error:`` that names the printer's last line (``Last Line: k``, Marlin and Prusa wordings) says
  which line was rejected: a ``Resend:`` after it for a line never sent is taken for k+1 (its number
  was garbled), so the rejected line is sent again and never counted as acknowledged.
- ``M999`` goes out alone (nothing behind it: the firmware renumbers), and the ``Resend: k`` it answers
  with (Marlin 1.0: the line after the last one before its stop, 1 if it never stopped) is where the
  numbering goes on, not a request to resend.
- One line rejected more than ``max_resends_per_line`` times (too long for the printer's buffer,
  garbled on every try) gives up with ``LinkLost`` naming the line: every retry loop has a bound.
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Optional

# ---------------------------------------------------------------------------------------------
# Events


@dataclass(frozen=True)
class Acked:
    """The printer acknowledged the line queued with ``tag`` (or wrote its ok off at a resync)."""

    line_number: int
    command: str
    tag: Any


@dataclass(frozen=True)
class Temperatures:
    hotend_c: Optional[float]
    hotend_target_c: Optional[float]
    bed_c: Optional[float]
    bed_target_c: Optional[float]


@dataclass(frozen=True)
class Position:
    x: float
    y: float
    z: float
    e: float


@dataclass(frozen=True)
class ResendRequested:
    line_number: int
    ignored: bool  # a repeat caused by lines already in flight, or a number never sent
    reason: str


@dataclass(frozen=True)
class Busy:
    text: str


@dataclass(frozen=True)
class Message:
    text: str


@dataclass(frozen=True)
class HostAction:
    """``//action:<name>`` from the printer (its own menu asked the host to pause, cancel ...)."""

    action: str


@dataclass(frozen=True)
class Garbage:
    data: bytes


@dataclass(frozen=True)
class Received:
    """One line as it came off the wire (``echo_lines=True``: for the caller's traffic log)."""

    text: str


@dataclass(frozen=True)
class PrinterReset:
    """The printer sent ``start``: it rebooted. Lines in flight are lost, the job must resume."""


@dataclass(frozen=True)
class PrinterHalted:
    """The printer stopped itself (kill, heater fault ...). ``text`` is its own words."""

    text: str


@dataclass(frozen=True)
class Timeout:
    tries: int
    quiet_s: float


@dataclass(frozen=True)
class LinkLost:
    text: str


@dataclass(frozen=True)
class FallbackToSingleLine:
    text: str


# ---------------------------------------------------------------------------------------------


# The text of an unknown command that still carries our checksum but no command word at its start.
_LOST_ITS_N = re.compile(r'command: "(?![GMT]\d)[^"]*\*\d+"?', re.I)


def frame(line_number: int, command: str) -> bytes:
    """``N<n> <command>*<checksum>\\n``: checksum = XOR of every byte before the ``*``."""
    prefix = f"N{line_number} {command}".encode("ascii", "replace")
    cs = 0
    for b in prefix:
        cs ^= b
    return prefix + b"*%d\n" % cs


_RESEND = re.compile(r"^(?:resend|rs)[:\s]\s*N?:?\s*(-?\d+)", re.I)
_TEMP = re.compile(r"(?<![A-Za-z@])(T0?|B):\s*(-?\d+(?:\.\d+)?)(?:\s*/\s*(-?\d+(?:\.\d+)?))?")
_POSITION = re.compile(r"X:\s*(-?[\d.]+)\s*Y:\s*(-?[\d.]+)\s*Z:\s*(-?[\d.]+)\s*E:\s*(-?[\d.]+)")
_ADV_OK = re.compile(r"\b([NPB])(-?\d+)")
# A report printed without its newline, then the ok (UM2 M119: "x_min: openy_max: openz_max: openok")
_GLUED_OK = re.compile(r"^(.*(?:open|TRIGGERED))ok$")
# Errors after which the firmware has stopped itself (Marlin 1.0 as on the UM2, Marlin 2,
# Prusa-Firmware): the job cannot go on. Any other ``Error:`` is shown and the print goes on; one
# followed at once by a ``Resend:`` is about a line, whatever its wording (other firmware and
# emulators word them differently: ``Error: Missing checksum``, ``Error: expected line 99 got 100``).
# Commands the firmware takes long to acknowledge while it says busy or reports temperatures.
WAITING_COMMANDS = ("M109", "M190", "M191", "G28", "G29", "G4", "M400", "M303", "M600")
_LAST_LINE = re.compile(r"last line:?\s*(\d+)", re.I)
HALTING_ERRORS = ("halted", "kill()", "stopped due to errors", "system stopped", "thermal runaway",
                  "mintemp", "maxtemp", "heating failed")


@dataclass
class _InFlight:
    line_number: int
    command: str
    tag: Any
    nbytes: int
    is_m105: bool


@dataclass
class _Rewind:
    """A Resend being obeyed: the lines that were in flight behind line ``line_number`` each cause a
    repeat of it, to be ignored, and nothing is sent until ``hold_until_s`` (their drain time)."""

    line_number: int
    repeats_left: int
    hold_until_s: float


@dataclass
class _Recovery:
    """What the link is in the middle of. Replaced whole by ``Protocol._settle``, the one way back to
    a quiet link (a new session, the printer's reset, a reply timeout)."""

    error_seen: bool = False  # the line just before was an Error: a Resend now is a real request
    probe_due: bool = False  # a line was lost without a word: probe (or retransmit) now, past the window
    rewind: Optional[_Rewind] = None
    stale_resends: int = 0  # requests in a row for lines long gone: at 3, the printer lost track
    oks_not_ours: int = 0  # oks still to come for lines that lost their N (Marlin 2 ran them unnumbered)
    halt_text: Optional[str] = None  # UM2 "Error:0": its next line says what halted it
    never_sent: Optional[int] = None  # the last request was for this line, beyond any sent
    error_last_line: Optional[int] = None  # the Error just seen said "Last Line: k"
    recent_resends: deque = field(default_factory=deque)  # next new line at each resend: the fallback


@dataclass
class _Stats:
    lines_sent: int = 0
    bytes_sent: int = 0
    resends: int = 0
    ignored_resends: int = 0
    timeouts: int = 0
    written_off_oks: int = 0
    garbage_lines: int = 0


class Protocol:
    """See the module docstring. All times are seconds on the caller's monotonic clock."""

    def __init__(
        self,
        rx_buffer_bytes: int = 128,
        command_slots: int = 8,
        *,
        baud: Optional[int] = 250000,
        max_in_flight: Optional[int] = None,
        timeout_s: float = 5.0,
        max_timeouts: int = 12,
        wait_limit_s: float = 1800.0,
        max_resends_per_line: int = 10,
        history_lines: int = 4096,
        fallback_resends: int = 8,
        fallback_window_lines: int = 200,
        resend_ok: Optional[bool] = None,
        echo_lines: bool = False,
    ):
        self.rx_usable_bytes = max(rx_buffer_bytes - 1, 16)  # AVR ring: one byte stays empty
        self.max_lines = max(1, min(command_slots, max_in_flight or command_slots))
        # lines sent after a waiting command that the printer can hold while it waits in it
        self._wait_window_lines = command_slots + self.rx_usable_bytes // 8 + 2
        self._last_wait_n: Optional[int] = None  # the last waiting command sent
        self.bytes_per_s = (baud / 10.0) if baud else None  # 8N1: ten bits a byte
        self.timeout_s = timeout_s
        self.max_timeouts = max_timeouts
        self.wait_limit_s = wait_limit_s
        self.max_resends_per_line = max_resends_per_line
        self.history_lines = history_lines
        self.fallback_resends = fallback_resends
        self.fallback_window_lines = fallback_window_lines
        self.echo_lines = echo_lines  # a Received event before each line's own events
        self.halts = True  # a halting error stops sending (False: a Message, for the safe sequence after a stop)
        self.stats = _Stats()

        self.state = "idle"  # idle (before begin) | ready | reset | halted | lost
        self._pending: deque = deque()  # (command, tag) not yet numbered
        self._history: dict = {}  # line number -> (command, tag)
        self._next_n = 1  # number of the next new line
        self._resend_from: Optional[int] = None  # next history line to retransmit
        self._in_flight: deque = deque()
        self._m105_out: deque = deque()  # line numbers of M105s sent and not answered yet
        self.resend_ok = resend_ok  # does an ok follow each Resend? None: learn it (Marlin 2.0.x: no)
        self._consumed_resend_ok = False
        self._in_flight_bytes = 0
        self._urgent = bytearray()
        self._rx = bytearray()
        self._last_was_resend = False
        self._last_heard_s: Optional[float] = None  # the reply clock: the last ok (or talk while waiting)
        self._last_ok_s = 0.0
        self._timeouts = 0
        self._resends_of: dict = {}  # line number -> times it was resent (until it is acknowledged)
        self._recovery = _Recovery()
        self._now_s = 0.0
        self._m999_n: Optional[int] = None  # an M999 in flight (it goes alone)
        self._renumber_to: Optional[int] = None  # the line its Resend asked for: numbering goes on there

    # -- what the caller asks ------------------------------------------------------------------

    def begin(self, now_s: float) -> None:
        """(Re)start numbering: forget everything in flight and queue ``N0 M110 N0`` first."""
        self.state = "ready"
        self._history.clear()
        self._in_flight.clear()
        self._m105_out.clear()
        self._in_flight_bytes = 0
        self._resend_from = None
        self._settle(new_session=True)
        self._timeouts = 0
        self._last_was_resend = False
        self._last_heard_s = self._last_ok_s = now_s
        self._resends_of.clear()
        self._last_wait_n = None
        self._m999_n = self._renumber_to = None
        self._urgent += frame(0, "M110 N0")
        # M110's own ok: counted like a line so the window stays honest
        self._push_in_flight(_InFlight(0, "M110 N0", None, len(frame(0, "M110 N0")), False))
        self._next_n = 1

    def go_on_after_halt(self) -> None:
        """Send again after a halting error (the safe sequence: a printer that still answers gets
        its heaters off): the numbering and the lines in flight stay as they were, so oks still to
        come for them are not taken for new lines, and halting errors are Messages from now on."""
        self.halts = False
        if self.state == "halted":
            self.state = "ready"

    def queue(self, command: str, tag: Any = None) -> None:
        """Append a stripped command to the outgoing queue (sent in order, numbered when sent)."""
        self._pending.append((command, tag))

    def clear_queue(self) -> list:
        """Drop commands not yet sent (pause, cancel); returns them as (command, tag)."""
        dropped = list(self._pending)
        self._pending.clear()
        return dropped

    def send_now(self, command: str) -> None:
        """A numbered line sent before anything queued, past the window (M108: the firmware's
        emergency parser reads it in the receive path, while the command slots are full)."""
        if self.state == "ready":
            self._urgent += self._send_new(command, None)

    @property
    def oldest_in_flight(self) -> Optional[str]:
        """The command of the oldest line not acknowledged yet (what the printer is busy with)."""
        return next((f.command for f in self._in_flight if f.line_number > 0), None)

    def send_immediately(self, command: str) -> None:
        """Bytes sent before anything else, unnumbered and outside flow control (M112)."""
        self._urgent += command.encode("ascii", "replace") + b"\n"

    @property
    def queued(self) -> int:
        return len(self._pending)

    def is_queued(self, command: str) -> bool:
        """``command`` waits in the queue, not sent yet."""
        return any(c == command for c, _ in self._pending)

    @property
    def in_flight(self) -> int:
        return len(self._in_flight)

    @property
    def in_flight_bytes(self) -> int:
        return self._in_flight_bytes

    @property
    def idle(self) -> bool:
        """Nothing queued, nothing to resend, nothing in flight."""
        return not self._pending and not self._in_flight and self._resend_from is None

    @property
    def single_line(self) -> bool:
        return self.max_lines == 1

    def abandon(self) -> list:
        """Give up the queue and any retransmission in progress (cancel): the printer is renumbered
        with M110 so that whatever is queued next is accepted. Returns the dropped (command, tag)."""
        dropped = self.clear_queue()
        # a line the printer has rejected and not taken since: it runs nothing after it until it has it
        rejected = [f.line_number for f in self._in_flight if f.line_number in self._resends_of]
        owed = [n for n in [self._resend_from] + rejected[:1] if n is not None]
        if owed:
            first = min(owed)
            dropped = [self._history[n] for n in range(first, self._next_n) if n in self._history] + dropped
            self._drop_in_flight_from(first)
            self._resend_from = None
            self._recovery.rewind = None
            self._renumber(self._next_n)
        return dropped

    def data_to_send(self, now_s: float) -> bytes:
        self._now_s = now_s
        out = bytearray(self._urgent)
        self._urgent.clear()
        if self.state != "ready":
            return bytes(out)
        force = False
        if self._recovery.probe_due:
            self._recovery.probe_due = False
            if self._resend_from is None:
                out += self._send_new("M105", None)  # a probe goes whatever the window says
            else:  # a rewind pending is its own probe: its line goes next, past the slot count
                force = True  # (bytes the buffer holds wait in it; only bytes beyond it are lost)
        if now_s < self._hold_until_s():
            return bytes(out)
        while True:
            if self._resend_from is not None:
                n = self._resend_from
                if n >= self._next_n:
                    self._resend_from = None
                    continue
                command, tag = self._history[n]
                data = frame(n, command)
                if not self._fits(len(data), past_slots=force):
                    break
                force = False
                self._resend_from = n + 1
                self._push_in_flight(_InFlight(n, command, tag, len(data), _is_m105(command)))
                out += data
                self._count_sent(data)
                continue
            if not self._pending:
                break
            command, tag = self._pending[0]
            data = frame(self._next_n, command)
            if not self._fits(len(data)) or (_is_m999(command) and self._in_flight):
                break
            self._pending.popleft()
            out += self._send_new(command, tag, data)
        return bytes(out)

    def next_deadline_s(self) -> Optional[float]:
        """When ``tick``/``data_to_send`` next has something to do by itself (None: only on input)."""
        times = []
        if self._in_flight and self._last_heard_s is not None:
            times.append(self._last_heard_s + self.timeout_s)
        if self._hold_until_s():
            times.append(self._hold_until_s())
        return min(times) if times else None

    def tick(self, now_s: float) -> list:
        self._now_s = now_s
        if self.state != "ready":
            return []
        rewind = self._recovery.rewind
        if rewind is not None and rewind.hold_until_s and now_s >= rewind.hold_until_s:
            rewind.hold_until_s = 0.0
        if not self._in_flight or self._last_heard_s is None:
            self._last_heard_s = now_s
            return []
        quiet_s = now_s - self._last_heard_s
        if quiet_s < self.timeout_s:
            return []
        self._timeouts += 1
        self.stats.timeouts += 1
        if self._consumed_resend_ok and self.resend_ok is None:
            self.resend_ok = False  # the "ok after Resend" we set aside was the line's own: 2.0.x
        self._last_heard_s = now_s
        if self._timeouts > self.max_timeouts:
            self.state = "lost"
            return [
                LinkLost(
                    f"no reply from the printer after {self._timeouts - 1} probes "
                    f"({self._timeouts * self.timeout_s:.0f} s): check the cable, the port and that the printer is on"
                )
            ]
        # Quiet is not proof that the lines in flight are gone: a printer that is merely slow (a
        # loaded host, a long move) still acknowledges them later, and had they been written off
        # here those late oks would be credited to newer lines — the window would overrun the
        # printer's buffer and the job's final M400 could count as done before it ran. So they
        # stay in flight and the probe settles it: its "ok T:" comes after every line sent before
        # it (written off there if their oks were lost), or the printer asks for a resend.
        if all(f.is_m105 for f in self._in_flight):
            # Only temperature queries are out (a reply garbled into a bare ok leaves one behind,
            # and every later reply would be taken for the one before it): nothing of the job
            # waits on them, so they are written off and the probe starts afresh.
            self.stats.written_off_oks += len(self._in_flight)
            self._in_flight.clear()
            self._m105_out.clear()
            self._in_flight_bytes = 0
        self._settle(probe_due=True)
        return [Timeout(self._timeouts, quiet_s)]

    # -- what the printer said -----------------------------------------------------------------

    def receive_data(self, data: bytes, now_s: float) -> list:
        self._now_s = now_s
        events: list = []
        self._rx += data
        while True:
            i = self._rx.find(b"\n")
            if i < 0:
                if len(self._rx) > 4096:  # no newline for ages: noise, not a line
                    events.append(Garbage(bytes(self._rx)))
                    self.stats.garbage_lines += 1
                    self._rx.clear()
                break
            raw = bytes(self._rx[:i])
            del self._rx[: i + 1]
            if self.echo_lines:
                events.append(Received(raw.rstrip(b"\r").decode("ascii", "backslashreplace")))
            try:
                self._line(raw, now_s, events)
            except Exception as err:  # never let one odd line break the link; say what it was
                events.append(Message(f"unreadable reply {raw!r}: {type(err).__name__}"))
        return events

    def _line(self, raw: bytes, now_s: float, events: list) -> None:
        raw = raw.strip(b"\r\x00 \t")
        if not raw:
            return
        error_seen, self._recovery.error_seen = self._recovery.error_seen, False  # "at once" only
        try:
            text = raw.decode("ascii")
        except UnicodeDecodeError:
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                self.stats.garbage_lines += 1
                events.append(Garbage(raw))
                self._last_was_resend = False
                return
        if not text.isprintable():
            self.stats.garbage_lines += 1
            events.append(Garbage(raw))
            self._last_was_resend = False
            return
        after_resend, self._last_was_resend = self._last_was_resend, False
        if after_resend and not (text == "ok" or text.startswith("ok ")) and self.resend_ok is None:
            self.resend_ok = False  # something else came right after a Resend: Marlin 2.0.x, no ok
        low = text.lower()
        if self._waiting(now_s):  # M109's reports, busy: it is working on the command that waits
            self._last_heard_s = now_s

        if low == "start":
            self._reset(events)
            return
        glued = _GLUED_OK.match(text)
        if glued:  # the UM2's M119 prints its endstop states without a newline: its ok comes glued on
            events.append(Message(glued.group(1)))
            text, low = "ok", "ok"
        if low.startswith("ok") and (len(low) == 2 or low[2] == " "):
            self._ok(text, after_resend, events)
            return
        m = _RESEND.match(text)
        if m:
            self._resend(int(m.group(1)), error_seen, now_s, events)
            self._last_was_resend = True
            return
        if low.startswith("error:"):
            self._error(text, events)
            return
        if self._recovery.halt_text is not None:  # the line after UM2's "Error:0" says what happened
            events.append(self._halt(f"{self._recovery.halt_text}{text}"))
            return
        if (low.startswith("printer stopped due to errors") or "kill() called" in low) and self.halts:
            events.append(self._halt(text))
            return
        if low.startswith("echo:busy:"):
            events.append(Busy(text[5:].strip()))
            return
        if low == "wait":
            if self._in_flight and not any(f.is_m105 for f in self._in_flight):
                self._recovery.probe_due = True  # printer idle yet we think lines are pending: resync
            return
        if low.startswith("//action:"):
            events.append(HostAction(text[9:].strip()))
            return
        if self._temperatures(text, events):
            return
        if self._position(text, events):
            return
        if low.startswith("echo:unknown command") and _LOST_ITS_N.search(text):
            # One of our lines arrived with its N corrupted (or is the tail of one the flush cut):
            # Marlin 2 took it for an unnumbered command. The ok after this echo is not a line's,
            # and the line itself is lost without a word: probe now rather than at the timeout.
            self._recovery.oks_not_ours += 1
            self._recovery.probe_due = True
        events.append(Message(text))

    def _ok(self, text: str, after_resend: bool, events: list) -> None:
        rest = text[2:].strip()
        if after_resend and not rest and self.resend_ok is not False:
            self._consumed_resend_ok = True
            return  # the ok UM2 and Marlin 2.1 send after every Resend: not a line's ok
        self._consumed_resend_ok = False
        if not rest and self._recovery.oks_not_ours:
            self._recovery.oks_not_ours -= 1
            return
        if rest:
            self._temperatures(rest, events)
        adv = dict(_ADV_OK.findall(rest)) if rest and not ("T:" in rest or "B:" in rest) else {}
        if "N" in adv:
            n = int(adv["N"])
            while self._in_flight and self._in_flight[0].line_number <= n:
                self._ack(self._in_flight[0], events)
            return
        if "T:" in rest and self._m105_out:
            # The reply of the oldest M105 not answered yet (the in-flight list cannot say which:
            # the UM2 acknowledges later moves before it). Every line sent before it has been
            # acknowledged, so oks still missing for them were lost: written off here.
            m = self._m105_out.popleft()
            while self._in_flight and 0 < self._in_flight[0].line_number < m:
                self.stats.written_off_oks += 1
                self._ack(self._in_flight[0], events)
        if self._in_flight:
            self._ack(self._in_flight[0], events)

    def _waiting(self, now_s: float) -> bool:
        """A command that waits was sent within the lines the printer can be holding, and it has
        not waited longer than ``wait_limit_s``."""
        return (bool(self._in_flight) and self._last_wait_n is not None
                and self._next_n - self._last_wait_n <= self._wait_window_lines
                and now_s - self._last_ok_s < self.wait_limit_s)

    def _ack(self, entry: _InFlight, events: list) -> None:
        self._last_heard_s = self._last_ok_s = self._now_s
        self._timeouts = 0
        self._resends_of.pop(entry.line_number, None)
        self._in_flight.popleft()
        self._in_flight_bytes -= entry.nbytes
        if entry.line_number == self._m999_n:
            self._m999_n = None
            if self._renumber_to is not None:
                n, self._renumber_to = self._renumber_to, None
                for old in [k for k in self._history if k >= n]:
                    del self._history[old]  # those numbers are the printer's new lines now
                self._next_n = n
        if entry.tag is not None or entry.line_number > 0:
            events.append(Acked(entry.line_number, entry.command, entry.tag))

    def _resend(self, n: int, error_seen: bool, now_s: float, events: list) -> None:
        if self._m999_in_flight and not error_seen:
            # M999's own request (Marlin 1.0: the line after the last one before its stop, 1 if it
            # never stopped; Marlin 2: the line after the M999): numbering goes on from there
            self._renumber_to = n
            events.append(ResendRequested(n, True, f"M999: the printer numbers its lines from {n} on"))
            return
        rec = self._recovery
        never_sent, rec.never_sent = rec.never_sent, None
        last_line, rec.error_last_line = rec.error_last_line, None
        if error_seen and last_line is not None and n >= self._next_n and last_line + 1 in self._history \
                and any(f.line_number == last_line + 1 for f in self._in_flight):
            n = last_line + 1  # the error names the line it rejected: the Resend's number was garbled
        if self.state != "ready":
            events.append(ResendRequested(n, True, "not printing"))
            return
        if n < self._next_n - 64:
            # A sane printer only ever asks for a line within the window just sent: it lost track
            # (a reset whose `start` was garbled). Rewinding that far would print old lines again.
            self._stale_resend(n, "far behind the lines in flight", events)
            return
        rec.stale_resends = 0
        if n >= self._next_n:
            self._resend_beyond(n, never_sent, events)
            return
        if n not in self._history:
            self._stale_resend(n, "a line no longer in the history", events)
            return
        if not error_seen:
            # Marlin rejects a line with an Error: line first; a bare request is a duplicate or a
            # glitch. Obeying each would feed a storm; if a line really is missing, the next one
            # is rejected with an error (or the reply timeout probes), and that is handled.
            self.stats.ignored_resends += 1
            events.append(ResendRequested(n, True, "no error before it: a duplicate"))
            return
        if rec.rewind is not None and rec.rewind.line_number == n and self._resend_from == n:
            # Only while line n has not gone out again: after that, an error about n is about
            # the retransmission (the count of lines behind can be off by an ok that was not ours).
            rec.rewind.repeats_left -= 1
            if rec.rewind.repeats_left == 0:
                rec.rewind = None  # every line behind the bad one is accounted for
            self.stats.ignored_resends += 1
            events.append(ResendRequested(n, True, "repeat caused by lines already in flight"))
            return
        self.stats.resends += 1
        tries = self._resends_of[n] = self._resends_of.get(n, 0) + 1
        if tries > self.max_resends_per_line:
            command = self._history[n][0]
            self.state = "lost"
            self._pending.clear()
            self._resend_from = None
            events.append(LinkLost(
                f"the printer rejected line {n} ({command[:40]!r}) {tries} times: it may be longer than the "
                "printer takes, or the link garbles it every time; check the file, the cable and the baud rate"))
            return
        behind = [f for f in self._in_flight if f.line_number > n]
        self._drop_in_flight_from(n)
        self._resend_from = n
        rec.rewind = None
        if behind:
            drain_s = 0.01 + (2.0 * sum(f.nbytes for f in behind) / self.bytes_per_s if self.bytes_per_s else 0.0)
            rec.rewind = _Rewind(n, len(behind), now_s + drain_s)
        events.append(ResendRequested(n, False, "line rejected by the printer"))
        recent = rec.recent_resends
        recent.append(self._next_n)
        while recent and recent[0] < self._next_n - self.fallback_window_lines:
            recent.popleft()
        if not self.single_line and len(recent) >= self.fallback_resends:
            self.max_lines = 1
            events.append(
                FallbackToSingleLine(
                    f"{len(recent)} resends in {self.fallback_window_lines} lines: "
                    "sending one line at a time from now on"
                )
            )

    def _resend_beyond(self, n: int, never_sent: Optional[int], events: list) -> None:
        """A request for the next new line or beyond: the printer has every line up to n-1, i.e. all
        we ever sent, so nothing is resent (a spurious request); beyond that (it expects a line never
        sent: the M110 was lost) it is renumbered to our next line, which cannot make it run
        anything twice. But while lines are still owed to it (a retransmission pending, lines in
        flight that renumbering would skip), a reply whose number was garbled is as likely as a
        lost M110: only a request made again is obeyed."""
        owed = self._resend_from is not None or (n > self._next_n and self._in_flight)
        self.stats.ignored_resends += 1
        if owed and never_sent != n:
            self._recovery.never_sent = n
            events.append(ResendRequested(n, True, "beyond the lines owed to the printer: obeyed if asked again"))
            return
        self._resend_from = None
        self._recovery.rewind = None
        if n > self._next_n:
            self._renumber(self._next_n)
            events.append(ResendRequested(n, True, f"a line never sent: printer renumbered to {self._next_n}"))
        else:
            events.append(ResendRequested(n, True, "asks for the next new line: nothing to resend"))

    def _stale_resend(self, n: int, reason: str, events: list) -> None:
        self._recovery.stale_resends += 1
        events.append(ResendRequested(n, True, reason))
        if self._recovery.stale_resends >= 3:
            self._reset(events)

    def _error(self, line: str, events: list) -> None:
        """``line``: the whole ``Error:...`` line, shown as the printer said it."""
        low = line.lower()
        if line[6:].strip().isdigit():  # UM2: "Error:0" then ": Extruder switched off. MAXTEMP triggered !"
            self._recovery.halt_text = line
            return
        if any(k in low for k in HALTING_ERRORS) and self.halts:
            events.append(self._halt(line))
            return
        self._recovery.error_seen = True
        m = _LAST_LINE.search(line)
        self._recovery.error_last_line = int(m.group(1)) if m else None
        if "no line number" in low:  # UM2: a line that lost its N, dropped with no Resend: probe
            self._recovery.probe_due = True
        events.append(Message(line))

    def _halt(self, text: str):
        self._recovery.halt_text = None
        if not self.halts:
            return Message(text)
        self.state = "halted"
        self._pending.clear()
        self._resend_from = None
        return PrinterHalted(text)

    def _reset(self, events: list) -> None:
        self.state = "reset"
        self._in_flight.clear()
        self._m105_out.clear()
        self._in_flight_bytes = 0
        self._resend_from = None
        self._settle()
        events.append(PrinterReset())

    def _settle(self, probe_due: bool = False, new_session: bool = False) -> None:
        """The one reset of every recovery flag. The record of recent resends (which decides the
        fallback to one line in flight) outlives a timeout or a reset, not a new session."""
        recent = deque() if new_session else self._recovery.recent_resends
        self._recovery = _Recovery(probe_due=probe_due, recent_resends=recent)

    def _hold_until_s(self) -> float:
        rewind = self._recovery.rewind
        return rewind.hold_until_s if rewind is not None else 0.0

    def _temperatures(self, text: str, events: list) -> bool:
        found = _TEMP.findall(text)
        if not found:
            return False
        values: dict = {}
        for name, current, target in found:
            key = "B" if name == "B" else "T"
            if key in values:
                continue
            values[key] = (float(current), float(target) if target else None)
        hot = values.get("T", (None, None))
        bed = values.get("B", (None, None))
        events.append(Temperatures(hot[0], hot[1], bed[0], bed[1]))
        return True

    def _position(self, text: str, events: list) -> bool:
        m = _POSITION.search(text.split("Count")[0])
        if not m:
            return False
        events.append(Position(*(float(v) for v in m.groups())))
        return True

    # -- internals -----------------------------------------------------------------------------

    def _drop_in_flight_from(self, n: int) -> None:
        self._m105_out = deque(m for m in self._m105_out if m < n)
        kept = deque(f for f in self._in_flight if f.line_number < n)
        self._in_flight = kept
        self._in_flight_bytes = sum(f.nbytes for f in kept)

    def _renumber(self, next_n: int) -> None:
        """M110 skips the sequence check: afterwards the printer expects ``next_n``."""
        data = frame(next_n - 1, f"M110 N{next_n - 1}")
        self._urgent += data
        self._push_in_flight(_InFlight(-1, "M110", None, len(data), False))

    @property
    def _m999_in_flight(self) -> bool:
        return self._m999_n is not None and any(f.line_number == self._m999_n for f in self._in_flight)

    def _fits(self, nbytes: int, past_slots: bool = False) -> bool:
        if not self._in_flight:
            return True
        if self._m999_in_flight:
            return False  # nothing goes with an M999: the lines behind it would meet the new numbering  # one line always goes (a line longer than the buffer is the file's problem)
        slot_free = past_slots or len(self._in_flight) < self.max_lines
        return slot_free and self._in_flight_bytes + nbytes <= self.rx_usable_bytes

    def _send_new(self, command: str, tag: Any, data: Optional[bytes] = None) -> bytes:
        """Number, frame (unless framed already), remember and count the next new line."""
        n = self._next_n
        self._next_n += 1
        self._history[n] = (command, tag)
        self._history.pop(n - self.history_lines, None)
        data = data or frame(n, command)
        self._push_in_flight(_InFlight(n, command, tag, len(data), _is_m105(command)))
        self._count_sent(data)
        return data

    def _push_in_flight(self, entry: _InFlight) -> None:
        if entry.command.split(" ", 1)[0].upper() in WAITING_COMMANDS:
            self._last_wait_n = entry.line_number
        if _is_m999(entry.command):
            self._m999_n = entry.line_number
        if entry.is_m105:
            self._m105_out.append(entry.line_number)
        if not self._in_flight:
            self._last_heard_s = self._now_s  # the reply clock starts with the first line in flight
        self._in_flight.append(entry)
        self._in_flight_bytes += entry.nbytes

    def _count_sent(self, data: bytes) -> None:
        self.stats.lines_sent += 1
        self.stats.bytes_sent += len(data)


def _is_m105(command: str) -> bool:
    return command.split(" ", 1)[0].upper() == "M105"


def _is_m999(command: str) -> bool:
    return command.split(" ", 1)[0].upper() == "M999"
