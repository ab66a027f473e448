"""fab's own heightfield slicer: ``Solid`` → layers → toolpaths (→ G-code in ``slicer.gcode``).

>>> result = slice_solid(solid, load_printer("ultimaker2"), load_material("pla"))
>>> stats = slicer.gcode.write_gcode(result, "relief.gcode", flavor="sd")

Every layer of a relief on a flat base is the set of points whose height reaches that layer, so
regions, walls, skins and infill come from one sampled height field and per-layer distance fields
(``slicer.layers``, ``slicer.paths``), not from triangles.
"""

from __future__ import annotations

import dataclasses
import math
import os
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from fab.errors import FabError
from fab.progress import Progress, no_progress
from fab.solid import Solid
from profiles import bed
from slicer import layers as L
from slicer.paths import (KINDS, SKIRT, WALL_OUTER, Layer, RegionGeometry, Toolpath, comb, fill_runs,
                          mark_retractions, order_layer, region_geometry, skirt_loops)
from slicer.settings import SliceSettings

_WORKERS = max(1, min(2, os.cpu_count() or 1))  # layers worked out at once

__all__ = ["slice_solid", "SliceSettings", "SliceResult", "Resolved", "resolved", "adhesion_margin_mm", "Layer", "Toolpath", "KINDS"]


@dataclass
class SliceResult:
    layers: list  # [Layer], bottom to top, paths in print order
    printer: object  # the printer profile
    material: object
    settings: SliceSettings
    line_width_mm: float
    offset_mm: tuple  # object (0, 0) sits at this bed position
    solid_volume_mm3: float  # the solid's volume (bilinear surface, frame, holes), for checks
    raster: L.Raster

    @property
    def layer_count(self) -> int:
        return len(self.layers)

    def bounds_mm(self):
        """((min x, min y, min z), (max x, max y, max z)) of all extrusion."""
        pts = [layer.points_mm for layer in self.layers if len(layer.points_mm)]
        if not pts:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        allp = np.concatenate(pts)
        zs = [layer.z_mm for layer in self.layers if len(layer.points_mm)]
        return ((float(allp[:, 0].min()), float(allp[:, 1].min()), min(zs)),
                (float(allp[:, 0].max()), float(allp[:, 1].max()), max(zs)))


@dataclass(frozen=True)
class Resolved:
    """The settings with the profile's values filled in where the settings say None."""

    settings: SliceSettings
    layer_mm: float
    first_mm: float
    base_layer_mm: float | None  # None: no thick base layers
    width_mm: float
    max_dev_mm: float
    min_travel_mm: float
    z_hop_mm: float


def resolved(settings: SliceSettings, profile) -> Resolved:
    """``settings`` completed from the printer ``profile``; layer heights outside its range are an error."""
    nozzle = profile.machine.nozzle_mm
    layer = settings.layer_mm if settings.layer_mm is not None else profile.layers.default_mm
    first = settings.first_layer_mm if settings.first_layer_mm is not None else max(profile.layers.first_mm, layer)
    for option, name, value in (("--layer-mm", "layer height", layer), ("--first-layer-mm", "first layer height", first)):
        if not profile.layers.min_mm - 1e-9 <= value <= profile.layers.max_mm + 1e-9:
            raise FabError(option, f"{name} {value:g} mm is outside this printer's range "
                           f"{profile.layers.min_mm:g}–{profile.layers.max_mm:g} mm")
    base_layer = None
    if settings.variable_layers:
        base_layer = settings.base_layer_mm or min(2 * layer, profile.layers.max_mm, 0.75 * nozzle)
    return Resolved(
        settings, layer_mm=layer, first_mm=first, base_layer_mm=base_layer,
        width_mm=settings.line_width_mm or nozzle,
        max_dev_mm=settings.max_deviation_mm if settings.max_deviation_mm is not None else nozzle / 10,
        min_travel_mm=(settings.retract_min_travel_mm if settings.retract_min_travel_mm is not None
                       else profile.retraction.min_travel_mm),
        z_hop_mm=settings.z_hop_mm if settings.z_hop_mm is not None else profile.retraction.z_hop_mm,
    )


def solid_volume_mm3(raster: L.Raster) -> float:
    h = raster.height_mm
    return float(np.sum(h[h > L.OUTSIDE / 2], dtype=np.float64)) * raster.res_mm ** 2


