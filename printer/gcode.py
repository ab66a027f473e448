"""The little G-code reading the printer link needs: strip comments, read words, follow layers,
track the machine state a resume or a park must restore.

>>> strip("G1 X10 Y5 ; travel")
'G1 X10 Y5'
>>> words("G1 X10 Y-5.5 F3000")
{'G': 1.0, 'X': 10.0, 'Y': -5.5, 'F': 3000.0}
"""

from __future__ import annotations

import dataclasses
import functools
import re
from dataclasses import dataclass
from typing import Iterable, Optional

_WORD = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+))")
_LAYER = re.compile(r"^;\s*LAYER\s*:\s*(-?\d+)", re.I)
_TIME_ELAPSED = re.compile(r"^;\s*TIME_ELAPSED\s*:\s*([\d.]+)", re.I)
_TIME_TOTAL = re.compile(r"^;\s*TIME\s*:\s*([\d.]+)", re.I)
# Cura's ";FLAVOR:UltiGCode" (in its header) and PrusaSlicer's "; gcode_flavor = marlin2" (in the
# config block it writes at the end of the file)
_FLAVOR = re.compile(r"^;\s*(?:FLAVOR\s*:|gcode_flavor\s*=)\s*(\S+)", re.I)


def strip(line: str) -> str:
    """The command part of a line: comments (``;`` and ``(...)``) and outer whitespace removed."""
    line = line.split(";", 1)[0]
    if "(" in line:
        line = re.sub(r"\([^)]*\)", "", line)
    return line.strip()


def words(command: str) -> dict:
    """Letter -> number for a stripped command (the first occurrence of each letter wins)."""
    out: dict = {}
    for letter, number in _WORD.findall(command):
        out.setdefault(letter.upper(), float(number))
    return out


def code(command: str) -> str:
    """``"G1"``, ``"M104"`` … of a stripped command, normalised (``G01`` -> ``G1``); ``""`` if none."""
    m = re.match(r"\s*([GMT])\s*0*(\d+)", command, re.I)
    return f"{m.group(1).upper()}{int(m.group(2))}" if m else ""


@dataclass(frozen=True)
class JobLine:
    """One command of a job: the command text, its 1-based line in the file, the layer it is in
    (-1 before the first ``;LAYER:``) and the file's elapsed-time estimate at that point (or None)."""

    command: str
    file_line: int
    layer: int
    elapsed_s: Optional[float]
    offset_bytes: int  # bytes of the file before this line: progress by bytes


@dataclass(frozen=True)
class Job:
    lines: tuple  # of JobLine
    flavor: Optional[str]  # the file's first flavour comment (";FLAVOR:", "; gcode_flavor ="), else None
    total_s: Optional[float]  # from ";TIME:" if the file has it
    size_bytes: int

    def layer_start(self, layer: int) -> int:
        """Index of the first command of ``layer`` (a FabError-free ValueError if there is none)."""
        for i, line in enumerate(self.lines):
            if line.layer >= layer:
                return i
        raise ValueError(f"the file has no layer {layer}")

    @functools.cached_property
    def layer_count(self) -> int:
        return max((line.layer for line in self.lines), default=-1) + 1

    def fraction_done(self, i: int) -> float:
        """How much of the job is done once command ``i`` has run: by the file's own time estimates
        (``;TIME:``, ``;TIME_ELAPSED:``) where it has them, else by bytes."""
        jl = self.lines[i]
        if i == len(self.lines) - 1:
            return 1.0
        if self.total_s and jl.elapsed_s is not None:
            return min(jl.elapsed_s / self.total_s, 1.0)
        return (jl.offset_bytes + len(jl.command) + 1) / max(self.size_bytes, 1)


