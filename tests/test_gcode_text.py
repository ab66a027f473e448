"""The G-code body, written line shape by line shape, against a slow per-move reference: the same bytes."""

from __future__ import annotations

import math

import numpy as np
import pytest

import profiles
import slicer
from slicer import gcode
from tests.slicer_cases import CASES

MATERIAL = profiles.load_material("pla")


def _reference_body(result, flavor):
    """The moves and comments one line at a time, straight from the job's arrays."""
    printer, m = result.printer, result.material.material
    job = gcode.build_job(result)
    t = gcode.apply_min_layer_time(job, printer, result.material, result.settings.min_layer_speed_mm_s)
    layer_t = np.bincount(job.layer, weights=t, minlength=result.layer_count)
    elapsed = np.cumsum(layer_t)
    sd = flavor == "sd"
    area = math.pi * (printer.machine.filament_mm / 2) ** 2
    e_abs = np.cumsum(job.vol) * (1.0 if sd else 1.0 / area)
    firmware = sd or printer.retraction.firmware
    r_len = printer.retraction.length_mm * (area if sd else 1.0)
    fan = int(round(255 * m.fan_percent / 100))
    by_index = {layer.index: layer for layer in result.layers}
    op, xyz, lay, kind = job.op.tolist(), job.xyz.tolist(), job.layer.tolist(), job.kind.tolist()
    lines, last_f, last_type = [], None, None
    for i, o in enumerate(op):
        if i == 0 or lay[i] != lay[i - 1]:
            layer = by_index[lay[i]]
            lines += [f";LAYER:{lay[i]}", ";LAYER_CHANGE", f";Z:{layer.z_mm:.3f}",
                      f";HEIGHT:{layer.height_mm:.3f}", f";WIDTH:{layer.width_mm:.3f}"]
            if lay[i] == result.settings.fan_from_layer and fan > 0:
                lines.append(f"M106 S{fan}")
            if lay[i] == 1 and not sd:
                if m.hotend_c != m.first_layer_hotend_c:
                    lines.append(f"M104 S{m.hotend_c:g}")
                if printer.machine.heated_bed and m.bed_c != m.first_layer_bed_c:
                    lines.append(f"M140 S{m.bed_c:g}")
        x, y, z = xyz[i]
        e = float(e_abs[i])
        if o in (gcode.RETRACT, gcode.UNRETRACT):
            if firmware:
                lines.append("G10" if o == gcode.RETRACT else "G11")
            else:
                e_r = e - r_len if o == gcode.RETRACT else e
                lines.append(f"G1 F{printer.retraction.speed_mm_s * 60:.0f} E{e_r:.5f}")
                last_f = None  # the next move states its speed again
        else:
            f = int(round(float(job.speed[i]) * 60))
            fs = "" if f == last_f else f" F{f}"
            last_f = f
            if o == gcode.EXTRUDE:
                if (kind[i], lay[i]) != last_type:
                    lines.append(f";TYPE:{slicer.KINDS[kind[i]]}")
                last_type = (kind[i], lay[i])
                lines.append(f"G1{fs} X{x:.3f} Y{y:.3f} E{e:.5f}")
            elif o == gcode.TRAVEL:
                lines.append(f"G0{fs} X{x:.3f} Y{y:.3f}")
            else:
                lines.append(f"G0{fs} X{x:.3f} Y{y:.3f} Z{z:.3f}" if i == 0 else f"G0{fs} Z{z:.3f}")
        if i == len(op) - 1 or lay[i + 1] != lay[i]:
            lines.append(f";TIME_ELAPSED:{elapsed[lay[i]]:.3f}")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("printer_name,hop_mm", [("ultimaker2", None), ("marlin_i3", 0.5)])
@pytest.mark.parametrize("flavor", ["usb", "sd"])
def test_body_matches_the_per_move_reference(printer_name, hop_mm, flavor):
    printer = profiles.load_printer(printer_name)
    settings = slicer.SliceSettings() if hop_mm is None else slicer.SliceSettings(z_hop_mm=hop_mm)
    result = slicer.slice_solid(CASES["frame_and_hole"](), printer, MATERIAL, settings)
    text, _ = gcode.render(result, flavor)
    body = text.split(f";LAYER_COUNT:{result.layer_count}\n", 1)[1].split(";End of Gcode\n", 1)[0]
    assert body == _reference_body(result, flavor)
