"""Previews a person looks at before spending hours on a print.

- ``layer_image``: one layer's toolpaths coloured by type (outer wall red, inner wall orange, skin
  yellow, infill green, skirt blue), travels as thin grey lines, seen from above; the legend, title
  and a 10 mm scale bar in a column beside it.
- ``as_printed``: the relief as it will come off the bed, every point at the top of the last layer
  that covers it, shaded from the upper left, so the stair-stepping of the layers shows; beside it
  the colour scale in mm and a scale bar.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from slicer.layers import OUTSIDE
from slicer.paths import KINDS, SKIRT, WALL_INNER, WALL_OUTER, SKIN, FILL

COLOURS_BGR = {WALL_OUTER: (40, 40, 220), WALL_INNER: (0, 150, 255), SKIN: (0, 215, 235),
               FILL: (60, 180, 60), SKIRT: (220, 140, 40)}
TRAVEL_BGR = (190, 190, 190)


def layer_image(result, index: int, px_per_mm: float = 8.0, max_px: int = 1600) -> np.ndarray:
    """BGR picture of layer ``index``'s toolpaths at their line width."""
    layers = [layer for layer in result.layers if len(layer.kind)]
    allpts = np.concatenate([layer.points_mm for layer in layers]) if layers else np.zeros((1, 2))
    lo = allpts.min(axis=0) - 2.0
    hi = allpts.max(axis=0) + 2.0
    scale = min(px_per_mm, max_px / max(hi - lo))
    w, h = (np.ceil((hi - lo) * scale)).astype(int) + 1
    img = np.full((h, w, 3), 255, np.uint8)
    layer = result.layers[index]
    shift = 4

    def to_px(p):
        q = np.empty_like(p)
        q[:, 0] = (p[:, 0] - lo[0]) * scale
        q[:, 1] = (hi[1] - p[:, 1]) * scale  # +Y up in the picture
        return np.rint(q * (1 << shift)).astype(np.int32)

    s = layer.starts
    pts = layer.points_mm
    if len(layer.kind) > 1:
        travels = np.stack([pts[s[1:-1] - 1], pts[s[1:-1]]], axis=1)
        cv2.polylines(img, list(to_px(travels.reshape(-1, 2)).reshape(-1, 2, 2)), False, TRAVEL_BGR, 1,
                      cv2.LINE_AA, shift)
    thickness = max(1, int(round(layer.width_mm * scale)))
    for k, kind in enumerate(KINDS):
        sel = np.flatnonzero(layer.kind == k)
        if not len(sel):
            continue
        polys = [to_px(pts[s[j]:s[j + 1]]) for j in sel]
        cv2.polylines(img, polys, False, COLOURS_BGR[kind], thickness, cv2.LINE_AA, shift)
    items = [(kind.lower(), colour, "box") for kind, colour in COLOURS_BGR.items()] + [("travel", TRAVEL_BGR, "line")]
    return _with_panel(img, f"layer {index}  z = {layer.z_mm:.2f} mm", items, px_per_mm=scale)