@dataclass(frozen=True)
class Slicing:
    """One solid's slicing, fixed before the first layer: the settings, the raster and its layer
    plan, and the settings in raster pixels."""

    r: Resolved
    raster: L.Raster
    plan: L.LayerPlan
    h_min_mm: float  # the relief's lowest point: layers below it are the whole footprint
    offset_mm: tuple  # object (0, 0) sits at this bed position
    step_px: float = 1.5  # scan-line samples; run ends are interpolated between them

    @property
    def w_px(self) -> float:
        return self.r.width_mm / self.raster.res_mm

    @property
    def n_top(self) -> int:
        """Layers of skin under every exposed top."""
        return max(1, int(math.ceil(self.r.settings.top_mm / self.r.layer_mm - 1e-6)))

    def is_flat(self, i: int) -> bool:
        """Layer i lies below the relief: its region is the whole footprint."""
        return float(self.plan.z_mid_mm[i]) < self.h_min_mm

    def region(self, i: int) -> RegionGeometry:
        s, res = self.r.settings, self.raster.res_mm
        return region_geometry(self.raster, float(self.plan.z_mid_mm[i]), s.walls, self.w_px, self.r.max_dev_mm / res,
                               s.min_segment_mm / res, s.gap_fill)

    def to_bed(self, pts_px: np.ndarray) -> np.ndarray:
        mm = self.raster.px_to_mm(pts_px)
        mm[:, 0] += self.offset_mm[0]
        mm[:, 1] += self.offset_mm[1]
        return mm


@dataclass
class _Shared:
    """What the layers share: the flat layers' one geometry, and fill runs where they can (two
    threads may both make a shared entry, the same one)."""

    base_geom: RegionGeometry | None = None
    fill_cache: dict = field(default_factory=dict)


def slice_solid(solid: Solid, profile, material, settings: SliceSettings = SliceSettings(),
                progress: Progress = no_progress) -> SliceResult:
    """Layers and their ordered toolpaths for ``solid`` on the printer ``profile`` with ``material``."""
    r = resolved(settings, profile)
    progress("slicing", 0.0)
    raster = L.rasterize(solid, L.raster_resolution_mm(solid, settings.raster_mm))
    h = raster.height_mm
    on = h > L.OUTSIDE / 2
    if not on.any():
        raise FabError("solid", "the solid has no footprint to slice")
    h_min = float(h[on].min())
    h_max = float(h[on].max())
    offset = _placement(solid, profile, settings, r.width_mm, h_max)
    plan = L.plan_layers(h_max, r.first_mm, r.layer_mm, base_top_mm=h_min, base_layer_mm=r.base_layer_mm)
    job = Slicing(r, raster, plan, h_min, offset)
    shared = _Shared()
    n_layers = len(plan)
    # Our threads are the parallelism: OpenCV's own thread pool on top only makes them contend.
    cv_threads = cv2.getNumThreads()
    if _WORKERS > 1:
        cv2.setNumThreads(1)
    try:
        with (ThreadPoolExecutor(max_workers=_WORKERS) if _WORKERS > 1 else _Inline()) as pool:
            # The first relief layers are worked out while this thread makes the flat layers' geometry.
            relief = [i for i in range(n_layers) if not job.is_flat(i)]
            ahead = {j: pool.submit(layer_work, job, shared, j) for j in relief[:_WORKERS]} if _WORKERS > 1 else {}
            flat_layers = [i for i in range(n_layers) if job.is_flat(i)]
            if flat_layers:
                shared.base_geom = job.region(flat_layers[0])
            layers_out = _order_layers(job, shared, pool, ahead, progress)
    finally:
        cv2.setNumThreads(cv_threads)

    w_mm = r.width_mm
    if layers_out and settings.adhesion != "none":
        first = layers_out[0]
        outer = first.points_mm[np.repeat(first.kind == KINDS.index(WALL_OUTER), np.diff(first.starts))]
        if len(outer):
            loops = skirt_loops(outer, settings, w_mm)
            if len(first.retract):
                first.retract[0] = True
            first.prepend([Toolpath(SKIRT, lp, w_mm, True) for lp in loops])
    _check_in_volume(layers_out, profile)
    _check_clear_of_clips(layers_out, profile)
    return SliceResult(layers_out, profile, material, settings, w_mm, offset, solid_volume_mm3(raster), raster)


