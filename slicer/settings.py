"""Slicer choices that are not machine or material facts (those live in profiles/)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class SliceSettings:
    """Slicer choices that are not machine or material facts (those live in profiles/).

    ``None`` means "from the printer profile" (layer heights, line width = nozzle, Z-hop, retraction
    travel threshold) or a derived default (max deviation = nozzle/10).
    """

    layer_mm: float | None = None
    first_layer_mm: float | None = None
    variable_layers: bool = False  # thick layers in the flat base, thin ones in the relief
    base_layer_mm: float | None = None  # thickness of those base layers (default: 2 × layer, ≤ profile max)
    line_width_mm: float | None = None
    walls: int = 2
    infill_percent: float = 20.0
    infill_angle_deg: float = 45.0
    top_mm: float = 0.8
    bottom_mm: float = 0.8
    adhesion: str = "skirt"  # skirt | brim | none
    skirt_distance_mm: float = 3.0
    skirt_min_length_mm: float = 250.0
    brim_width_mm: float = 8.0
    max_deviation_mm: float | None = None
    min_segment_mm: float = 0.5
    gap_fill: bool = True  # fill features thinner than the walls need (else they are left out)
    raster_mm: float = 0.125  # coarsest raster pixel (the node pitch is divided evenly down to it)
    retract_min_travel_mm: float | None = None
    comb_max_mm: float = math.inf  # a travel inside the part this long retracts anyway (Cura: no limit)
    comb: bool = True  # route a travel that would leave the region through a point inside it, unretracted
    z_hop_mm: float | None = None
    min_layer_speed_mm_s: float = 10.0  # slowest speed the minimum layer time may ask for
    fan_from_layer: int = 1  # fan off on the first layer(s), material's fan speed from this layer on
    center_on_bed: bool = True

    def __post_init__(self):
        if self.adhesion not in ("skirt", "brim", "none"):
            raise ValueError("adhesion must be skirt, brim or none")
        if not 0 < self.infill_percent <= 100:
            raise ValueError("infill_percent must be in (0, 100]")
        if self.walls < 0:
            raise ValueError("walls must be >= 0")
