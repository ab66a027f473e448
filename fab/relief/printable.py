"""The printable relief: a relief map band-limited to what the nozzle draws and the layers resolve.

Not from the paper: the paper's maps know nothing of a 0.4 mm nozzle and 0.1 mm layers, so a relief
full of ridges and pits narrower than a road prints differently from how it looks. This step takes
a relief map (float, 0 = base … 1 = ``relief_mm`` above it) and the print's geometry and returns the
map the printer can reproduce:

1. Band limit (``band_limit``): an opening, a closing and an opening of the grey levels by the
   road's disc (diameter = line width, plus half a node for the bilinear surface between nodes).
   For every height t the region above t becomes a union of road discs (the openings: no ridge
   narrower than a road at any layer, every point of a layer reachable by a road), and pits
   narrower than a road are filled (the closing).
2. Appearance kept (``restore_detail``): what the band limit removed is not thrown away but moved to
   the next coarser scale: blurred over a road (σ = half the road width: SSIM of the shading measured best there, against
   σ = 1 and 1.5 road widths) and scaled so that its rms is
   that of the removed detail (gain capped at ``max_gain``), added back and band-limited again. A map
   that is already printable loses nothing and gains nothing (the step is idempotent up to rounding).
3. Terraces on layers (``snap_terraces``): flat regions (height varying by less than a quarter layer
   over a road's disc, at least ``terrace_min_roads`` road discs in area) are shifted to the nearest
   layer boundary the slicer uses, the shift feathered out over a road so that no step appears.

``printable_relief`` runs the three and reports what changed; ``printable_edges`` (used by the
paper's pipeline, where E is known) raises the γ·E edge term to at least one layer or drops it.
Pure functions, arrays in and out; sizes in mm with the pixel size given.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

# The opening's disc radius beyond half the road, in nodes: between nodes the surface is bilinear,
# so a region's corner can sit up to half a node inside the nodes that hold it.
BILINEAR_MARGIN_PX = 0.5
# Gain of the detail moved to the coarser scale is capped here (noise would be amplified without end).
MAX_GAIN = 3.0
# A terrace: height varies by less than this share of a layer over a road's disc ...
TERRACE_FLATNESS_LAYERS = 0.25
# ... over at least this many road discs of area.
TERRACE_MIN_ROADS = 4.0


@dataclass(frozen=True)
class PrintGeometry:
    """What the printer makes of a map: ``pixel_mm`` between map pixels on the print, ``road_mm`` the
    line width, ``relief_mm`` the height of map value 1 above the base, ``layer_tops_mm`` the layer
    boundaries the slicer uses, measured from the base's top (ascending; those in [0, relief_mm]
    matter)."""

    pixel_mm: float
    road_mm: float
    relief_mm: float
    layer_tops_mm: tuple[float, ...]

    @property
    def layer_mm(self) -> float:
        """The thinnest layer in the relief's range (the one the relief is printed in)."""
        tops = np.asarray(self.layer_tops_mm)
        steps = np.diff(tops[(tops >= -1e-9) & (tops <= self.relief_mm + 1e-9)])
        return float(steps.min()) if steps.size else float(np.diff(tops).min())

    @property
    def road_radius_px(self) -> float:
        return self.road_mm / 2.0 / self.pixel_mm

    def to_dict(self) -> dict:
        return {"pixel_mm": self.pixel_mm, "road_mm": self.road_mm, "relief_mm": self.relief_mm,
                "layer_mm": self.layer_mm}


def geometry_for(printer, cols: int, width_mm: float, relief_mm: float, base_mm: float,
                 layer_mm: float | None = None, first_mm: float | None = None,
                 base_layer_mm: float | None = None, line_mm: float | None = None) -> PrintGeometry:
    """The geometry of a map ``cols`` pixels across printed ``width_mm`` wide on ``printer`` (a
    profiles printer): layers as the slicer plans them (``base_layer_mm``: variable layers)."""
    layer = float(layer_mm or printer.layers.default_mm)
    first = float(first_mm or max(printer.layers.first_mm, layer))  # as slicer.resolved does
    tops = layer_boundaries_mm(base_mm + relief_mm, first, layer, base_mm, base_layer_mm)
    return PrintGeometry(pixel_mm=width_mm / max(1, cols - 1), road_mm=float(line_mm or printer.machine.nozzle_mm),
                         relief_mm=float(relief_mm), layer_tops_mm=tuple(float(t) - base_mm for t in tops))


def layer_boundaries_mm(top_mm: float, first_mm: float, layer_mm: float, base_top_mm: float,
                        base_layer_mm: float | None = None) -> np.ndarray:
    """Layer tops above the bed, as the slicer's ``plan_layers`` makes them (one more above the top)."""
    from slicer.layers import plan_layers

    plan = plan_layers(top_mm + layer_mm, first_mm, layer_mm, base_top_mm=base_top_mm, base_layer_mm=base_layer_mm)
    return np.asarray(plan.z_hi_mm, dtype=np.float64)


