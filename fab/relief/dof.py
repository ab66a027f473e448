"""DOF (section 6): each pixel's value spread evenly over its circle of confusion, fast.

CoC = μ·|D_orig - focalDepth| (diameter, px), capped at ``coc_max_px``, with sharp lines thinner
than THIN_FOCUS_PX between blurred pixels closed (fab's choice, against dotted ridges). Pixel p spreads value/n_p
over the n_p pixels within radius CoC/2; the output at q is what q received divided by the weight
it received. No leaking: what a pixel behind the focal plane spreads onto a pixel whose circle of
confusion is a share s of its own is weighted by a ramp, 0 below s = 1/4, 1 above 3/4 (a clearly
sharper pixel is then in front of it: an in-focus object is never veiled by the background behind
it, while background pixels of nearly the same depth still blur into each other; the ramp instead
of a cut at s = 1/2 leaves no dotted outlines where a depth edge crosses the focal depth). Pixels in front of the focal plane do spread over
sharper ones behind them, as a blurred foreground does.

Fast version: discs of a few radii (0, 1.5, 3, then ×1.5 each) are layers; a pixel's weight is
split linearly between the two layers around its own radius, so the blur grows smoothly with
|D - f|. Each layer is a disc filter of (value·w, w) for the pixels in front of and behind focus,
over the bounding box of the layer's pixels; the no-leak rule is the ramp's weight on the
receiving pixels (their radius against the layer's). Layers of radius ≥ 6 px are filtered on a coarser
grid (2, 4, ... times) where the disc keeps at least 3 px radius, and upsampled. On images wider
than GRID_WIDTH_PX all blurred layers work on a grid ⌈width/640⌉ times coarser (cells average their
pixels' weight, value, layer and side of focus) while the in-focus share stays at full resolution
and what comes from behind is weighted by the ramp against the smallest circle. Value and weight go
through the same filters, so a constant map stays exactly constant, and μ = 0 is the identity.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

_RADIUS_STEP = 1.5
_COARSE_FROM_PX = 6.0
# Images wider than this get their blurred layers on a coarser grid (the in-focus share stays).
GRID_WIDTH_PX = 640
# No leaking, softly: what a pixel behind focus spreads onto a pixel whose CoC is a share s of its
# own is weighted by the ramp from 0 at s = LEAK_FROM to 1 at s = LEAK_FULL (a hard cut at one
# share, per pixel, left 1-2 px dotted outlines where a depth edge crosses the focal depth).
LEAK_FROM = 0.25
LEAK_FULL = 0.75
SHARPER = 0.5  # the ramp's middle
# Sharp lines narrower than this (px) between blurred pixels are blurred too: the CoC map is closed
# (grey dilation, then erosion) by a disc of this diameter. Where a depth edge crosses the focal
# depth the depth map passes through focus in a pixel or two, and those pixels, kept sharp and
# spared the background behind them, printed as a dotted ridge along the edge. A closing leaves
# every sharp region wider than the disc as it is, to its edge: nothing leaks onto it.
THIN_FOCUS_PX = 5


def leak_weight(receiver_radius_px, source_radius_px: float) -> np.ndarray:
    """Share (float32, 0..1) of a behind-focus source's spread that a receiver takes."""
    share = np.asarray(receiver_radius_px, dtype=np.float32) * np.float32(1.0 / max(source_radius_px, 1e-12))
    share -= np.float32(LEAK_FROM)
    share *= np.float32(1.0 / (LEAK_FULL - LEAK_FROM))
    return np.clip(share, 0.0, 1.0, out=share)


def coc_diameter_px(depth, mu_px: float, focal_depth: float, coc_max_px: float) -> np.ndarray:
    """Circle-of-confusion diameter per pixel: min(μ·|D - f|, cap), float32."""
    coc = np.subtract(np.asarray(depth, dtype=np.float32), np.float32(focal_depth))
    np.abs(coc, out=coc)
    coc *= np.float32(mu_px)
    return np.minimum(coc, np.float32(coc_max_px), out=coc)


def closed_coc(coc: np.ndarray) -> np.ndarray:
    """The CoC map with sharp lines narrower than THIN_FOCUS_PX between blurred pixels filled in
    (a grey closing by that disc; the image's edge replicated)."""
    r = THIN_FOCUS_PX // 2
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disc = (yy * yy + xx * xx <= (THIN_FOCUS_PX / 2) ** 2).astype(np.uint8)
    return cv2.morphologyEx(np.asarray(coc, np.float32), cv2.MORPH_CLOSE, disc, borderType=cv2.BORDER_REPLICATE)


