"""Slow, literal versions of the three maps: per-pixel windows, per-pixel loops, per-pixel scatter.

They exist to check the fast versions on small images (tests/test_relief_*.py) and to measure the
speed-up (benchmarks/relief.py). Each follows the paper's description step by step; where the fast
version makes a documented choice (RankRatio orientation, interpolation inside a bin, the no-leak
rule) this code makes the same choice in the plainest way. What the paper defines (the window, the
bins, Θ, the Gaussian's reach) is written out here, not taken from the fast code.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from fab.relief.dof import LEAK_FROM, LEAK_FULL, THIN_FOCUS_PX


def window_radius(window_px) -> int:
    """Half the odd window side nearest ``window_px`` (the fast code's side for windows under 15 px;
    above, it rounds to a multiple of its cells)."""
    side = max(1, int(round(float(window_px))))
    return (side if side % 2 else side + 1) // 2


def bin_and_fraction(value: float, bins: int):
    """The bin b_i of a value in [0, 1] (the top edge into the last bin) and its place inside it."""
    t = min(max(float(value), 0.0), 1.0) * bins
    i = min(int(t), bins - 1)
    return i, t - i


def every_pixel(shape):
    rows, cols = shape
    return ((y, x) for y in range(rows) for x in range(cols))


def clahe_literal(values, window_px, bins=256, clip=0.02, d_max=1.0, thresholds=None, pixels=None):
    """Plain CLAHE with a true per-pixel window histogram; ``thresholds`` (per pixel) overrides θ.

    ``pixels`` (an iterable of (y, x); default all) limits the work to those pixels, so the
    benchmark can time a sample of a large image."""
    values = np.asarray(values, dtype=np.float32)
    radius = window_radius(window_px)
    index = np.minimum((np.clip(values, 0.0, 1.0) * np.float32(bins)).astype(np.intp), bins - 1)
    out = np.zeros(values.shape, np.float32)
    for y, x in pixels if pixels is not None else every_pixel(values.shape):
        window = index[max(0, y - radius) : y + radius + 1, max(0, x - radius) : x + radius + 1]
        n = window.size
        h = np.bincount(window.ravel(), minlength=bins).astype(np.float64)
        theta = clip if thresholds is None else thresholds[y, x]
        limit = theta * n
        cut = np.minimum(h, limit)
        cut += (n - cut.sum()) / bins  # the excess, spread evenly over every bin
        c = np.cumsum(cut)  # c[i] = clipped count up to the top of bin i
        i, frac = bin_and_fraction(values[y, x], bins)
        below = c[i - 1] if i > 0 else 0.0
        inside = below + frac * cut[i]  # linear inside bin i; = c_i at the bin's top
        span = c[-1] - c[0]
        out[y, x] = max(0.0, (inside - c[0]) / span) * d_max if span > 0 else 0.0
    return out


def rank_ratio_literal(depth, window_px, focal_depth, pixels=None):
    """RankRatio(|D - f|) per pixel: share of its window at least as far from focus as it is."""
    depth = np.asarray(depth, dtype=np.float32)
    radius = window_radius(window_px)
    away = np.abs(depth - np.float32(focal_depth))
    out = np.zeros(depth.shape, np.float32)
    for y, x in pixels if pixels is not None else every_pixel(depth.shape):
        window = away[max(0, y - radius) : y + radius + 1, max(0, x - radius) : x + radius + 1]
        out[y, x] = np.count_nonzero(window >= away[y, x]) / window.size
    return out


def depth_weighted_clahe_literal(depth, window_px, bins=256, clip=0.02, spread_k=0.0, focal_depth=0.5, d_max=1.0):
    """Θ(x, y) = k·θ·(RankRatio(|D - f|) - 1) + θ (smoothed as in base.threshold_map), then CLAHE
    with that per-pixel threshold."""
    if spread_k == 0:
        return clahe_literal(depth, window_px, bins, clip, d_max)
    rank = rank_ratio_literal(depth, window_px, focal_depth)
    theta = (spread_k * clip * (rank.astype(np.float64) - 1.0) + clip).astype(np.float32)
    sigma = (2 * window_radius(window_px) + 1) / 16.0  # smoothed over window/16, as base.py says
    thresholds = cv2.GaussianBlur(theta, (0, 0), sigmaX=sigma, borderType=cv2.BORDER_REPLICATE) if sigma >= 0.5 else theta
    return clahe_literal(depth, window_px, bins, clip, d_max, thresholds=thresholds)


def selective_gaussian_literal(values, sigma_px, tau, pixels=None):
    """Per pixel: Gaussian-weighted mean of the neighbours (inside the image and the kernel disk)
    within τ of it."""
    values = np.asarray(values, dtype=np.float32)
    rows, cols = values.shape
    reach_px = max(1.0, 2.5 * sigma_px) if sigma_px > 0 else 0.0  # the disk of 2.5σ, at least 4 neighbours
    radius = int(math.floor(reach_px))
    out = np.zeros_like(values)
    for y, x in pixels if pixels is not None else every_pixel(values.shape):
        num = den = 0.0
        for dy in range(-radius, radius + 1):
            for dx in range(-radius, radius + 1):
                qy, qx = y + dy, x + dx
                if not (0 <= qy < rows and 0 <= qx < cols) or dy * dy + dx * dx > reach_px * reach_px:
                    continue
                if abs(values[qy, qx] - values[y, x]) > np.float32(tau):
                    continue
                w = math.exp(-(dy * dy + dx * dx) / (2.0 * sigma_px * sigma_px)) if sigma_px > 0 else 1.0
                num += w * values[qy, qx]
                den += w
        out[y, x] = num / den
    return out


def dof_literal(relief, depth, mu_px, focal_depth, coc_max_px, pixels=None):
    """Per-pixel scatter of each pixel's value, evenly over its circle of confusion.

    Every pixel p spreads value/n over the n pixels within radius CoC(p)/2; the result at q is the
    received value divided by the received weight (what the paper's pseudo-code means; it clears
    the output inside the per-pixel function). The CoC map is first closed by a disc of
    dof.THIN_FOCUS_PX (fab's choice, as in dof.py: sharp lines that thin are blurred). No leaking: what a pixel behind the focal plane
    spreads onto a pixel whose circle of confusion is a share s of its own is weighted by the ramp
    from 0 at s = dof.LEAK_FROM to 1 at dof.LEAK_FULL (fab's choice, as in dof.py).
    """
    relief = np.asarray(relief, dtype=np.float64)
    rows, cols = relief.shape
    coc = np.minimum(np.float32(mu_px) * np.abs(np.asarray(depth, np.float32) - np.float32(focal_depth)), np.float32(coc_max_px))
    coc = closing_literal(coc, THIN_FOCUS_PX / 2)
    behind = np.asarray(depth) < focal_depth
    discs = {}

    def disc_of(r):
        if r not in discs:
            ri = int(math.floor(r + 1e-6))
            discs[r] = [(dy, dx) for dy in range(-ri, ri + 1) for dx in range(-ri, ri + 1) if dy * dy + dx * dx <= (r + 1e-6) ** 2]
        return discs[r]

    num = np.zeros((rows, cols))
    den = np.zeros((rows, cols))
    for y, x in pixels if pixels is not None else every_pixel(relief.shape):  # the sources
        disc = disc_of(coc[y, x] / 2.0)
        share = 1.0 / len(disc)
        for dy, dx in disc:
            qy, qx = y + dy, x + dx
            if not (0 <= qy < rows and 0 <= qx < cols):
                continue
            weight = share
            if behind[y, x]:
                s = coc[qy, qx] / coc[y, x] if coc[y, x] > 0 else 1.0
                weight *= min(1.0, max(0.0, (s - LEAK_FROM) / (LEAK_FULL - LEAK_FROM)))
            num[qy, qx] += relief[y, x] * weight
            den[qy, qx] += weight
    with np.errstate(invalid="ignore", divide="ignore"):
        return (num / den).astype(np.float32)


def closing_literal(image, radius_px):
    """Grey closing: per pixel the largest value over the disc (dy² + dx² ≤ radius²), then the
    smallest of those over the disc; outside the image, the nearest edge pixel."""
    rows, cols = image.shape
    r = int(math.floor(radius_px))
    disc = [(dy, dx) for dy in range(-r, r + 1) for dx in range(-r, r + 1) if dy * dy + dx * dx <= radius_px * radius_px]

    def over_disc(a, pick):
        out = np.empty_like(a)
        for y, x in every_pixel(a.shape):
            out[y, x] = pick(a[min(rows - 1, max(0, y + dy)), min(cols - 1, max(0, x + dx))] for dy, dx in disc)
        return out

    return over_disc(over_disc(image, max), min)


def literal_maps():
    """The three literal maps, for ``compute_relief(..., maps=literal_maps())``."""
    from fab.relief.pipeline import MapImplementations

    return MapImplementations(base=depth_weighted_clahe_literal, selective=selective_gaussian_literal, dof=dof_literal)
