"""Print-time estimate: a trapezoidal motion planner with the profile's feedrates, acceleration and jerk.

Model (Marlin's, simplified and stated so a test can compute it by hand):
- Each move has a nominal speed (its feedrate, lowered until no axis exceeds its maximum feedrate)
  and the profile's acceleration. Its length is the XYZ distance, or |E| for an extruder-only move.
- The speed at a junction between two moves is the lower nominal speed, scaled down until the jump
  in velocity (XY vector, Z, E separately, each move at its nominal speed) is within that axis's jerk.
  Starting from and stopping at rest are junctions with a standing move.
- Junction speeds are lowered until every move can accelerate / decelerate between them
  (v_exit² ≤ v_entry² + 2·a·L and back), then each move is a trapezoid (or triangle).
The two planner passes are min-plus recurrences, solved in closed form with cumulative minima, so
the whole job is planned in a few vector operations.
"""

from __future__ import annotations

import numpy as np


def move_times_s(d: np.ndarray, speed_mm_s: np.ndarray, *, accel_mm_s2: float, max_feed_mm_s, jerk_mm_s) -> np.ndarray:
    """Seconds for each move of a job.

    ``d`` (N, 4): displacement X, Y, Z, E (mm of filament); ``speed_mm_s`` (N,) the commanded speed;
    ``max_feed_mm_s`` = (x, y, z, e); ``jerk_mm_s`` = (xy, z, e).
    """
    d = np.asarray(d, np.float64).reshape(-1, 4)
    n = len(d)
    if n == 0:
        return np.zeros(0)
    # One contiguous array per axis (X, Y, Z, E): much faster than columns of an (N, 4) array.
    axes = [np.ascontiguousarray(d[:, k]) for k in range(4)]
    xyz = np.sqrt(axes[0] ** 2 + axes[1] ** 2 + axes[2] ** 2)
    length = np.where(xyz > 0, xyz, np.abs(axes[3]))
    moving = length > 0
    safe_len = np.where(moving, length, 1.0)
    unit = [a / safe_len for a in axes]
    v = np.asarray(speed_mm_s, np.float64).copy()
    for axis in range(4):
        comp = np.abs(unit[axis])
        with np.errstate(divide="ignore"):
            cap = np.where(comp > 0, max_feed_mm_s[axis] / np.maximum(comp, 1e-12), np.inf)
        v = np.minimum(v, cap)
    v = np.where(moving, v, 0.0)
    # Change of each axis's velocity (at nominal speed) at junction k (move k-1 → move k), from
    # and to rest at the ends.
    dv = [np.diff(np.concatenate([[0.0], u * v, [0.0]])) for u in unit]
    jxy = np.hypot(dv[0], dv[1])
    jz, je = np.abs(dv[2]), np.abs(dv[3])
    vb = np.concatenate([[np.inf], v])
    va = np.concatenate([v, [np.inf]])
    vmax = np.minimum(vb, va)
    vmax = np.where(np.isfinite(vmax), vmax, 0.0)
    scale = np.ones(n + 1)
    for jerk, limit in ((jxy, jerk_mm_s[0]), (jz, jerk_mm_s[1]), (je, jerk_mm_s[2])):
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.minimum(scale, np.where(jerk > limit, limit / np.maximum(jerk, 1e-12), 1.0))
    # A junction's speed is at most what the jerk allows relative to each move alone.
    J = (vmax * scale) ** 2
    c = 2.0 * accel_mm_s2 * length
    C = np.concatenate([[0.0], np.cumsum(c)])  # C[k] = sum of c before boundary k
    # Backward pass: b[k] = min over m >= k of (J[m] + C[m]) - C[k]
    b = np.minimum.accumulate((J + C)[::-1])[::-1] - C
    # Forward pass: f[k] = min over m <= k of (b[m] - C[m]) + C[k]
    f = np.minimum.accumulate(b - C) + C
    f = np.maximum(f, 0.0)
    v0 = np.sqrt(f[:-1])
    v1 = np.sqrt(f[1:])
    a = accel_mm_s2
    vc = v
    vc2, v02, v12 = vc ** 2, v0 ** 2, v1 ** 2  # each used twice
    da = (vc2 - v02) / (2 * a)
    dd = (vc2 - v12) / (2 * a)
    cruise = length - da - dd
    trapezoid = cruise >= 0
    vp = np.sqrt(np.maximum((c + v02 + v12) / 2, 0.0))  # c = 2·a·length
    vp = np.minimum(vp, vc)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_trap = (vc - v0) / a + (vc - v1) / a + np.where(vc > 0, cruise / np.maximum(vc, 1e-12), 0.0)
        t_tri = (vp - v0) / a + (vp - v1) / a
    t = np.where(trapezoid, t_trap, t_tri)
    return np.where(moving, np.maximum(t, 0.0), 0.0)


def printer_limits(printer) -> dict:
    mo = printer.motion
    return dict(
        accel_mm_s2=mo.acceleration_mm_s2,
        max_feed_mm_s=(mo.max_feedrate_x_mm_s, mo.max_feedrate_y_mm_s, mo.max_feedrate_z_mm_s, mo.max_feedrate_e_mm_s),
        jerk_mm_s=(mo.jerk_xy_mm_s, mo.jerk_z_mm_s, mo.jerk_e_mm_s),
    )


def format_duration(seconds: float) -> str:
    s = int(round(seconds))
    d, s = divmod(s, 86400)
    h, s = divmod(s, 3600)
    m, s = divmod(s, 60)
    return (f"{d}d " if d else "") + (f"{h}h " if h or d else "") + f"{m}m {s}s"
