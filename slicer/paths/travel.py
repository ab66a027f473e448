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


COMB_CANDIDATES = 12  # via points tried per travel: the wall vertices giving the shortest detours
COMB_CELL_PX = 16  # wall vertices are found through a grid of cells this size
COMB_REACH_CELLS = 1  # a via is sought this many cells beyond the travel's bounding box


def _inside_along(mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For each segment a[i] → b[i] (px), whether every pixel it passes (sampled each pixel and a
    half) is in ``mask`` (walls and the points they are sought from lie over a pixel inside)."""
    length = np.hypot(*(b - a).T)
    n = np.ceil(length / 1.5).astype(np.intp) + 1
    seg = np.repeat(np.arange(len(a)), n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(np.maximum(n - 1, 1), n)
    pts = a[seg] + (b - a)[seg] * t[:, None]
    xi = np.clip(np.rint(pts[:, 0]).astype(np.intp), 0, mask.shape[1] - 1)
    yi = np.clip(np.rint(pts[:, 1]).astype(np.intp), 0, mask.shape[0] - 1)
    outside = np.bincount(seg, weights=~mask[yi, xi], minlength=len(a))
    return outside == 0


def comb(points: np.ndarray, starts: np.ndarray, mask: np.ndarray, walls: list, start_px, retract: np.ndarray):
    """Travels that would retract because their straight line leaves the layer's region, sent
    round through one via point inside it instead (combing, as Cura does, without the retraction):
    the via is a wall vertex near the travel (walls lie inside the region) from which both ends are
    in sight within the region, the one giving the shortest detour. Returns (retract, via px (P, 2),
    NaN where a travel goes straight); a travel with no such via still retracts."""
    via = np.full((len(retract), 2), np.nan)
    loops = [lp for group in walls for lp, _ in group]
    todo = np.flatnonzero(retract)
    if not len(todo) or not loops:
        return retract, via
    first = points[starts[:-1]]
    last = points[starts[1:] - 1]
    prev = np.vstack([np.asarray(start_px, np.float64)[None, :], last[:-1]])
    a, b = prev[todo], first[todo]
    # Only travels between two points of the region that the straight line leaves are combed.
    ends_in = _inside_along(mask, a, a) & _inside_along(mask, b, b)
    todo, a, b = todo[ends_in], a[ends_in], b[ends_in]
    if not len(todo):
        return retract, via
    verts = np.concatenate(loops).astype(np.float64)
    n_cols = mask.shape[1] // COMB_CELL_PX + 2
    cell = np.floor(verts / COMB_CELL_PX).astype(np.intp)
    key = cell[:, 1] * n_cols + cell[:, 0]
    by_cell = np.argsort(key, kind="stable")
    keys = key[by_cell]
    lo = np.floor(np.minimum(a, b) / COMB_CELL_PX).astype(np.intp) - COMB_REACH_CELLS
    hi = np.floor(np.maximum(a, b) / COMB_CELL_PX).astype(np.intp) + COMB_REACH_CELLS
    lo[:, 0], hi[:, 0] = np.maximum(lo[:, 0], 0), np.minimum(hi[:, 0], n_cols - 1)
    owner, cands = [], []
    for i in range(len(todo)):
        rows = np.arange(lo[i, 1], hi[i, 1] + 1) * n_cols
        s0, s1 = np.searchsorted(keys, rows + lo[i, 0]), np.searchsorted(keys, rows + hi[i, 0] + 1)
        near = by_cell[np.concatenate([np.arange(u, v) for u, v in zip(s0.tolist(), s1.tolist())])]
        if not len(near):
            continue
        v = verts[near]
        detour = np.hypot(*(v - a[i]).T) + np.hypot(*(v - b[i]).T)
        take = np.argsort(detour)[:COMB_CANDIDATES]
        owner.append(np.full(len(take), i))
        cands.append(v[take])
    if not cands:
        return retract, via
    # Rank by rank (each travel's shortest detour first), testing only the travels still without a via.
    width = max(len(c) for c in cands)
    table = np.full((len(cands), width, 2), np.nan)
    for j, c in enumerate(cands):
        table[j, :len(c)] = c
    travel = np.concatenate([o[:1] for o in owner])
    open_ = np.arange(len(cands))
    found_rows, found_via = [], []
    for rank in range(width):
        c = table[open_, rank]
        have = np.isfinite(c[:, 0])
        open_, c = open_[have], c[have]
        if not len(open_):
            break
        t = travel[open_]
        ok = _inside_along(mask, a[t], c) & _inside_along(mask, c, b[t])
        found_rows.append(todo[t[ok]])
        found_via.append(c[ok])
        open_ = open_[~ok]
    rows = np.concatenate(found_rows)
    via[rows] = np.concatenate(found_via)
    retract = retract.copy()
    retract[rows] = False
    return retract, via
