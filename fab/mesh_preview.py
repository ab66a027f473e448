"""A preview of a mesh as a PNG: a shaded three-quarter view above a side view at true scale.

The side view matters (the paper's Figure 10): a bas-relief looks deep from above and is in fact a
few millimetres thick. Rendered by our own rasterizer (fab.raster) with orthographic projection and
flat shading, so it needs no display or GPU.
"""

from __future__ import annotations

import math

import numpy as np

from fab.raster import rasterize_faces

BACKGROUND_BGR = (246, 244, 242)
MATERIAL_BGR = np.array([200, 215, 230], dtype=np.float64)  # a light warm filament colour
SUPERSAMPLE = 2


def render_preview(vertices: np.ndarray, triangles: np.ndarray, *, width_px: int = 1200,
                   title: str = "", base_mm: float | None = None) -> np.ndarray:
    """BGR uint8 image: three-quarter view (top), side view from the front at true scale (bottom),
    with a dashed line at the top of the base (``base_mm``) when given."""
    import cv2

    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    size = hi - lo
    three_quarter, _ = _view(vertices, triangles, azimuth_deg=-30, elevation_deg=40, width_px=width_px,
                          max_height_px=int(width_px * 0.75))
    side, row_of_height = _view(vertices, triangles, azimuth_deg=0, elevation_deg=0, width_px=width_px,
                 max_height_px=int(width_px * 0.5))
    gap = 36
    canvas = np.full((three_quarter.shape[0] + side.shape[0] + 3 * gap, width_px, 3), BACKGROUND_BGR, np.uint8)
    canvas[gap:gap + three_quarter.shape[0]] = three_quarter
    y_side = 2 * gap + three_quarter.shape[0]
    canvas[y_side:y_side + side.shape[0]] = side
    if base_mm is not None:
        row = y_side + int(round(row_of_height(base_mm)))
        for x in range(8, width_px - 8, 12):
            cv2.line(canvas, (x, row), (x + 6, row), (90, 90, 200), 1, cv2.LINE_AA)
        cv2.putText(canvas, f"base {base_mm:g} mm", (width_px - 130, min(canvas.shape[0] - 6, y_side + side.shape[0] + 18)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, (90, 90, 200), 1, cv2.LINE_AA)
    font = cv2.FONT_HERSHEY_SIMPLEX
    head = f"{size[0]:.1f} x {size[1]:.1f} x {size[2]:.2f} mm, {len(triangles):,} triangles"
    cv2.putText(canvas, (title + "  " if title else "") + head, (12, 24), font, 0.6, (60, 60, 60), 1, cv2.LINE_AA)
    cv2.putText(canvas, "side view from the front, true scale", (12, y_side - 10), font, 0.55, (60, 60, 60), 1, cv2.LINE_AA)
    return canvas


def _view(vertices, triangles, *, azimuth_deg: float, elevation_deg: float, width_px: int, max_height_px: int):
    """(image, row of a height z in it — meaningful for the level side view)."""
    import cv2

    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    to_camera = np.array([math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)])
    right = np.cross(-to_camera, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right)
    up = np.cross(right, -to_camera)
    sx, sy, depth = vertices @ right, vertices @ up, vertices @ to_camera
    margin = 8
    span_x, span_y = np.ptp(sx), np.ptp(sy)
    scale = min((width_px - 2 * margin) / max(span_x, 1e-9), (max_height_px - 2 * margin) / max(span_y, 1e-9))
    height_px = int(math.ceil(span_y * scale)) + 2 * margin
    s = scale * SUPERSAMPLE
    px = (sx - sx.min()) * s + margin * SUPERSAMPLE + (width_px - 2 * margin - span_x * scale) * SUPERSAMPLE / 2
    py = (sy.max() - sy) * s + margin * SUPERSAMPLE
    tri = np.asarray(triangles)
    a, b, c = (vertices[tri[:, i]] for i in range(3))
    normals = np.cross(b - a, c - a)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    front = normals @ to_camera > 1e-9  # a closed solid: back faces are hidden anyway
    shape = (height_px * SUPERSAMPLE, width_px * SUPERSAMPLE)
    _, face = rasterize_faces(np.column_stack([px, py]), depth, tri[front], shape, nearest="max")
    light = np.array([-0.45, -0.35, 0.82]) + 0.35 * to_camera
    light /= np.linalg.norm(light)
    lambert = np.clip(normals[front] @ light, 0, 1)
    shade = 0.25 + 0.75 * lambert  # ambient + diffuse
    image = np.empty(shape + (3,), np.float64)
    image[:] = BACKGROUND_BGR
    hit = face >= 0
    image[hit] = shade[face[hit], None] * MATERIAL_BGR[None, :]
    image = np.clip(image, 0, 255).astype(np.uint8)
    top = sy.max()
    return cv2.resize(image, (width_px, height_px), interpolation=cv2.INTER_AREA), lambda z: (top - z) * scale + margin
