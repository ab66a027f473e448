"""A simulated Marlin printer behind a real pseudo-terminal, for tests, the demo and `fab simulate`.

    sim = Simulator(profiles.load_printer("ultimaker2"), time_scale=50, faults=Faults(corrupt_byte_rate=0.001))
    path = sim.start()          # e.g. /dev/pts/7 — pyserial opens it like a USB printer
    ...                         # print to it
    sim.executed                # [Executed(line_number, command, state), ...] in execution order
    sim.stop()

Three dialects, as shared/reference/marlin-protocol.md describes the first two and Prusa-Firmware's
source (Firmware/Marlin_main.cpp, cmdqueue.cpp) the third (``dialect`` defaults to the profile's
``link.dialect``):

- ``"um2"`` (Ultimaker2Marlin): 8 command slots, reads serial only while fewer than 7 are queued,
  acknowledges G0-G3 on receipt and everything else after execution, ``N`` anywhere makes a line
  numbered, checksum up to the first ``*``, ``*`` without ``N`` is an error with neither Resend nor
  ok, Resend always followed by ok, no M112/M155, unknown M codes get a bare ok, M105 with one
  decimal, M114 without spaces, M115 without Cap: lines.
- ``"marlin2"`` (Marlin 2.1 defaults): 4 slots (or the profile's), ok after execution, checksum up to
  the last ``*``, M110 takes the second N, Resend followed by ok (``marlin_resend_ok=False``
  emulates 2.0.x, which sends none), ``echo:busy: processing`` every 2 s while blocked, M155
  auto-reports, M112 kills when read, ``echo:Unknown command``, Cap: lines.

- ``"prusa"`` (Prusa-Firmware 3.x, MK3S): Marlin 2's ways, but checksum up to the first ``*``, a
  Resend always followed by ok, ``*`` without ``N`` rejected with a Resend, ``ok T:.. /.. B:.. /..
  T0:.. /.. @:.. B@:.. P:.. A:..`` for M105 (its ok first), M109 reports as the UM2's (``T:.. E:0
  W:?``, 3 s residency), ``echo:busy: processing`` every 2 s in any command that holds the main loop
  (a full planner too), ``Unknown M code: ...`` (no M999), its own M114/M115 and Cap: lines, lines
  dropped without an ok while stopped (its heater faults stop it; M112 kills).

All: exact error strings (``Error:checksum mismatch, Last Line: 41`` ...), flush of the receive
buffer on a bad line, a receive buffer of ``link.rx_buffer_bytes`` that silently drops bytes
arriving while it is full (the AVR ring keeps one byte free), a 16-block planner whose moves take
their real duration divided by ``time_scale``, a thermal model (M104/M109/M140/M190, the reports
printed while waiting), M105/M114/M115/M400/G4/G28, bytes paced at ``baud``/10 bytes per second
each way (``baud=None``: as fast as the pty goes), and the reset a USB printer does when the host
opens the port (``start`` after a boot delay).

``Faults`` injects: corrupted bytes at a rate (to the printer and from it; at most one per line, so
the XOR checksum always catches it — framing bytes are never hit), dropped ``ok``, spurious and
duplicated ``Resend:``, and once-only events after N executed commands: reset, disconnect (the pty
goes away; a new one appears at ``sim.path`` and the board resets when it is opened), kill, and a
thermal-runaway error; and two states: a hot-end sensor that reads open (MINTEMP at boot) and an
endstop that never triggers (G28 fails and the UM2 stops). Below ``limits.min_extrude_c`` every
dialect skips a move's E part and says ``echo: cold extrusion prevented``.

``Firmware`` is the printer without any I/O (fed bytes, told the time); ``Simulator`` wires it to a
pty in a thread.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pty
import random
import re
import select
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass, field
from typing import Optional

from printer import gcode

AMBIENT_C = 21.0
DIALECTS = ("um2", "marlin2", "prusa")
HOMING_MM_S = {"X": 100.0, "Y": 100.0, "Z": 40.0}  # the UM2's HOMING_FEEDRATE; a run that finds no endstop is 1.5x the axis
TX_BUFFER_BYTES = {"um2": 0, "marlin2": 32, "prusa": 0}  # beyond these the firmware's serial writes block


@dataclass(frozen=True)
class Faults:
    corrupt_byte_rate: float = 0.0  # per byte to the printer (at most one per line)
    corrupt_reply_rate: float = 0.0  # per byte from the printer (at most one per line)
    drop_ok_rate: float = 0.0  # per ok
    spurious_resend_rate: float = 0.0  # per accepted line: a Resend for the next line, unasked
    duplicate_resend_rate: float = 0.0  # per Resend: sent twice
    reset_after: Optional[int] = None  # executed commands, then the board reboots
    disconnect_after: Optional[int] = None
    kill_after: Optional[int] = None
    thermal_runaway_after: Optional[int] = None
    open_sensor: bool = False  # the hot end's sensor reads open (0 °C): MINTEMP at boot, and again after each M999
    broken_endstop: bool = False  # G28 never finds an endstop (UM2: it says so for each axis and stops)
    seed: int = 0


@dataclass(frozen=True)
class Executed:
    line_number: Optional[int]  # None for a line sent without N
    command: str
    state: "Planned"  # where the planner has the head after the command, and the modes
    t_s: float


_NUMBER = re.compile(r"\s*([-+]?(?:\d+\.?\d*|\.\d+))")
_COMMAND = re.compile(r"\s*([GM])\s*(\d+)", re.I)


def _seen(command: str, letter: str) -> Optional[float]:
    """Marlin's ``code_seen``/``code_value``: the number after the first ``letter`` anywhere in the
    command, None if the letter is not there (a letter without a number reads as 0, as strtod does)."""
    i = command.find(letter)
    if i < 0:
        return None
    m = _NUMBER.match(command, i + 1)
    return float(m.group(1)) if m else 0.0


@dataclass(frozen=True)
class Planned:
    """The firmware's own idea of position and modes (Marlin's ``current_position``,
    ``relative_mode`` and the extruder's relative flag), kept apart from the host's reading in
    ``printer.gcode`` so that a wrong rule on either side shows. Marlin 1.0 (the UM2) keeps G90/G91
    and M82/M83 apart: E moves relative after G91 *or* M83, and G90 leaves an M83 in force. Marlin 2's
    G90/G91 set E's mode too, and the later of them and M82/M83 wins. Prusa-Firmware's (``e_apart``)
    G90/G91 set X, Y and Z only: E is relative after M83 alone. G92 sets the axes it names and
    nothing else (a bare G92 does nothing); G28 puts the axes it names (all if none) at 0."""

    marlin1: bool
    e_apart: bool = False
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    e: float = 0.0
    f: float = 1500.0  # mm/min, Marlin's start-up feed rate
    relative_mode: bool = False  # G91
    relative_e: bool = False  # M83 (Marlin 2: also G91, cleared by G90)

    @property
    def absolute_xyz(self) -> bool:
        return not self.relative_mode

    @property
    def absolute_e(self) -> bool:
        return not (self.relative_e or (self.marlin1 and not self.e_apart and self.relative_mode))

    def after(self, command: str) -> "Planned":
        m = _COMMAND.match(command)
        rule = _PLANNED_RULES.get(f"{m.group(1).upper()}{int(m.group(2))}") if m else None
        return rule(self, command[m.end():]) if rule else self

    def _move(self, command: str) -> "Planned":
        changes = {}
        for axis in "XYZ":
            v = _seen(command, axis)
            if v is not None:
                changes[axis.lower()] = getattr(self, axis.lower()) + v if self.relative_mode else v
        v = _seen(command, "E")
        if v is not None:
            changes["e"] = self.e + v if not self.absolute_e else v
        v = _seen(command, "F")
        if v is not None and v > 0:  # F0 is ignored
            changes["f"] = v
        return dataclasses.replace(self, **changes)

    def _home(self, command: str) -> "Planned":
        named = [a for a in "XYZ" if _seen(command, a) is not None] or list("XYZ")
        return dataclasses.replace(self, **{a.lower(): 0.0 for a in named})

    def _set_position(self, command: str) -> "Planned":
        return dataclasses.replace(self, **{a.lower(): v for a in "XYZE" if (v := _seen(command, a)) is not None})

    def _absolute(self, command: str) -> "Planned":
        return dataclasses.replace(self, relative_mode=False,
                                   relative_e=self.relative_e if self.marlin1 or self.e_apart else False)

    def _relative(self, command: str) -> "Planned":
        return dataclasses.replace(self, relative_mode=True,
                                   relative_e=self.relative_e if self.marlin1 or self.e_apart else True)

    def _e_absolute(self, command: str) -> "Planned":
        return dataclasses.replace(self, relative_e=False)

    def _e_relative(self, command: str) -> "Planned":
        return dataclasses.replace(self, relative_e=True)


_PLANNED_RULES = {"G0": Planned._move, "G1": Planned._move, "G2": Planned._move, "G3": Planned._move,
                  "G28": Planned._home, "G92": Planned._set_position, "G90": Planned._absolute,
                  "G91": Planned._relative, "M82": Planned._e_absolute, "M83": Planned._e_relative}


class Firmware:
    """A Marlin printer without I/O: ``feed(bytes, now)`` (bytes as they arrive off the wire),
    ``step(now)``, ``take_output()``, ``next_event_s(now)``."""

    def __init__(self, profile, dialect=None, time_scale=1.0, faults=Faults(), marlin_resend_ok=True, rng=None,
                 *, sd_card=False, stored_settings=True):
        self.dialect = dialect or profile.link.dialect
        if self.dialect not in DIALECTS:
            raise ValueError(f"unknown dialect {self.dialect!r} ({', '.join(DIALECTS)})")
        self.um2 = self.dialect == "um2"
        self.prusa = self.dialect == "prusa"  # Marlin 2's ways where this does not say otherwise
        self.rx_size = profile.link.rx_buffer_bytes
        self.slots = 8 if self.um2 else profile.link.command_slots
        self.time_scale = float(time_scale)
        self.faults = faults
        self.marlin_resend_ok = marlin_resend_ok
        self.rng = rng or random.Random(faults.seed)
        self.max_hotend_c = profile.limits.max_hotend_c
        self.extrude_min_c = profile.limits.min_extrude_c  # EXTRUDE_MINTEMP (M302 S changes it)
        self.sd_card = sd_card  # the UM2 says "SD init fail" on the first command without one
        self.stored_settings = stored_settings  # else a blank EEPROM: the defaults, and the UM2's material reset
        self.cold_extrusions = 0  # moves whose E part was skipped (too cold)
        self.planner_blocks = profile.link.planner_blocks
        m = profile.machine
        self.homing_run_s = {a: 1.5 * length / HOMING_MM_S[a]
                             for a, length in zip("XYZ", (m.width_mm, m.depth_mm, m.height_mm))}
        self.executed: list = []
        self.dropped_bytes = 0
        self.log: list = []  # (t_s, "rx"|"tx", text) of whole lines, for debugging
        self._fired: set = set()
        self._out = bytearray()
        self.killed = False
        self.hotend_c = AMBIENT_C
        self.bed_c = AMBIENT_C
        self._reset_state(0.0)
        self.booting_until: Optional[float] = None
        # The transport sets this while the replies already written have not left the wire: the
        # real firmware's serial writes block then (UM2: no TX buffer; Marlin 2: 32 bytes), so its
        # main loop reads and runs nothing and can never answer lines faster than it can say so.
        self.tx_blocked = False

    # -- state ------------------------------------------------------------------------------------

    def _reset_state(self, now_s: float) -> None:
        self.rx = bytearray()
        self.ring: deque = deque()  # (line_number, command)
        self.planner: deque = deque()  # durations_s (real time)
        self.head_end_s = 0.0
        self.state = Planned(marlin1=self.um2, e_apart=self.prusa)
        self.last_n = 0
        self.stopped = False
        self.stopped_last_n = 0  # Marlin 1.0's Stopped_gcode_LastN: M999 numbers on from there
        self._sd_said = False
        self.blocked = None  # (kind, data) while a command blocks the main loop
        self.hotend_target_c = 0.0
        self.bed_target_c = 0.0
        self.autoreport_s = 0.0
        self._next_autoreport_s = None
        self._next_report_s = None
        self._next_busy_s = None
        self._last_thermal_s = now_s

    def reset(self, now_s: float, boot_s: float = 0.3, power_up: bool = False) -> None:
        """The board reboots (DTR on open, a reset fault; ``power_up``: switched on): everything
        volatile is gone."""
        self._reset_state(now_s)
        self._power_up = power_up
        self.killed = False
        self._out.clear()
        self.booting_until = now_s + boot_s

    _power_up = False

    def _boot_banner(self) -> None:
        self._say("start")
        if self.um2:
            for line in (
                "echo:PowerUp" if self._power_up else "echo: External Reset",
                "Marlin 1.0.0",
                "echo: Last Updated: fab simulator | Author: Version DEV",
                "Compiled: fab simulator",
                "echo: Free Memory: 2786  PlannerBufferBytes: 1232",
                "echo:Stored settings retrieved" if self.stored_settings else "echo:Hardcoded Default Settings Loaded",
                *UM2_SETTINGS_DUMP,
            ):
                self._say(line)
            if not self.stored_settings:  # UltiLCD2's check of the (blank) material table
                self._say("echo:Invalid material settings found, resetting to defaults")
        elif self.prusa:  # setup(): its version, the reset cause (no echo:), the build, the memory
            for line in (
                "echo: 3.14.1-8237_fabsim",
                "PowerUp" if self._power_up else " External Reset",
                "echo: Last Updated: fab simulator | Author: (none, default config)",
                "echo: Free Memory: 2051  PlannerBufferBytes: 1392",
            ):
                self._say(line)
        else:
            for line in (
                "echo:External Reset",
                "Marlin 2.1.2 (fab simulator)",
                "echo: Last Updated: fab simulator | Author: (fab)",
                "echo: Compiled: fab simulator",
                "echo: Free Memory: 2786  PlannerBufferBytes: 1232",
            ):
                self._say(line)

    # -- wire ---------------------------------------------------------------------------------------

    emergency_parser = False  # Marlin 2's EMERGENCY_PARSER (off by default): M108/M112 caught as they arrive

    def feed(self, data: bytes, now_s: float) -> None:
        """Bytes arriving at the UART: into the receive ring, dropped when it is full."""
        if self.killed or self.booting_until is not None:
            return  # nobody listens (halted) or the bootloader eats them
        if self.emergency_parser and not self.um2:
            self._emergency_parse(data)
        for i in range(len(data)):
            if len(self.rx) >= self.rx_size - 1:
                self._read_lines(now_s)  # the main loop may have a free slot
                if len(self.rx) >= self.rx_size - 1:
                    self.dropped_bytes += 1
                    continue
            b = data[i]
            self.rx.append(b)
            if b == 10 or b == 13:
                self._read_lines(now_s)  # the AVR main loop takes a line as soon as it is complete

    def _emergency_parse(self, data: bytes) -> None:
        """The receive path's parser: M108 ends a heating wait, M112 kills, before any queue."""
        if b"M112" in data:
            self._say("echo:M112 Shutdown")
            self._kill()
        elif b"M108" in data and self.blocked is not None and self.blocked[0] == "heat":
            self.blocked = None
            self._next_report_s = self._next_busy_s = None
            self._ok()

    def take_output(self) -> bytes:
        out = bytes(self._out)
        self._out.clear()
        return out

    def _say(self, line: str) -> None:
        self.log.append((None, "tx", line))
        self._out += line.encode("ascii", "replace") + b"\n"

    def _ok(self, extra: str = "") -> None:
        if self.faults.drop_ok_rate and self.rng.random() < self.faults.drop_ok_rate:
            return
        self._say("ok" + (" " + extra if extra else ""))

    # -- main loop --------------------------------------------------------------------------------

    def step(self, now_s: float) -> None:
        if self.booting_until is not None:
            if now_s < self.booting_until:
                return
            self.booting_until = None
            self._last_thermal_s = now_s
            self._boot_banner()
        self._thermal(now_s)
        self._planner(now_s)
        if self.faults.open_sensor:
            # min_temp_error at every reading: the heaters off (a heating wait ends at once), and
            # the error and the stop at boot and again after each M999 while the sensor is open
            self.hotend_target_c = self.bed_target_c = 0.0
            if not self.stopped and not self.killed:
                self._heater_fault("MINTEMP")
        if self.killed:
            return
        self._autoreport(now_s)
        if self.tx_blocked:
            return
        for _ in range(64):  # bounded: one main-loop pass per command
            if self.blocked is not None and not self._unblock(now_s):
                break
            self._read_lines(now_s)
            if not self.ring or self.killed:
                break
            n, command, acked = self.ring.popleft()
            self._execute(n, command, acked, now_s)

    def next_event_s(self, now_s: float) -> float:
        """When ``step`` should run again at the latest (input wakes it earlier)."""
        times = [now_s + 0.25]
        if self.booting_until is not None:
            times.append(self.booting_until)
        if self.planner:
            times.append(self.head_end_s)
        if self.blocked is not None:
            kind = self.blocked[0]
            if kind == "heat":
                times.append(now_s + 0.02)
            elif kind in ("dwell", "homing"):
                times.append(self.blocked[1])
        # only Marlin 2 says busy, and only in the waits that say it (a full planner does not)
        busy_s = (self._next_busy_s if self.blocked and (self.blocked[0] != "move" or self.prusa) and not self.um2
                  else None)
        for t in (self._next_report_s, busy_s, self._next_autoreport_s):
            if t is not None:
                times.append(t)
        if self.ring and self.blocked is None:
            times.append(now_s)
        return min(times)

    # -- reading lines ------------------------------------------------------------------------------

    def _read_lines(self, now_s: float) -> None:
        if self.blocked is not None or self.killed or self.tx_blocked:
            return  # the main loop is stuck in a command: nobody reads serial
        if self.um2 and len(self.ring) >= self.slots - 1:
            return
        while len(self.ring) < self.slots:
            ends = [j for j in (self.rx.find(b"\n"), self.rx.find(b"\r"), self.rx.find(b":") if self.um2 else -1) if j >= 0]
            i = min(ends) if ends else -1  # '\n', '\r', and ':' on the UM2 end a line
            if i < 0:
                if len(self.rx) >= 95 and self.um2:  # MAX_CMD_SIZE-1: the rest becomes a new line
                    i = 95
                    raw = bytes(self.rx[:i])
                    del self.rx[:i]
                elif len(self.rx) > 95:  # Marlin 2 ignores what a line has beyond MAX_CMD_SIZE-1
                    del self.rx[95:]
                    return
                else:
                    return
            else:
                raw = bytes(self.rx[:i])
                del self.rx[: i + 1]
            text = raw.decode("latin-1")
            self.log.append((now_s, "rx", text))
            if self.um2 and not self.sd_card and not self._sd_said:
                self._sd_said = True  # its card check runs when the first command comes
                self._say("echo:SD init fail")
            self._check_line(text, now_s)
            if self.killed:
                return

    def _check_line(self, text: str, now_s: float) -> None:
        line = text.split(";", 1)[0].strip()
        if not self.um2:
            line = line[:95]
        if not line:
            return
        numbered = ("N" in line) if self.um2 else line.startswith("N")
        n = None
        if numbered:
            start = line.index("N") + 1
            n = _leading_int(line[start:])
            if "M110" in line and not self.um2:
                second = line.find("N", start)
                if second >= 0:
                    n = _leading_int(line[second + 1 :])
            if n is None:
                n = 0
            if "M110" not in line and n != self.last_n + 1:
                return self._reject(f"Line Number is not Last Line Number+1, Last Line: {self.last_n}")
            if "*" not in line:
                return self._reject(f"No Checksum with line number, Last Line: {self.last_n}")
            star = line.find("*") if self.um2 or self.prusa else line.rfind("*")
            cs = 0
            for ch in line[:star].encode("latin-1"):
                cs ^= ch
            given = _leading_int(line[star + 1 :].strip())
            if given != cs:
                return self._reject(f"checksum mismatch, Last Line: {self.last_n}")
            self.last_n = n
            body = line[start:star]
            command = body.lstrip("-0123456789").strip()
        else:
            if self.prusa and "*" in line:  # with FlushSerialRequestResend
                return self._reject(f"No Line Number with checksum, Last Line: {self.last_n}")
            if self.um2 and "*" in line:
                self._say(f"Error:No Line Number with checksum, Last Line: {self.last_n}")
                return
            command = line
        if not self.um2 and gcode.code(command) == "M112":  # "critical commands early"
            self._say("echo:M112 Shutdown")
            return self._kill()
        if self.prusa and self.stopped:
            return  # dropped without a word while stopped: no ok, and the line number does not count
        if self.faults.spurious_resend_rate and self.rng.random() < self.faults.spurious_resend_rate:
            self._say(f"Resend: {self.last_n + 1}")
            if self.um2 or self.prusa or self.marlin_resend_ok:
                self._say("ok")
        if self.um2 and gcode.code(command) in ("G0", "G1", "G2", "G3"):
            if self.stopped:  # said at receipt; the ok comes when it runs (as a dwell of nothing)
                self._say(_STOPPED_TEXT)
                self.ring.append((n, command, False))
                return
            self._ok()  # the UM2 acknowledges moves when it stores them
            self.ring.append((n, command, True))
        else:
            self.ring.append((n, command, False))

    error_wording = "marlin"  # a key of ERROR_WORDINGS: how a rejected line is reported

    def _reject(self, error: str) -> None:
        words = ERROR_WORDINGS[self.error_wording]
        kind = next(k for k in ("No Line Number", "checksum", "Line Number", "No Checksum") if k in error)
        if kind == "No Line Number":  # Prusa-Firmware's own: no other wording has it
            self._say(f"Error:{error}")
            self.rx.clear()
            self._say(f"Resend: {self.last_n + 1}")
            self._say("ok")
            return
        self._say("Error:" + words[kind].format(last=self.last_n, want=self.last_n + 1))
        self.rx.clear()  # FlushSerialRequestResend / flush_and_request_resend
        times = 2 if self.faults.duplicate_resend_rate and self.rng.random() < self.faults.duplicate_resend_rate else 1
        for _ in range(times):
            self._say(words["resend"].format(want=self.last_n + 1))
            if self.um2 or self.prusa or self.marlin_resend_ok:
                self._say("ok")

    # -- executing ----------------------------------------------------------------------------------

    def _execute(self, n: Optional[int], command: str, acked: bool, now_s: float) -> None:
        c = gcode.code(command)
        w = gcode.words(command)
        if not c:  # not a G/M/T command: nothing runs
            self._say(f'echo:Unknown command: "{command}"' + ("(2)" if self.prusa else ""))
            return self._ok()
        if c in ("G0", "G1", "G2", "G3"):
            if self.stopped:
                return self._done(n, command, now_s, acked, log=False)
            if len(self.planner) >= self.planner_blocks:
                self.blocked = ("move", (n, command, acked))
                return
            return self._move(n, command, acked, now_s)
        if c in ("G28", "G4", "M400"):
            if self.planner:
                self.blocked = ("drain", (n, command, acked))
                self._next_busy_s = now_s + 2.0 / self.time_scale
                return
            return self._after_drain(n, command, acked, now_s)
        if c in ("M109", "M190"):
            self._log(n, command, now_s)
            if "S" in w or "R" in w:
                target = w.get("S", w.get("R"))
                if c == "M109":
                    self.hotend_target_c = target
                else:
                    self.bed_target_c = target
            self.blocked = ("heat", (n, command, acked, c, "R" in w, None))
            self._next_report_s = now_s + 1.0 / self.time_scale
            self._next_busy_s = now_s + 2.0 / self.time_scale
            return
        self._log(n, command, now_s)
        if c == "M104" and "S" in w:
            self.hotend_target_c = w["S"]
        elif c == "M140" and "S" in w:
            self.bed_target_c = w["S"]
        elif c == "M105":
            if self.prusa:  # its ok first, then the report; PINDA and ambient sensors too
                t = f"{self.hotend_reading_c:.1f} /{self.hotend_target_c:.1f}"
                return self._ok(f"T:{t} B:{self.bed_c:.1f} /{self.bed_target_c:.1f} T0:{t} @:{self._power()[0]} "
                                f"B@:{self._power()[1]} P:{AMBIENT_C + 14:.1f} A:{AMBIENT_C + 5:.1f}")
            return self._ok(self._temps_text())
        elif c == "M114":
            s = self.state
            if self.um2:
                self._say(f"X:{s.x:.2f}Y:{s.y:.2f}Z:{s.z:.2f}E:{s.e:.2f} Count X: {s.x:.2f}Y:{s.y:.2f}Z:{s.z:.2f}")
            elif self.prusa:
                self._say(f"X:{s.x:.2f} Y:{s.y:.2f} Z:{s.z:.2f} E:{s.e:.2f} Count X: {s.x:.2f} Y:{s.y:.2f} "
                          f"Z:{s.z:.2f} E:{s.e:.2f}")
            else:
                self._say(f"X:{s.x:.2f} Y:{s.y:.2f} Z:{s.z:.2f} E:{s.e:.2f} Count X:{round(s.x * 80)} Y:{round(s.y * 80)} Z:{round(s.z * 200)}")
        elif c == "M115":
            if self.um2:
                self._say(
                    "FIRMWARE_NAME:Marlin Ultimaker2; Sprinter/grbl mashup for gen6 FIRMWARE_URL:http://github.com/Ultimaker "
                    "PROTOCOL_VERSION:1.0 MACHINE_TYPE:Ultimaker EXTRUDER_COUNT:1"
                )
            elif self.prusa:
                self._say("FIRMWARE_NAME:Prusa-Firmware 3.14.1+8237_fabsim based on Marlin FIRMWARE_URL:"
                          "https://github.com/prusa3d/Prusa-Firmware PROTOCOL_VERSION:1.0 MACHINE_TYPE:Prusa i3 MK3S "
                          "EXTRUDER_COUNT:1 UUID:00000000-0000-0000-0000-000000000000")
                for cap in ("AUTOREPORT_TEMP", "AUTOREPORT_FANS", "AUTOREPORT_POSITION", "EXTENDED_M20", "PRUSA_MMU2"):
                    self._say(f"Cap:{cap}:1")
            else:
                self._say(
                    "FIRMWARE_NAME:Marlin 2.1.2 (fab simulator) SOURCE_CODE_URL:github.com/MarlinFirmware/Marlin "
                    "PROTOCOL_VERSION:1.0 MACHINE_TYPE:fab simulator EXTRUDER_COUNT:1 UUID:00000000-0000-0000-0000-000000000000"
                )
                for cap in ("SERIAL_XON_XOFF:0", "EEPROM:1", "AUTOREPORT_TEMP:1", "PROGRESS:0", "PRINT_JOB:1",
                            f"EMERGENCY_PARSER:{int(self.emergency_parser)}", "THERMAL_PROTECTION:1", "ARCS:1"):
                    self._say(f"Cap:{cap}")
        elif c == "M155" and not self.um2:
            self.autoreport_s = w.get("S", 0.0)
            self._next_autoreport_s = now_s + self.autoreport_s / self.time_scale if self.autoreport_s else None
        elif c == "M119":
            self._say("Reporting endstop status")
            if self.um2:  # the UM2 prints its states without newlines, and its ok glued on
                self._out += b"x_min: openy_max: openz_max: open"
                self.log.append((now_s, "tx", "x_min: openy_max: openz_max: open (ok follows)"))
            else:
                for state in ("x_min: open", "y_min: open", "z_min: open"):
                    self._say(state)
        elif c == "M302":  # Marlin 1.0: the minimum extrusion temperature (bare: any)
            if "S" in w or self.um2:
                self.extrude_min_c = w.get("S", 0.0)
        elif c == "M999" and self.prusa:
            self._say(f"Unknown M code: {command}")  # Prusa-Firmware has no M999
        elif c == "M999":
            # Marlin 1.0 numbers on from the last line before the stop and asks for the next;
            # Marlin 2 asks for the line after the M999 (FlushSerialRequestResend / flush_and_request_resend)
            self.stopped = False
            if self.um2:
                self.last_n = self.stopped_last_n
            self._say(f"Resend: {self.last_n + 1}")
            if self.um2 or self.marlin_resend_ok:
                self._say("ok")
        elif c == "M112":
            pass  # UM2: no M112 at all, a bare ok
        self._ok()

    def _done(self, n, command, now_s, acked, log=True) -> None:
        if log:
            self._log(n, command, now_s)
        if not acked:
            self._ok()

    def _move(self, n, command, acked, now_s) -> None:
        before = self.state
        self._log(n, command, now_s)
        after = self.state
        # the planner skips the E part of a move below the minimum temperature, and says so
        cold = after.e != before.e and self.hotend_reading_c < self.extrude_min_c
        if cold:
            self.cold_extrusions += 1
            self._say(COLD_EXTRUSION_TEXT)
        dist = math.dist((before.x, before.y, before.z), (after.x, after.y, after.z))
        if dist == 0.0 and not cold:
            dist = abs(after.e - before.e)
        feed_mm_s = max(after.f / 60.0, 0.1)
        duration_s = max(dist / feed_mm_s, 0.0) / self.time_scale
        if duration_s > 0:
            if not self.planner:
                self.head_end_s = now_s + duration_s
            self.planner.append(duration_s)
        if not acked:
            self._ok()

    def _after_drain(self, n, command, acked, now_s) -> None:
        c = gcode.code(command)
        w = gcode.words(command)
        if c == "M400":
            return self._done(n, command, now_s, acked)
        if c == "G4":
            wait_s = w.get("P", 0.0) / 1000.0 + w.get("S", 0.0)
        elif self.faults.broken_endstop:  # each axis runs its whole length and finds no endstop
            named = [a for a in "XYZ" if a in command.upper()[3:]]
            axes = [a for a in ("ZXY" if self.um2 else "XYZ") if a in named or not named]  # the UM2 homes Z first
            self._log(n, command, now_s)
            self.blocked = ("homing", now_s + self.homing_run_s[axes[0]] / self.time_scale, (n, command, acked), axes)
            return
        else:  # G28: a few seconds of homing
            wait_s = 3.0
        self._log(n, command, now_s)
        self.blocked = ("dwell", now_s + wait_s / self.time_scale, (n, command, acked))

    def _unblock(self, now_s: float) -> bool:
        kind = self.blocked[0]
        if kind == "move":
            if len(self.planner) >= self.planner_blocks:
                return False
            n, command, acked = self.blocked[1]
            self.blocked = None
            self._move(n, command, acked, now_s)
            return True
        if kind == "drain":
            if self.planner:
                self._busy(now_s)
                return False
            n, command, acked = self.blocked[1]
            self.blocked = None
            self._after_drain(n, command, acked, now_s)
            return self.blocked is None
        if kind == "homing":
            if now_s < self.blocked[1]:
                self._busy(now_s)
                return False
            _, _, job, axes = self.blocked
            if not self.um2:  # VALIDATE_HOMING_ENDSTOPS: kill("Homing Failed")
                self._kill()
                return False
            self._say(ENDSTOP_BROKEN_TEXT)
            self._stop()
            rest = axes[1:]
            self.blocked = ("homing", now_s + self.homing_run_s[rest[0]] / self.time_scale, job, rest) if rest else None
            if self.blocked is None and not job[2]:
                self._ok()
            return self.blocked is None
        if kind == "dwell":
            if now_s < self.blocked[1]:
                self._busy(now_s)
                return False
            n, command, acked = self.blocked[2]
            self.blocked = None
            if not acked:
                self._ok()
            return True
        if kind == "heat":
            n, command, acked, c, both_ways, reached_s = self.blocked[1]
            if c == "M109":
                current, target, window = self.hotend_reading_c, self.hotend_target_c, 2.0
                residency_s = (3.0 if self.um2 or self.prusa else 10.0) / self.time_scale
                window = 1.0 if self.prusa else window
            else:
                current, target, window = self.bed_c, self.bed_target_c, 1.0
                residency_s = 0.0
            heating = target > current
            done = current >= target - window if (heating or not both_ways) else current <= target + window
            if target <= 0:
                done = True
            if done and reached_s is None:
                reached_s = now_s
                self.blocked = ("heat", (n, command, acked, c, both_ways, reached_s))
            if not done:
                reached_s = None
                self.blocked = ("heat", (n, command, acked, c, both_ways, None))
            if reached_s is not None and now_s - reached_s >= residency_s:
                self.blocked = None
                self._next_report_s = None
                self._next_busy_s = None
                self._ok()
                return True
            if self._next_report_s is not None and now_s >= self._next_report_s:
                self._next_report_s = now_s + 1.0 / self.time_scale
                left = "?" if reached_s is None else str(int(max(residency_s - (now_s - reached_s), 0) * self.time_scale))
                if self.um2 or self.prusa:
                    if c == "M109":
                        self._say(f"T:{self.hotend_reading_c:.1f} E:0 W:{left}")
                    else:
                        self._say(f"T:{self.hotend_c:.2f} E:0 B:{self.bed_c:.1f}")
                else:
                    self._say(f" {self._temps_text()} W:{left}")
            self._busy(now_s)
            return False
        return True

    def _busy(self, now_s: float) -> None:
        if self.um2 or self._next_busy_s is None:
            return
        if now_s >= self._next_busy_s:
            self._next_busy_s = now_s + 2.0 / self.time_scale
            self._say("echo:busy: processing")

    def _log(self, n, command, now_s) -> None:
        self.state = self.state.after(command)
        self.executed.append(Executed(n, command, self.state, now_s))
        count = len(self.executed)
        f = self.faults
        for name, after in (("reset", f.reset_after), ("disconnect", f.disconnect_after),
                            ("kill", f.kill_after), ("thermal", f.thermal_runaway_after)):
            if after is not None and count >= after and name not in self._fired:
                self._fired.add(name)
                self.pending_fault = name

    pending_fault: Optional[str] = None

    def fire_fault(self, now_s: float, boot_s: float) -> Optional[str]:
        """Fire the once-only fault flagged after the last command. Returns "disconnect", which only
        the transport can do (the cable is pulled), or None."""
        name, self.pending_fault = self.pending_fault, None
        if name == "reset":
            self.reset(now_s, boot_s)
        elif name == "kill":
            self._kill()
        elif name == "thermal":
            self.thermal_runaway()
        return name if name == "disconnect" else None

    def _kill(self) -> None:
        self._say("Error:Printer halted. kill() called!")
        self.killed = True
        self.hotend_target_c = self.bed_target_c = 0.0
        self.ring.clear()
        self.planner.clear()
        self.blocked = None

    def thermal_runaway(self) -> None:
        self._heater_fault("MAXTEMP")

    def _heater_fault(self, kind: str) -> None:
        """MAXTEMP (the thermal-runaway fault) or MINTEMP (an open sensor): the UM2 stops, Marlin 2 is killed."""
        if self.um2:
            self._say("Error:0")
            self._say(f": Extruder switched off. {kind} triggered !")
            self._stop()
        elif self.prusa:  # temp_error_messagepgm / temp_runaway_stop, then ThermalStop
            self._say(f"Error:0: Heaters switched off. {kind} triggered!" if kind == "MINTEMP" else
                      "Error: HOTEND THERMAL RUNAWAY")
            self.hotend_target_c = self.bed_target_c = 0.0
            if not self.stopped:
                self.stopped = True
                self._say("Error:Printer stopped due to errors. Supervision required.")
        else:
            self._say("Error:Thermal Runaway, system stopped! Heater_ID: 0" if kind == "MAXTEMP"
                      else f"Error:{kind} triggered, system stopped! Heater_ID: 0")
            self._kill()

    def _stop(self) -> None:
        """Marlin 1.0's Stop(): heaters off; the first time, the line number is kept for M999 and it says so."""
        self.hotend_target_c = self.bed_target_c = 0.0
        if not self.stopped:
            self.stopped = True
            self.stopped_last_n = self.last_n
            self._say("Error:" + _STOPPED_TEXT)

    @property
    def hotend_reading_c(self) -> float:
        return 0.0 if self.faults.open_sensor else self.hotend_c

    # -- physics ------------------------------------------------------------------------------------

    def _planner(self, now_s: float) -> None:
        while self.planner and now_s >= self.head_end_s:
            self.planner.popleft()
            if self.planner:
                self.head_end_s += self.planner[0]

    def _thermal(self, now_s: float) -> None:
        dt = max(now_s - self._last_thermal_s, 0.0) * self.time_scale
        self._last_thermal_s = now_s
        if dt == 0:
            return
        self.hotend_c = _heat(self.hotend_c, self.hotend_target_c, dt, rate_c_s=4.0, tau_s=60.0)
        self.bed_c = _heat(self.bed_c, self.bed_target_c, dt, rate_c_s=0.6, tau_s=400.0)

    def _power(self):
        """The heaters' PWM (0-127): full while heating, some to hold a target."""
        hp = 127 if self.hotend_c < self.hotend_target_c - 1 else (40 if self.hotend_target_c > 0 else 0)
        bp = 127 if self.bed_c < self.bed_target_c - 1 else (30 if self.bed_target_c > 0 else 0)
        return hp, bp

    def _temps_text(self) -> str:
        d = 1 if self.um2 else 2
        hp, bp = self._power()
        return (f"T:{self.hotend_reading_c:.{d}f} /{self.hotend_target_c:.{d}f} B:{self.bed_c:.{d}f} "
                f"/{self.bed_target_c:.{d}f} @:{hp} B@:{bp}")

    def _autoreport(self, now_s: float) -> None:
        if self._next_autoreport_s is not None and now_s >= self._next_autoreport_s:
            self._next_autoreport_s = now_s + self.autoreport_s / self.time_scale
            self._say(" " + self._temps_text())


