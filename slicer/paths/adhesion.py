"""Skirt and brim loops around the first layer."""

from __future__ import annotations

import math

import cv2
import numpy as np

from slicer.settings import SliceSettings


def skirt_loops(first_layer_pts_mm: np.ndarray, settings: SliceSettings, width_mm: float) -> list[np.ndarray]:
    """Skirt: loops around the first layer's convex hull at the skirt distance, as many as it takes to
    prime ``skirt_min_length_mm`` of line. Brim: loops hugging the outline outward."""
    if len(first_layer_pts_mm) < 3 or settings.adhesion == "none":
        return []
    hull = cv2.convexHull(first_layer_pts_mm.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    if settings.adhesion == "brim":
        offsets = [width_mm * (k + 0.5) for k in range(max(1, int(settings.brim_width_mm / width_mm)))]
    else:
        offsets = []
        total = 0.0
        k = 0
        while not offsets or total < settings.skirt_min_length_mm and k < 20:
            off = settings.skirt_distance_mm + width_mm * (k + 0.5)
            offsets.append(off)
            total += _perimeter(hull) + 2 * math.pi * off
            k += 1
    loops = []
    ang = np.linspace(0, 2 * math.pi, 33)[:-1]
    circle = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    for off in sorted(offsets, reverse=True):  # outermost first, ending next to the part
        pts = (hull[:, None, :] + off * circle[None, :, :]).reshape(-1, 2)
        loop = cv2.convexHull(pts.astype(np.float32)).reshape(-1, 2).astype(np.float64)
        loops.append(np.vstack([loop, loop[:1]]))
    return loops


def _perimeter(poly):
    return float(np.hypot(*(np.roll(poly, -1, axis=0) - poly).T).sum())
