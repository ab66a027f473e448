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

Θ is smoothed over window/16 (threshold_map), so it follows regions rather than texture.

The fast version computes exact window histograms at a grid of window centres (one per cell of
about window/5 pixels: per-cell histograms summed over 5×5 cells), builds the clipped mapping there
for three thresholds spanning [θ(1-k), θ], and interpolates per pixel bilinearly between the four
nearest centres, linearly inside the bin and between thresholds (cv2.remap on the table laid out as
an image). RankRatio comes from the same window histograms: the share at least |D - f| from focus
is C(f - a) + N - C(f + a) over N, read on every (σ/2)-th pixel and resized. Where every pixel is
a centre (windows under 15 px) and k = 0 the result equals the literal per-pixel version; elsewhere
the difference is the interpolation's (tolerances in tests/test_relief_base.py).
"""

from __future__ import annotations

import cv2
import numpy as np

# Thresholds at which the clipped mapping is tabulated when k > 0 (linear in between).
THRESHOLD_LEVELS = 3
# Window centres: one per cell; a window is this many cells on a side (odd).
CELLS_PER_WINDOW = 5
# Θ is smoothed with σ = window / this.
THRESHOLD_SMOOTHING = 16.0
# Pixels handled at once in the per-pixel stage (bounds memory on 12-megapixel photos).
STRIP_PX = 1 << 19
# Cells of at least this many pixels are counted by cv2.calcHist (its per-call cost pays off).
CALCHIST_CELL_PX = 1024
# cv2.remap takes sources of fewer than 32767 rows.
REMAP_ROWS = 32000


def window_cells(window_px: float) -> tuple[int, int]:
    """(cell_px, cells_per_window), both odd, so the window (their product) is centred on pixels.

    Windows under 15 px are one centre per pixel; larger ones are 5 cells of the odd size nearest
    window/5. The fast and the literal versions both use the side ``cell_px * cells_per_window``.
    """
    window_px = max(1.0, float(window_px))
    if window_px < 3 * CELLS_PER_WINDOW:
        side = int(round(window_px))
        return 1, side if side % 2 else side + 1
    cell = int(round(window_px / CELLS_PER_WINDOW))
    if cell % 2 == 0:
        cell += 1 if window_px / CELLS_PER_WINDOW > cell else -1
    return cell, CELLS_PER_WINDOW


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
    counts = _window_histograms(bin_index(depth, bins), bins, cell, cells)  # (gy, gx, bins)
    total = counts.sum(axis=-1)  # pixels in each centre's window

    thresholds = np.linspace(clip * (1.0 - spread_k), clip, THRESHOLD_LEVELS, dtype=np.float32)
    spread = clip < 1.0 and thresholds[-1] > thresholds[0]  # k > 0 that makes a difference
    if not spread:
        thresholds = np.array([clip], dtype=np.float32)
    table = _clipped_mappings(counts, total, thresholds)  # (gy, gx, levels, bins + 1)
    position = np.clip(depth, 0.0, 1.0) * np.float32(bins)  # bin coordinate: edge e at e

    level = None
    if spread:
        theta = _threshold_map_fast(depth, focal_depth, bins, cell, cells, counts, total, clip, spread_k)
        level = (theta - thresholds[0]) * np.float32((len(thresholds) - 1) / (thresholds[-1] - thresholds[0]))
    out = _interpolate(table, cell, position, level)
    if d_max != 1.0:
        out *= np.float32(d_max)
    return out


def _threshold_map_fast(depth, focal_depth, bins, cell, cells, counts, total, clip, spread_k):
    """Θ from the window histograms of D itself: the share of a window at least |D(p) - f| from
    focus is C(f - a) + N - C(f + a) over N, C the window's cumulative count, a = |D(p) - f|.
    As Θ is smoothed over window/16 anyway, it is looked up on every (σ/2)-th pixel, smoothed
    there and resized to the image."""
    rows, cols = depth.shape
    below = np.zeros(counts.shape[:2] + (1, bins + 1), np.float32)
    np.cumsum(counts, axis=-1, out=below[..., 0, 1:])
    below /= np.maximum(total, 1.0)[..., None, None]  # C(e) / N
    sigma = cell * cells / THRESHOLD_SMOOTHING
    step = max(1, int(sigma // 2))
    ys = np.arange(min(step // 2, rows - 1), rows, step)
    xs = np.arange(min(step // 2, cols - 1), cols, step)
    d = depth[np.ix_(ys, xs)]
    away = np.abs(d - np.float32(focal_depth))
    near_side = np.clip(np.float32(focal_depth) - away, 0.0, 1.0) * np.float32(bins)
    far_side = np.clip(np.float32(focal_depth) + away, 0.0, 1.0) * np.float32(bins)
    rank = _interpolate(below, cell, near_side, rows_px=ys, cols_px=xs)
    rank += np.float32(1.0) - _interpolate(below, cell, far_side, rows_px=ys, cols_px=xs)
    # a pixel's own bin counts in full on one side, so the two sides overlap by up to one bin
    theta = threshold_map(np.clip(rank, 0.0, 1.0), clip, spread_k, cell * cells / step)
    if step > 1:
        theta = cv2.resize(theta, (cols, rows), interpolation=cv2.INTER_LINEAR)
    return theta


def bin_index(values: np.ndarray, bins: int) -> np.ndarray:
    """The bin (0..bins-1, uint16: cv2.calcHist counts it) of each value in [0, 1]."""
    t = np.clip(values, 0.0, 1.0)
    t *= np.float32(bins)
    index = t.astype(np.uint16)
    return np.minimum(index, bins - 1, out=index)


def _interpolate(table: np.ndarray, cell: int, position: np.ndarray, level=None, rows_px=None, cols_px=None) -> np.ndarray:
    """Per pixel: table[centre, level, position], bilinear between the four nearest centres,
    linear in position (inside a bin) and in level. ``table`` is (gy, gx, levels, edges).

    cv2.remap does the position and level interpolation: the table is an image whose rows are
    (centre, level) and whose columns are bin edges, read once per neighbouring centre. remap
    takes sources of fewer than 32767 rows, so big grids go in tiles of centres.
    """
    gy, gx, levels, edges = table.shape
    rows, cols = position.shape
    y_lo, wy = _centre_coords(np.arange(rows) if rows_px is None else rows_px, cell, gy)
    x_lo, wx = _centre_coords(np.arange(cols) if cols_px is None else cols_px, cell, gx)
    span = max(2, int(np.sqrt(REMAP_ROWS / levels)))  # centres per tile side
    out = np.empty((rows, cols), np.float32)
    for cy0 in range(0, gy, span - 1):  # tiles overlap by one centre: each pixel's +1 neighbour
        ys = np.nonzero((y_lo >= cy0) & ((y_lo < cy0 + span - 1) | (cy0 + span >= gy)))[0]
        if ys.size == 0:
            continue
        for cx0 in range(0, gx, span - 1):
            xs = np.nonzero((x_lo >= cx0) & ((x_lo < cx0 + span - 1) | (cx0 + span >= gx)))[0]
            if xs.size == 0:
                continue
            tile = table[cy0 : cy0 + span, cx0 : cx0 + span]
            th, tw = tile.shape[:2]
            atlas = np.ascontiguousarray(tile).reshape(th * tw * levels, edges)
            step_x = np.float32(levels if tw > 1 else 0)  # one centre to the right
            step_y = np.float32(tw * levels if th > 1 else 0)  # one centre down
            row_of = ((y_lo - cy0) * (tw * levels)).astype(np.float32)
            col_of = ((x_lo - cx0) * levels).astype(np.float32)
            c0, c1 = xs[0], xs[-1] + 1
            wxs = wx[None, c0:c1]
            strip_rows = max(1, STRIP_PX // (c1 - c0))
            for r0 in range(ys[0], ys[-1] + 1, strip_rows):
                r1 = min(ys[-1] + 1, r0 + strip_rows)
                map_x = position[r0:r1, c0:c1]
                map_y = row_of[r0:r1, None] + col_of[None, c0:c1]
                if level is not None:
                    map_y += np.clip(level[r0:r1, c0:c1], 0.0, levels - 1)

                def read(offset):
                    return cv2.remap(atlas, map_x, map_y + offset if offset else map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

                top, right = read(0), read(step_x)
                right -= top
                right *= wxs
                top += right  # blended along x
                bottom, corner = read(step_y), read(step_y + step_x)
                corner -= bottom
                corner *= wxs
                bottom += corner
                bottom -= top
                bottom *= wy[r0:r1, None]
                top += bottom  # and along y
                out[r0:r1, c0:c1] = top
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
    if cell * cell < CALCHIST_CELL_PX:  # one bincount over (cell, bin) keys
        key = (np.arange(rows) // cell)[:, None] * (gx * bins) + (np.arange(cols) // cell)[None, :] * bins
        key += index
        counts = np.bincount(key.ravel(), minlength=gy * gx * bins).reshape(gy, gx, bins).astype(np.float32)
    else:  # calcHist cell by cell: about 2× faster than the bincount on big cells (12 MP photos)
        counts = np.empty((gy, gx, bins), np.float32)
        for cy in range(gy):
            strip = index[cy * cell : (cy + 1) * cell]
            for cx in range(gx):
                hist = cv2.calcHist([strip[:, cx * cell : (cx + 1) * cell]], [0], None, [bins], [0, bins])
                counts[cy, cx] = hist.reshape(bins)
    # window sums over cells x cells neighbours (zero outside); exact, counts stay below 2^24
    return _neighbour_sum(_neighbour_sum(counts, cells // 2, axis=0), cells // 2, axis=1)


def _neighbour_sum(a: np.ndarray, reach: int, axis: int) -> np.ndarray:
    """Sum over the 2·reach + 1 neighbours along ``axis`` (zero outside), by shifted adds."""
    out = a.copy()
    n = a.shape[axis]
    for shift in range(1, min(reach, n - 1) + 1):
        lo = [slice(None)] * a.ndim
        hi = [slice(None)] * a.ndim
        lo[axis], hi[axis] = slice(0, n - shift), slice(shift, n)
        out[tuple(hi)] += a[tuple(lo)]
        out[tuple(lo)] += a[tuple(hi)]
    return out


def _clipped_mappings(counts: np.ndarray, total: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Normalised clipped cumulative histograms at bin edges: (gy, gx, levels, bins + 1) in [0, 1].

    Entry e is (C(e) - c_1) / (c_B - c_1), clamped at 0, with C(e) the clipped count below edge e.
    """
    bins = counts.shape[-1]
    limit = thresholds[None, None, :, None] * total[..., None, None]  # (gy, gx, L, 1)
    clipped = np.minimum(counts[:, :, None, :], limit)
    excess = total[..., None] - clipped.sum(axis=-1)  # (gy, gx, L)
    clipped += (excess * np.float32(1.0 / bins))[..., None]
    table = np.zeros(clipped.shape[:-1] + (bins + 1,), np.float32)
    np.cumsum(clipped, axis=-1, out=table[..., 1:])
    c1 = table[..., 1:2].copy()
    span = total[..., None, None] - c1
    span[span <= 0] = np.inf  # a window all in the lowest bin maps to 0
    table -= c1
    table /= span
    return np.maximum(table, 0.0, out=table)


def _centre_coords(coords_px: np.ndarray, cell: int, centres: int):
    """Per row (or column): the centre at or before it and the weight of the one after."""
    u = (np.asarray(coords_px, dtype=np.float64) - (cell - 1) / 2.0) / cell
    lo = np.clip(np.floor(u), 0, centres - 1).astype(np.intp)
    w = np.clip(u - lo, 0.0, 1.0).astype(np.float32)
    w[lo == centres - 1] = 0.0
    return lo, w
