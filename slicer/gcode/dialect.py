"""The printer's two G-code dialects: what each file says before, between and after the moves.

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

from fab.errors import FabError
from slicer import estimate, thumbnail
from slicer.gcode.moves import filament_area_mm2


@dataclass(frozen=True)
class Dialect:
    flavor: str
    volumetric_e: bool  # E in mm³ (else mm of filament)
    drives_heaters: bool  # the file sets temperatures and carries the profile's start and end code
    always_firmware_retraction: bool  # G10/G11 whatever the profile says
    tail_bytes: int  # at least this much text after the last move


DIALECTS = {
    "usb": Dialect("usb", volumetric_e=False, drives_heaters=True, always_firmware_retraction=False, tail_bytes=0),
    "sd": Dialect("sd", volumetric_e=True, drives_heaters=False, always_firmware_retraction=True, tail_bytes=512),
}
FLAVORS = tuple(DIALECTS)
SD_TAIL_BYTES = DIALECTS["sd"].tail_bytes


def dialect(flavor: str) -> Dialect:
    if flavor not in DIALECTS:
        raise FabError("--flavor", f"unknown flavour '{flavor}' (use {' or '.join(FLAVORS)})")
    return DIALECTS[flavor]


def e_per_mm3(d: Dialect, profile) -> float:
    """E units per mm³ of material."""
    return 1.0 if d.volumetric_e else 1.0 / filament_area_mm2(profile)


def firmware_retraction(d: Dialect, profile) -> bool:
    return d.always_firmware_retraction or profile.retraction.firmware


def retraction_e(d: Dialect, profile) -> float:
    """A retraction's length in E units."""
    return profile.retraction.length_mm * (filament_area_mm2(profile) if d.volumetric_e else 1.0)


def commands(d: Dialect, profile) -> list[str]:
    """The command that starts each move's line, by ``slicer.gcode.moves`` op (travel, extrude,
    retract, unretract, Z move); a G1 retraction also states its speed (its E follows)."""
    if firmware_retraction(d, profile):
        return ["G0", "G1", "G10", "G11", "G0"]
    feed = f"G1 F{profile.retraction.speed_mm_s * 60:.0f}"
    return ["G0", "G1", feed, feed, "G0"]


def check_temperatures(profile, material) -> None:
    m, lim = material.material, profile.limits
    checks = [("hotend_c", m.hotend_c, lim.max_hotend_c), ("first_layer_hotend_c", m.first_layer_hotend_c, lim.max_hotend_c)]
    if profile.machine.heated_bed:  # an unheated bed is never set
        checks += [("bed_c", m.bed_c, lim.max_bed_c), ("first_layer_bed_c", m.first_layer_bed_c, lim.max_bed_c)]
    for name, value, high in checks:
        if value > high:
            raise FabError(material.path, f"material.{name} = {value:g} °C is above the printer's maximum {high:g} °C")


@dataclass(frozen=True)
class Totals:
    """The figures a file's header and tail state."""

    time_s: float
    volume_mm3: float
    filament_mm: float
    mass_g: float
    lo_mm: tuple  # (x, y, z) of all extrusion
    hi_mm: tuple
    layer_count: int


def head_lines(d: Dialect, result, totals: Totals) -> list[str]:
    """Everything before the first layer."""
    profile, m = result.printer, result.material.material
    out = [";FLAVOR:UltiGCode" if d.flavor == "sd" else ";FLAVOR:Marlin", f";TIME:{int(math.ceil(totals.time_s))}"]
    if d.flavor == "sd":
        out += [f";MATERIAL:{int(round(totals.volume_mm3))}", ";MATERIAL2:0",
                f";NOZZLE_DIAMETER:{profile.machine.nozzle_mm:g}"]
    out.append(f";Filament used: {totals.filament_mm / 1000:.5f}m")
    out.append(f";Layer height: {result.layers[-1].height_mm if result.layers else 0:g}")
    out += [f";MIN{axis}:{v:.3f}" for axis, v in zip("XYZ", totals.lo_mm)]
    out += [f";MAX{axis}:{v:.3f}" for axis, v in zip("XYZ", totals.hi_mm)]
    out.append(f";Generated with fab (heightfield slicer) for {profile.printer.display_name}, {m.display_name}")
    out += thumbnail.gcode_lines(result)
    if d.drives_heaters:
        bed = profile.machine.heated_bed
        out += [f"M140 S{m.first_layer_bed_c:g}"] * bed + ["M105"] + [f"M190 S{m.first_layer_bed_c:g}"] * bed
        out += [f"M104 S{m.first_layer_hotend_c:g}", "M105", f"M109 S{m.first_layer_hotend_c:g}",
                "M82 ;absolute extrusion mode", *profile.gcode.start_usb, "G92 E0"]
    else:
        # The printer primes at the front left corner before the file starts: Cura's first move
        # clears the blob before the head travels anywhere.
        out += ["M107", "G0 F3000 Y50"]
    out.append(f";LAYER_COUNT:{totals.layer_count}")
    return out


def layer_head_lines(d: Dialect, result, layer) -> list[str]:
    """The comments and commands before a layer's first move: the fan from the settings' layer on,
    the material's own temperatures after the first layer."""
    profile, m = result.printer, result.material.material
    li = layer.index
    out = [f";LAYER:{li}", ";LAYER_CHANGE", f";Z:{layer.z_mm:.3f}", f";HEIGHT:{layer.height_mm:.3f}",
           f";WIDTH:{layer.width_mm:.3f}"]
    fan = int(round(255 * m.fan_percent / 100))
    if li == result.settings.fan_from_layer and fan > 0:
        out.append(f"M106 S{fan}")
    if li == 1 and d.drives_heaters:
        if m.hotend_c != m.first_layer_hotend_c:
            out.append(f"M104 S{m.hotend_c:g}")
        if profile.machine.heated_bed and m.bed_c != m.first_layer_bed_c:
            out.append(f"M140 S{m.bed_c:g}")
    return out


def tail_lines(d: Dialect, result, totals: Totals) -> list[str]:
    """Everything after the last move."""
    out = [";End of Gcode", "M107"]
    if d.drives_heaters:
        out += result.printer.gcode.end_usb
    out += [f"; filament used [mm] = {totals.filament_mm:.2f}",
            f"; filament used [cm3] = {totals.volume_mm3 / 1000:.3f}",
            f"; filament used [g] = {totals.mass_g:.2f}",
            f"; estimated printing time (normal mode) = {estimate.format_duration(totals.time_s)}"]
    size = sum(len(line) + 1 for line in out)
    if size < d.tail_bytes:
        # The firmware must not reach the end of the file while moves are still planned.
        out.append(";" + " " * max(d.tail_bytes - size - 2, 0))  # ';' + newline
    return out