def layer_radii(max_radius_px: float) -> list[float]:
    """Layer radii (px): 0, 1.5, 3, then ×1.5 each, up to the first at or above ``max_radius_px``."""
    radii = [0.0, 1.5, 3.0]
    while radii[-1] < max_radius_px:
        radii.append(radii[-1] * _RADIUS_STEP)
    return [r for i, r in enumerate(radii) if i == 0 or radii[i - 1] < max_radius_px]


def layer_position(radius_px: np.ndarray) -> np.ndarray:
    """Fractional layer index of each radius (linear up to 3 px, logarithmic beyond)."""
    beyond = np.maximum(radius_px, np.float32(3.0))
    beyond *= np.float32(1.0 / 3.0)
    np.log(beyond, out=beyond)
    beyond *= np.float32(1.0 / math.log(_RADIUS_STEP))
    linear = np.minimum(radius_px, np.float32(3.0))
    linear *= np.float32(1.0 / 1.5)
    linear += beyond
    return linear


@functools.lru_cache(maxsize=64)
def disc_kernel(radius_px: float) -> np.ndarray:
    """The pixels within ``radius_px`` of the centre, each 1/n (n = their number)."""
    ri = int(math.floor(radius_px + 1e-6))
    yy, xx = np.mgrid[-ri : ri + 1, -ri : ri + 1]
    disc = (yy * yy + xx * xx <= (radius_px + 1e-6) ** 2).astype(np.float32)
    return disc / disc.sum()


def dof(relief: np.ndarray, depth: np.ndarray, mu_px: float, focal_depth: float, coc_max_px: float) -> np.ndarray:
    """The DOF-blurred ``relief`` (float32, same shape) for depths ``depth`` (larger = nearer)."""
    relief = np.asarray(relief, dtype=np.float32)
    depth = np.asarray(depth, dtype=np.float32)
    radius = closed_coc(coc_diameter_px(depth, mu_px, focal_depth, coc_max_px))
    radius *= np.float32(0.5)
    max_radius = float(radius.max()) if radius.size else 0.0
    if max_radius <= 0.0:
        return relief.copy()
    radii = layer_radii(max_radius)
    # layer l takes max(0, 1 - |position - l|) of a pixel's weight: a linear split between two
    position = layer_position(radius)
    behind = depth < np.float32(focal_depth)  # bool: multiplies as 0/1

    own = np.subtract(np.float32(1.0), position)  # layer 0: the pixel itself
    np.maximum(own, np.float32(0.0), out=own)
    grid = max(1, math.ceil(relief.shape[1] / GRID_WIDTH_PX))
    if grid == 1:
        parts = _blurred_layers(relief, None, position, behind, radius, radii, 1)
        num = relief * own + parts[0] + parts[2]
        den = own + parts[1] + parts[3]
    else:
        num, den = _blurred_on_a_grid(relief, own, position, behind, radius, radii, grid)
    out = relief.copy()
    return np.divide(num, den, out=out, where=den > 0)


def _blurred_layers(relief, weight, position, behind, radius, radii, scale):
    """Layers 1.. of the scatter on a grid ``scale`` pixels coarse: (num, den) from in front of
    focus, (num, den) from behind (no-leak masked). ``weight`` (None = 1) is each cell's share
    of source weight; radii are in full-resolution pixels."""
    num_front, den_front = np.zeros_like(relief), np.zeros_like(relief)
    num_back, den_back = np.zeros_like(relief), np.zeros_like(relief)
    # which rows and columns hold which layers: layer l needs position in (l - 1, l + 1)
    row_lo, row_hi = position.min(axis=1), position.max(axis=1)
    col_lo, col_hi = position.min(axis=0), position.max(axis=0)
    for index in range(1, len(radii)):
        r_here = radii[index] / scale
        box = _layer_box(index, row_lo, row_hi, col_lo, col_hi, _reach_px(r_here))
        if box is None:
            continue
        share = np.subtract(position[box], np.float32(index))
        np.abs(share, out=share)
        np.subtract(np.float32(1.0), share, out=share)
        np.maximum(share, np.float32(0.0), out=share)
        if weight is not None:
            share *= weight[box]
        value = relief[box]
        w_back = np.multiply(share, behind[box], dtype=np.float32)
        w_front = np.subtract(share, w_back, out=share)
        if w_front.any():
            num_front[box] += _disc_filter(value * w_front, r_here)
            den_front[box] += _disc_filter(w_front, r_here)
        if w_back.any():
            # no leaking: what comes from behind focus reaches only pixels not much sharper
            # the layer holds sources from the layer below's radius to the one above's; weighed
            # against the lower middle, a source whose radius is the receiver's never counts as sharper
            receives = leak_weight(radius[box], 0.5 * (radii[index - 1] + radii[index]))
            cv2.accumulateProduct(_disc_filter(value * w_back, r_here), receives, num_back[box])
            cv2.accumulateProduct(_disc_filter(w_back, r_here), receives, den_back[box])
    return num_front, den_front, num_back, den_back


