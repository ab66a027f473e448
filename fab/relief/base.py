"""D_base: the paper's depth-weighted CLAHE (section 4), fast.

For a pixel p with window W(p) (a square of ``window_px`` pixels, clipped to the image), histogram
{h_1..h_B} of the window's values, the per-pixel clip threshold is

    Θ(p) = k·θ·(RankRatio(|D(p) - f|) - 1) + θ

Bins holding more than Θ(p)·N(p) of the window's N(p) pixels are cut to that and the excess is spread
evenly over all B bins (Zuiderveld's rule, as in OpenCV). With c_i the clipped cumulative counts,
p in bin i maps to (c_i - c_1)/(c_B - c_1)·D'max, the paper's formula. Two deliberate readings:

* RankRatio is the share of the window's pixels at least as far from focus as p, so the pixel
  nearest focus ranks 1 and keeps the full θ (the contrast the paper wants for in-focus objects);
  ranking the other way round would give in-focus pixels the *lowest* threshold.
* Within bin i the cumulative count is interpolated linearly (value at the bin's top = the paper's
  c_i), so the relief has no B-level terraces. The literal reference does exactly the same.

The fast version computes exact window histograms at a grid of window centres (one per cell of
about window/5 pixels, from per-cell histograms and a summed-area table), builds the clipped
mapping there for a few thresholds spanning [θ(1-k), θ], and interpolates per pixel bilinearly
between the four nearest centres and linearly between thresholds. RankRatio comes the same way
from window histograms of |D - f|. At a grid centre with k = 0 the result equals the literal
per-pixel version; elsewhere the difference is the interpolation's (see tests/test_relief_base.py).
"""

from __future__ import annotations

import cv2
import numpy as np

# Thresholds at which the clipped mapping is tabulated when k > 0 (linear in between).
THRESHOLD_LEVELS = 5
# Window centres: one per cell; a window is this many cells on a side (odd).
MIN_CELLS_PER_WINDOW = 5
MAX_CELLS_PER_WINDOW = 9
# Θ is smoothed with σ = window / this.
THRESHOLD_SMOOTHING = 16.0
# Rows handled at once in the per-pixel stage (bounds memory on 12-megapixel photos).
STRIP_ROWS = 256


