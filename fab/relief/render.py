"""Pictures of the maps: a lit heightfield (like the paper's relief figures) and a contact sheet."""

from __future__ import annotations

import cv2
import numpy as np


def shaded(height01: np.ndarray, relief_height_px: float | None = None, light=(-1.0, -1.0, 1.2)) -> np.ndarray:
    """The surface z = height·relief_height_px lit from the upper left: uint8 (rows, cols).

    ``relief_height_px`` defaults to 4 % of the image width, a typical bas-relief depth.
    """
    h = np.asarray(height01, dtype=np.float32)
    if relief_height_px is None:
        relief_height_px = 0.04 * h.shape[1]
    z = h * np.float32(relief_height_px)
    dzdx = cv2.Sobel(z, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE) / 8.0
    dzdy = cv2.Sobel(z, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE) / 8.0
    lx, ly, lz = np.asarray(light, dtype=np.float32) / np.linalg.norm(light)
    # normal (-dz/dx, -dz/dy, 1) / |.|
    lambert = (-dzdx * lx - dzdy * ly + lz) / np.sqrt(dzdx * dzdx + dzdy * dzdy + 1.0)
    image = 0.12 + 0.88 * np.clip(lambert, 0.0, 1.0)
    return np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)


def to_u8(image01: np.ndarray) -> np.ndarray:
    return np.clip(np.asarray(image01, dtype=np.float32) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def contact_sheet(panels: list[tuple[str, np.ndarray]], columns: int = 3, panel_width_px: int = 480) -> np.ndarray:
    """Labelled uint8 panels (gray or BGR) side by side in rows of ``columns``: a BGR image."""
    tiles = []
    for label, image in panels:
        image = image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        scale = panel_width_px / image.shape[1]
        tile = cv2.resize(image, (panel_width_px, max(1, round(image.shape[0] * scale))), interpolation=cv2.INTER_AREA)
        bar = np.full((28, panel_width_px, 3), 255, np.uint8)
        cv2.putText(bar, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.vstack([bar, tile]))
    height = max(t.shape[0] for t in tiles)
    tiles = [np.vstack([t, np.full((height - t.shape[0], panel_width_px, 3), 255, np.uint8)]) for t in tiles]
    while len(tiles) % columns:
        tiles.append(np.full_like(tiles[0], 255))
    rows = [np.hstack(tiles[i : i + columns]) for i in range(0, len(tiles), columns)]
    return np.vstack(rows)


def printability(printable, shown_layers: float = 2.0) -> np.ndarray:
    """What the printer-aware step changed, over the printable relief's shading (BGR uint8): red
    where material was taken away, blue where it was added (full colour at ``shown_layers``
    layers), green tint on terraces snapped to a layer."""
    base = shaded(np.nan_to_num(printable.relief)).astype(np.float32)
    image = np.dstack([base, base, base])
    g = printable.geometry
    change = np.nan_to_num(printable.changed) * np.float32(g.relief_mm / (shown_layers * g.layer_mm))
    lower = np.clip(-change, 0.0, 1.0)[..., None]
    higher = np.clip(change, 0.0, 1.0)[..., None]
    image = image * (1 - lower) + lower * np.array([40, 40, 230], np.float32)
    image = image * (1 - higher) + higher * np.array([230, 90, 30], np.float32)
    terraces = printable.terraces[..., None] * np.float32(0.25)
    image = image * (1 - terraces) + terraces * np.array([60, 200, 60], np.float32)
    return np.clip(image + 0.5, 0, 255).astype(np.uint8)
