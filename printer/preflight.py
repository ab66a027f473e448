"""Pre-flight: refuse a G-code file the printer should not run, before a byte is sent.

    problems = check(job, profile)          # [] when the file is fine
    require_ok(job, profile, path)          # raises FabError naming the first problem

Checks, against the printer profile:
- every move stays inside the build volume (X 0..width, Y 0..depth, Z 0..height, or centred when
  ``machine.origin_at_center``), following G90/G91, G92 offsets and G28 homing;
- no extruding move enters a disallowed area of the bed (``machine.disallowed_areas_mm``: the
  clips), crosses one or ends on one;
- hot end and bed temperatures (M104/M109/M140/M190) stay under ``limits.max_hotend_c/max_bed_c``;
- the flavour is right for USB: an UltiGCode file (``;FLAVOR:UltiGCode``) carries no temperatures
  and volumetric E values for the printer's own SD-card start, so streamed over USB it would print
  cold and over-extrude about 6.4x. It is refused with a message that says so.
"""

from __future__ import annotations

import numpy as np

from printer import gcode
from profiles import bed

# Slicers put tiny overshoots into purge lines and retraction moves; a hair outside is not a crash.
TOLERANCE_MM = 0.5


def check(job: gcode.Job, profile) -> list:
    """Problems found, each ``(file_line, text)``; empty when the file may be streamed."""
    problems = []
    flavor = (job.flavor or "").lower()
    if flavor == "ultigcode":
        problems.append((1, "this is an UltiGCode file (;FLAVOR:UltiGCode): over USB the printer would "
                            "print it cold and over-extrude (its E values are mm³, not mm of filament); "
                            "print it from the SD card, or slice it with --flavor usb"))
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
        elif c in ("M104", "M109") and w.get("S", 0) > max_hot:
            problems.append((jl.file_line, f"line {jl.file_line}: hot end {w['S']:.0f} °C is over the "
                                           f"printer's maximum {max_hot:.0f} °C"))
        elif c in ("M140", "M190") and w.get("S", 0) > max_bed:
            problems.append((jl.file_line, f"line {jl.file_line}: bed {w['S']:.0f} °C is over the "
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