def read_job(text_lines: Iterable[str]) -> Job:
    """A job from the lines of a G-code file (str, without or with their newline)."""
    out = []
    layer = -1
    elapsed = None
    flavor = None
    total = None
    offset = 0
    for number, raw in enumerate(text_lines, start=1):
        line = raw.rstrip("\r\n")
        if number == 1:
            line = line.lstrip("\ufeff")  # a byte-order mark is not part of the first line
        start = offset
        offset += len(raw.encode("utf-8", "replace")) + (0 if raw.endswith("\n") else 1)
        s = line.strip()
        if s.startswith(";") or s.startswith("("):
            # anywhere (the UM2 reads lines 1-2 only, of its own SD card): a byte-order mark or a blank
            # line first must not make an UltiGCode file look like one to stream
            if flavor is None and (m := _FLAVOR.match(s)):
                flavor = m.group(1)
            elif m := _LAYER.match(s):
                layer = int(m.group(1))
            elif m := _TIME_ELAPSED.match(s):
                elapsed = float(m.group(1))
            elif total is None and (m := _TIME_TOTAL.match(s)):
                total = float(m.group(1))
            continue
        command = strip(line)
        if command:
            out.append(JobLine(command, number, layer, elapsed, start))
    return Job(tuple(out), flavor, total, offset)


@dataclass(frozen=True)
class MachineState:
    """What the printer's coordinates and modes are after some commands (host-side bookkeeping),
    by Marlin's rules: G92 sets only the axes it names (a bare G92 does nothing); Marlin 2's G90/G91
    set E's mode too, Marlin 1.0's (``marlin1``, the UM2's) leave an M83 in force, Prusa-Firmware's
    (``e_apart``) leave E alone: M82/M83 alone set it."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    e: float = 0.0
    f: float = 3000.0
    absolute_xyz: bool = True
    absolute_e: bool = True
    hotend_c: float = 0.0
    bed_c: float = 0.0
    fan: float = 0.0
    marlin1: bool = False
    m83: bool = False  # Marlin 1.0: M83 in force (E moves relative even after G90)
    e_apart: bool = False

    @property
    def e_relative_mode(self) -> bool:
        """Whether restoring these modes takes an M83 (else M82) after the G90/G91."""
        return self.m83 if self.marlin1 else not self.absolute_e

    def after(self, command: str) -> "MachineState":
        """The state after one stripped command (only what G0-G3/G28/G90/G91/G92/M82/M83/M104/M109/
        M140/M190/M106/M107 change; arcs end at their end point)."""
        c = code(command)
        if not c:
            return self
        w = words(command)
        s = self
        if c in ("G0", "G1", "G2", "G3"):
            changes = {}
            for axis in "XYZ":
                if axis in w:
                    value = w[axis] if s.absolute_xyz else getattr(s, axis.lower()) + w[axis]
                    changes[axis.lower()] = value
            if "E" in w:
                changes["e"] = w["E"] if s.absolute_e else s.e + w["E"]
            if w.get("F", 0.0) > 0:  # Marlin ignores F0
                changes["f"] = w["F"]
            return dataclasses.replace(s, **changes)
        if c == "G28":
            axes = [a for a in "XYZ" if a in command.upper()[3:]] or list("XYZ")
            return dataclasses.replace(s, **{a.lower(): 0.0 for a in axes})
        if c in ("G90", "G91") and s.e_apart:
            return dataclasses.replace(s, absolute_xyz=c == "G90")
        if c == "G90":
            return dataclasses.replace(s, absolute_xyz=True, absolute_e=not (s.marlin1 and s.m83))
        if c == "G91":
            return dataclasses.replace(s, absolute_xyz=False, absolute_e=False)
        if c == "M82":
            return dataclasses.replace(s, absolute_e=s.absolute_xyz or not s.marlin1, m83=False)
        if c == "M83":
            return dataclasses.replace(s, absolute_e=False, m83=True)
        if c == "G92":
            return dataclasses.replace(s, **{a.lower(): w[a] for a in "XYZE" if a in w})
        if c in ("M104", "M109") and "S" in w:
            return dataclasses.replace(s, hotend_c=w["S"])
        if c in ("M140", "M190") and "S" in w:
            return dataclasses.replace(s, bed_c=w["S"])
        if c == "M106":
            return dataclasses.replace(s, fan=w.get("S", 255.0))
        if c == "M107":
            return dataclasses.replace(s, fan=0.0)
        return s


def state_after(commands: Iterable[str], state: MachineState = MachineState()) -> MachineState:
    for command in commands:
        state = state.after(command)
    return state
