"""Off the bed clips: the placement and --fit keep every road off the profile's disallowed areas,
a part that cannot be kept off is an error naming the clip, and preflight refuses a file that
prints onto one."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import profiles
import slicer
from fab.errors import FabError
from fab.solid import make_solid
from printer import gcode as host_gcode
from printer import preflight
from profiles import bed

MATERIAL = profiles.load_material("pla")


def _extruded_segments(result):
    for layer in result.layers:
        for path in layer.paths:
            yield layer.index, path.points_mm


def test_inside_matches_opencv_on_random_points():
    rng = np.random.default_rng(1)
    for area in bed.disallowed_areas_mm(profiles.load_printer("ultimaker2")):
        lo, hi = area.min(axis=0) - 2, area.max(axis=0) + 2
        pts = rng.uniform(lo, hi, (2000, 2))
        want = np.array([cv2.pointPolygonTest(area.astype(np.float32), (float(x), float(y)), True) for x, y in pts])
        got = bed.inside(area, pts)
        clear = np.abs(want) > 1e-6
        assert (got[clear] == (want[clear] > 0)).all()


def test_cura_areas_are_mirrored_to_gcode_y():
    # Cura's scene Y points to the front: the UM2's 10 mm deep clips (Cura y 102.5–112.5) are the
    # front ones in G-code, at Y 0 (its bed is 223 mm deep: Y = 111.5 - y).
    areas = bed.disallowed_areas_mm(profiles.load_printer("ultimaker2"))
    front_left = min(areas, key=lambda a: (a[:, 1].min(), a[:, 0].min()))
    assert front_left[:, 1].min() == pytest.approx(-1.0) and front_left[:, 1].max() == pytest.approx(9.0)
    assert front_left[:, 0].min() == pytest.approx(-3.5) and front_left[:, 0].max() == pytest.approx(29.5)


@pytest.mark.parametrize("adhesion", ["skirt", "brim"])
@pytest.mark.parametrize("name", profiles.printer_names())
def test_fit_keeps_every_road_off_the_clips(name, adhesion):
    profile = profiles.load_printer(name)
    settings = slicer.SliceSettings(adhesion=adhesion, walls=1, infill_percent=5, top_mm=0.2, bottom_mm=0.2)
    clear = slicer.adhesion_margin_mm(settings, profile.machine.nozzle_mm)
    relief = np.zeros((9, 9), np.float32)
    solid = make_solid(relief, profile, fit=True, relief_mm=0.0, base_mm=0.3, keep_clear_mm=clear, pitch_mm=2.0)
    result = slicer.slice_solid(solid, profile, MATERIAL, settings)
    areas = [a.astype(np.float32) for a in bed.disallowed_areas_mm(profile)]
    for index, pts in _extruded_segments(result):
        # Every 0.1 mm along the roads near a clip, by OpenCV's own point test.
        seg = np.diff(pts, axis=0)
        n = np.maximum(1, np.ceil(np.hypot(*seg.T) / 0.1)).astype(int)
        t = np.concatenate([np.linspace(0, 1, k + 1) for k in n])
        row = np.repeat(np.arange(len(seg)), n + 1)
        samples = pts[:-1][row] + seg[row] * t[:, None]
        for area in areas:
            lo, hi = area.min(axis=0) - 1, area.max(axis=0) + 1
            near = samples[((samples >= lo) & (samples <= hi)).all(axis=1)]
            assert all(cv2.pointPolygonTest(area, (float(x), float(y)), False) < 0 for x, y in near), \
                f"{name} {adhesion}: layer {index} prints onto a clip"
    if areas:  # the --fit part reaches towards the clips: this test is not passing by a margin
        lo, hi = result.bounds_mm()
        assert hi[0] - lo[0] > 0.7 * profile.machine.width_mm


def test_a_part_that_cannot_be_kept_off_is_an_error_naming_the_clip():
    profile = profiles.load_printer("ultimaker2")
    solid = make_solid(np.zeros((9, 9), np.float32), profile, width_mm=200, relief_mm=0.0, base_mm=0.3, pitch_mm=2.0)
    with pytest.raises(FabError, match=r"cannot be kept off the bed clips: it would touch the front left clip"):
        slicer.slice_solid(solid, profile, MATERIAL, slicer.SliceSettings(adhesion="brim"))


def test_a_part_off_centre_is_moved_off_the_clips():
    profile = profiles.load_printer("ultimaker2")
    solid = make_solid(np.zeros((9, 9), np.float32), profile, width_mm=60, relief_mm=0.0, base_mm=0.3, pitch_mm=2.0)
    result = slicer.slice_solid(solid, profile, MATERIAL, slicer.SliceSettings(center_on_bed=False, adhesion="brim"))
    areas = bed.disallowed_areas_mm(profile)
    pts = np.concatenate([layer.points_mm for layer in result.layers])
    assert not any(bed.inside(a, pts).any() for a in areas)
    assert pts[:, 1].min() < 20  # moved only as far as it takes: still near the front


def _job(lines):
    return host_gcode.read_job(lines)


def test_preflight_refuses_a_road_onto_a_clip_and_lets_travels_pass():
    profile = profiles.load_printer("ultimaker2")
    head = ["G90", "M82", "G92 E0", "G1 Z0.2 F600"]
    travel = head + ["G0 X15 Y4 F6000", "G0 X100 Y100", "G1 X110 Y100 E1"]
    assert preflight.check(_job(travel), profile) == []
    onto = head + ["G0 X40 Y4", "G1 X15 Y4 E2", "G1 X15 Y50 E3"]
    problems = preflight.check(_job(onto), profile)
    assert problems and problems[0][0] == 6 and "front left clip" in problems[0][1]
    across = head + ["G0 X5 Y20", "G1 X20 Y-0.4 E2"]  # both ends off the clip, the road through it
    assert "front left clip" in preflight.check(_job(across), profile)[0][1]
    relative = head + ["M83", "G0 X40 Y4", "G1 X15 Y4 E-1", "G1 X16 Y4 E0.5"]  # a retract, then a road
    assert preflight.check(_job(relative), profile)[0][0] == 8


def test_fit_shrinks_only_where_the_skirt_would_reach_a_clip():
    go = profiles.load_printer("ultimaker2_go")
    relief = np.zeros((41, 31), np.float32)  # taller than wide: on the Go's square bed, depth is the limit
    bare = make_solid(relief, go, fit=True, margin_mm=10, keep_clear_mm=0.0)
    skirted = make_solid(relief, go, fit=True, margin_mm=10)  # the default skirt's reach
    assert bare.depth_mm == pytest.approx(100, abs=bare.pitch_mm)
    assert skirted.depth_mm < bare.depth_mm - 1
    clear = slicer.adhesion_margin_mm(slicer.SliceSettings(), go.machine.nozzle_mm, skirted.width_mm, skirted.depth_mm)
    x0, y0 = (120 - skirted.width_mm) / 2 - clear, (120 - skirted.depth_mm) / 2 - clear
    areas = bed.disallowed_areas_mm(go)
    assert bed.rect_touches(areas, (x0, y0), (x0 + skirted.width_mm + 2 * clear, y0 + skirted.depth_mm + 2 * clear)) is None
    assert bed.rect_touches(areas, (x0 - 1, y0 - 1), (x0 + skirted.width_mm + 2 * clear + 1,
                                                      y0 + skirted.depth_mm + 2 * clear + 1)) is not None
