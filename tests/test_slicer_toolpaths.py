"""The toolpaths describe the solid: roads fill each cross-section, volumes match, skins cover tops."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

import profiles
import slicer
from slicer import gcode, readback
from slicer.paths import FILL, SKIN, SKIRT, WALL_INNER, WALL_OUTER
from tests.slicer_cases import CASES, reference_heights

RES_MM = 0.05  # test raster, finer than the slicer's own
PRINTER = profiles.load_printer("ultimaker2")
MATERIAL = profiles.load_material("pla")


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    solid = CASES[request.param]()
    heights, x0, y0 = reference_heights(solid, RES_MM)
    return request.param, solid, heights, x0, y0


def _cross_section(heights, z_mid):
    return heights >= z_mid


def _iou(a, b):
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 1.0


def _roads_by_layer(moves, layers, offset, shape, x0, y0, kinds=None):
    """Rasterise the extrusion of each layer (object coordinates) from G-code read back."""
    out = []
    sel_kind = np.ones(len(moves.z), bool) if kinds is None else np.isin(moves.kind, list(kinds))
    shifted = readback.Moves(moves.x0 - offset[0], moves.y0 - offset[1], moves.x1 - offset[0], moves.y1 - offset[1],
                             moves.z, moves.e, moves.kind, moves.travel_mm, moves.min_xyz, moves.max_xyz,
                             moves.retractions)
    for layer in layers:
        sel = sel_kind & (np.abs(moves.z - layer.z_mm) < 1e-3)
        out.append(readback.rasterize_roads(shifted, sel, layer.width_mm + RES_MM, RES_MM, shape, (x0, y0)))
    return out


@pytest.mark.parametrize("flavor", ["usb", "sd"])
def test_full_infill_roads_fill_every_cross_section_and_volume_matches(case, flavor, tmp_path):
    name, solid, heights, x0, y0 = case
    settings = slicer.SliceSettings(infill_percent=100, adhesion="none")
    result = slicer.slice_solid(solid, PRINTER, MATERIAL, settings)
    path = tmp_path / f"{name}.gcode"
    stats = gcode.write_gcode(result, path, flavor=flavor)
    moves = readback.read_moves(path.read_text())
    roads = _roads_by_layer(moves, result.layers, result.offset_mm, heights.shape, x0, y0)
    inter = union = 0
    for layer, road in zip(result.layers, roads):
        z_mid = layer.z_mm - layer.height_mm / 2
        section = _cross_section(heights, z_mid)
        inter += np.count_nonzero(section & road)
        union += np.count_nonzero(section | road)
        if np.count_nonzero(section) * RES_MM ** 2 > 100:  # large sections must each match too
            assert _iou(section, road) >= 0.93, (name, layer.index, _iou(section, road))
    assert inter / union >= 0.95, (name, inter / union)

    # Total E converts to the solid's volume (mm of filament × area for usb, mm³ for sd).
    finite = np.isfinite(heights)
    solid_volume = float(heights[finite].sum()) * RES_MM ** 2
    area = math.pi * (PRINTER.machine.filament_mm / 2) ** 2
    e_total = float(moves.e.sum())
    volume = e_total * area if flavor == "usb" else e_total
    assert volume == pytest.approx(solid_volume, rel=0.03), (name, flavor, volume, solid_volume)
    assert stats.volume_mm3 == pytest.approx(volume, rel=1e-4)


def test_default_infill_outer_walls_enclose_the_cross_section_and_skins_cover_tops(case):
    name, solid, heights, x0, y0 = case
    result = slicer.slice_solid(solid, PRINTER, MATERIAL, slicer.SliceSettings())
    off = result.offset_mm
    inter = union = 0
    exposed_total = exposed_covered = 0
    sections = [_cross_section(heights, layer.z_mm - layer.height_mm / 2) for layer in result.layers]
    thick = max(1, int(round(result.line_width_mm / RES_MM)))
    for i, layer in enumerate(result.layers):
        inside = np.zeros(heights.shape, np.uint8)
        cover = np.zeros(heights.shape, np.uint8)
        loops = []
        for p in layer.paths:
            q = np.rint((p.points_mm - off - (x0, y0)) / RES_MM * 16).astype(np.int32)
            if p.kind == WALL_OUTER:
                loops.append(q)
            if p.kind in (WALL_OUTER, WALL_INNER, SKIN):
                cv2.polylines(cover, [q], False, 1, thick, cv2.LINE_8, 4)
        # Inside the outer walls: the loops filled (even-odd: lakes stay open) plus the walls' own width.
        cv2.fillPoly(inside, loops, 1, cv2.LINE_8, 4)
        cv2.polylines(inside, loops, False, 1, thick, cv2.LINE_8, 4)
        inside = inside.astype(bool)
        inter += np.count_nonzero(inside & sections[i])
        union += np.count_nonzero(inside | sections[i])
        # Top-exposed: in this layer's section but not in the next one's.
        exposed = sections[i] & ~(sections[i + 1] if i + 1 < len(sections) else np.zeros_like(sections[i]))
        exposed_total += np.count_nonzero(exposed)
        exposed_covered += np.count_nonzero(exposed & cover.astype(bool))
    assert inter / union >= 0.98, (name, inter / union)
    # The rough "wavy" texture has many features about one road wide, whose tips no road reaches.
    need = 0.95 if name == "wavy" else 0.985
    assert exposed_covered / exposed_total >= need, (name, exposed_covered / exposed_total)


def test_layers_reproduce_the_top_within_half_a_layer(case):
    name, solid, heights, x0, y0 = case
    result = slicer.slice_solid(solid, PRINTER, MATERIAL, slicer.SliceSettings(layer_mm=0.15))
    top = solid.height_mm
    last = result.layers[-1]
    assert abs(last.z_mm - top) <= last.height_mm / 2 + 1e-9
    z = np.array([layer.z_mm for layer in result.layers])
    assert z[0] == pytest.approx(PRINTER.layers.first_mm)
    assert np.allclose(np.diff(z), 0.15)


def test_variable_layers_are_thick_in_the_base_and_thin_in_the_relief():
    solid = CASES["bumps"]()
    result = slicer.slice_solid(solid, PRINTER, MATERIAL, slicer.SliceSettings(variable_layers=True))
    h = np.array([layer.height_mm for layer in result.layers])
    z = np.array([layer.z_mm for layer in result.layers])
    assert h[1:][z[1:] <= solid.base_mm].min() > 0.1 + 1e-9  # thick below the relief
    assert np.allclose(h[z > solid.base_mm + 0.2], 0.1)  # thin within it
    assert abs(z[-1] - solid.height_mm) <= 0.05 + 1e-9


def test_walls_are_sub_pixel_and_within_max_deviation():
    """A disc: its outer wall must be a circle of radius R - w/2, far closer than a pixel staircase."""
    from fab.solid import Solid

    pitch = 0.25
    n = 161
    c = (n - 1) / 2 * pitch
    x = np.arange(n) * pitch
    xx, yy = np.meshgrid(x, x)
    r = np.hypot(xx - c, yy - c)
    top = np.where(r < 12.0, 3.0, 1.0) + 0.0
    # A smooth edge (bilinear) at radius 12 exactly: 1 mm below, 3 mm above; the 2 mm level is at 12.
    top = 1.0 + 2.0 * np.clip((12.0 - r) / 0.5 + 0.5, 0, 1)
    solid = Solid(top_mm=top, pitch_mm=pitch, base_mm=1.0)
    result = slicer.slice_solid(solid, PRINTER, MATERIAL, slicer.SliceSettings(adhesion="none"))
    w = result.line_width_mm
    layer = next(lay for lay in result.layers if lay.z_mm - lay.height_mm / 2 > 2.1 and lay.z_mm < 2.6)
    z_mid = layer.z_mm - layer.height_mm / 2
    edge_radius = 12.0 - (z_mid - 2.0) * 0.5 / 2.0  # where the bilinear ramp crosses z_mid (along a radius)
    outer = [p.points_mm for p in layer.paths if p.kind == WALL_OUTER and len(p.points_mm) > 20]
    assert len(outer) == 1
    radius = np.hypot(*(outer[0] - np.array(result.offset_mm) - c).T)
    assert np.abs(radius - (edge_radius - w / 2)).max() < 0.05
    # Between vertices the chords stay within the maximum deviation (nozzle/10) of the circle too.
    mids = (outer[0][1:] + outer[0][:-1]) / 2
    mid_r = np.hypot(*(mids - np.array(result.offset_mm) - c).T)
    assert np.abs(mid_r - (edge_radius - w / 2)).max() < 0.05 + PRINTER.machine.nozzle_mm / 10
    seg = np.hypot(*np.diff(outer[0], axis=0).T)
    assert np.median(seg) >= 0.5  # simplified, not one vertex per pixel


def test_travel_retracts_across_open_space_only():
    solid = CASES["bumps"]()
    result = slicer.slice_solid(solid, PRINTER, MATERIAL, slicer.SliceSettings())
    top_layers = [layer for layer in result.layers if layer.z_mm > solid.base_mm + 1.0]
    # High up, the bumps are separate islands: going from one to another crosses open space.
    assert any(layer.retract[1:].any() for layer in top_layers)
    # Skin lines next to each other inside one region never retract.
    base = result.layers[2]
    skin = base.kind == list(slicer.KINDS).index(SKIN)
    assert skin.sum() > 50
    assert base.retract[skin].mean() < 0.05


def test_skirt_surrounds_the_first_layer():
    solid = CASES["bumps"]()
    result = slicer.slice_solid(solid, PRINTER, MATERIAL, slicer.SliceSettings(skirt_distance_mm=3.0))
    first = result.layers[0]
    skirt = [p.points_mm for p in first.paths if p.kind == SKIRT]
    assert skirt
    total = sum(float(np.hypot(*np.diff(s, axis=0).T).sum()) for s in skirt)
    assert total >= 250.0
    part = np.concatenate([p.points_mm for p in first.paths if p.kind != SKIRT])
    gap = min(cv2.pointPolygonTest(s.astype(np.float32), tuple(map(float, q)), True) for s in skirt for q in part[::50])
    assert gap >= 3.0 - 0.05
    assert all(p.kind != SKIRT for lay in result.layers[1:] for p in lay.paths)


def test_bilinear_sampling_takes_any_number_of_points():
    """OpenCV's remap refuses maps of 32767 rows or more; contours of detailed reliefs are longer."""
    from slicer.layers import sample

    img = np.arange(50 * 60, dtype=np.float32).reshape(50, 60)
    rng = np.random.default_rng(1)
    px = rng.uniform(0, 59, 70001)
    py = rng.uniform(0, 49, 70001)
    x0, y0 = np.floor(px).astype(int), np.floor(py).astype(int)
    fx, fy = px - x0, py - y0
    ref = (img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x0 + 1] * fx * (1 - fy)
           + img[y0 + 1, x0] * (1 - fx) * fy + img[y0 + 1, x0 + 1] * fx * fy)
    got = sample(img, px, py)
    assert got.shape == px.shape
    assert np.abs(got - ref).max() < 60 / 32 + 1e-3  # OpenCV interpolates in 1/32-pixel steps
