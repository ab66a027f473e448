"""Variable-width walls: each wall vertex's road as wide as the region leaves room for.

A wall of fixed width leaves a strip whose width is not a whole number of roads either overlapped
(the two sides of a thin strip lay material on each other) or with a hole down its middle too
narrow for gap fill (a speck that gets no road, or a dab that spills). Here the innermost wall at
each point takes up the difference, as Arachne does in PrusaSlicer 2.5+ and Cura 5: with R the
region's half-width there (the distance field's ridge along the inward normal), wall k is the
innermost one where R < (k + 1½)·w, and its road is R - k·w wide (up to 1.5 roads: a wider one is
more than the nozzle's flat can press; never narrower than a road, see WALL_FLOW_MIN), its centre moved
so that its outer side stays where it was: the outer wall's on the exact edge, an inner wall's
against the wall outside it. Material is scaled to match (``Layer.point_flow``).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from slicer import layers as L

# Walls only widen: narrowing a wall where a strip is under two roads wide (to R, down to 0.75
# roads) left 1.3 % more of the camera relief's top skin unfilled (the judge of `python -m
# benchmarks slicer`), at strip ends and where the field's ridge misjudges the strip, for the
# overlap it saves; a strip under 0.75 roads is gap fill's (0.75 to 1.5 roads wide).
WALL_FLOW_MIN = 1.0
WALL_FLOW_MAX = 1.5
RIDGE_STEPS = 12  # distance-field samples along each vertex's inward normal, over 1.5 roads


def wall_widths(dist: np.ndarray, loops: list[np.ndarray], k: int, w_px: float):
    """Wall ``k``'s ``loops`` (px) with each vertex moved for its road's width, and each vertex's
    width as a share of ``w_px`` (1 where the wall is not the innermost or the region is wide)."""
    if not loops:
        return loops, []
    sizes = np.fromiter((len(lp) for lp in loops), np.intp, len(loops))
    p = np.concatenate(loops).astype(np.float32)
    n_in = _inward_normals(dist, p)
    t = np.linspace(0.0, 1.5 * w_px, RIDGE_STEPS, dtype=np.float32)
    px = p[:, 0:1] + n_in[:, 0:1] * t[None, :]
    py = p[:, 1:2] + n_in[:, 1:2] * t[None, :]
    s = L.sample(dist, px, py, border=cv2.BORDER_CONSTANT, value=-1.0)
    # The ridge: where the field first falls beyond it at least half as fast as it rose (the middle
    # of a strip, where the far side's edge takes over), else none (the region goes on widening, or
    # the ray runs past a convex corner's bisector, beyond which the field stays level: not a strip).
    dt = float(t[1] - t[0])
    falls = s[:, 2:] < s[:, :-2] - dt
    has = falls.any(axis=1)
    j = np.argmax(falls, axis=1) + 2
    # Measured from the vertex, which lies (k + ½)·w from the exact edge: the pixel distance field
    # knows the edge only to half a pixel.
    ridge = np.maximum.accumulate(s, axis=1)[np.arange(len(p)), j] - s[:, 0] + (k + 0.5) * w_px
    share = np.where(has & (ridge < (k + 1.5) * w_px),
                     np.clip((ridge - k * w_px) / w_px, WALL_FLOW_MIN, WALL_FLOW_MAX), 1.0)
    shift = 0.5 * (share - 1.0) * w_px  # inward: the outer side stays put
    q = p + n_in * shift[:, None].astype(np.float32)
    return L.split_sizes(q, sizes), L.split_sizes(share, sizes)


def _inward_normals(dist: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Unit gradient of the (bilinear) distance field at ``p``: towards the region's middle."""
    e = np.float32(0.75)
    x, y = p[:, 0], p[:, 1]
    gx = L.sample(dist, x + e, y) - L.sample(dist, x - e, y)
    gy = L.sample(dist, x, y + e) - L.sample(dist, x, y - e)
    g = np.maximum(np.hypot(gx, gy), 1e-6)
    return np.stack([gx / g, gy / g], axis=1).astype(np.float32)


def widened_cover(shape, walls_widths, w_px: float, reach: float) -> np.ndarray | None:
    """Pixels the widened wall roads reach beyond a road of full width: ``walls_widths`` holds
    (loop px, per-vertex share) pairs; each segment wider than a road is drawn at the width of its
    narrower end, ``reach`` of its half width (as ``gaps_walls_miss`` counts a wall's cover)."""
    out = None
    bins = (1.0, 1.1, 1.2, 1.3, 1.4, 1.5 + 1e-6)
    for lo, hi in zip(bins[:-1], bins[1:]):
        segs = []
        for lp, share in walls_widths:
            if len(lp) < 2:
                continue
            seg_share = np.minimum(share, np.roll(share, -1))  # segment i: vertex i to i + 1 (closed)
            sel = np.flatnonzero((seg_share > lo + 1e-6) & (seg_share < hi))
            if len(sel):
                a, b = lp[sel], lp[(sel + 1) % len(lp)]
                segs.append(np.stack([a, b], axis=1))
        if not segs:
            continue
        lines = np.zeros(shape, np.uint8)
        q = np.rint(np.concatenate(segs) * 16).astype(np.int32)
        cv2.polylines(lines, list(q), False, 1, 1, cv2.LINE_8, 4)
        radius = reach * 0.5 * w_px * lo
        r = int(math.floor(radius))
        yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
        disc = (np.hypot(xx, yy) <= radius).astype(np.uint8)
        grown = cv2.dilate(lines, disc).view(bool)
        out = grown if out is None else out | grown
    return out