@functools.lru_cache(maxsize=32)
def road_disc(radius_px: float) -> np.ndarray:
    """The structuring element: pixels within ``radius_px`` of the centre (uint8, odd square)."""
    r = max(0.0, float(radius_px))
    ri = int(math.floor(r + 1e-6))
    yy, xx = np.mgrid[-ri : ri + 1, -ri : ri + 1]
    return (yy * yy + xx * xx <= (r + 1e-6) ** 2).astype(np.uint8)


def band_limit(relief: np.ndarray, radius_px: float) -> np.ndarray:
    """Grey opening, closing and opening again by the disc of ``radius_px`` (float32): the closing
    fills pits narrower than the disc; the last opening makes every level set a union of such discs
    again (a closing alone can leave narrow necks where it joined two regions)."""
    relief = np.asarray(relief, dtype=np.float32)
    disc = road_disc(radius_px)
    if disc.size == 1:
        return relief.copy()
    out = cv2.morphologyEx(relief, cv2.MORPH_OPEN, disc, borderType=cv2.BORDER_REPLICATE)
    out = cv2.morphologyEx(out, cv2.MORPH_CLOSE, disc, borderType=cv2.BORDER_REPLICATE)
    return cv2.morphologyEx(out, cv2.MORPH_OPEN, disc, borderType=cv2.BORDER_REPLICATE)


def restore_detail(relief: np.ndarray, limited: np.ndarray, sigma_px: float, max_gain: float = MAX_GAIN) -> tuple[np.ndarray, float]:
    """The band-limited map plus what the limit removed, moved to the scale ``sigma_px``: (map, gain).

    The removed part is blurred with σ = ``sigma_px`` and scaled to keep its rms (≤ ``max_gain``)."""
    removed = np.subtract(relief, limited, dtype=np.float32)
    coarse = cv2.GaussianBlur(removed, (0, 0), sigmaX=max(sigma_px, 0.5), borderType=cv2.BORDER_REPLICATE)
    spread_removed = float(np.sqrt(np.mean(np.square(removed - removed.mean())))) if removed.size else 0.0
    spread_coarse = float(np.sqrt(np.mean(np.square(coarse - coarse.mean())))) if coarse.size else 0.0
    gain = min(max_gain, spread_removed / spread_coarse) if spread_coarse > 1e-9 else 0.0
    out = limited + np.float32(gain) * (coarse - np.float32(coarse.mean()))  # its variation, not its mean
    return out, gain


