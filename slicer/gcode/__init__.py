"""G-code for a ``SliceResult`` in the printer's two dialects (see ``slicer.gcode.dialect``).

Four parts, one job each: ``moves`` builds every move as arrays, ``cooling`` slows layers to the
material's minimum layer time, ``dialect`` says what each flavour writes around the moves, ``text``
writes the moves as lines.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fab.outputs import write_atomic
from slicer import estimate  # noqa: F401  (callers read estimate.format_duration through here)
from slicer.gcode import dialect as _dialect
from slicer.gcode.cooling import apply_min_layer_time, job_times
from slicer.gcode.dialect import FLAVORS, SD_TAIL_BYTES, Totals
from slicer.gcode.moves import EXTRUDE, RETRACT, TRAVEL, UNRETRACT, ZMOVE, Job, build_job, filament_area_mm2
from slicer.gcode.text import body_text

__all__ = ["FLAVORS", "SD_TAIL_BYTES", "GcodeStats", "render", "write_gcode", "build_job", "apply_min_layer_time",
           "job_times", "Job", "TRAVEL", "EXTRUDE", "RETRACT", "UNRETRACT", "ZMOVE"]


@dataclass(frozen=True)
class GcodeStats:
    time_s: float
    filament_mm: float
    volume_mm3: float
    mass_g: float
    lines: int
    layer_count: int
    layer_times_s: tuple


def render(result, flavor: str = "usb") -> tuple[str, GcodeStats]:
    """The whole G-code text and its figures."""
    d = _dialect.dialect(flavor)
    profile, material = result.printer, result.material
    _dialect.check_temperatures(profile, material)
    job = build_job(result)
    t = apply_min_layer_time(job, profile, material, result.settings.min_layer_speed_mm_s)
    n_layers = result.layer_count
    layer_t = np.bincount(job.layer, weights=t, minlength=n_layers)
    volume = float(job.vol.sum())
    lo, hi = _bounds(job)
    filament_mm = volume / filament_area_mm2(profile)
    totals = Totals(time_s=float(t.sum()), volume_mm3=volume, filament_mm=filament_mm,
                    mass_g=volume / 1000.0 * material.material.density_g_cm3, lo_mm=lo, hi_mm=hi,
                    layer_count=n_layers)
    firmware = _dialect.firmware_retraction(d, profile)
    heads = {layer.index: _dialect.layer_head_lines(d, result, layer) for layer in result.layers}
    body = body_text(job, _dialect.commands(d, profile), np.cumsum(job.vol) * _dialect.e_per_mm3(d, profile),
                     None if firmware else _dialect.retraction_e(d, profile), heads, np.cumsum(layer_t))
    text = ("\n".join(_dialect.head_lines(d, result, totals)) + "\n" + body
            + "\n".join(_dialect.tail_lines(d, result, totals)) + "\n")
    stats = GcodeStats(totals.time_s, filament_mm, volume, totals.mass_g, text.count("\n"), n_layers,
                       tuple(float(v) for v in layer_t))
    return text, stats


def _bounds(job: Job):
    """((min x, y, z), (max x, y, z)) of the extruding moves."""
    ext = job.op == EXTRUDE
    if not ext.any():
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    axes = [job.xyz[:, k][ext] for k in range(3)]  # a column at a time: much faster than axis=0
    return tuple(a.min() for a in axes), tuple(a.max() for a in axes)


def write_gcode(result, path, flavor: str = "usb") -> GcodeStats:
    """Write ``result`` as G-code of ``flavor`` ("usb" Marlin, "sd" UltiGCode) to ``path``, whole or
    not at all. Returns time, filament, mass and line count."""
    text, stats = render(result, flavor)
    write_atomic(Path(path), text)
    return stats