def layer_work(job: Slicing, shared: _Shared, i: int):
    """Layer i's region geometry and fill runs: independent of every other layer (flat layers
    share one geometry, made before the threads start, and runs where they can), so layers are
    worked out two at a time."""
    s, plan = job.r.settings, job.plan
    n_layers, n_top = len(plan), job.n_top
    flat = job.is_flat(i)
    geom = shared.base_geom if flat else job.region(i)
    all_skin = plan.z_lo_mm[i] < s.bottom_mm - 1e-6 or i + n_top >= n_layers
    z_above = None if i + n_top >= n_layers else float(plan.z_mid_mm[i + n_top])
    angle = math.radians(s.infill_angle_deg + (90.0 if i % 2 else 0.0))
    covered = z_above is not None and z_above < job.h_min_mm  # all of this layer lies under N more layers
    # Flat layers share runs only where no layer above shapes their skin (else z_above differs).
    key = (i % 2, all_skin, covered) if flat and (all_skin or covered) else None
    if key is not None and key in shared.fill_cache:
        return geom, shared.fill_cache[key]
    skin_field = None if (all_skin or covered) else (job.raster.height_mm, z_above)
    w_px = job.w_px
    runs = fill_runs(geom, skin_field, all_skin=all_skin, n_walls=s.walls, w_px=w_px,
                     infill_spacing_px=w_px / (s.infill_percent / 100.0), angle_rad=angle, step_px=job.step_px)
    if key is not None:
        shared.fill_cache[key] = runs
    if not flat:  # ordering needs only the walls, gap lines and mask: free the fields meanwhile
        geom = dataclasses.replace(geom, dist_px=None, labels=None)
    return geom, runs


# Layers worked out ahead of the one being ordered: enough that the workers never wait while this
# thread orders a flat layer's long skin and infill (a relief layer's geometry is a few MB).
AHEAD = 8


def _order_layers(job: Slicing, shared: _Shared, pool, ahead: dict, progress: Progress) -> list[Layer]:
    """Each layer's ``layer_work`` (up to ``AHEAD`` layers ahead, on ``_WORKERS`` threads: OpenCV and
    numpy release the GIL in their heavy calls), then its toolpaths ordered from where the last layer
    ended."""
    r, plan, raster = job.r, job.plan, job.raster
    n_layers = len(plan)
    layers_out = []
    pos_px = raster.mm_to_px(np.array([[-job.offset_mm[0], -job.offset_mm[1]]]))[0]  # the bed origin
    window = AHEAD if _WORKERS > 1 else 1
    for i in range(n_layers):
        for j in range(i, min(n_layers, i + window)):
            if j not in ahead:
                ahead[j] = pool.submit(layer_work, job, shared, j)
        geom, (skin, fill) = ahead.pop(i).result()
        (pts, starts, kinds, flow, point_flow), pos_end = order_layer(geom, skin, fill, pos_px)
        retract = mark_retractions(pts, starts, geom.mask, pos_px, raster.res_mm, r.min_travel_mm,
                                   r.settings.comb_max_mm)
        via = None
        if r.settings.comb:
            retract, via_px = comb(pts, starts, geom.mask, geom.walls, pos_px, retract)
            via = job.to_bed(via_px) if np.isfinite(via_px[:, 0]).any() else None
        pos_px = pos_end
        layer = Layer(index=i, z_mm=float(plan.z_hi_mm[i]), height_mm=float(plan.height_mm[i]), width_mm=r.width_mm,
                      points_mm=job.to_bed(pts), starts=starts, kind=kinds, retract=retract, area_mm2=geom.area_mm2,
                      flow=flow if (flow != 1).any() else None, via_mm=via, point_flow=point_flow)
        layers_out.append(layer)
        progress("slicing", (i + 1) / n_layers)
    return layers_out


