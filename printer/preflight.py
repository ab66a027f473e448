"""Pre-flight: refuse a G-code file the printer should not run, before a byte is sent.

    problems = check(job, profile)          # [] when the file is fine
    require_ok(job, profile, path)          # raises FabError naming the first problem

Checks, against the printer profile:
- every move stays inside the build volume (X 0..width, Y 0..depth, Z 0..height, or centred when
  ``machine.origin_at_center``), following G90/G91, G92 offsets and G28 homing;
- no extruding move enters a disallowed area of the bed (``machine.disallowed_areas_mm``: the
  clips), crosses one or ends on one;
- hot end and bed temperatures (M104/M109/M140/M190, ``S`` and ``R``) stay under
  ``limits.max_hotend_c/max_bed_c``;
- the flavour is right for USB: an UltiGCode file (``;FLAVOR:UltiGCode``) carries no temperatures
  and volumetric E values for the printer's own SD-card start, so streamed over USB it would print
  cold and over-extrude about 6.4x. It is refused with a message that says so;
- the file is G-code: no binary data, every command a G/M/T code with letter-number words (text
  only after the few commands that take text, such as M117), else the first bad line is named;
- every line fits the firmware's command buffer (``link.max_command_bytes``, MAX_CMD_SIZE) as it
  is sent, with its line number and checksum: Marlin cuts a longer line, fails its checksum and
  asks for it again for ever.
"""

from __future__ import annotations

import re

import numpy as np

from printer import gcode
from profiles import bed

# Slicers put tiny overshoots into purge lines and retraction moves; a hair outside is not a crash.
TOLERANCE_MM = 0.5


# Commands whose argument is free text (a message, a file name, a macro), not letter-number words.
TEXT_CODES = frozenset(["M16", "M23", "M28", "M30", "M32", "M33", "M117", "M118", "M928"]
                       + [f"M{n}" for n in range(810, 820)])
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)"
# a word: letter and number (or quoted string, as in Prusa's M862.3 P "MK3S"), or a bare letter
# (G28 X Y; capitals may run together: G28 XY)
_WORD = rf'(?:[A-Za-z][ \t]*(?:{_NUMBER}|"[^"]*")|[A-Z](?=[A-Z \t]|$)|[a-z](?=[ \t]|$))'
_CODE = r"(?:N\d+[ \t]*)?[GMTgmt][ \t]*\d+(?:\.\d+)?"
_COMMAND = re.compile(rf"{_CODE}(?:[ \t]*{_WORD})*[ \t]*(?:\*\d+)?")
_TEXT_COMMAND = re.compile(rf"{_CODE}(?:[ \t].*)?")
_BINARY = re.compile(r"[\x00-\x08\x0b-\x1f\x7f\ufffd]")  # control bytes, or bytes that are not UTF-8
LONGEST_CHECKED = 1024  # longer lines are not G-code for any firmware; no need to parse them


def not_gcode(command: str) -> str:
    """Why a stripped command is not G-code ("" if it is)."""
    if len(command) > LONGEST_CHECKED:
        return "binary data" if _BINARY.search(command) else "not G-code"
    if _COMMAND.fullmatch(command):
        return ""
    if _BINARY.search(command):
        return "binary data"
    if gcode.code(command) in TEXT_CODES and _TEXT_COMMAND.fullmatch(command):
        return ""
    return "not G-code"


def framed_bytes(command: str, line_number: int) -> int:
    """Bytes of ``command`` as the host sends it (``N<n> <command>*<checksum>``, newline not counted)."""
    return len(f"N{line_number} {command}*255".encode("utf-8", "replace"))


def _text_problems(job: gcode.Job, profile) -> list:
    """The file is not G-code, or a line is too long for the firmware: one problem, naming the first
    line (and how many more there are)."""
    bad = [(jl, why) for jl in job.lines if (why := not_gcode(jl.command))]
    if bad:
        jl, why = bad[0]
        shown = jl.command[:40].encode("ascii", "backslashreplace").decode() + ("…" if len(jl.command) > 40 else "")
        more = f"; {len(bad)} of {len(job.lines)} command lines are not G-code" if len(bad) > 1 else ""
        quoted = "" if why == "binary data" else f' ("{shown}")'  # binary: nothing worth showing
        return [(jl.file_line, f"line {jl.file_line} is {why}{quoted}{more}: is this a G-code file?")]
    # Line numbers grow with every line sent (the job's, the host's temperature polls, a resume's
    # prelude): allow for numbers well past the job's length.
    limit = profile.link.max_command_bytes - 1  # the buffer keeps one byte for the terminating NUL
    longest_n = 10 * len(job.lines) + 1000
    frame = framed_bytes("", longest_n)  # bytes ≥ characters: only long or non-ASCII lines need framing
    long_lines = [jl for jl in job.lines if (len(jl.command) + frame > limit or not jl.command.isascii())
                  and framed_bytes(jl.command, longest_n) > limit]
    if long_lines:
        jl = long_lines[0]
        more = f" (and {len(long_lines) - 1} more such lines)" if len(long_lines) > 1 else ""
        return [(jl.file_line, f"line {jl.file_line} is {framed_bytes(jl.command, longest_n)} bytes as sent "
                               f"(with its line number and checksum), longer than the printer's {limit}-byte "
                               f"command buffer (link.max_command_bytes {profile.link.max_command_bytes}): "
                               f"the firmware would cut it; shorten that line{more}")]
    return []