# How firmware words a rejected line (the kind, as Marlin says it, -> the words) and its request.
# Marlin 1.0/2 and Prusa-Firmware name the last good line; OctoPrint's virtual printer does not,
# and "terse" stands for firmware that words it its own way and asks with "rs".
ERROR_WORDINGS = {
    "marlin": {"checksum": "checksum mismatch, Last Line: {last}",
               "Line Number": "Line Number is not Last Line Number+1, Last Line: {last}",
               "No Checksum": "No Checksum with line number, Last Line: {last}", "resend": "Resend: {want}"},
    "virtual": {"checksum": " Checksum mismatch", "Line Number": " expected line {want} got another",
                "No Checksum": " Missing checksum", "resend": "Resend:{want}"},
    "terse": {"checksum": "the line was not to my liking", "Line Number": "the line was not to my liking",
              "No Checksum": "the line was not to my liking", "resend": "rs {want}"},
}

# Config_PrintSettings after the settings are loaded (EEPROM_CHITCHAT), with Ultimaker2Marlin's defaults
UM2_SETTINGS_DUMP = (
    "echo:Steps per unit:",
    "echo:  M92 X80.00 Y80.00 Z200.00 E282.00",
    "echo:Maximum feedrates (mm/s):",
    "echo:  M203 X300.00 Y300.00 Z40.00 E45.00",
    "echo:Maximum Acceleration (mm/s2):",
    "echo:  M201 X9000 Y9000 Z100 E10000",
    "echo:Acceleration: S=acceleration, T=retract acceleration",
    "echo:  M204 S3000.00 T3000.00",
    "echo:Advanced variables: S=Min feedrate (mm/s), T=Min travel feedrate (mm/s), B=minimum segment time (ms), "
    "X=maximum XY jerk (mm/s),  Z=maximum Z jerk (mm/s),  E=maximum E jerk (mm/s)",
    "echo:  M205 S0.00 T0.00 B20000 X20.00 Z0.40 E5.00",
    "echo:Home offset (mm):",
    "echo:  M206 X0.00 Y0.00 Z0.00",
    "echo:PID settings:",
    "echo:   M301 P10.00 I2.50 D100.00",
)
COLD_EXTRUSION_TEXT = "echo: cold extrusion prevented"
ENDSTOP_BROKEN_TEXT = "Error:Endstop not pressed after homing down. Endstop broken?"
_STOPPED_TEXT = ("Printer stopped due to errors. Fix the error and use M999 to restart. "
                 "(Temperature is reset. Set it after restarting)")


