"""The bed's disallowed areas (clips, screws) in G-code coordinates, and what touches them.

A profile's ``machine.disallowed_areas_mm`` is Cura's ``machine_disallowed_areas``: polygons about
the bed's centre in Cura's scene space, whose Y points to the front (Cura's BuildVolume: "Y direction
of g-code is the inverse of Y direction of Cura's scene space"). In G-code, X = x + width/2 and
Y = depth/2 - y (X = x, Y = -y when ``machine.origin_at_center``).
"""

from __future__ import annotations

import cv2
import numpy as np


def disallowed_areas_mm(profile) -> list[np.ndarray]:
    """Each area as an (N, 2) polygon in the G-code's bed coordinates."""
    m = profile.machine
    cx, cy = (0.0, 0.0) if m.origin_at_center else (m.width_mm / 2, m.depth_mm / 2)
    return [np.column_stack([cx + a[:, 0], cy - a[:, 1]])
            for a in (np.asarray(area, np.float64).reshape(-1, 2) for area in m.disallowed_areas_mm) if len(a) >= 3]


def inside(polygon: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Which of ``pts`` (N, 2) lie inside ``polygon`` (M, 2) (even-odd rule; the edge counts as inside
    for points on it within 1e-9 mm, for a closed polygon with none of its edges degenerate)."""
    x, y = pts[:, 0:1], pts[:, 1:2]
    a, b = polygon, np.roll(polygon, -1, axis=0)
    ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    straddles = (ay > y) != (by > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = ax + (y - ay) * (bx - ax) / (by - ay)
    return np.count_nonzero(straddles & (x < x_cross), axis=1) % 2 == 1


def where(polygon: np.ndarray, profile) -> str:
    """Where on the bed an area lies, in words (front left, back right, …) and its extent."""
    m = profile.machine
    c = polygon.mean(axis=0)
    cx, cy = (0.0, 0.0) if m.origin_at_center else (m.width_mm / 2, m.depth_mm / 2)
    side_y = "front" if c[1] < cy - m.depth_mm / 6 else "back" if c[1] > cy + m.depth_mm / 6 else "middle"
    side_x = "left" if c[0] < cx - m.width_mm / 6 else "right" if c[0] > cx + m.width_mm / 6 else "centre"
    lo, hi = polygon.min(axis=0), polygon.max(axis=0)
    return (f"the {side_y} {side_x} clip (X {lo[0]:.0f}–{hi[0]:.0f}, Y {lo[1]:.0f}–{hi[1]:.0f} mm)")


def first_touch(areas: list[np.ndarray], a: np.ndarray, b: np.ndarray, step_mm: float = 0.25):
    """The first segment of ``a[i] → b[i]`` that enters one of ``areas``: (segment index, area
    index), or None. Each segment is sampled every ``step_mm`` (an area narrower than that could be
    crossed unseen; clips are millimetres across)."""
    if not areas or not len(a):
        return None
    length = np.hypot(*(b - a).T)
    n = np.ceil(length / step_mm).astype(np.intp) + 1
    seg = np.repeat(np.arange(len(a)), n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(np.maximum(n - 1, 1), n)
    pts = a[seg] + (b - a)[seg] * t[:, None]
    best = None
    for k, poly in enumerate(areas):
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        near = np.flatnonzero((pts[:, 0] >= lo[0]) & (pts[:, 0] <= hi[0]) & (pts[:, 1] >= lo[1]) & (pts[:, 1] <= hi[1]))
        hit = near[inside(poly, pts[near])] if len(near) else near
        if len(hit) and (best is None or seg[hit[0]] < best[0]):
            best = (int(seg[hit[0]]), k)
    return best


def rect_touches(areas: list[np.ndarray], lo: tuple, hi: tuple):
    """The index of the first area that the rectangle ``lo``–``hi`` (x, y) overlaps, or None."""
    (x0, y0), (x1, y1) = lo, hi
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64)
    for k, poly in enumerate(areas):
        if ((poly[:, 0] >= x0) & (poly[:, 0] <= x1) & (poly[:, 1] >= y0) & (poly[:, 1] <= y1)).any():
            return k  # a vertex of the area inside the rectangle
        if first_touch([poly], corners, np.roll(corners, -1, axis=0)) is not None:
            return k  # the rectangle's edge inside the area
    return None


def clear_position(areas: list[np.ndarray], size: tuple, allowed_lo: tuple, allowed_hi: tuple,
                   preferred: tuple, res_mm: float = 0.25):
    """The lower-left corner nearest ``preferred`` between ``allowed_lo`` and ``allowed_hi`` where a
    rectangle of ``size`` (x, y) overlaps none of ``areas``, or None.

    The areas are drawn on a grid of ``res_mm`` (grown by a cell, so the grid errs on the safe side),
    and every corner position's window is summed at once from the grid's integral image; the
    position found is then checked exactly."""
    lo, hi, size = np.asarray(allowed_lo, float), np.asarray(allowed_hi, float), np.asarray(size, float)
    if (hi < lo - 1e-9).any():
        return None
    p = np.clip(np.asarray(preferred, float), lo, hi)
    if rect_touches(areas, tuple(p), tuple(p + size)) is None:
        return tuple(p)
    cells = np.ceil((hi - lo + size) / res_mm).astype(int) + 2
    grid = np.zeros((cells[1], cells[0]), np.uint8)
    for poly in areas:
        q = np.rint((poly - lo) / res_mm * 16).astype(np.int32)
        cv2.fillPoly(grid, [q], 1, cv2.LINE_8, 4)
    grid = cv2.dilate(grid, np.ones((3, 3), np.uint8))
    total = cv2.integral(grid)
    wx, wy = (np.ceil(size / res_mm).astype(int) + 1)
    nx, ny = int(np.floor((hi[0] - lo[0]) / res_mm)) + 1, int(np.floor((hi[1] - lo[1]) / res_mm)) + 1
    iy, ix = np.mgrid[0:ny, 0:nx]
    window = total[iy + wy, ix + wx] - total[iy, ix + wx] - total[iy + wy, ix] + total[iy, ix]
    fy, fx = np.nonzero(window == 0)
    cand = lo + np.column_stack([fx, fy]) * res_mm
    for c in cand[np.argsort(np.hypot(*(cand - p).T), kind="stable")][:50]:
        if rect_touches(areas, tuple(c), tuple(c + size)) is None:
            return tuple(float(v) for v in c)
    return None