def window_cells(window_px: float) -> tuple[int, int]:
    """(cell_px, cells_per_window), both odd, so the window (their product) is centred on pixels.

    The cell is the largest odd size giving at least ``MIN_CELLS_PER_WINDOW`` cells per window;
    the fast and the literal versions both use the window side ``cell_px * cells_per_window``.
    """
    window_px = max(1.0, float(window_px))
    best = None
    largest = max(1, int(window_px // MIN_CELLS_PER_WINDOW))
    for cell in range(largest - (largest % 2 == 0), 0, -2):
        if cell * MAX_CELLS_PER_WINDOW < window_px and best is not None:
            break
        low = max(1, int(window_px // cell))
        low -= low % 2 == 0
        for cells in (low, low + 2):
            error = abs(cells * cell - window_px)
            if best is None or error < best[0]:
                best = (error, cell, cells)
    return best[1], best[2]


def effective_window_px(window_px: float) -> int:
    """The odd window side actually used for ``window_px``."""
    cell, cells = window_cells(window_px)
    return cell * cells


def quantize(values: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Bin index (0..bins-1, intp) and position inside the bin (0..1, float32) of values in [0, 1]."""
    t = np.clip(values, 0.0, 1.0).astype(np.float32) * np.float32(bins)
    index = np.minimum(t.astype(np.intp), bins - 1)
    return index, t - index.astype(np.float32)


def depth_weighted_clahe(
    depth: np.ndarray,
    window_px: float = 161.0,
    bins: int = 256,
    clip: float = 0.02,
    spread_k: float = 0.0,
    focal_depth: float = 0.5,
    d_max: float = 1.0,
) -> np.ndarray:
    """Depth-weighted CLAHE of ``depth`` (float, values in [0, 1]) -> float32 in [0, d_max].

    ``clip`` is θ as a share of the window's pixels (1 = no limit: plain AHE); ``spread_k`` = 0 is
    plain CLAHE. ``focal_depth`` (in [0, 1]) matters only when ``spread_k`` > 0.
    """
    depth = np.asarray(depth, dtype=np.float32)
    rows, cols = depth.shape
    bins = int(bins)
    cell, cells = window_cells(window_px)
    index, frac = quantize(depth, bins)
    counts = _window_histograms(index, bins, cell, cells)  # (gy, gx, bins) float32
    total = counts.sum(axis=-1)  # pixels in each centre's window

    spread = spread_k > 0 and clip < 1.0
    if spread:
        thresholds = np.linspace(clip * (1.0 - spread_k), clip, THRESHOLD_LEVELS, dtype=np.float32)
    else:
        thresholds = np.array([clip], dtype=np.float32)
    table = _clipped_mappings(counts, total, thresholds)  # (gy, gx, levels, bins + 1)

    if spread:
        away = np.abs(depth - np.float32(focal_depth))
        a_index, a_frac = quantize(away, bins)
        a_counts = _window_histograms(a_index, bins, cell, cells)
        a_edges = np.zeros(a_counts.shape[:2] + (bins + 1,), np.float32)
        np.cumsum(a_counts, axis=-1, out=a_edges[..., 1:])
        # share of the window at least as far from focus as the edge: (N - C(e)) / N
        rank_table = (total[..., None] - a_edges) / np.maximum(total[..., None], 1.0)
        rank_pairs = _pair_table(rank_table[:, :, None, :], levels=1)
    table_pairs = _pair_table(table, levels=len(thresholds))

    out = np.empty((rows, cols), np.float32)
    cy = _centre_coords(rows, cell, counts.shape[0])
    cx = _centre_coords(cols, cell, counts.shape[1])
    cx = tuple(part[None, :] for part in cx)
    gx = counts.shape[1]
    strips = [(r0, min(rows, r0 + STRIP_ROWS)) for r0 in range(0, rows, STRIP_ROWS)]
    if spread:
        theta = np.empty((rows, cols), np.float32)
        for r0, r1 in strips:
            ys = tuple(part[r0:r1, None] for part in cy)
            rank = _lookup(rank_pairs, ys, cx, gx, a_index[r0:r1], a_frac[r0:r1], None, bins, 1)
            theta[r0:r1] = rank
        theta = threshold_map(theta, clip, spread_k, cell * cells)
    for r0, r1 in strips:
        ys = tuple(part[r0:r1, None] for part in cy)
        idx, frc = index[r0:r1], frac[r0:r1]
        if spread:
            q = (theta[r0:r1] - thresholds[0]) / (thresholds[-1] - thresholds[0]) * (len(thresholds) - 1)
            level = np.clip(q.astype(np.intp), 0, len(thresholds) - 2)
            w_level = np.clip(q - level, 0.0, 1.0).astype(np.float32)
            out[r0:r1] = _lookup(table_pairs, ys, cx, gx, idx, frc, (level, w_level), bins, len(thresholds))
        else:
            out[r0:r1] = _lookup(table_pairs, ys, cx, gx, idx, frc, None, bins, 1)
    if d_max != 1.0:
        out *= np.float32(d_max)
    return out


def threshold_map(rank_ratio: np.ndarray, clip: float, spread_k: float, window_px: int) -> np.ndarray:
    """Θ = k·θ·(RankRatio - 1) + θ, smoothed over window/16 so it follows regions, not texture.

    Pixel by pixel the rank tracks the texture itself, and Θ varying with it adds contrast of its
    own to out-of-focus regions (the opposite of the intent; tests/test_relief_base.py).
    """
    theta = (np.float32(spread_k * clip) * (rank_ratio - np.float32(1.0)) + np.float32(clip)).astype(np.float32)
    sigma = window_px / THRESHOLD_SMOOTHING
    if sigma >= 0.5:
        theta = cv2.GaussianBlur(theta, (0, 0), sigmaX=sigma, borderType=cv2.BORDER_REPLICATE)
    return theta


def _window_histograms(index: np.ndarray, bins: int, cell: int, cells: int) -> np.ndarray:
    """Exact histograms of the windows centred on each cell's centre pixel: (gy, gx, bins)."""
    rows, cols = index.shape
    gy, gx = -(-rows // cell), -(-cols // cell)
    cell_of = (np.arange(rows) // cell)[:, None] * gx + (np.arange(cols) // cell)[None, :]
    per_cell = np.bincount((cell_of * bins + index).ravel(), minlength=gy * gx * bins)
    per_cell = per_cell.reshape(gy, gx, bins)
    sat = np.zeros((gy + 1, gx + 1, bins), np.int64)  # summed-area table over cells
    np.cumsum(np.cumsum(per_cell, axis=0), axis=1, out=sat[1:, 1:])
    half = cells // 2
    y0 = np.clip(np.arange(gy) - half, 0, gy)
    y1 = np.clip(np.arange(gy) + half + 1, 0, gy)
    x0 = np.clip(np.arange(gx) - half, 0, gx)
    x1 = np.clip(np.arange(gx) + half + 1, 0, gx)
    win = sat[y1][:, x1] - sat[y0][:, x1] - sat[y1][:, x0] + sat[y0][:, x0]
    return win.astype(np.float32)


def _clipped_mappings(counts: np.ndarray, total: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Normalised clipped cumulative histograms at bin edges: (gy, gx, levels, bins + 1) in [0, 1].

    Entry e is (C(e) - c_1) / (c_B - c_1), clamped at 0, with C(e) the clipped count below edge e.
    """
    bins = counts.shape[-1]
    limit = thresholds[None, None, :, None] * total[..., None, None]  # (gy, gx, L, 1)
    clipped = np.minimum(counts[:, :, None, :], limit)
    excess = total[..., None] - clipped.sum(axis=-1)  # (gy, gx, L)
    clipped += (excess / bins)[..., None]
    edges = np.zeros(clipped.shape[:-1] + (bins + 1,), np.float32)
    np.cumsum(clipped, axis=-1, out=edges[..., 1:])
    c1 = edges[..., 1:2]
    span = total[..., None, None] - c1
    with np.errstate(divide="ignore", invalid="ignore"):
        table = np.where(span > 0, (edges - c1) / span, 0.0)
    return np.clip(table, 0.0, 1.0).astype(np.float32)


def _pair_table(table: np.ndarray, levels: int) -> np.ndarray:
    """Pack what one pixel needs from one centre into one element, so one gather fetches it.

    levels == 1: (T[e], T[e+1]) as complex64; else (T[l,e], T[l,e+1], T[l+1,e], T[l+1,e+1]) as
    complex128, indexed [centre, l, e] with l < levels - 1.
    """
    if levels == 1:
        t = table[:, :, 0, :]
        packed = np.stack([t[..., :-1], t[..., 1:]], axis=-1)
        return np.ascontiguousarray(packed, dtype=np.float32).view(np.complex64).reshape(-1)
    lo, hi = table[:, :, :-1, :], table[:, :, 1:, :]
    packed = np.stack([lo[..., :-1], lo[..., 1:], hi[..., :-1], hi[..., 1:]], axis=-1)
    return np.ascontiguousarray(packed, dtype=np.float32).view(np.complex128).reshape(-1)


def _centre_coords(n: int, cell: int, centres: int):
    """Per row (or column): lower centre index, upper centre index, weight of the upper one."""
    u = (np.arange(n, dtype=np.float64) - (cell - 1) / 2.0) / cell
    lo = np.clip(np.floor(u), 0, centres - 1).astype(np.intp)
    hi = np.minimum(lo + 1, centres - 1)
    w = np.clip(u - lo, 0.0, 1.0).astype(np.float32)
    w[hi == lo] = 0.0
    return lo, hi, w


def _lookup(pairs, ys, xs, gx, index, frac, level, bins, levels):
    """Bilinear in space, linear inside the bin (and between threshold levels) per pixel."""
    y_lo, y_hi, wy = ys
    x_lo, x_hi, wx = xs
    stride = (levels - 1 if levels > 1 else 1) * bins
    offset = index if level is None else level[0] * bins + index
    out = None
    for yc, wyc in ((y_lo, 1.0 - wy), (y_hi, wy)):
        for xc, wxc in ((x_lo, 1.0 - wx), (x_hi, wx)):
            flat = (yc * gx + xc) * stride + offset
            got = np.take(pairs, flat)
            f = got.view(np.float32).reshape(got.shape + (-1,))
            if level is None:
                value = f[..., 0] + frac * (f[..., 1] - f[..., 0])
            else:
                low = f[..., 0] + frac * (f[..., 1] - f[..., 0])
                high = f[..., 2] + frac * (f[..., 3] - f[..., 2])
                value = low + level[1] * (high - low)
            term = (wyc * wxc) * value
            out = term if out is None else out + term
    return out
