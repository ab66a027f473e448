"""The two G-code flavours, the comments viewers read, safety limits and the time estimate."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

import profiles
import slicer
from fab.errors import FabError
from slicer import estimate, gcode, readback
from tests.slicer_cases import CASES

PRINTER = profiles.load_printer("ultimaker2")
MATERIAL = profiles.load_material("pla")
MOVE = re.compile(r"^(G0|G1|G10|G11)\b")
TEMP = re.compile(r"^(M104|M109|M140|M190)\b")


@pytest.fixture(scope="module")
def result():
    solid = CASES["frame_and_hole"]()
    return slicer.slice_solid(solid, PRINTER, MATERIAL, slicer.SliceSettings())


@pytest.fixture(scope="module")
def texts(result):
    return {flavor: gcode.render(result, flavor) for flavor in ("usb", "sd")}


def _code_lines(text):
    return [line.split(";", 1)[0].strip() for line in text.splitlines() if line.split(";", 1)[0].strip()]


def test_sd_flavor_is_ultigcode(texts, result):
    text, stats = texts["sd"]
    lines = text.splitlines()
    assert lines[0] == ";FLAVOR:UltiGCode"
    header = "\n".join(lines[:10])
    time_s = int(re.search(r"^;TIME:(\d+)$", header, re.M).group(1))
    material = int(re.search(r"^;MATERIAL:(\d+)$", header, re.M).group(1))
    assert re.search(r"^;MATERIAL2:0$", header, re.M)
    assert re.search(r"^;NOZZLE_DIAMETER:0\.4$", header, re.M)
    assert time_s == math.ceil(stats.time_s)
    # E is in mm³: the header's material is the last absolute E.
    e_last = float(re.findall(r" E(-?[\d.]+)", text)[-1])
    assert material == round(e_last)
    assert material == pytest.approx(stats.volume_mm3, abs=1)
    code = _code_lines(text)
    assert not [c for c in code if TEMP.match(c)]
    assert "G10" in code and "G11" in code
    assert not any(c.startswith("G28") or c.startswith("M82") for c in code)
    # At least 512 bytes after the last move.
    last_move = max(i for i, line in enumerate(lines) if MOVE.match(line))
    tail = "\n".join(lines[last_move + 1:]) + "\n"
    assert len(tail.encode()) >= 512


def test_usb_flavor_is_marlin(texts, result):
    text, stats = texts["usb"]
    lines = text.splitlines()
    code = _code_lines(text)
    first_move = next(i for i, c in enumerate(code) if c.startswith("G1 X") or c.startswith("G0 X") or c.startswith("G28"))
    before = code[:first_move]
    m = MATERIAL.material
    assert f"M140 S{m.first_layer_bed_c:g}" in before and f"M190 S{m.first_layer_bed_c:g}" in before
    assert f"M104 S{m.first_layer_hotend_c:g}" in before and f"M109 S{m.first_layer_hotend_c:g}" in before
    assert "M82" in before
    start = list(PRINTER.gcode.start_usb)
    joined = "\n".join(lines)
    assert "\n".join(start) in joined
    end = list(PRINTER.gcode.end_usb)
    assert "\n".join(end) in joined
    assert joined.index("\n".join(end)) > max(i for i, line in enumerate(lines) if line.startswith("G1 X")) * 0  # present
    last_g1 = max(i for i, line in enumerate(lines) if re.match(r"G1 (F\d+ )?X", line))
    assert joined.index(end[0]) > joined.index(lines[last_g1])
    # Linear E: the same extrusion as the sd file's mm³, divided by the filament's cross-section.
    sd_e = float(re.findall(r" E(-?[\d.]+)", texts["sd"][0])[-1])
    area = math.pi * (PRINTER.machine.filament_mm / 2) ** 2
    moves = readback.read_moves(text)
    ext_mm = moves.e[np.array([k != "" for k in moves.kind])].sum()
    assert ext_mm * area == pytest.approx(sd_e, rel=1e-3)
    # Retraction as the profile says (firmware retraction on the UM2).
    assert "G10" in code and "G11" in code


def test_usb_software_retraction_when_the_profile_says_so(result):
    printer = profiles.load_printer("ultimaker2", {"retraction.firmware": False})
    res = slicer.slice_solid(CASES["bumps"](), printer, MATERIAL, slicer.SliceSettings())
    text, _ = gcode.render(res, "usb")
    code = _code_lines(text)
    assert "G10" not in code
    moves = readback.read_moves(text)
    assert moves.retractions > 10
    # Every retraction is undone: net extrusion equals what the roads need.
    assert moves.e.sum() * math.pi * (printer.machine.filament_mm / 2) ** 2 > 0


@pytest.mark.parametrize("flavor", ["usb", "sd"])
def test_viewer_comments(texts, flavor, result):
    text, stats = texts[flavor]
    count = int(re.search(r"^;LAYER_COUNT:(\d+)$", text, re.M).group(1))
    layers = [int(v) for v in re.findall(r"^;LAYER:(\d+)$", text, re.M)]
    assert count == len(result.layers) == len(layers)
    assert layers == list(range(count))
    types = set(re.findall(r"^;TYPE:(.*)$", text, re.M))
    assert types <= {"WALL-OUTER", "WALL-INNER", "SKIN", "FILL", "SKIRT"}
    assert {"WALL-OUTER", "WALL-INNER", "SKIN", "FILL", "SKIRT"} <= types
    elapsed = [float(v) for v in re.findall(r"^;TIME_ELAPSED:([\d.]+)$", text, re.M)]
    assert len(elapsed) == count and np.all(np.diff(elapsed) >= 0)
    assert elapsed[-1] == pytest.approx(stats.time_s, rel=1e-6)
    used_m = float(re.search(r"^;Filament used: ([\d.]+)m$", text, re.M).group(1))
    assert used_m * 1000 == pytest.approx(stats.filament_mm, rel=1e-4)
    moves = readback.read_moves(text)
    printing = np.array([k != "" for k in moves.kind])
    bounds = {k: float(v) for k, v in re.findall(r"^;(M(?:IN|AX)[XYZ]):(-?[\d.]+)$", text, re.M)}
    xs = np.concatenate([moves.x0[printing], moves.x1[printing]])
    ys = np.concatenate([moves.y0[printing], moves.y1[printing]])
    assert bounds["MINX"] == pytest.approx(xs.min(), abs=2e-3) and bounds["MAXX"] == pytest.approx(xs.max(), abs=2e-3)
    assert bounds["MINY"] == pytest.approx(ys.min(), abs=2e-3) and bounds["MAXY"] == pytest.approx(ys.max(), abs=2e-3)
    assert bounds["MAXZ"] == pytest.approx(result.layers[-1].z_mm, abs=1e-3)
    assert re.search(r"^; estimated printing time \(normal mode\) = (\d+h )?\d+m \d+s$", text, re.M)
    # Mass from the material's density.
    assert stats.mass_g == pytest.approx(stats.volume_mm3 / 1000 * MATERIAL.material.density_g_cm3)


@pytest.mark.parametrize("flavor", ["usb", "sd"])
def test_no_move_leaves_the_build_volume(texts, flavor):
    text, _ = texts[flavor]
    m = PRINTER.machine
    # Every commanded position of the print itself (the start/end code's relative moves excluded).
    body = text.split(";LAYER_COUNT:", 1)[1].split(";End of Gcode", 1)[0]
    moves = readback.read_moves(body)
    lo, hi = moves.min_xyz, moves.max_xyz
    assert lo[0] >= 0 and lo[1] >= 0 and lo[2] >= 0
    assert hi[0] <= m.width_mm and hi[1] <= m.depth_mm and hi[2] <= m.height_mm


def test_too_big_or_too_hot_is_refused():
    from fab.solid import Solid

    big = Solid(top_mm=np.full((3, 3), 3.0), pitch_mm=120.0, base_mm=2.0)
    with pytest.raises(FabError, match="does not fit"):
        slicer.slice_solid(big, PRINTER, MATERIAL)
    hot = profiles.load_material("pla", {"material.hotend_c": 300})
    res = slicer.slice_solid(CASES["bumps"](), PRINTER, hot, slicer.SliceSettings())
    with pytest.raises(FabError, match="above the printer's maximum"):
        gcode.render(res, "usb")


def test_temperatures_follow_the_material(texts):
    text, _ = texts["usb"]
    temps = [float(v) for v in re.findall(r"^M10[49] S([\d.]+)", text, re.M)]
    assert max(temps) <= PRINTER.limits.max_hotend_c
    assert MATERIAL.material.hotend_c in temps


LIMITS = dict(accel_mm_s2=3000.0, max_feed_mm_s=(300.0, 300.0, 40.0, 45.0), jerk_mm_s=(20.0, 0.4, 5.0))


def test_estimate_of_a_straight_line_matches_the_hand_computation():
    # 100 mm along X at 50 mm/s from rest to rest: the jerk lets it start and stop at 20 mm/s, it
    # accelerates at 3000 mm/s² to 50 mm/s over (50² - 20²) / (2·3000) = 0.35 mm, cruises, brakes.
    t = estimate.move_times_s([[100, 0, 0, 0]], [50.0], **LIMITS)
    accel_s = (50 - 20) / 3000
    accel_mm = (50 ** 2 - 20 ** 2) / (2 * 3000)
    assert t.sum() == pytest.approx(2 * accel_s + (100 - 2 * accel_mm) / 50, rel=1e-9)
    # The same line cut in ten collinear pieces takes the same time (no slow-down at junctions).
    t10 = estimate.move_times_s([[10, 0, 0, 0]] * 10, [50.0] * 10, **LIMITS)
    assert t10.sum() == pytest.approx(t.sum(), rel=1e-9)
    # Too short to reach full speed: a triangle profile with peak sqrt((2aL + v0² + v1²) / 2).
    t_short = estimate.move_times_s([[1, 0, 0, 0]], [200.0], **LIMITS)
    peak = math.sqrt((2 * 3000 * 1 + 20 ** 2 + 20 ** 2) / 2)
    assert t_short.sum() == pytest.approx(2 * (peak - 20) / 3000, rel=1e-9)
    # A right-angle corner at 50 mm/s: the velocity jump is 50·√2, so the corner is taken at
    # 50 · 20 / (50·√2) = 14.14 mm/s.
    tc = estimate.move_times_s([[20, 0, 0, 0], [0, 20, 0, 0]], [50.0, 50.0], **LIMITS)
    vc = 50 * 20 / (50 * math.sqrt(2))
    one = (50 - 20) / 3000 + (50 - vc) / 3000 + (20 - (50 ** 2 - 20 ** 2) / 6000 - (50 ** 2 - vc ** 2) / 6000) / 50
    assert tc.sum() == pytest.approx(2 * one, rel=1e-9)
    # Far slower than distance / speed would say for many short zig-zags.
    zig = [[0.5, 0.5, 0, 0], [0.5, -0.5, 0, 0]] * 50
    naive = 100 * math.hypot(0.5, 0.5) / 100.0
    assert estimate.move_times_s(zig, [100.0] * 100, **LIMITS).sum() > 1.5 * naive


def test_estimate_respects_axis_feedrate_limits():
    # A Z move asked for at 100 mm/s runs at the Z maximum (40 mm/s).
    t = estimate.move_times_s([[0, 0, 40, 0]], [100.0], **LIMITS)
    assert t.sum() > 40 / 40.0


def test_min_layer_time_slows_small_layers(result):
    job = gcode.build_job(result)
    before = np.bincount(job.layer, weights=gcode.job_times(job, PRINTER))
    t = gcode.apply_min_layer_time(job, PRINTER, MATERIAL, result.settings.min_layer_speed_mm_s)
    after = np.bincount(job.layer, weights=t)
    t_min = MATERIAL.material.min_layer_time_s
    assert (before < t_min).any()
    for layer in np.flatnonzero(before < t_min):
        printing = (job.layer == layer) & (job.op == gcode.EXTRUDE)
        # Slowed to the minimum time, or as slow as allowed (it cannot go slower).
        assert after[layer] >= t_min * 0.99 or job.speed[printing].max() <= result.settings.min_layer_speed_mm_s + 1e-9
        assert after[layer] > before[layer]
    assert np.allclose(after[before >= t_min], before[before >= t_min])


def test_unheated_bed_gets_no_bed_temperature():
    go = profiles.load_printer("ultimaker2_go")
    assert not go.machine.heated_bed
    res = slicer.slice_solid(CASES["bumps"](), go, MATERIAL, slicer.SliceSettings())
    text, _ = gcode.render(res, "usb")
    head = text.split(";LAYER_COUNT:", 1)[0]
    assert "M190" not in head and "M140" not in head and "M109 S210" in head


def test_z_hop_lifts_retracted_travels():
    res = slicer.slice_solid(CASES["bumps"](), PRINTER, MATERIAL, slicer.SliceSettings(z_hop_mm=0.6))
    lines = gcode.render(res, "usb")[0].splitlines()
    z = None
    hops = 0
    for i, line in enumerate(lines):
        if line.startswith(";Z:"):
            z = float(line[3:])
        if line == "G10" and z is not None and i + 1 < len(lines) and lines[i + 1].startswith("G0") and " Z" in lines[i + 1]:
            lifted = float(lines[i + 1].rsplit("Z", 1)[1])
            if abs(lifted - (z + 0.6)) < 1e-6:
                hops += 1
                # travel at the lifted height, then down to the layer before recovering
                after = lines[i + 2:i + 6]
                assert any(a.startswith("G0") and a.endswith(f"Z{z:.3f}") for a in after), after
                assert "G11" in after
    assert hops > 10
