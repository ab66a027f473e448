"""The typed profile classes: one frozen dataclass per section of ``profiles.schema``.

Written out so that a reader (and a type checker) sees every key and its type; ``checked`` holds
them to the schema table, the one place keys, ranges and defaults are said, whenever profiles are
imported. A list in the schema is a tuple here (profiles are frozen); defaults are filled in by the
loader from the schema.
"""

from __future__ import annotations

import dataclasses
from typing import get_args, get_origin


@dataclasses.dataclass(frozen=True)
class PrinterPrinter:
    name: str
    display_name: str
    inherits: str


@dataclasses.dataclass(frozen=True)
class PrinterMachine:
    width_mm: float
    depth_mm: float
    height_mm: float
    heated_bed: bool
    nozzle_mm: float
    nozzle_options_mm: tuple[float, ...]
    filament_mm: float
    origin_at_center: bool
    gantry_height_mm: float
    head_polygon_mm: tuple[tuple[float, float], ...]
    disallowed_areas_mm: tuple[tuple[tuple[float, float], ...], ...]


@dataclasses.dataclass(frozen=True)
class PrinterLayers:
    min_mm: float
    max_mm: float
    default_mm: float
    first_mm: float


@dataclasses.dataclass(frozen=True)
class PrinterLimits:
    max_hotend_c: float
    max_bed_c: float
    min_extrude_c: float


@dataclasses.dataclass(frozen=True)
class PrinterMotion:
    max_feedrate_x_mm_s: float
    max_feedrate_y_mm_s: float
    max_feedrate_z_mm_s: float
    max_feedrate_e_mm_s: float
    acceleration_mm_s2: float
    jerk_xy_mm_s: float
    jerk_z_mm_s: float
    jerk_e_mm_s: float
    max_acceleration_mm_s2: tuple[float, ...]
    steps_per_mm: tuple[float, ...]


@dataclasses.dataclass(frozen=True)
class PrinterSpeeds:
    print_mm_s: float
    wall_outer_mm_s: float
    wall_inner_mm_s: float
    skin_mm_s: float
    infill_mm_s: float
    first_layer_mm_s: float
    travel_mm_s: float
    z_mm_s: float


@dataclasses.dataclass(frozen=True)
class PrinterRetraction:
    length_mm: float
    speed_mm_s: float
    min_travel_mm: float
    z_hop_mm: float
    firmware: bool


@dataclasses.dataclass(frozen=True)
class PrinterLink:
    baud: int
    rx_buffer_bytes: int
    command_slots: int
    dialect: str
    max_command_bytes: int
    planner_blocks: int
    min_segment_time_s: float


@dataclasses.dataclass(frozen=True)
class PrinterGcode:
    usb_flavor: str
    sd_flavor: str
    start_usb: tuple[str, ...]
    end_usb: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class Printer:
    printer: PrinterPrinter
    machine: PrinterMachine
    layers: PrinterLayers
    limits: PrinterLimits
    motion: PrinterMotion
    speeds: PrinterSpeeds
    retraction: PrinterRetraction
    link: PrinterLink
    gcode: PrinterGcode
    path: str  # the file it was read from


@dataclasses.dataclass(frozen=True)
class MaterialMaterial:
    name: str
    display_name: str
    inherits: str
    hotend_c: float
    bed_c: float
    first_layer_hotend_c: float
    first_layer_bed_c: float
    density_g_cm3: float
    fan_percent: float
    min_layer_time_s: float
    flow_percent: float


@dataclasses.dataclass(frozen=True)
class Material:
    material: MaterialMaterial
    path: str  # the file it was read from


def annotation(t) -> str:
    """How a schema type is written on a field here (lists as tuples)."""
    if get_origin(t) is list:
        return f"tuple[{annotation(get_args(t)[0])}, ...]"
    if get_origin(t) is tuple:
        return "tuple[" + ", ".join(annotation(a) for a in get_args(t)) + "]"
    return t.__name__


def checked(cls: type, spec: dict) -> type:
    """``cls`` once its sections and their keys are those of ``spec`` with the same types, in the
    same order; it then carries ``_spec`` and ``_sections`` (name -> section class) for the loader."""
    sections = {f.name: f.type for f in dataclasses.fields(cls) if f.name != "path"}
    if list(sections) != list(spec):
        raise TypeError(f"{cls.__name__}: sections {list(sections)} are not the schema's {list(spec)}")
    classes = {}
    for name, keys in spec.items():
        section = globals()[sections[name]]
        fields = [(f.name, f.type) for f in dataclasses.fields(section)]
        want = [(key, annotation(kspec[0])) for key, kspec in keys.items()]
        if fields != want:
            raise TypeError(f"{section.__name__}: fields {fields} are not the schema's {want}")
        classes[name] = section
    cls._spec, cls._sections = spec, classes
    return cls