def check(job: gcode.Job, profile) -> list:
    """Problems found, each ``(file_line, text)``; empty when the file may be streamed."""
    problems = []
    flavor = (job.flavor or "").lower()
    if flavor == "ultigcode":
        problems.append((1, "this is an UltiGCode file (;FLAVOR:UltiGCode): over USB the printer would "
                            "print it cold and over-extrude (its E values are mm³, not mm of filament); "
                            "print it from the SD card, or slice it with --flavor usb"))
        return problems
    problems = _text_problems(job, profile)
    if problems:
        return problems
    m = profile.machine
    if getattr(m, "origin_at_center", False):
        lo = (-m.width_mm / 2, -m.depth_mm / 2, 0.0)
        hi = (m.width_mm / 2, m.depth_mm / 2, m.height_mm)
    else:
        lo, hi = (0.0, 0.0, 0.0), (m.width_mm, m.depth_mm, m.height_mm)
    max_hot, max_bed = profile.limits.max_hotend_c, profile.limits.max_bed_c
    pos = [0.0, 0.0, 0.0]
    offset = [0.0, 0.0, 0.0]  # machine = logical + offset (G92 shifts the logical frame)
    absolute = True
    e_now, e_relative, extruding = 0.0, False, []  # (file line, from x y, to x y) of moves that extrude
    for jl in job.lines:
        c = gcode.code(jl.command)
        if not c:
            continue
        w = gcode.words(jl.command)
        if c in ("G0", "G1", "G2", "G3"):
            start_xy = (pos[0], pos[1])
            for i, axis in enumerate("XYZ"):
                if axis in w:
                    pos[i] = (w[axis] + offset[i]) if absolute else pos[i] + w[axis]
            for i, axis in enumerate("XYZ"):
                if axis in w and not lo[i] - TOLERANCE_MM <= pos[i] <= hi[i] + TOLERANCE_MM:
                    problems.append((jl.file_line, f"line {jl.file_line}: move to {axis}={pos[i]:.2f} mm "
                                                   f"is outside the build volume ({lo[i]:.0f} to {hi[i]:.0f} mm)"))
                    break
            if "E" in w:
                pushes = w["E"] > 0 if e_relative else w["E"] > e_now
                e_now = e_now + w["E"] if e_relative else w["E"]
                if pushes and ("X" in w or "Y" in w):
                    extruding.append((jl.file_line, start_xy, (pos[0], pos[1])))
        elif c == "M82":
            e_relative = False
        elif c == "M83":
            e_relative = True
        elif c == "G28":
            axes = [i for i, a in enumerate("XYZ") if a in jl.command.upper()[3:]] or [0, 1, 2]
            for i in axes:
                pos[i], offset[i] = 0.0, 0.0
        elif c == "G90":
            absolute = True
        elif c == "G91":
            absolute = False
        elif c == "G92":
            for i, axis in enumerate("XYZ"):
                if axis in w:
                    offset[i] = pos[i] - w[axis]
            e_now = w.get("E", e_now)
        elif c in ("M104", "M109") and (t := max(w.get("S", 0), w.get("R", 0))) > max_hot:
            # M109 R waits for the target heating or cooling: a target all the same
            problems.append((jl.file_line, f"line {jl.file_line}: hot end {t:.0f} °C is over the "
                                           f"printer's maximum {max_hot:.0f} °C"))
        elif c in ("M140", "M190") and (t := max(w.get("S", 0), w.get("R", 0))) > max_bed:
            problems.append((jl.file_line, f"line {jl.file_line}: bed {t:.0f} °C is over the "
                                           f"printer's maximum {max_bed:.0f} °C"))
        if len(problems) >= 20:
            break
    areas = bed.disallowed_areas_mm(profile)
    if extruding and areas and len(problems) < 20:
        lines, a, b = zip(*extruding)
        a, b = np.array(a), np.array(b)
        # A move that starts on an area (the nozzle homes over a clip) is judged by where it ends.
        start_on = np.any([bed.inside(area, a) for area in areas], axis=0)
        a[start_on] = b[start_on]
        hit = bed.first_touch(areas, a, b)
        if hit is not None:
            line = lines[hit[0]]
            problems.append((line, f"line {line}: an extruding move onto {bed.where(areas[hit[1]], profile)}: "
                                   "the nozzle would hit it"))
            problems.sort(key=lambda p: p[0])
    return problems


def require_ok(job: gcode.Job, profile, path) -> None:
    """Raise ``FabError(path, first problem (+ how many more))`` if the file must not be streamed."""
    from fab.errors import FabError

    problems = check(job, profile)
    if problems:
        more = f" (and {len(problems) - 1} more problems)" if len(problems) > 1 else ""
        raise FabError(path, problems[0][1] + more)
