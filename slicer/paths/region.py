"""A layer's region: its mask, inside distance field, islands and walls (iso-lines of the distance
field at (k + ½)·line width), and the gap-fill roads along what the walls cannot reach."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from slicer import layers as L
from slicer.paths.gaps import GAP_REACH, gap_polylines, gaps_between_walls, gaps_walls_miss
from slicer.paths.widths import wall_widths, widened_cover


# Merging short wall segments may move a wall by this many times the maximum deviation (measured
# against the traced contour): the outer wall forms the printed edge and is held close; an inner
# wall is hidden under the next layers and between the outer wall and the skin, so it may give
# more for fewer sub-0.5-mm moves.
OUTER_MERGE = 1.75
INNER_MERGE = 3.0


@dataclass
class RegionGeometry:
    """What depends only on a layer's region (shared by the identical layers of a flat base)."""

    mask: np.ndarray
    dist_px: np.ndarray
    labels: np.ndarray
    walls: list  # per wall index: list of (loop px (N,2), label)
    bbox: tuple
    area_mm2: float
    gap_lines: list = field(default_factory=list)  # (open polyline px (N,2), label, flow): roads along thin parts
    wall_flow: list = field(default_factory=list)  # per wall index: each loop's per-vertex share of a road's width


def region_geometry(raster: L.Raster, z_mid_mm: float, n_walls: int, w_px: float, max_dev_px: float,
                    min_seg_px: float, gap_fill: bool = True, variable_width: bool = True) -> RegionGeometry:
    mask = raster.height_mm >= z_mid_mm
    dist = L.inside_distance_px(mask)
    n_labels, labels = cv2.connectedComponents(mask.view(np.uint8), connectivity=8)
    walls, wall_flow = [], []
    for k in range(n_walls):
        level = (k + 0.5) * w_px
        # The outer wall forms the printed surface: its edge is searched thoroughly. An inner wall's
        # is searched along its normal within a pixel only: on the detailed reliefs that leaves
        # < 0.1 % more top skin unfilled than the thorough search, at a small share of its cost.
        loops = L.iso_contours_px(dist, level, max_dev_px=max_dev_px, min_seg_px=min_seg_px,
                                  surface=(raster, z_mid_mm), thorough=k == 0,
                                  merge_dev_px=(OUTER_MERGE if k == 0 else INNER_MERGE) * max_dev_px)
        labs = _labels_of_loops(labels, dist, loops)
        if variable_width:
            loops, shares = wall_widths(dist, loops, k, w_px)
        else:
            shares = [np.ones(len(lp)) for lp in loops]
        walls.append(list(zip(loops, labs)))
        wall_flow.append(shares)
    ys, xs = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    bbox = (float(xs[0]) - 1, float(ys[0]) - 1, float(xs[-1]) + 1, float(ys[-1]) + 1) if len(xs) else None
    area = float(np.count_nonzero(mask)) * raster.res_mm ** 2
    gap_lines = []
    if gap_fill and n_walls:
        gap = gaps_between_walls(mask, dist, n_walls, w_px)
        drawn = gaps_walls_miss(mask, dist, walls, n_walls, w_px)
        if drawn is not None:
            # Only what is at least three pixels across: one-pixel slivers along a wall are rounding.
            drawn = cv2.morphologyEx(drawn.view(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).view(bool)
            gap = drawn if gap is None else gap | drawn
        if gap is not None and variable_width:
            wide = widened_cover(mask.shape, [(lp, sh) for group, shares in zip(walls, wall_flow)
                                              for (lp, _), sh in zip(group, shares)], w_px, GAP_REACH)
            if wide is not None:
                gap &= ~wide
        if gap is not None and gap.any():
            lines = gap_polylines(gap, raster, z_mid_mm, w_px, max_dev_px)
            labs = _labels_of_loops(labels, dist, [ln for ln, _ in lines])
            gap_lines = [(ln, lab, flow) for (ln, flow), lab in zip(lines, labs)]
    return RegionGeometry(mask, dist, labels, walls, bbox, area, gap_lines, wall_flow)


def _labels_of_loops(labels, dist, loops) -> list[int]:
    """Each loop's island: the label under the loop's vertex that lies furthest inside the region."""
    if not loops:
        return []
    sizes = np.fromiter((len(lp) for lp in loops), np.intp, len(loops))
    pts = np.concatenate(loops)
    xi = np.clip(np.rint(pts[:, 0]).astype(np.intp), 0, labels.shape[1] - 1)
    yi = np.clip(np.rint(pts[:, 1]).astype(np.intp), 0, labels.shape[0] - 1)
    d = dist[yi, xi]
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    loop_of = np.repeat(np.arange(len(loops)), sizes)
    best_d = np.maximum.reduceat(d, starts)
    is_best = d == best_d[loop_of]
    first_best = np.full(len(loops), -1, np.intp)
    idx = np.flatnonzero(is_best)
    first_best[loop_of[idx[::-1]]] = idx[::-1]  # the first such vertex of each loop
    return labels[yi[first_best], xi[first_best]].tolist()
