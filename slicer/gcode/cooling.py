"""Minimum layer time: a layer printed too fast is slowed so the one below can cool."""

from __future__ import annotations

import numpy as np

from slicer import estimate
from slicer.gcode.moves import EXTRUDE, Job, displacements


def job_times(job: Job, profile) -> np.ndarray:
    """Seconds per move by the planner model of ``slicer.estimate``."""
    return estimate.move_times_s(displacements(job, profile), job.speed, **estimate.printer_limits(profile))


def apply_min_layer_time(job: Job, profile, material, min_speed_mm_s: float) -> np.ndarray:
    """Slow each layer's printing moves so the layer takes at least the material's minimum layer time
    (the layer below must cool), never below ``min_speed_mm_s``. Returns the final move times."""
    d = displacements(job, profile)  # speeds change below, displacements do not
    limits = estimate.printer_limits(profile)
    t = estimate.move_times_s(d, job.speed, **limits)
    t_min = material.material.min_layer_time_s
    if t_min <= 0:
        return t
    n_layers = int(job.layer.max()) + 1
    printing = job.op == EXTRUDE
    floor = np.minimum(min_speed_mm_s, job.speed)
    for _ in range(8):  # acceleration makes time not quite inverse to speed: a few rounds converge
        per_layer = np.bincount(job.layer, weights=t, minlength=n_layers)
        slowable = printing & (job.speed > floor + 1e-9)
        slow_time = np.bincount(job.layer[slowable], weights=t[slowable], minlength=n_layers)
        slow = (per_layer < t_min * 0.999) & (slow_time > 0)
        if not slow.any():
            break
        # Stretch the moves that can still go slower by the missing seconds.
        factor = np.ones(n_layers)
        factor[slow] = slow_time[slow] / (slow_time[slow] + (t_min - per_layer[slow]))
        sel = printing & slow[job.layer]
        job.speed[sel] = np.maximum(job.speed[sel] * factor[job.layer[sel]], floor[sel])
        # Only the slowed layers are planned again (each starts from a standstill).
        redo = slow[job.layer]
        t = t.copy()
        t[redo] = estimate.move_times_s(d[redo], job.speed[redo], **limits)
    return t