def _leading_int(text: str) -> Optional[int]:
    i = 0
    if text[:1] in ("-", "+"):
        i = 1
    j = i
    while j < len(text) and text[j].isdigit():
        j += 1
    return int(text[:j]) if j > i else None


def _heat(current_c: float, target_c: float, dt_s: float, rate_c_s: float, tau_s: float) -> float:
    if target_c > current_c:
        return min(current_c + rate_c_s * dt_s, target_c)
    floor = max(target_c, AMBIENT_C) if target_c > 0 else AMBIENT_C
    cooled = AMBIENT_C + (current_c - AMBIENT_C) * math.exp(-dt_s / tau_s)
    return max(cooled, floor) if target_c > 0 else cooled


# ---------------------------------------------------------------------------------------------------


class Simulator:
    """A ``Firmware`` on a real pty, run by a thread. See the module docstring."""

    def __init__(self, profile, dialect=None, time_scale=1.0, faults=None, baud="profile",
                 boot_s=None, marlin_resend_ok=True):
        self.profile = profile
        self.faults = faults or Faults()
        self.rng = random.Random(self.faults.seed)
        self.firmware = Firmware(profile, dialect, time_scale, self.faults, marlin_resend_ok, self.rng)
        self.baud = profile.link.baud if baud == "profile" else baud
        self.bytes_per_s = self.baud / 10.0 if self.baud else None
        self.boot_s = boot_s if boot_s is not None else max(1.5 / time_scale, 0.05)
        self.path: Optional[str] = None
        self.disconnects = 0
        self._master: Optional[int] = None
        self._thread: Optional[threading.Thread] = None
        self._running = False
        self._lock = threading.Lock()
        self.connected = threading.Event()

    @property
    def executed(self) -> list:
        return self.firmware.executed

    @property
    def dialect(self) -> str:
        return self.firmware.dialect

    def start(self) -> str:
        """Open the pty, start the printer thread; returns the path pyserial should open."""
        self._open_pty()
        self._running = True
        self._thread = threading.Thread(target=self._run, name="printer-simulator", daemon=True)
        self._thread.start()
        return self.path

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self._master is not None:
            os.close(self._master)
            self._master = None

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    def _open_pty(self) -> None:
        master, slave = pty.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)  # the host opens it by path; no one holds it meanwhile (POLLHUP = nobody)
        os.set_blocking(master, False)
        self._master = master

    def _run(self) -> None:
        fw = self.firmware
        wire_in = bytearray()
        in_clock = 0.0
        line_end_s = 0.0
        reply_credit_s = 0.0
        answering = False
        wire_out = bytearray()
        out_clock = 0.0
        connected = False
        corrupting_in = corrupting_out = False
        poller = select.poll()
        poller.register(self._master, select.POLLIN | select.POLLHUP | select.POLLERR)
        while self._running:
            now = time.monotonic()
            wake_s = fw.next_event_s(now)
            if wire_in:  # wake when the next line has arrived in full (or the chunk has)
                j = wire_in.find(b"\n")
                j = len(wire_in) - 1 if j < 0 else j
                wake_s = min(wake_s, in_clock + (j + 1) / self.bytes_per_s if self.bytes_per_s else now)
            if wire_out:  # wake when the wire is free for the next reply line
                wake_s = min(wake_s, out_clock if self.bytes_per_s else now)
            timeout_s = min(max(wake_s - now, 0.0), 0.05)
            # select() sleeps with microsecond resolution (poll() only whole milliseconds)
            last_look_s = now
            select.select([self._master], [], [], timeout_s)
            now = time.monotonic()
            mask = 0
            for _, ev in poller.poll(0):
                mask |= ev
            if mask & select.POLLHUP:  # nobody has the port open (poll() returns at once then)
                if connected:  # what is on the wire still arrives; replies go nowhere
                    connected = False
                    self.connected.clear()
                    wire_out.clear()
                time.sleep(0.002)
            elif not connected:
                connected = True
                self.connected.set()
                with self._lock:
                    fw.reset(now, self.boot_s)  # DTR on open resets the board
            if connected and mask & select.POLLIN and len(wire_in) < 4096:
                try:
                    data = os.read(self._master, 4096 - len(wire_in))
                except (BlockingIOError, OSError):
                    data = b""
                if data:
                    data, corrupting_in = _corrupt(data, self.faults.corrupt_byte_rate, self.rng, corrupting_in)
                    if not wire_in:
                        # Written at the earliest since we last looked, and the host answered a reply
                        # we wrote late by reply_credit_s: our lateness is not the host's (a real
                        # printer answers within microseconds of a line's last byte).
                        start = max(in_clock, last_look_s - reply_credit_s)
                        in_clock = start
                    wire_in += data
            with self._lock:
                if self.bytes_per_s:  # replies not yet on their way block the firmware's writes
                    backlog = len(wire_out) + max(out_clock - now, 0.0) * self.bytes_per_s
                    fw.tx_blocked = backlog > TX_BUFFER_BYTES[fw.dialect]
                if wire_in:
                    k = len(wire_in) if self.bytes_per_s is None else min(len(wire_in), int((now - in_clock) * self.bytes_per_s))
                    if k > 0:
                        chunk = bytes(wire_in[:k])
                        del wire_in[:k]
                        in_clock += k / self.bytes_per_s if self.bytes_per_s else 0.0
                        if b"\n" in chunk:
                            line_end_s = in_clock  # when its last byte arrived, on the wire's clock
                            answering = True
                        fw.feed(chunk, now)
                fw.step(now)
                reopened = self._faults(now)
                out = fw.take_output()
            if reopened:
                poller = select.poll()
                poller.register(self._master, select.POLLIN | select.POLLHUP | select.POLLERR)
                connected = False
                wire_in.clear()
                wire_out.clear()
                continue
            if not connected:
                if wire_in:
                    time.sleep(0.001)
                continue
            if out:
                out, corrupting_out = _corrupt(out, self.faults.corrupt_reply_rate, self.rng, corrupting_out)
                wire_out += out
            # Replies go out a whole line at a time when the wire is free, which it then is again
            # after the line's length at the baud rate (one write, one wake-up of the host a line).
            while wire_out and (self.bytes_per_s is None or now >= out_clock):
                j = wire_out.find(b"\n")
                k = len(wire_out) if (j < 0 or self.bytes_per_s is None) else j + 1
                try:
                    written = os.write(self._master, bytes(wire_out[:k]))
                except (BlockingIOError, OSError):
                    break
                del wire_out[:written]
                if self.bytes_per_s:
                    out_clock = max(out_clock, now) + written / self.bytes_per_s
                    # a reply to a line that just arrived: the host could have had it in full at the
                    # line's end + the reply's length, not before (and no sooner than we wrote it
                    # minus our own lateness, which a real printer does not have)
                    late_s = now - (line_end_s + written / self.bytes_per_s) if answering else 0.0
                    reply_credit_s = min(late_s, 0.05)
                    answering = False

    def _faults(self, now: float) -> bool:
        """Fire a once-only fault the firmware flagged; True if the pty was replaced."""
        if self.firmware.fire_fault(now, self.boot_s) == "disconnect":
            # The cable is pulled: the port vanishes; a new one appears (reset on the next open).
            self.disconnects += 1
            old = self._master
            self._open_pty()
            os.close(old)
            self.connected.clear()
            return True
        return False


def _corrupt(data: bytes, rate: float, rng: random.Random, in_line: bool):
    """Flip one bit of a byte at ``rate`` per byte, at most once per line, never touching or
    making framing bytes, so that every corrupted line is detectable (a single changed byte
    always changes the XOR checksum)."""
    if not rate:
        return data, in_line
    out = bytearray(data)
    for i, b in enumerate(out):
        if b == 10:
            in_line = False
            continue
        if in_line or b in (13, 42) or rng.random() >= rate:
            continue
        for _ in range(8):
            flipped = b ^ (1 << rng.randrange(7))
            if 32 <= flipped < 127 and chr(flipped) not in ";:*\n\r" and b not in (13,):
                out[i] = flipped
                in_line = True
                break
    return bytes(out), in_line