def terrace_mask(relief: np.ndarray, geometry: PrintGeometry, flatness_layers: float = TERRACE_FLATNESS_LAYERS,
                 min_roads: float = TERRACE_MIN_ROADS) -> np.ndarray:
    """Pixels of flat regions (bool): max - min over a road's disc below ``flatness_layers`` layers,
    in connected regions of at least ``min_roads`` road discs."""
    disc = road_disc(max(1.0, geometry.road_radius_px))
    spread = cv2.dilate(relief, disc, borderType=cv2.BORDER_REPLICATE) - cv2.erode(relief, disc, borderType=cv2.BORDER_REPLICATE)
    flat = (spread * np.float32(geometry.relief_mm) < np.float32(flatness_layers * geometry.layer_mm)).view(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(flat, connectivity=8)
    big = np.zeros(n, bool)
    big[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_roads * math.pi * max(1.0, geometry.road_radius_px) ** 2
    return big[labels]


def snap_terraces(relief: np.ndarray, geometry: PrintGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Each terrace shifted (as a whole, by its mean) onto the nearest layer boundary, the shift
    fading out over a road width beyond it: (map, terrace mask)."""
    relief = np.asarray(relief, dtype=np.float32)
    mask = terrace_mask(relief, geometry)
    if not mask.any():
        return relief.copy(), mask
    n, labels = cv2.connectedComponents(mask.view(np.uint8), connectivity=8)
    tops = np.asarray(geometry.layer_tops_mm, dtype=np.float64) / geometry.relief_mm  # in map units
    # each terrace's mean height (flat to a quarter layer: mean and median agree to that)
    counts = np.bincount(labels.ravel(), minlength=n)
    means = np.bincount(labels.ravel(), weights=relief.ravel(), minlength=n) / np.maximum(counts, 1)
    k = np.clip(np.searchsorted(tops, means), 1, len(tops) - 1)
    target = np.where(np.abs(tops[k] - means) < np.abs(tops[k - 1] - means), tops[k], tops[k - 1])
    shift = (target - means).astype(np.float32)
    shift[0] = 0.0
    field = shift[labels]
    # beyond a terrace: the shift of the terraces nearby (normalised blur), fading over a road width
    reach = max(1.0, 2.0 * geometry.road_radius_px)
    weight = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), reach, borderType=cv2.BORDER_REPLICATE)
    nearby = cv2.GaussianBlur(field, (0, 0), reach, borderType=cv2.BORDER_REPLICATE)
    nearby /= np.maximum(weight, np.float32(1e-6))
    distance = cv2.distanceTransform((~mask).view(np.uint8), cv2.DIST_L2, 3)
    fade = np.clip(np.float32(1.0) - distance / np.float32(reach), 0.0, 1.0)
    nearby *= fade
    np.copyto(nearby, field, where=mask)
    return relief + nearby, mask


@dataclass(frozen=True)
class Printable:
    """The printable map (float32, NaN where the input was) and what changed on the way."""

    relief: np.ndarray
    removed: np.ndarray  # original - band-limited (before the detail was moved back), map units
    changed: np.ndarray  # printable - original, map units
    terraces: np.ndarray  # bool: pixels snapped onto a layer
    gain: float
    geometry: PrintGeometry
    footprint: np.ndarray | None = None  # bool: a cut-out's material, no part narrower than a road

    def report(self) -> str:
        """One line: how much was removed and changed, in µm and layers."""
        g = self.geometry
        on = np.isfinite(self.changed)
        um = 1000.0 * g.relief_mm
        removed = float(np.sqrt(np.mean(np.square(self.removed[on])))) * um if on.any() else 0.0
        changed = np.abs(self.changed[on]) * g.relief_mm
        moved = float(np.mean(changed > g.layer_mm / 2)) * 100.0 if on.any() else 0.0
        snapped = float(np.mean(self.terraces[on])) * 100.0 if on.any() else 0.0
        return (f"printer-aware: removed {removed:.0f} µm rms of detail narrower than a {g.road_mm:g} mm road "
                f"(moved to coarser scales ×{self.gain:.2f}); {moved:.1f} % of the surface changed by more than "
                f"half a {g.layer_mm:g} mm layer; {snapped:.1f} % in terraces snapped to layers")


def printable_footprint(footprint: np.ndarray, radius_px: float) -> np.ndarray:
    """A cut-out's material (bool) with no part narrower than a road and no gap it cannot draw
    (binary opening and closing by the road's disc, as ``band_limit`` does to the heights)."""
    opened = band_limit(np.asarray(footprint, np.float32), radius_px) > 0.5
    return opened if opened.any() else np.asarray(footprint, bool).copy()


def fill_outside(relief: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """``relief`` with the pixels off ``footprint`` taking the nearest pixel's height on it: the cut
    is a wall, not a cliff the band limit would wear down."""
    from fab.solid import fill_unknown

    return fill_unknown(np.where(footprint, relief, np.float32(np.nan)))


def printable_relief(relief: np.ndarray, geometry: PrintGeometry, snap: bool = True,
                     footprint: np.ndarray | None = None) -> Printable:
    """The map ``relief`` (float in [0, 1], NaN = outside) as the printer can reproduce it.
    ``footprint`` (bool, a cut-out relief's material): heights beyond it are taken from the
    subject's edge, and the footprint itself loses what is narrower than a road."""
    relief = np.asarray(relief, dtype=np.float32)
    unknown = ~np.isfinite(relief)
    filled = np.where(unknown, np.float32(0.0), relief) if unknown.any() else relief
    if footprint is not None:
        footprint = np.asarray(footprint, bool) & ~unknown
        filled = fill_outside(filled, footprint)
        footprint = printable_footprint(footprint, geometry.road_radius_px + BILINEAR_MARGIN_PX)
    radius = geometry.road_radius_px + BILINEAR_MARGIN_PX
    limited = band_limit(filled, radius)
    restored, gain = restore_detail(filled, limited, sigma_px=geometry.road_radius_px)
    out = band_limit(np.clip(restored, 0.0, 1.0), radius)
    terraces = np.zeros(relief.shape, bool)
    if snap:
        out, terraces = snap_terraces(out, geometry)
        out = np.clip(out, 0.0, 1.0)
    removed = filled - limited
    changed = out - filled
    if unknown.any():
        for image in (out, removed, changed):
            image[unknown] = np.nan
        terraces &= ~unknown
    if footprint is not None:  # what is cut away is not reported (its heights only shape the walls)
        for image in (removed, changed):
            image[~footprint] = np.nan
        terraces &= footprint
    return Printable(relief=out.astype(np.float32), removed=removed, changed=changed, terraces=terraces,
                     gain=float(gain), geometry=geometry, footprint=footprint)


def printable_edges(edges: np.ndarray, gamma: float, edge_height_mm_per_unit: float, layer_mm: float) -> np.ndarray:
    """E with every edge that shows raised to at least one layer and the rest dropped (float32).

    An edge pixel's height on the print is γ·E·``edge_height_mm_per_unit``; at least half a layer
    it is raised to one layer (the slicer rounds it to a layer or none), below that it is set to 0
    (it would vanish in print, only adding noise under the layer boundaries)."""
    edges = np.asarray(edges, dtype=np.float32)
    scale = abs(gamma) * edge_height_mm_per_unit
    if scale <= 0:
        return edges.copy()
    height = edges * np.float32(scale)
    one_layer = np.float32(layer_mm / scale)
    out = np.where(height >= np.float32(layer_mm / 2), np.maximum(edges, one_layer), np.float32(0.0))
    return out.astype(np.float32)
