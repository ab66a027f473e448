"""A print job (``JobControl`` and its ``Protocol``) paired with a simulated printer's ``Firmware`` on
a virtual clock: no pty, no thread, no sleeping (like h11's tests/helpers.py ``ConnectionPair``).

    pair = LinkPair(profile, lines, Faults(seed=3, corrupt_byte_rate=0.003))
    pair.open()
    assert pair.run() == "done"
    pair.executed   # the firmware's Executed list; pair.events the job's events

The wire between them runs at the profile's baud rate each way: the host's bytes reach the printer
in pieces of up to ``CHUNK_BYTES`` as they arrive (so a buffer flush can cut a line in two, as on
a real wire), the printer's replies a line at a time. The fault injection is the ``Simulator``'s:
corrupted bytes both ways, and the firmware's own faults; a disconnect pulls the cable, and
``resume_from`` plugs it in again (which resets the board, as opening a USB printer's port does).
"""

from __future__ import annotations

import random
from collections import deque
from typing import Callable, Optional

from printer.job import TERMINAL, EmergencyStop, JobControl
from printer.simulator import TX_BUFFER_BYTES, Faults, Firmware, _corrupt

CHUNK_BYTES = 16
MIN_STEP_S = 1e-6


class Wire:
    """One direction of a serial line: what is written at ``t`` arrives at the baud rate, in order."""

    def __init__(self, bytes_per_s: Optional[float], chunk_bytes: Optional[int]):
        self.bytes_per_s = bytes_per_s
        self.chunk_bytes = chunk_bytes
        self.free_s = 0.0  # the wire is busy with earlier bytes until then
        self.arriving: deque = deque()  # (arrival_s, bytes)

    def write(self, data: bytes, now_s: float) -> None:
        t = max(self.free_s, now_s)
        for line in data.splitlines(keepends=True):
            step = self.chunk_bytes or len(line)
            for i in range(0, len(line), step):
                piece = line[i: i + step]
                t += len(piece) / self.bytes_per_s if self.bytes_per_s else 0.0
                self.arriving.append((t, piece))
        self.free_s = t

    def take(self, now_s: float) -> bytes:
        out = bytearray()
        while self.arriving and self.arriving[0][0] <= now_s:
            out += self.arriving.popleft()[1]
        return bytes(out)

    def next_s(self) -> Optional[float]:
        return self.arriving[0][0] if self.arriving else None

    def clear(self) -> None:
        self.arriving.clear()


class LinkPair:
    def __init__(self, profile, lines, faults: Optional[Faults] = None, *, dialect: Optional[str] = None,
                 time_scale: float = 20.0, marlin_resend_ok: bool = True, boot_s: float = 0.05,
                 port: str = "virtual", **control_options):
        self.faults = faults or Faults()
        self.rng = random.Random(self.faults.seed)
        self.firmware = Firmware(profile, dialect, time_scale, self.faults, marlin_resend_ok, self.rng)
        if dialect is not None and dialect != profile.link.dialect:
            raise ValueError("the host learns the dialect from the profile: give a profile of that dialect")
        control_options.setdefault("timeout_s", 1.0)
        control_options.setdefault("boot_wait_s", 1.0)
        self.control = JobControl(lines, profile, **control_options)
        bytes_per_s = profile.link.baud / 10.0 if profile.link.baud else None
        self.to_printer = Wire(bytes_per_s, CHUNK_BYTES)
        self.to_host = Wire(bytes_per_s, None)
        self.boot_s = boot_s
        self.tx_slack_s = TX_BUFFER_BYTES[self.firmware.dialect] / bytes_per_s if bytes_per_s else 0.0
        self.port = port
        self.now_s = 0.0
        self.events: list = []
        self.connected = False
        self.disconnects = 0
        self._corrupting_in = self._corrupting_out = False

    @property
    def executed(self) -> list:
        """The firmware's ``Executed`` list, in the order it ran them."""
        return self.firmware.executed

    # -- what the host's transport does --------------------------------------------------------------

    def open(self, from_line: int = 0) -> None:
        """Plug in and open the port: the board resets, the job starts from ``from_line``."""
        self.connected = True
        self.to_printer.clear()
        self.to_host.clear()
        self.firmware.reset(self.now_s, self.boot_s)
        self.events += self.control.open(self.port, self.now_s, from_line)

    def resume_from(self, line: Optional[int] = None, layer: Optional[int] = None) -> None:
        self.open(self.control.resume_from(line, layer))

    def command(self, command) -> None:
        if isinstance(command, EmergencyStop):
            self._send(b"M112\n")  # written at once, ahead of everything
            if self.control.wants_board_reset:
                self.firmware.reset(self.now_s, self.boot_s)  # DTR
                command = EmergencyStop(board_reset=True)
        self.events += self.control.command(command, self.now_s)

    def run(self, until: Optional[Callable[["LinkPair"], bool]] = None, max_s: float = 7200.0) -> str:
        """Step the clock from event to event until the job has ended (or ``until(self)``)."""
        ctl, fw = self.control, self.firmware
        while ctl.state not in TERMINAL and not (until and until(self)):
            if self.now_s > max_s:
                raise AssertionError(f"no end after {max_s} virtual seconds: {ctl.state}")
            now = self.now_s
            fw.tx_blocked = self.to_host.free_s - now > self.tx_slack_s
            fw.feed(self.to_printer.take(now), now)
            fw.step(now)
            if fw.fire_fault(now, self.boot_s) == "disconnect":
                self._pull_cable()
                continue
            out = fw.take_output()
            if out and self.connected:
                out, self._corrupting_out = _corrupt(out, self.faults.corrupt_reply_rate, self.rng,
                                                     self._corrupting_out)
                self.to_host.write(out, now)
            self.events += ctl.receive_data(self.to_host.take(now), now)
            self.events += ctl.tick(now)
            self._send(ctl.data_to_send(now))
            self.now_s = self._next_s(now)
        return ctl.state

    # -- internals ------------------------------------------------------------------------------------

    def _send(self, data: bytes) -> None:
        if data and self.connected:
            data, self._corrupting_in = _corrupt(data, self.faults.corrupt_byte_rate, self.rng, self._corrupting_in)
            self.to_printer.write(data, self.now_s)

    def _pull_cable(self) -> None:
        self.connected = False
        self.disconnects += 1
        self.to_printer.clear()
        self.to_host.clear()
        self.events += self.control.transport_failed("cable pulled", True, self.now_s)

    def _next_s(self, now: float) -> float:
        times = [self.firmware.next_event_s(now), self.to_printer.next_s(), self.to_host.next_s(),
                 self.control.next_deadline_s()]
        if self.firmware.tx_blocked:
            times.append(self.to_host.free_s - self.tx_slack_s)
        return max(min(t for t in times if t is not None), now + MIN_STEP_S)
