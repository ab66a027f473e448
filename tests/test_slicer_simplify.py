"""Contour simplification, gap fill along thin parts, and threaded slicing, each against a slow reference."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

import profiles
import slicer
from fab.solid import Solid
from slicer import layers as L
from slicer import paths as P
from slicer import readback

PRINTER = profiles.load_printer("ultimaker2")
MATERIAL = profiles.load_material("pla")


def _wiggly_loops(seed: int, n_loops: int = 6):
    """Closed traced-looking loops: circles with bumps of several frequencies, one point per pixel."""
    rng = np.random.default_rng(seed)
    loops = []
    for _ in range(n_loops):
        r0 = rng.uniform(6, 40)
        n = int(2 * math.pi * r0)
        t = np.linspace(0, 2 * math.pi, n, endpoint=False)
        r = r0 * (1 + sum(rng.uniform(-0.08, 0.08) * np.sin(k * t + rng.uniform(0, 6)) for k in (2, 5, 11, 23)))
        r += rng.normal(0, 0.05, n)  # a little pixel-level noise, as traced contours have
        c = rng.uniform(50, 150, 2)
        loops.append(np.stack([c[0] + r * np.cos(t), c[1] + r * np.sin(t)], axis=1).astype(np.float32))
    return loops


def _point_to_polygon_px(q, poly):
    """Distance from point q to the closed polygon ``poly``, one segment at a time (slow, obvious)."""
    best = math.inf
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        ab = b - a
        denom = float(ab @ ab)
        t = 0.0 if denom == 0 else min(1.0, max(0.0, float((q - a) @ ab) / denom))
        best = min(best, float(np.hypot(*(a + t * ab - q))))
    return best


@pytest.mark.parametrize("seed,merge", [(1, 2.0), (2, 2.0), (3, 2.0), (4, 1.75), (5, 3.0)])
def test_simplified_loops_stay_within_the_stated_deviation_of_the_traced_contour(seed, merge):
    """Douglas-Peucker within max_dev, merges within 2·max_dev of every traced point they replace
    (measured against the traced contour, so deviations cannot stack over merge passes), and the
    fit moves a vertex by at most max_dev: every traced point ends within the merge bound of the
    result and every vertex within max_dev of the traced contour."""
    max_dev, min_seg = 0.48, 6.0  # px: nozzle/10 and 0.5 mm on a 0.083-mm raster
    loops = _wiggly_loops(seed)
    out = L.simplify_loops(loops, max_dev, min_seg, merge * max_dev)
    assert len(out) == len(loops)
    for traced, simple in zip(loops, out):
        assert len(simple) < len(traced) / 2  # really simplified
        worst = max(_point_to_polygon_px(q, simple.astype(np.float64)) for q in traced.astype(np.float64))
        assert worst <= max(merge, 1.0) * max_dev + 1e-4, worst
        back = max(_point_to_polygon_px(v, traced.astype(np.float64)) for v in simple.astype(np.float64))
        assert back <= max_dev + 1e-4, back  # float32 vertices


def test_merging_leaves_fewer_short_segments_than_douglas_peucker_alone():
    loops = _wiggly_loops(7)
    out = L.simplify_loops(loops, 0.48, 6.0)
    dp = [cv2.approxPolyDP(lp.reshape(-1, 1, 2), 0.48, True).reshape(-1, 2) for lp in loops]

    def shorts(polys):
        return sum(int(np.count_nonzero(np.hypot(*(np.roll(p, -1, axis=0) - p).T) < 6.0)) for p in polys)

    assert shorts(out) < 0.8 * shorts(dp), (shorts(out), shorts(dp))


def test_skeleton_trace_visits_every_pixel_once_along_neighbours():
    rng = np.random.default_rng(4)
    img = np.zeros((120, 160), np.uint8)
    for _ in range(25):  # random strokes and blobs, thinned
        p = rng.integers(5, 115, 2)
        q = rng.integers(5, 115, 2)
        cv2.line(img, (int(p[0]), int(p[1])), (int(q[0] + 40), int(q[1])), 255, int(rng.integers(1, 6)))
    skel = cv2.ximgproc.thinning(img)
    lines = P._trace_skeleton(skel)
    seen = {}
    for ln in lines:
        for x, y in ln.astype(int).tolist():
            seen[(x, y)] = seen.get((x, y), 0) + 1
        assert np.abs(np.diff(ln, axis=0)).max(initial=0) <= 1  # 8-neighbours along each line
    ys, xs = np.nonzero(skel)
    pixels = set(zip(xs.tolist(), ys.tolist()))
    assert set(seen) <= pixels and max(seen.values()) == 1
    # Contour following may step diagonally past a corner pixel; a road there still passes within one.
    for x, y in pixels - set(seen):
        assert any((x + dx, y + dy) in seen for dx in (-1, 0, 1) for dy in (-1, 0, 1))
    assert len(pixels - set(seen)) < 0.02 * len(pixels)


def _ridge_solid(width_at_mid_mm=0.3):
    """A straight, slanted ridge on a base: its cross-section at 2 mm is a strip narrower than a road."""
    pitch = 0.1
    n = 201
    x = np.arange(n) * pitch
    xx, yy = np.meshgrid(x, x[::-1])
    d = np.abs((xx - 10) * math.cos(0.4) - (yy - 10) * math.sin(0.4))  # distance to a slanted line
    half = width_at_mid_mm / 2
    top = 1.0 + 2.0 * np.clip(1 - d / (2 * half), 0, 1)  # 2 mm reached at d = half
    return Solid(top_mm=top, pitch_mm=pitch, base_mm=1.0)


def test_a_strip_narrower_than_a_road_gets_one_road_down_its_middle():
    solid = _ridge_solid(0.3)
    result = slicer.slice_solid(solid, PRINTER, MATERIAL, slicer.SliceSettings(adhesion="none", raster_mm=0.05))
    layer = min(result.layers, key=lambda lay: abs(lay.z_mm - lay.height_mm / 2 - 2.0))
    z_mid = layer.z_mm - layer.height_mm / 2
    res = 0.01
    xs = (np.arange(int(solid.width_mm / res)) + 0.5) * res
    xx, yy = np.meshgrid(xs, xs)
    strip = L.surface_mm(solid, xx, yy) >= z_mid
    core = strip & (np.hypot(xx - 10, yy - 10) < 8)  # away from the strip's ends
    moves = readback.read_moves(_gcode(result))
    off = result.offset_mm
    shifted = readback.Moves(moves.x0 - off[0], moves.y0 - off[1], moves.x1 - off[0], moves.y1 - off[1], moves.z,
                             moves.e, moves.kind, 0, 0, 0, 0)
    sel = np.abs(moves.z - layer.z_mm) < 1e-3
    road = readback.rasterize_roads(shifted, sel, layer.width_mm, res, strip.shape, (res / 2, res / 2))
    assert np.count_nonzero(core & road) / np.count_nonzero(core) > 0.98
    # Spill beside the strip: about a centred road's (road width - strip width along its length).
    length = 16.0
    width = np.count_nonzero(core) * res * res / length
    assert width < 0.8 * layer.width_mm  # too thin for a wall loop
    spill = np.count_nonzero(road & ~strip & (np.hypot(xx - 10, yy - 10) < 8)) * res * res
    assert spill <= (layer.width_mm - width) * length * 1.3, (spill, width)
    # Its material is the strip's width, not a full road's (the surplus would spill beside it).
    mid = np.hypot((moves.x0 + moves.x1) / 2 - off[0] - 10, (moves.y0 + moves.y1) / 2 - off[1] - 10) < 7
    area = math.pi * (PRINTER.machine.filament_mm / 2) ** 2
    vol = float(moves.e[sel & mid].sum()) * area
    run = float(moves.length[sel & mid].sum())
    assert vol / (run * layer.height_mm) == pytest.approx(width, rel=0.3), (vol / (run * layer.height_mm), width)


def _gcode(result):
    from slicer import gcode

    text, _ = gcode.render(result, flavor="usb")
    return text


def test_threaded_slicing_gives_the_same_toolpaths_as_one_thread(monkeypatch):
    from tests.slicer_cases import CASES

    solid = CASES["wavy"]()
    monkeypatch.setattr(slicer, "_WORKERS", 1)
    one = slicer.slice_solid(solid, PRINTER, MATERIAL, slicer.SliceSettings())
    monkeypatch.setattr(slicer, "_WORKERS", 2)
    two = slicer.slice_solid(solid, PRINTER, MATERIAL, slicer.SliceSettings())
    assert len(one.layers) == len(two.layers)
    for a, b in zip(one.layers, two.layers):
        assert np.array_equal(a.points_mm, b.points_mm) and np.array_equal(a.kind, b.kind)
