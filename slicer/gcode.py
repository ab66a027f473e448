"""G-code for a ``SliceResult`` in the printer's two dialects.

- ``usb`` (Marlin/RepRap): the file drives everything: temperatures (M140/M190/M104/M109), the
  profile's start and end sequences, absolute E (M82) in millimetres of filament, retraction as the
  profile says (G10/G11 for firmware retraction, else G1 E moves).
- ``sd`` (UltiGCode): first line ``;FLAVOR:UltiGCode``, then ``;TIME:``, ``;MATERIAL:`` (mm³),
  ``;MATERIAL2:``, ``;NOZZLE_DIAMETER:``; E is a volume in mm³; G10/G11; no temperature or start/end
  commands (the printer heats and primes from its material menu); at least 512 bytes after the last
  move (the UM2 firmware can abort a file that ends before the planner has drained).
Both carry the comments Cura, PrusaSlicer and OctoPrint viewers read: ``;LAYER_COUNT:``,
``;LAYER:n``, ``;TYPE:``, ``;TIME_ELAPSED:``, ``;Filament used:``, ``;MINX:``…``;MAXZ:``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path as FsPath

import numpy as np

from fab.errors import FabError
from fab.outputs import write_atomic
from slicer import estimate
from slicer.paths import SKIRT, WALL_INNER, WALL_OUTER, SKIN, FILL

FLAVORS = ("usb", "sd")
SD_TAIL_BYTES = 512

TRAVEL, EXTRUDE, RETRACT, UNRETRACT, ZMOVE = range(5)


@dataclass(frozen=True)
class GcodeStats:
    time_s: float
    filament_mm: float
    volume_mm3: float
    mass_g: float
    lines: int
    layer_count: int
    layer_times_s: tuple


def _speeds(printer):
    s = printer.speeds
    return {WALL_OUTER: s.wall_outer_mm_s, WALL_INNER: s.wall_inner_mm_s, SKIN: s.skin_mm_s,
            FILL: s.infill_mm_s, SKIRT: s.first_layer_mm_s}


@dataclass
class _Job:
    """The whole print as parallel arrays, one entry per move (before it is written as text)."""

    op: np.ndarray
    xyz: np.ndarray  # target of each move (N, 3)
    vol: np.ndarray  # mm³ extruded by each move (extrude moves), 0 otherwise
    speed: np.ndarray  # mm/s
    layer: np.ndarray
    kind: np.ndarray  # index into KIND_NAMES, -1 for non-printing moves


KIND_NAMES = (WALL_OUTER, WALL_INNER, SKIN, FILL, SKIRT)


def build_job(result) -> _Job:
    p = result.printer
    m = result.material.material
    speeds = _speeds(p)
    first_speed = p.speeds.first_layer_mm_s
    travel = p.speeds.travel_mm_s
    z_speed = p.speeds.z_mm_s
    hop = _hop(result)
    flow = m.flow_percent / 100.0
    ops, pts, vols, spd, lays, kinds = [], [], [], [], [], []
    pos = None
    for layer in result.layers:
        z = layer.z_mm
        first_in_layer = True
        for path in layer.paths:
            q = path.points_mm
            ki = KIND_NAMES.index(path.kind)
            v = speeds[path.kind] if layer.index else min(speeds[path.kind], first_speed)
            retract = pos is not None and (path.retract or first_in_layer)
            seq_op, seq_pt, seq_sp = [], [], []
            if retract:
                seq_op.append(RETRACT); seq_pt.append(pos); seq_sp.append(p.retraction.speed_mm_s)
            travel_z = (max(pos[2], z) + hop) if (retract and hop > 0) else z
            if pos is None:
                seq_op.append(ZMOVE); seq_pt.append((q[0, 0], q[0, 1], travel_z)); seq_sp.append(z_speed)
            elif pos[2] != travel_z:
                seq_op.append(ZMOVE); seq_pt.append((pos[0], pos[1], travel_z)); seq_sp.append(z_speed)
            seq_op.append(TRAVEL); seq_pt.append((q[0, 0], q[0, 1], travel_z)); seq_sp.append(travel)
            if travel_z != z:
                seq_op.append(ZMOVE); seq_pt.append((q[0, 0], q[0, 1], z)); seq_sp.append(z_speed)
            if retract:
                seq_op.append(UNRETRACT); seq_pt.append((q[0, 0], q[0, 1], z)); seq_sp.append(p.retraction.speed_mm_s)
            k = len(seq_op)
            ops.append(np.array(seq_op, np.int8)); pts.append(np.array(seq_pt, np.float64))
            vols.append(np.zeros(k)); spd.append(np.array(seq_sp, np.float64))
            lays.append(np.full(k, layer.index, np.int32)); kinds.append(np.full(k, -1, np.int8))
            n = len(q) - 1
            seg = np.hypot(*np.diff(q, axis=0).T)
            ops.append(np.full(n, EXTRUDE, np.int8))
            pts.append(np.column_stack([q[1:], np.full(n, z)]))
            vols.append(seg * path.width_mm * layer.height_mm * flow)
            spd.append(np.full(n, v, np.float64))
            lays.append(np.full(n, layer.index, np.int32)); kinds.append(np.full(n, ki, np.int8))
            pos = (q[-1, 0], q[-1, 1], z)
            first_in_layer = False
    if not ops:
        raise FabError("solid", "nothing to print: the sliced solid has no toolpaths")
    return _Job(np.concatenate(ops), np.concatenate(pts), np.concatenate(vols), np.concatenate(spd),
                np.concatenate(lays), np.concatenate(kinds))


def _hop(result) -> float:
    s = result.settings
    return s.z_hop_mm if s.z_hop_mm is not None else result.printer.retraction.z_hop_mm


def _filament_area_mm2(printer) -> float:
    return math.pi * (printer.machine.filament_mm / 2) ** 2


def job_times(job: _Job, printer) -> np.ndarray:
    """Seconds per move by the planner model of ``slicer.estimate``."""
    area = _filament_area_mm2(printer)
    start = np.vstack([[0.0, 0.0, job.xyz[0, 2]], job.xyz[:-1]])
    d = np.zeros((len(job.op), 4))
    d[:, :3] = job.xyz - start
    d[:, 3] = job.vol / area
    r = printer.retraction.length_mm
    d[job.op == RETRACT, :3] = 0
    d[job.op == RETRACT, 3] = -r
    d[job.op == UNRETRACT, :3] = 0
    d[job.op == UNRETRACT, 3] = r
    return estimate.move_times_s(d, job.speed, **estimate.printer_limits(printer))


def apply_min_layer_time(job: _Job, printer, material, min_speed_mm_s: float) -> np.ndarray:
    """Slow each layer's printing moves so the layer takes at least the material's minimum layer time
    (the layer below must cool), never below ``min_speed_mm_s``. Returns the final move times."""
    t = job_times(job, printer)
    t_min = material.material.min_layer_time_s
    if t_min <= 0:
        return t
    n_layers = int(job.layer.max()) + 1
    per_layer = np.bincount(job.layer, weights=t, minlength=n_layers)
    printing = job.op == EXTRUDE
    print_time = np.bincount(job.layer[printing], weights=t[printing], minlength=n_layers)
    slow = (per_layer < t_min) & (print_time > 0)
    if not slow.any():
        return t
    # Stretch the printing time by the missing seconds.
    factor = np.ones(n_layers)
    factor[slow] = print_time[slow] / (print_time[slow] + (t_min - per_layer[slow]))
    sel = printing & slow[job.layer]
    job.speed[sel] = np.maximum(np.minimum(job.speed[sel] * factor[job.layer[sel]], job.speed[sel]),
                                np.minimum(min_speed_mm_s, job.speed[sel]))
    return job_times(job, printer)


def _check_temperatures(printer, material) -> None:
    m, lim = material.material, printer.limits
    for name, value, high in (("hotend_c", m.hotend_c, lim.max_hotend_c),
                              ("first_layer_hotend_c", m.first_layer_hotend_c, lim.max_hotend_c),
                              ("bed_c", m.bed_c, lim.max_bed_c), ("first_layer_bed_c", m.first_layer_bed_c, lim.max_bed_c)):
        if value > high:
            raise FabError(material.path, f"material.{name} = {value:g} °C is above the printer's maximum {high:g} °C")


def _fmt(v: float) -> str:
    s = f"{v:.3f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def render(result, flavor: str = "usb") -> tuple[str, GcodeStats]:
    """The whole G-code text and its figures."""
    if flavor not in FLAVORS:
        raise FabError("--flavor", f"unknown flavour '{flavor}' (use usb or sd)")
    printer, material = result.printer, result.material
    _check_temperatures(printer, material)
    job = build_job(result)
    t = apply_min_layer_time(job, printer, material, result.settings.min_layer_speed_mm_s)
    area = _filament_area_mm2(printer)
    n_layers = result.layer_count
    layer_t = np.bincount(job.layer, weights=t, minlength=n_layers)
    total_s = float(t.sum())
    volume = float(job.vol.sum())
    filament_mm = volume / area
    mass_g = volume / 1000.0 * material.material.density_g_cm3
    sd = flavor == "sd"
    e_scale = 1.0 if sd else 1.0 / area
    e_abs = np.cumsum(job.vol) * e_scale
    firmware = sd or printer.retraction.firmware
    r_len = printer.retraction.length_mm * (area if sd else 1.0)
    ext = job.op == EXTRUDE
    (lo, hi) = _bounds(job, ext)
    nozzle = printer.machine.nozzle_mm
    fan = int(round(255 * material.material.fan_percent / 100))
    fan_layer = result.settings.fan_from_layer

    out: list[str] = []
    w = out.append
    if sd:
        w(";FLAVOR:UltiGCode")
        w(f";TIME:{int(math.ceil(total_s))}")
        w(f";MATERIAL:{int(round(volume))}")
        w(";MATERIAL2:0")
        w(f";NOZZLE_DIAMETER:{nozzle:g}")
    else:
        w(";FLAVOR:Marlin")
        w(f";TIME:{int(math.ceil(total_s))}")
    w(f";Filament used: {filament_mm / 1000:.5f}m")
    w(f";Layer height: {result.layers[-1].height_mm if result.layers else 0:g}")
    for axis, a, b in (("X", lo[0], hi[0]), ("Y", lo[1], hi[1]), ("Z", lo[2], hi[2])):
        w(f";MIN{axis}:{a:.3f}")
    for axis, b in (("X", hi[0]), ("Y", hi[1]), ("Z", hi[2])):
        w(f";MAX{axis}:{b:.3f}")
    w(f";Generated with fab (heightfield slicer) for {printer.printer.display_name}, {material.material.display_name}")
    if not sd:
        m = material.material
        if printer.machine.heated_bed:
            w(f"M140 S{m.first_layer_bed_c:g}")
        w("M105")
        if printer.machine.heated_bed:
            w(f"M190 S{m.first_layer_bed_c:g}")
        w(f"M104 S{m.first_layer_hotend_c:g}")
        w("M105")
        w(f"M109 S{m.first_layer_hotend_c:g}")
        w("M82 ;absolute extrusion mode")
        out.extend(printer.gcode.start_usb)
        w("G92 E0")
    else:
        w("M107")
    w(f";LAYER_COUNT:{n_layers}")
    op, xyz, speed, lay, kind = job.op, job.xyz, job.speed, job.layer, job.kind
    cur_layer = -1
    cur_kind = -2
    cur_f = None
    elapsed = 0.0
    e_now = 0.0
    layer_end = np.searchsorted(lay, np.arange(n_layers), side="right")
    z_of = {layer.index: layer for layer in result.layers}
    for i in range(len(op)):
        li = lay[i]
        if li != cur_layer:
            if cur_layer >= 0:
                elapsed += float(layer_t[cur_layer])
                w(f";TIME_ELAPSED:{elapsed:.3f}")
            cur_layer = li
            layer = z_of[int(li)]
            w(f";LAYER:{li}")
            w(";LAYER_CHANGE")
            w(f";Z:{layer.z_mm:.3f}")
            w(f";HEIGHT:{layer.height_mm:.3f}")
            if li == fan_layer and fan > 0:
                w(f"M106 S{fan}")
            if li == 1 and not sd:
                m = material.material
                if m.hotend_c != m.first_layer_hotend_c:
                    w(f"M104 S{m.hotend_c:g}")
                if printer.machine.heated_bed and m.bed_c != m.first_layer_bed_c:
                    w(f"M140 S{m.bed_c:g}")
            cur_kind = -2
        o = op[i]
        f = speed[i] * 60.0
        fs = ""
        if f != cur_f and o != RETRACT and o != UNRETRACT:
            fs = f" F{f:.0f}"
            cur_f = f
        x, y, z = xyz[i]
        if o == EXTRUDE:
            k = kind[i]
            if k != cur_kind:
                w(f";TYPE:{KIND_NAMES[k]}")
                cur_kind = k
            e_now = e_abs[i]
            w(f"G1{fs} X{x:.3f} Y{y:.3f} E{e_now:.5f}")
        elif o == TRAVEL:
            w(f"G0{fs} X{x:.3f} Y{y:.3f}")
        elif o == ZMOVE:
            w(f"G0{fs} Z{z:.3f}" if i else f"G0{fs} X{x:.3f} Y{y:.3f} Z{z:.3f}")
        elif o == RETRACT:
            if firmware:
                w("G10")
            else:
                w(f"G1 F{printer.retraction.speed_mm_s * 60:.0f} E{e_now - r_len:.5f}")
                cur_f = None
        else:
            if firmware:
                w("G11")
            else:
                w(f"G1 F{printer.retraction.speed_mm_s * 60:.0f} E{e_now:.5f}")
                cur_f = None
    elapsed += float(layer_t[cur_layer])
    w(f";TIME_ELAPSED:{elapsed:.3f}")
    del layer_end
    tail = [";End of Gcode", "M107"]
    if not sd:
        tail.extend(printer.gcode.end_usb)
    tail += [f"; filament used [mm] = {filament_mm:.2f}",
             f"; filament used [cm3] = {volume / 1000:.3f}",
             f"; filament used [g] = {mass_g:.2f}",
             f"; estimated printing time (normal mode) = {estimate.format_duration(total_s)}"]
    if sd:
        # The firmware must not reach the end of the file while moves are still planned.
        size = sum(len(line) + 1 for line in tail)
        if size < SD_TAIL_BYTES:
            pad = SD_TAIL_BYTES - size - 2  # ';' + newline
            tail.append(";" + " " * max(pad, 0))
    out.extend(tail)
    text = "\n".join(out) + "\n"
    stats = GcodeStats(total_s, filament_mm, volume, mass_g, len(out), n_layers, tuple(float(v) for v in layer_t))
    return text, stats


def _bounds(job, ext):
    if not ext.any():
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    p = job.xyz[ext]
    return tuple(p.min(axis=0)), tuple(p.max(axis=0))


def write_gcode(result, path, flavor: str = "usb") -> GcodeStats:
    """Write ``result`` as G-code of ``flavor`` ("usb" Marlin, "sd" UltiGCode) to ``path``, whole or
    not at all. Returns time, filament, mass and line count."""
    text, stats = render(result, flavor)
    write_atomic(FsPath(path), text)
    return stats
