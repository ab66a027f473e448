"""Small solids for the slicer tests and a slow, obviously-correct cross-section reference."""

from __future__ import annotations

import numpy as np

from fab.solid import Frame, Hole, Solid


def bumps_solid(width_mm=40.0, depth_mm=30.0, pitch_mm=0.5, base_mm=2.0, relief_mm=3.0, frame=None, holes=()):
    """Separate round bumps and a ridge on a base: islands above the base, slopes of all steepness."""
    cols = int(round(width_mm / pitch_mm)) + 1
    rows = int(round(depth_mm / pitch_mm)) + 1
    x = np.arange(cols) * pitch_mm
    y = (rows - 1 - np.arange(rows)) * pitch_mm
    xx, yy = np.meshgrid(x, y)
    h = np.zeros_like(xx)
    for cx, cy, r, a in ((10, 10, 6, 1.0), (28, 20, 5, 0.8), (30, 8, 3, 0.6)):
        h = np.maximum(h, a * np.clip(1 - ((xx - cx) ** 2 + (yy - cy) ** 2) / r ** 2, 0, None) ** 0.7)
    h = np.maximum(h, 0.5 * np.clip(1 - np.abs(yy - 22) / 2.5, 0, None) * (xx < 20))
    return Solid(top_mm=base_mm + relief_mm * h, pitch_mm=pitch_mm, base_mm=base_mm, frame=frame, holes=tuple(holes))


def wavy_solid(pitch_mm=0.4):
    """A rough sinusoidal texture: many small islands and lakes per layer."""
    cols, rows = 76, 61
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    h = 0.5 + 0.25 * np.sin(c * 0.45) * np.cos(r * 0.37) + 0.25 * np.sin(c * 0.13 + r * 0.21)
    return Solid(top_mm=1.5 + 2.0 * h, pitch_mm=pitch_mm, base_mm=1.5)


CASES = {
    "bumps": lambda: bumps_solid(),
    "frame_and_hole": lambda: bumps_solid(frame=Frame(width_mm=3.0, top_mm=3.4),
                                          holes=(Hole(center_x_mm=20.0, center_y_mm=15.0, radius_mm=3.0),)),
    "wavy": lambda: wavy_solid(),
}


def reference_height(solid: Solid, x_mm: float, y_mm: float) -> float:
    """Height of the solid's top at one point, straight from the definition in fab/solid.py
    (deliberately scalar and slow); -inf off the solid."""
    if not (0 <= x_mm <= solid.width_mm and 0 <= y_mm <= solid.depth_mm):
        return -np.inf
    for hole in solid.holes:
        if (x_mm - hole.center_x_mm) ** 2 + (y_mm - hole.center_y_mm) ** 2 < hole.radius_mm ** 2:
            return -np.inf
    col = x_mm / solid.pitch_mm
    row = (solid.rows - 1) - y_mm / solid.pitch_mm
    c0 = min(int(col), solid.cols - 2)
    r0 = min(int(row), solid.rows - 2)
    fc, fr = col - c0, row - r0
    t = solid.top_mm
    top = (t[r0, c0] * (1 - fc) * (1 - fr) + t[r0, c0 + 1] * fc * (1 - fr)
           + t[r0 + 1, c0] * (1 - fc) * fr + t[r0 + 1, c0 + 1] * fc * fr)
    if solid.frame is not None:
        edge = min(x_mm, solid.width_mm - x_mm, y_mm, solid.depth_mm - y_mm)
        if edge < solid.frame.width_mm:
            top = max(top, solid.frame.top_mm)
    return float(top)


def reference_heights(solid: Solid, res_mm: float):
    """``reference_height`` on a grid of ``res_mm`` pixel centres (the same formula, over arrays):
    (heights[rows, cols], x0, y0) with row k at y = y0 + k·res (y grows with rows here)."""
    nx = int(round(solid.width_mm / res_mm))
    ny = int(round(solid.depth_mm / res_mm))
    xs = (np.arange(nx) + 0.5) * res_mm
    ys = (np.arange(ny) + 0.5) * res_mm
    x, y = np.meshgrid(xs, ys)
    col = x / solid.pitch_mm
    row = (solid.rows - 1) - y / solid.pitch_mm
    c0 = np.minimum(col.astype(int), solid.cols - 2)
    r0 = np.minimum(row.astype(int), solid.rows - 2)
    fc, fr = col - c0, row - r0
    t = solid.top_mm
    top = (t[r0, c0] * (1 - fc) * (1 - fr) + t[r0, c0 + 1] * fc * (1 - fr)
           + t[r0 + 1, c0] * (1 - fc) * fr + t[r0 + 1, c0 + 1] * fc * fr)
    if solid.frame is not None:
        edge = np.minimum(np.minimum(x, solid.width_mm - x), np.minimum(y, solid.depth_mm - y))
        top = np.where(edge < solid.frame.width_mm, np.maximum(top, solid.frame.top_mm), top)
    for hole in solid.holes:
        top = np.where((x - hole.center_x_mm) ** 2 + (y - hole.center_y_mm) ** 2 < hole.radius_mm ** 2, -np.inf, top)
    # Spot-check the array formula against the scalar definition.
    for k in range(0, x.size, max(1, x.size // 50)):
        i, j = divmod(k, nx)
        assert abs(top[i, j] - reference_height(solid, x[i, j], y[i, j])) < 1e-9 or top[i, j] == reference_height(solid, x[i, j], y[i, j])
    return top, xs[0], ys[0]