class _Inline:
    """An executor that runs each job when it is submitted (one worker: no threads at all)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def submit(self, fn, *args):
        f = Future()
        f.set_result(fn(*args))
        return f


def adhesion_margin_mm(settings: SliceSettings, w_mm: float, part_w_mm: float = 0.0, part_d_mm: float = 0.0) -> float:
    """How far the skirt or brim (or the outer wall's road, without either) reaches beyond the part:
    as many skirt loops as ``skirt_loops`` makes around a ``part_w_mm`` × ``part_d_mm`` outline."""
    if settings.adhesion == "brim":
        return settings.brim_width_mm + w_mm
    if settings.adhesion != "skirt":
        return w_mm
    loops, total = 0, 0.0
    while not loops or total < settings.skirt_min_length_mm and loops < 20:  # as skirt_loops counts
        total += 2 * (part_w_mm + part_d_mm) + 2 * math.pi * (settings.skirt_distance_mm + w_mm * (loops + 0.5))
        loops += 1
    return settings.skirt_distance_mm + w_mm * (loops + 1)


def _placement(solid: Solid, profile, settings: SliceSettings, w_mm: float, height_mm: float):
    """Where the object's (0, 0) goes on the bed: centred (or in the corner without
    ``center_on_bed``), moved as little as it takes to keep the part and its adhesion off every
    disallowed area; a part that cannot be kept off them is an error saying where it collides."""
    m = profile.machine
    margin = adhesion_margin_mm(settings, w_mm, solid.width_mm, solid.depth_mm)
    need_x, need_y = solid.width_mm + 2 * margin, solid.depth_mm + 2 * margin
    if need_x > m.width_mm + 1e-9 or need_y > m.depth_mm + 1e-9:
        raise FabError("solid", f"{solid.width_mm:.1f} × {solid.depth_mm:.1f} mm (plus {margin:.1f} mm for adhesion) "
                       f"does not fit the {m.width_mm:.0f} × {m.depth_mm:.0f} mm bed: make it smaller")
    if height_mm > m.height_mm:
        raise FabError("solid", f"{height_mm:.1f} mm tall does not fit under the {m.height_mm:.0f} mm build height")
    lo_x, lo_y = (-m.width_mm / 2, -m.depth_mm / 2) if m.origin_at_center else (0.0, 0.0)
    if m.origin_at_center or settings.center_on_bed:
        offset = (lo_x + (m.width_mm - solid.width_mm) / 2, lo_y + (m.depth_mm - solid.depth_mm) / 2)
    else:
        offset = (margin, margin)
    areas = bed.disallowed_areas_mm(profile)
    corner = bed.clear_position(areas, (need_x, need_y), (lo_x, lo_y),
                                (lo_x + m.width_mm - need_x, lo_y + m.depth_mm - need_y),
                                (offset[0] - margin, offset[1] - margin))
    if corner is None:
        k = bed.rect_touches(areas, (offset[0] - margin, offset[1] - margin),
                             (offset[0] - margin + need_x, offset[1] - margin + need_y))
        what = "with its " + settings.adhesion if settings.adhesion != "none" else "with its outer wall"
        raise FabError("solid", f"{solid.width_mm:.1f} × {solid.depth_mm:.1f} mm {what} ({margin:.1f} mm around it) "
                       f"cannot be kept off the bed clips: it would touch {bed.where(areas[k], profile)}; "
                       "make it smaller (--width-mm), or --fit")
    return (corner[0] + margin, corner[1] + margin)


def _check_clear_of_clips(layers: list[Layer], profile) -> None:
    """No extruding move enters a disallowed area of the bed (the placement keeps the part's box
    off them; this holds every road to it)."""
    areas = bed.disallowed_areas_mm(profile)
    if not areas:
        return
    for layer in layers:
        pts, s = layer.points_mm, layer.starts
        if len(pts) < 2:
            continue
        inner = np.ones(len(pts) - 1, bool)  # segment j runs from point j to j + 1 within a path
        inner[s[1:-1] - 1] = False
        a, b = pts[:-1][inner], pts[1:][inner]
        hit = bed.first_touch(areas, a, b)
        if hit is not None:
            raise FabError("solid", f"layer {layer.index} would print onto {bed.where(areas[hit[1]], profile)}: "
                           "make the relief smaller")


def _check_in_volume(layers, profile) -> None:
    m = profile.machine
    lo_x, lo_y = (-m.width_mm / 2, -m.depth_mm / 2) if m.origin_at_center else (0.0, 0.0)
    for layer in layers:
        if not len(layer.points_mm):
            continue
        pts = layer.points_mm
        if (pts[:, 0].min() < lo_x - 1e-6 or pts[:, 0].max() > lo_x + m.width_mm + 1e-6
                or pts[:, 1].min() < lo_y - 1e-6 or pts[:, 1].max() > lo_y + m.depth_mm + 1e-6
                or layer.z_mm > m.height_mm):
            raise FabError("solid", f"layer {layer.index} would leave the build volume: make the relief smaller")
