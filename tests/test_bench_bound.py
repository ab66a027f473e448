"""The slicer benchmark's bound (what roads as wide as the judge draws them reach without spilling)
against a slow, literal construction on a small relief."""

import math

import cv2
import numpy as np
import pytest

from benchmarks import slicer as bench


def literal_no_spill(heights):
    """Each layer: a road's disc may sit wherever it lies wholly inside the cross-section (beyond the
    judged grid counts as inside: nothing is judged there); the layer covers every such disc. Disc by
    disc, one offset at a time (an explicit erosion then dilation by the disc's pixels; no distance
    transform, which is what the bound uses)."""
    bounds, mids, k_ideal, ideal = bench.ideal_layers(heights)
    r = (bench.LINE_MM + bench.GRID_MM) / 2 / bench.GRID_MM
    n = int(math.ceil(r))
    offsets = [(dy, dx) for dy in range(-n, n + 1) for dx in range(-n, n + 1) if math.hypot(dy, dx) <= r]
    rows, cols = heights.shape
    printed = np.zeros(heights.shape)
    filled = np.zeros(heights.shape, bool)
    for k, (b, m) in enumerate(zip(bounds, mids)):
        region = heights >= m
        if not region.any():
            break
        # A disc centred at p fits when no pixel of the grid within it lies outside the cross-section
        # (strictly inside the radius, as the distance transform counts it); off the grid is inside.
        inside = np.pad(region, n, constant_values=True)
        fits = region.copy()
        for dy, dx in offsets:
            if math.hypot(dy, dx) < r:
                fits &= inside[n + dy: n + dy + rows, n + dx: n + dx + cols]
        # ... and then covers every pixel of the grid within it
        centres = np.pad(fits, n, constant_values=False)
        cover = np.zeros_like(region)
        for dy, dx in offsets:
            cover |= centres[n - dy: n - dy + rows, n - dx: n - dx + cols]
        printed = np.where(cover, b, printed)
        filled |= cover & (k_ideal == k)
    floor = float(np.abs(ideal - heights).mean())
    return float(np.abs(printed - heights).mean()) / floor, 1.0 - filled.mean()


@pytest.mark.parametrize("seed", [1, 2])
def test_no_spill_bound_matches_literal_construction(seed):
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.random((64, 64)).astype(np.float32), (0, 0), 3)
    noise = (noise - noise.min()) / (noise.max() - noise.min())
    heights = 2.0 + 0.8 * noise.astype(np.float64)  # ridges and pits a few roads wide and narrower
    got = bench.road_bound(heights)
    ratio, unfilled = literal_no_spill(heights)
    assert got["mae_mm"] / got["floor_mm"] == pytest.approx(ratio, rel=1e-9)
    assert got["unfilled"] == pytest.approx(unfilled, abs=1e-12)
    assert 0.0 < got["unfilled"] < 1.0  # some parts are narrower than a road, some are not


def test_parts_wider_than_a_road_are_reproduced_to_the_floor():
    # Terraces 2 mm wide, each a layer higher: every point is inside a road's reach of its own terrace.
    x = np.arange(400) * bench.GRID_MM
    heights = np.tile(2.0 + 0.1 * np.floor(x / 2.0), (50, 1))
    got = bench.road_bound(heights)
    assert got["unfilled"] == 0.0
    assert got["mae_mm"] == pytest.approx(got["floor_mm"], abs=1e-12)