def _blurred_on_a_grid(relief, own, position, behind, radius, radii, grid):
    """Large images: the blurred layers on a grid ``grid`` times coarser, the in-focus share at
    full resolution. Cells average their pixels' blurred weight, value, layer and depth side;
    pixels sharper than half the smallest circle take nothing from behind (no leaking)."""
    rows, cols = relief.shape
    small = (max(1, -(-cols // grid)), max(1, -(-rows // grid)))

    def shrink(image):
        return cv2.resize(image, small, interpolation=cv2.INTER_AREA)

    blurred = np.subtract(np.float32(1.0), own)
    scratch = np.empty_like(relief)  # full-resolution buffers are reused: fresh ones cost page faults

    def shrink_weighted(image):  # the cell's mean over its pixels' blurred weight
        return shrink(np.multiply(image, blurred, out=scratch)) / safe

    weight = shrink(blurred)
    safe = np.maximum(weight, np.float32(1e-12))
    value = shrink_weighted(relief)
    where = np.maximum(shrink_weighted(position), np.float32(1.0))  # all of it in layers ≥ 1
    side = shrink_weighted(behind)
    parts = _blurred_layers(value, weight, where, side, shrink(radius), radii, grid)
    gate = leak_weight(radius, 0.5 * (radii[0] + radii[1]))

    def grow(image):
        return cv2.resize(image, (cols, rows), dst=scratch, interpolation=cv2.INTER_LINEAR)

    num = np.multiply(relief, own, out=blurred)
    num += grow(parts[0])
    cv2.accumulateProduct(grow(parts[2]), gate, num)
    den = own  # own is not needed any more
    den += grow(parts[1])
    cv2.accumulateProduct(grow(parts[3]), gate, den)
    return num, den


def _reach_px(radius_px: float) -> int:
    """How far a layer's filter reaches beyond its pixels (disc plus the coarse grid's blur)."""
    return int(math.ceil(radius_px)) + 2 * _coarse_factor(radius_px) + 1


def _layer_box(index, row_lo, row_hi, col_lo, col_hi, margin: int):
    """Rows and columns that may hold layer ``index`` (a superset), widened by ``margin``."""
    rows = np.flatnonzero((row_lo < index + 1) & (row_hi > index - 1))
    cols = np.flatnonzero((col_lo < index + 1) & (col_hi > index - 1))
    if rows.size == 0 or cols.size == 0:
        return None
    y0, y1 = max(0, rows[0] - margin), min(row_lo.size, rows[-1] + 1 + margin)
    x0, x1 = max(0, cols[0] - margin), min(col_lo.size, cols[-1] + 1 + margin)
    return slice(y0, y1), slice(x0, x1)


def _coarse_factor(radius_px: float) -> int:
    factor = 1
    while radius_px / (factor * 2) >= _COARSE_FROM_PX / 2:
        factor *= 2
    return factor


def _disc_filter(image: np.ndarray, radius_px: float) -> np.ndarray:
    """Scatter (= correlate, the disc is symmetric) ``image`` with a normalised disc; zero outside."""
    rows, cols = image.shape[:2]
    factor = _coarse_factor(radius_px)
    if factor == 1:
        out = cv2.filter2D(image, -1, disc_kernel(radius_px), borderType=cv2.BORDER_CONSTANT)
    else:
        small_size = (max(1, -(-cols // factor)), max(1, -(-rows // factor)))
        small = cv2.resize(image, small_size, interpolation=cv2.INTER_AREA)
        small = cv2.filter2D(small, -1, disc_kernel(radius_px / factor), borderType=cv2.BORDER_CONSTANT)
        out = cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR)
    return out