PANEL_PX = 230  # the legend's column beside the picture (never over the toolpaths)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _with_panel(img, title, items=(), px_per_mm=None, colour_scale=None):
    """``img`` with a white column on its right: the title, legend ``items`` ((label, BGR, "box" or
    "line")), a 10 mm scale bar at ``px_per_mm``, and ``colour_scale`` = (lo mm, hi mm, colormap)."""
    rows = max(img.shape[0], 60 + 22 * len(items) + (70 if px_per_mm else 0) + (240 if colour_scale else 0))
    panel = np.full((rows, PANEL_PX, 3), 255, np.uint8)
    cv2.putText(panel, title, (10, 22), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    y = 50
    for label, colour, style in items:
        if style == "line":
            cv2.line(panel, (10, y - 4), (26, y - 4), colour, 2, cv2.LINE_AA)
        else:
            cv2.rectangle(panel, (10, y - 10), (26, y + 2), colour, -1)
        cv2.putText(panel, label, (34, y), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        y += 22
    if px_per_mm:
        bar = int(round(10 * px_per_mm))
        y += 14
        cv2.line(panel, (10, y), (10 + bar, y), (0, 0, 0), 2)
        for x in (10, 10 + bar):
            cv2.line(panel, (x, y - 5), (x, y + 5), (0, 0, 0), 1)
        cv2.putText(panel, "10 mm", (10, y + 22), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        y += 40
    if colour_scale:
        lo, hi, cmap = colour_scale
        ramp = cv2.applyColorMap(np.linspace(255, 0, 200).astype(np.uint8)[:, None], cmap)
        panel[y + 10:y + 210, 10:34] = np.repeat(ramp, 24, axis=1)
        cv2.putText(panel, f"{hi:.2f} mm", (40, y + 18), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(panel, f"{lo:.2f} mm", (40, y + 210), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    if rows > img.shape[0]:
        img = np.vstack([img, np.full((rows - img.shape[0],) + img.shape[1:], 255, np.uint8)])
    return np.hstack([img, panel])


def printed_height_mm(result) -> np.ndarray:
    """Top of the print at each raster pixel: the top of the highest layer whose region covers it
    (NaN off the solid)."""
    h = result.raster.height_mm
    z_mid = np.array([0.5 * (2 * layer.z_mm - layer.height_mm) for layer in result.layers])
    z_top = np.array([layer.z_mm for layer in result.layers])
    k = np.searchsorted(z_mid, h, side="right") - 1
    out = np.where(k >= 0, z_top[np.clip(k, 0, len(z_top) - 1)], 0.0)
    return np.where(h > OUTSIDE / 2, out, np.nan)[1:-1, 1:-1]


def as_printed(result, max_px: int = 1600) -> np.ndarray:
    """Shaded BGR render of the printed top, coloured by height, with its layer steps."""
    z = printed_height_mm(result)
    res = result.raster.res_mm
    on = np.isfinite(z)
    zf = np.where(on, z, np.nanmin(z) if on.any() else 0.0)
    # Relief shading: light from the upper left, heights exaggerated so 0.1 mm steps read.
    gy, gx = np.gradient(zf * 4.0, res)
    normal = np.dstack([-gx, gy, np.ones_like(zf)])
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    light = np.array([-1.0, 1.0, 1.4])
    light /= np.linalg.norm(light)
    shade = np.clip(normal @ light, 0, 1)
    lo, hi = float(zf[on].min()), float(zf[on].max())
    level = ((zf - lo) / max(hi - lo, 1e-9) * 255).astype(np.uint8)
    colour = cv2.applyColorMap(level, cv2.COLORMAP_VIRIDIS).astype(np.float32) / 255.0
    img = (colour * (0.35 + 0.65 * shade[..., None]) * 255).astype(np.uint8)
    img[~on] = 255
    scale = min(1.0, max_px / max(img.shape[:2]))
    if scale < 1.0:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return _with_panel(img, f"as printed: {len(result.layers)} layers", (), px_per_mm=scale / res,
                       colour_scale=(lo, hi, cv2.COLORMAP_VIRIDIS))


def chosen_layers(result) -> list[int]:
    """First layer, the first layer of the relief, and quarter points up to the top."""
    n = len(result.layers)
    if n == 0:
        return []
    picks = {0, n - 1, n // 4, n // 2, (3 * n) // 4}
    return sorted(picks)


def previews(result, layers: list[int] | None = None) -> dict[str, np.ndarray]:
    """{file name: BGR image}: chosen layers' toolpaths and the as-printed render."""
    out = {f"layer_{i:04d}.png": layer_image(result, i) for i in (layers if layers is not None else chosen_layers(result))}
    out["as_printed.png"] = as_printed(result)
    return out


def write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")
