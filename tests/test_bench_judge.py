"""The benchmark's judge on prints with a known answer: a road of known width, and a hand-written
box whose layers are whole, thinned by half their material, or missing every other road."""

from __future__ import annotations

import math

import numpy as np
import pytest

import profiles
from benchmarks import slicer as bench
from fab.solid import make_solid
from slicer import readback

AREA = math.pi * (bench.FILAMENT_MM / 2) ** 2


def _road_e(width_mm, height_mm, length_mm):
    return width_mm * height_mm * length_mm / AREA


def test_a_road_is_drawn_as_wide_as_its_material_makes_it():
    text = "\n".join(["G90", "M82", "G92 E0", "G1 Z0.2", "G0 X100 Y100",
                      f"G1 X110 Y100 E{_road_e(0.6, 0.2, 10):.5f}", "G1 Z0.3",
                      f"G1 X100 Y100 E{_road_e(0.6, 0.2, 10) + _road_e(0.3, 0.1, 10):.5f}"])
    mv = readback.read_moves(text)
    assert readback.road_widths_mm(mv, bench.FILAMENT_MM) == pytest.approx([0.6, 0.3], rel=1e-3)  # E has 5 decimals
    res = 0.01
    for k, width in ((0, 0.6), (1, 0.3)):
        sel = np.arange(len(mv.z)) == k
        cover = readback.rasterize_roads(mv, sel, readback.road_widths_mm(mv, bench.FILAMENT_MM), res,
                                         (200, 1700), (95.0, 99.0))
        drawn = cover.sum() * res * res
        assert drawn == pytest.approx(10 * width + math.pi * (width / 2) ** 2, rel=0.05)


def _box(holes_in_layer=None, thin_layer=None):
    """A 10 × 10 mm box, 0.4 mm tall (layers 0.2, 0.3, 0.4), centred on the judge's bed, every layer
    raster-filled with 0.4 mm roads at 0.4 mm; ``holes_in_layer``: that layer has every other road
    left out; ``thin_layer``: that layer's roads carry half the material."""
    x0, y0 = 111.5 - 5, 111.5 - 5
    lines, e = ["G90", "M82", "G92 E0"], 0.0
    for k, (z, h) in enumerate(((0.2, 0.2), (0.3, 0.1), (0.4, 0.1))):
        lines.append(f"G1 Z{z:.1f}")
        for j in range(25):
            if k == holes_in_layer and j % 2:
                continue
            y = y0 + 0.2 + 0.4 * j
            a, b = (x0 + 0.2, x0 + 9.8) if j % 2 == 0 else (x0 + 9.8, x0 + 0.2)
            lines.append(f"G0 X{a:.3f} Y{y:.3f}")
            e += _road_e(0.4 * (0.5 if k == thin_layer else 1.0), h, 9.6)
            lines.append(f"G1 X{b:.3f} Y{y:.3f} E{e:.5f}")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def box_solid():
    solid = make_solid(np.zeros((11, 11), np.float32), profiles.load_printer("ultimaker2"), width_mm=10,
                       relief_mm=0.0, base_mm=0.4, pitch_mm=1.0)
    return solid, bench.judging_heights(solid)


@pytest.mark.parametrize("case, low, high", [
    ({}, 0.0, 0.02),  # whole: only the corners the round road ends leave
    ({"thin_layer": 2}, 0.35, 0.55),  # top roads 0.2 mm wide at 0.4 mm: about half the top bare
    ({"holes_in_layer": 1}, 0.4, 0.55),  # the layer under the top: every other road gone
])
def test_unfilled_skin_counts_the_whole_top_band(tmp_path, box_solid, case, low, high):
    solid, heights = box_solid
    path = tmp_path / "box.gcode"
    path.write_text(_box(**case))
    j = bench.judge(path, solid, heights)
    assert low <= j["unfilled"] <= high
    if not case:
        assert j["mae_mm"] == pytest.approx(j["floor_mm"], abs=0.01)


def test_overfill_is_the_share_printed_above_the_top_a_perfect_print_gives(tmp_path, box_solid):
    solid, heights = box_solid
    path = tmp_path / "box.gcode"
    path.write_text(_box())
    assert bench.judge(path, solid, heights)["overfill"] == 0.0
    # One more road, 0.4 mm wide and 9.6 mm long, a layer above the box's top: its area overfilled.
    x0, y = 111.5 - 5, 111.5
    e = sum(_road_e(0.4, h, 9.6) * 25 for h in (0.2, 0.1, 0.1)) + _road_e(0.4, 0.1, 9.6)
    path.write_text(_box() + f"G1 Z0.5\nG0 X{x0 + 0.2:.3f} Y{y:.3f}\nG1 X{x0 + 9.8:.3f} Y{y:.3f} E{e:.5f}\n")
    drawn = (9.6 * 0.42 + math.pi * 0.21 ** 2) / 100.0  # as judged: a grid pixel wider
    assert bench.judge(path, solid, heights)["overfill"] == pytest.approx(drawn, rel=0.1)
