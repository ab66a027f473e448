"""Which travels between paths retract."""

from __future__ import annotations

import numpy as np


def mark_retractions(points: np.ndarray, starts: np.ndarray, mask: np.ndarray, start_px, res_mm: float,
                     min_travel_mm: float, comb_max_mm: float) -> np.ndarray:
    """Which travels retract: those at least ``min_travel_mm`` long that cross open space (leave the
    layer's region) or are longer than ``comb_max_mm`` (a travel within the part is left unretracted
    up to that length, as Cura's combing does)."""
    if len(starts) < 2:
        return np.zeros(0, bool)
    first = points[starts[:-1]]
    last = points[starts[1:] - 1]
    prev = np.vstack([np.asarray(start_px, np.float64)[None, :], last[:-1]])
    vec = first - prev
    length_px = np.hypot(*vec.T)
    length_mm = length_px * res_mm
    candidates = np.nonzero(length_mm >= min_travel_mm)[0]
    retract = length_mm > comb_max_mm
    check = candidates[~retract[candidates]]
    if len(check):
        n = np.ceil(length_px[check]).astype(np.intp) + 1
        which = np.repeat(np.arange(len(check)), n)
        offs = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        t = offs / np.repeat(np.maximum(n - 1, 1), n)
        pts = prev[check][which] + vec[check][which] * t[:, None]
        xi = np.clip(np.rint(pts[:, 0]).astype(np.intp), 0, mask.shape[1] - 1)
        yi = np.clip(np.rint(pts[:, 1]).astype(np.intp), 0, mask.shape[0] - 1)
        outside = ~mask[yi, xi]
        crosses = np.bincount(which, weights=outside, minlength=len(check)) > 0
        retract[check[crosses]] = True
    return retract
