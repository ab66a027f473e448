"""Toolpaths of one layer: walls, infill, skins, adhesion, and the order and travels between them.

All geometry is computed in the layer raster's pixel coordinates (see ``slicer.layers``) and turned
into bed millimetres at the end. Walls are iso-lines of the layer's inside distance field at
(k + ½)·line width; infill and skin are straight scan lines sampled against the same field (and,
for skins, against the height field N layers up), with each end placed on the level set by linear
interpolation between samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from slicer import layers as L

WALL_OUTER = "WALL-OUTER"
WALL_INNER = "WALL-INNER"
SKIN = "SKIN"
FILL = "FILL"
SKIRT = "SKIRT"
# A thin part smaller than this share of a road's disc gets no road (its spill would cost more than
# it fills); one whose skeleton is shorter than GAP_DAB road widths gets a single dab.
GAP_MIN_AREA = 0.5
# Merging short wall segments may move a wall by this many times the maximum deviation (measured
# against the traced contour): the outer wall forms the printed edge and is held close; an inner
# wall is hidden under the next layers and between the outer wall and the skin, so it may give
# more for fewer sub-0.5-mm moves.
OUTER_MERGE = 1.75
INNER_MERGE = 3.0
GAP_DAB = 1.0
GAP_FLOW_MIN = 0.5  # a gap road never gets less than half a road of material (a 0.2-mm bead)
# Skin runs shorter than this many road widths are left to the walls and neighbouring runs' ends:
# they are mostly sub-0.5-mm moves and add little cover.
SKIN_MIN = 1.0
KINDS = (WALL_OUTER, WALL_INNER, SKIN, FILL, SKIRT)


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
    comb_max_mm: float = 20.0  # a travel inside the part this long retracts anyway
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


@dataclass(slots=True)
class Path:
    kind: str
    points_mm: np.ndarray  # (N, 2) bed coordinates; a closed loop repeats its first point at the end
    width_mm: float
    retract: bool = False  # retract before travelling to this path's start


@dataclass
class Layer:
    """One layer's toolpaths in print order, stored flat: path j is ``points_mm[starts[j]:starts[j+1]]``
    (a closed loop repeats its first point), of kind ``KINDS[kind[j]]``; ``retract[j]``: retract
    before travelling to it."""

    index: int
    z_mm: float  # top of the layer: nozzle height
    height_mm: float
    width_mm: float
    points_mm: np.ndarray
    starts: np.ndarray
    kind: np.ndarray
    retract: np.ndarray
    area_mm2: float = 0.0  # cross-section area
    flow: np.ndarray | None = None  # per path: share of a full road's width of material (None: all full)

    def path_widths_mm(self) -> np.ndarray:
        w = np.full(len(self.kind), self.width_mm)
        return w if self.flow is None else w * self.flow

    @property
    def paths(self) -> list[Path]:
        s = self.starts
        w = self.path_widths_mm()
        return [Path(KINDS[self.kind[j]], self.points_mm[s[j]:s[j + 1]], float(w[j]), bool(self.retract[j]))
                for j in range(len(self.kind))]

    def prepend(self, paths: list[Path]) -> None:
        if not paths:
            return
        pts = [p.points_mm for p in paths]
        sizes = np.array([len(p) for p in pts])
        self.points_mm = np.concatenate(pts + [self.points_mm])
        self.starts = np.concatenate([[0], np.cumsum(sizes), self.starts[1:] + sizes.sum()])
        self.kind = np.concatenate([[KINDS.index(p.kind) for p in paths], self.kind]).astype(np.int8)
        self.retract = np.concatenate([[p.retract for p in paths], self.retract]).astype(bool)
        if self.flow is not None:
            self.flow = np.concatenate([[p.width_mm / self.width_mm for p in paths], self.flow])


def _scan_runs(fields, levels_ok, d, n, spacing_px, step_px, bbox, phase_px=0.0):
    """Sample straight parallel lines across ``bbox`` and return runs where ``levels_ok`` holds.

    ``fields``: (image, sign, offset) each, the field sign·(image + offset) sampled bilinearly
    along the lines (the sum taken on the samples, not the whole image: there are fewer);
    ``levels_ok(samples) -> bool mask``. Lines have direction ``d`` and lie at normal offsets
    v = phase + k·spacing. Returns (a (M,2), b (M,2), line index (M,), mid (M,2)).
    """
    x0, y0, x1, y1 = bbox
    corners = np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]], np.float64)
    u = corners @ d
    v = corners @ n
    k0 = math.floor((v.min() - phase_px) / spacing_px)
    k1 = math.ceil((v.max() - phase_px) / spacing_px)
    vs = phase_px + np.arange(k0, k1 + 1) * spacing_px
    us = np.arange(u.min() - step_px, u.max() + 2 * step_px, step_px)
    if len(vs) == 0 or len(us) < 2:
        e = np.zeros((0, 2))
        return e, e, np.zeros(0, np.intp), e
    # Sample (k, j) lies at us[j]·d + vs[k]·n: an affine map of the image, which OpenCV samples
    # without per-sample coordinate maps.
    to_image = np.array([[step_px * d[0], spacing_px * n[0], us[0] * d[0] + vs[0] * n[0]],
                         [step_px * d[1], spacing_px * n[1], us[0] * d[1] + vs[0] * n[1]]])
    samples = []
    for image, sign, offset in fields:
        s = cv2.warpAffine(image, to_image, (len(us), len(vs)), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=-1e9 * sign - offset)  # off the image: -1e9
        s += np.float32(offset)
        if sign < 0:
            np.negative(s, out=s)
        samples.append(s)
    ok = levels_ok(samples)
    ok[:, 0] = False
    ok[:, -1] = False
    dif = np.diff(ok.view(np.int8), axis=1)
    sl, sj = _nonzero_2d(dif == 1)  # sample sj false, sj+1 true
    el, ej = _nonzero_2d(dif == -1)  # sample ej true, ej+1 false
    if len(sl) == 0:
        e = np.zeros((0, 2))
        return e, e, np.zeros(0, np.intp), e
    t_start = _crossing(samples, sl, sj)
    t_end = _crossing(samples, el, ej)
    ua = us[sj] + t_start * step_px
    ub = us[ej] + t_end * step_px
    vv = vs[sl]
    a = ua[:, None] * d[None, :] + vv[:, None] * n[None, :]
    b = ub[:, None] * d[None, :] + vv[:, None] * n[None, :]
    jm = (sj + 1 + ej) // 2
    mid = us[jm][:, None] * d[None, :] + vv[:, None] * n[None, :]
    return a, b, sl, mid


def _nonzero_2d(a: np.ndarray):
    """``np.nonzero`` of a 2-D array (rows, cols in row-major order), several times faster."""
    return np.divmod(np.flatnonzero(a), a.shape[1])


def _crossing(samples, li, j):
    """Fraction between sample j and j+1 where the first field that changes sign crosses zero."""
    t = np.full(len(li), 0.5)
    done = np.zeros(len(li), bool)
    for f in samples:
        fa = f[li, j].astype(np.float64)
        fb = f[li, j + 1].astype(np.float64)
        flips = ((fa > 0) != (fb > 0)) & ~done
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = fa / (fa - fb)
        t = np.where(flips & np.isfinite(tt), np.clip(tt, 0, 1), t)
        done |= flips
    return t


@dataclass
class _Geometry:
    """What depends only on a layer's region (shared by the identical layers of a flat base)."""

    mask: np.ndarray
    dist_px: np.ndarray
    labels: np.ndarray
    walls: list  # per wall index: list of (loop px (N,2), label)
    bbox: tuple
    area_mm2: float
    gap_lines: list = field(default_factory=list)  # (open polyline px (N,2), label, flow): roads along thin parts


def region_geometry(raster: L.Raster, z_mid_mm: float, n_walls: int, w_px: float, max_dev_px: float,
                    min_seg_px: float, gap_fill: bool = True) -> _Geometry:
    mask = raster.height_mm >= z_mid_mm
    dist = L.inside_distance_px(mask)
    n_labels, labels = cv2.connectedComponents(mask.view(np.uint8), connectivity=8)
    walls = []
    for k in range(n_walls):
        level = (k + 0.5) * w_px
        # The outer wall forms the printed surface: its edge is searched thoroughly. An inner wall's
        # is searched along its normal within a pixel only: on the detailed reliefs that leaves
        # < 0.1 % more top skin unfilled than the thorough search, at a small share of its cost.
        loops = L.iso_contours_px(dist, level, max_dev_px=max_dev_px, min_seg_px=min_seg_px,
                                  surface=(raster, z_mid_mm), thorough=k == 0,
                                  merge_dev_px=(OUTER_MERGE if k == 0 else INNER_MERGE) * max_dev_px)
        walls.append(list(zip(loops, _labels_of_loops(labels, dist, loops))))
    ys, xs = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    bbox = (float(xs[0]) - 1, float(ys[0]) - 1, float(xs[-1]) + 1, float(ys[-1]) + 1) if len(xs) else None
    area = float(np.count_nonzero(mask)) * raster.res_mm ** 2
    gap_lines = []
    if gap_fill and n_walls:
        gap = _gaps(mask, dist, n_walls, w_px)
        drawn = _gaps_drawn(mask, dist, walls, n_walls, w_px)
        if drawn is not None:
            # Only what is at least three pixels across: one-pixel slivers along a wall are rounding.
            drawn = cv2.morphologyEx(drawn.view(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).view(bool)
            gap = drawn if gap is None else gap | drawn
        if gap is not None:
            lines = _gap_polylines(gap, raster, z_mid_mm, w_px, max_dev_px)
            labs = _labels_of_loops(labels, dist, [ln for ln, _ in lines])
            gap_lines = [(ln, lab, flow) for (ln, flow), lab in zip(lines, labs)]
    return _Geometry(mask, dist, labels, walls, bbox, area, gap_lines)


# A pixel further than this share of half a road from every wall's centre line counts as uncovered
# (a centre line drawn on whole pixels is up to half a pixel off, so the full half width would
# count some uncovered pixels as covered).
GAP_REACH = 0.8
# Parts of the fill area narrower than this many road widths get skeleton roads too: fill runs
# across them would be shorter than SKIN_MIN and dropped, leaving a sliver between the inner walls.
THIN_FILL = 1.0


def _gaps_drawn(mask, dist, walls, n_walls, w_px):
    """Parts of the region outside the fill area (or in slivers of it too thin for fill runs) that
    the walls' roads, as they will be printed, do not reach: the analytic ``_gaps`` reasons on the pixel distance field, which misplaces the
    edge of pits and features a few pixels across, around which the walls (placed on the exact
    edge) then leave rings and strips uncovered."""
    inner = dist > n_walls * w_px
    gap = mask & ~inner
    if THIN_FILL > 0 and inner.any():
        # Parts of the fill area too narrow for a fill run of the shortest kept length at any angle.
        r = max(1, int(round(0.5 * THIN_FILL * w_px)))
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        wide = cv2.morphologyEx(inner.view(np.uint8), cv2.MORPH_OPEN, disc).view(bool)
        gap |= inner & ~wide
    if not gap.any():
        return None
    loops = [lp for group in walls for lp, _ in group]
    if loops:
        lines = np.zeros(mask.shape, np.uint8)
        q = [np.rint(lp * 16).astype(np.int32) for lp in loops]
        cv2.polylines(lines, q, True, 1, 1, cv2.LINE_8, 4)
        # Every pixel centre within the reach of a line pixel: a dilation by that disc.
        radius = GAP_REACH * 0.5 * w_px
        r = int(math.floor(radius))
        yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
        disc = (np.hypot(xx, yy) <= radius).astype(np.uint8)
        gap &= ~cv2.dilate(lines, disc).view(bool)
    return gap if gap.any() else None


def _gaps(mask, dist, n_walls, w_px):
    """Parts of the region that no wall road reaches and that lie outside the fill area: features
    thinner than a road, and strips between walls where the region is too thin for the next wall.
    Wall k's road covers the pixels within half a road of its level set (k + ½)·w, i.e. within half
    a road of {dist >= (k + ½)·w}, and less than (k + 1)·w deep. Returns a bool mask or None."""
    gap = mask & (dist < n_walls * w_px)
    if not gap.any():
        return None
    # Every pixel centre within half a road (and half a pixel) of the core: a disc of whole pixels
    # (radius round(w/2)) would leave one-pixel slivers along every wall.
    r = int(math.floor(0.5 * w_px + 0.5))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    kernel = (np.hypot(xx, yy) <= 0.5 * w_px + 0.5).astype(np.uint8)
    for k in range(n_walls):
        core = dist >= (k + 0.5) * w_px
        if not core.any():
            break
        covered = cv2.dilate(core.view(np.uint8), kernel).view(bool)
        gap &= ~(covered & (dist < (k + 1) * w_px + 0.5))
    return gap if gap.any() else None


def _gap_polylines(gap: np.ndarray, raster: L.Raster, z_mid_mm: float, w_px: float,
                   max_dev_px: float) -> list[np.ndarray]:
    """Roads along the middle (medial axis) of the thin parts: one road down the centre of a strip
    narrower than a road covers it with the least spill on either side, where scan lines across
    it would leave dabs with holes between them.

    Each part is thinned to a one-pixel skeleton, traced into open polylines (each skeleton pixel
    once), each vertex moved to the middle between the cross-section's edges on either side
    (sub-pixel, where both edges are within reach; a strip between walls keeps the skeleton's
    position), then simplified within ``max_dev_px``. Specks too small for a road to be worth its
    spill are left out; a part whose skeleton is shorter than a road is one dab at its middle, and
    spurs shorter than half a road (covered by their neighbours' round ends) are dropped.
    """
    min_area_px = GAP_MIN_AREA * math.pi * (0.5 * w_px) ** 2
    n, lab = cv2.connectedComponents(gap.view(np.uint8), connectivity=8)
    skel = np.zeros((gap.shape[0] + 2, gap.shape[1] + 2), np.uint8)
    sy, sx = _thin_parts(gap, lab, n, min_area_px)
    skel[sy + 1, sx + 1] = 255
    parts = _trace_skeleton(skel)
    if not parts:
        return []
    offset = np.array([-1.0, -1.0])
    sizes = np.fromiter((len(p) for p in parts), np.intp, len(parts))
    allp = np.concatenate(parts) + offset
    starts = np.cumsum(sizes) - sizes
    step = np.zeros(len(allp))
    step[1:] = np.hypot(*np.diff(allp, axis=0).T)
    step[starts] = 0.0
    length = np.add.reduceat(step, starts)
    comp = lab[allp[starts, 1].astype(np.intp), allp[starts, 0].astype(np.intp)]
    total = np.bincount(comp, length, minlength=n)
    dab = total[comp] < GAP_DAB * w_px
    lines = [allp[a:a + k] for a, k, keep in zip(starts.tolist(), sizes.tolist(),
                                                 ((~dab) & (length >= 0.5 * w_px)).tolist()) if keep]
    # A part whose skeleton is shorter than a road: one dab at the skeleton point nearest its middle.
    dab_pts = np.repeat(dab, sizes)
    if dab_pts.any():
        pc = np.repeat(comp, sizes)[dab_pts]
        q = allp[dab_pts]
        cnt = np.bincount(pc, minlength=n)
        mean = np.stack([np.bincount(pc, q[:, 0], n), np.bincount(pc, q[:, 1], n)], axis=1) / np.maximum(cnt, 1)[:, None]
        d = np.hypot(*(q - mean[pc]).T)
        order = np.lexsort((d, pc))
        firsts = order[np.concatenate([[True], np.diff(pc[order]) != 0])]
        for c in q[firsts]:
            lines.append(np.array([c - (0.25, 0), c + (0.25, 0)]))
    if not lines:
        return []
    lines, widths = _centre_between_edges(lines, raster, z_mid_mm, 0.5 * w_px + 1.5)
    out = []
    for line, width in zip(lines, widths):
        if len(line) > 2:
            line = cv2.approxPolyDP(line.reshape(-1, 1, 2).astype(np.float32), max_dev_px, False).reshape(-1, 2)
        # A road down a strip narrower than a road gets the strip's width of material (no less than
        # GAP_FLOW_MIN of a road): full flow there would spill the surplus beside the strip.
        flow = 1.0 if not math.isfinite(width) else min(1.0, max(GAP_FLOW_MIN, width / w_px))
        out.append((line.astype(np.float32), flow))
    return out


ATLAS_WIDTH_PX = 1024


def _thin_parts(gap: np.ndarray, lab: np.ndarray, n: int, min_area_px: float):
    """The one-pixel skeletons of the parts of ``gap`` (labelled ``lab``, ``n`` labels) of at least
    ``min_area_px`` pixels: (rows, cols) of their pixels.

    OpenCV's thinning costs the whole image on every pass, and the parts are small and sparse, so
    they are thinned together in an atlas: each part's bounding box (with a blank border, so parts
    never touch) placed on shelves, tallest first. A part's skeleton depends only on its own pixels,
    so this is the same as thinning each part alone."""
    ys, xs = _nonzero_2d(gap)
    part = lab[ys, xs]
    area = np.bincount(part, minlength=n)
    keep = area >= min_area_px
    keep[0] = False
    sel = keep[part]
    if not sel.any():
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    ys, xs, part = ys[sel], xs[sel], part[sel]
    order = np.argsort(part, kind="stable")
    ys, xs, part = ys[order], xs[order], part[order]
    firsts = np.flatnonzero(np.concatenate([[True], part[1:] != part[:-1]]))
    ids = part[firsts]
    x0, x1 = np.minimum.reduceat(xs, firsts), np.maximum.reduceat(xs, firsts)
    y0, y1 = np.minimum.reduceat(ys, firsts), np.maximum.reduceat(ys, firsts)
    bw, bh = x1 - x0 + 3, y1 - y0 + 3  # boxes with a one-pixel blank border all round
    tall = np.argsort(-bh, kind="stable")
    start = np.cumsum(bw[tall]) - bw[tall]
    shelf = start // ATLAS_WIDTH_PX
    ox = np.empty(len(ids), np.intp)
    ox[tall] = start - shelf * ATLAS_WIDTH_PX
    heights = np.maximum.reduceat(bh[tall], np.flatnonzero(np.concatenate([[True], np.diff(shelf) != 0])))
    shelf_y = np.concatenate([[0], np.cumsum(heights)])
    shelf_index = np.cumsum(np.concatenate([[0], np.diff(shelf) != 0]))
    oy = np.empty(len(ids), np.intp)
    oy[tall] = shelf_y[shelf_index]
    slot = np.zeros(n, np.intp)
    slot[ids] = np.arange(len(ids))
    k = slot[part]
    ay, ax = ys - y0[k] + 1 + oy[k], xs - x0[k] + 1 + ox[k]
    atlas = np.zeros((int(shelf_y[-1]), int(ATLAS_WIDTH_PX + bw.max())), np.uint8)
    atlas[ay, ax] = 255
    owner = np.zeros(atlas.shape, np.int32)
    owner[ay, ax] = k + 1
    ty, tx = _nonzero_2d(cv2.ximgproc.thinning(atlas))
    k = owner[ty, tx] - 1
    return ty - 1 - oy[k] + y0[k], tx - 1 - ox[k] + x0[k]


def _trace_skeleton(skel: np.ndarray) -> list[np.ndarray]:
    """Open polylines through a one-pixel skeleton, every pixel in exactly one of them.

    The contours of a one-pixel-wide shape run along each branch and back; keeping each pixel's first
    visit and cutting where consecutive kept pixels are not neighbours leaves each branch once. A
    contour that starts mid-branch leaves that branch in two pieces, rejoined here."""
    contours, _ = cv2.findContours(skel, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return []
    sizes = np.fromiter((len(c) for c in contours), np.intp, len(contours))
    pts = np.concatenate(contours).reshape(-1, 2).astype(np.intp)
    which = np.repeat(np.arange(len(contours)), sizes)
    ids = pts[:, 1] * skel.shape[1] + pts[:, 0]
    _, first = np.unique(ids, return_index=True)
    kept = np.zeros(len(pts), bool)
    kept[first] = True
    p = pts[kept]
    c = which[kept]
    jump = np.abs(np.diff(p, axis=0)).max(axis=1) > 1
    cut = np.flatnonzero(jump | (np.diff(c) != 0)) + 1
    pieces = L.split_sizes(p, np.diff(np.concatenate([[0], cut, [len(p)]])))
    owner = c[np.concatenate([[0], cut])]
    out = []
    j = 0
    while j < len(pieces):
        k = j
        while k + 1 < len(pieces) and owner[k + 1] == owner[j]:
            k += 1
        group = pieces[j:k + 1]
        if len(group) > 1 and np.abs(group[-1][0] - group[0][0]).max() <= 1:
            group = [np.concatenate([group[-1][::-1], group[0]])] + group[1:-1]
        out += [g.astype(np.float64) for g in group]
        j = k + 1
    return out


def _centre_between_edges(lines: list[np.ndarray], raster: L.Raster, z_mid_mm: float, reach_px: float,
                          steps: int = 8) -> list[np.ndarray]:
    """Move each vertex across its polyline to midway between the cross-section's edges, where both
    lie within ``reach_px`` (a thin feature); elsewhere (next to a wall) it stays put."""
    sizes = np.fromiter((len(ln) for ln in lines), np.intp, len(lines))
    p = np.concatenate(lines)
    first = np.cumsum(sizes) - sizes
    loop = np.repeat(np.arange(len(lines)), sizes)
    idx = np.arange(len(p))
    prev_i = np.maximum(idx - 1, first[loop])
    next_i = np.minimum(idx + 1, first[loop] + sizes[loop] - 1)
    t = p[next_i] - p[prev_i]
    tl = np.hypot(*t.T)
    ok = tl > 1e-9
    normal = np.where(ok[:, None], np.stack([-t[:, 1], t[:, 0]], axis=1) / np.maximum(tl, 1e-9)[:, None], 0.0)
    s = np.linspace(0.0, reach_px, steps)
    edges = []
    for sign in (1.0, -1.0):
        px = p[:, 0:1] + sign * normal[:, 0:1] * s[None, :]
        py = p[:, 1:2] + sign * normal[:, 1:2] * s[None, :]
        f = raster.level_field_mm(z_mid_mm, px, py)
        inside = f >= 0
        change = inside[:, :-1] & ~inside[:, 1:]
        has = change.any(axis=1) & inside[:, 0]
        j = np.argmax(change, axis=1)
        rows = np.arange(len(p))
        fa = f[rows, j].astype(np.float64)
        fb = f[rows, j + 1].astype(np.float64)
        frac = np.where(fa - fb > 1e-12, fa / np.maximum(fa - fb, 1e-12), 0.5)
        edges.append((has, s[j] + frac * (s[1] - s[0])))
    (h1, a), (h2, b) = edges
    both = h1 & h2 & ok
    shift = np.where(both, np.clip(0.5 * (a - b), -1.0, 1.0), 0.0)
    q = p + normal * shift[:, None]
    # Each line's width across: the median over its vertices that see both edges (NaN if under half do).
    across = np.where(both, a + b, np.inf)
    seen = np.bincount(loop, both, minlength=len(lines)).astype(np.intp)
    order = np.lexsort((across, loop))  # each line's widths ascending, the unseen (inf) last
    ranked = across[order]
    lo = first + (seen - 1) // 2
    hi = first + seen // 2
    median = 0.5 * (ranked[np.minimum(lo, len(p) - 1)] + ranked[np.minimum(hi, len(p) - 1)])
    widths = np.where((seen > 0) & (2 * seen >= sizes), median, np.nan).tolist()
    return L.split_sizes(q, sizes), widths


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


def fill_runs(geom: _Geometry, skin_field: np.ndarray | None, *, all_skin: bool, n_walls: int, w_px: float,
              infill_spacing_px: float, angle_rad: float, step_px: float):
    """Skin runs (spacing one line width) and infill runs (spacing width / density) of one layer.

    Returns two tuples (a, b, label) of run ends in px, in boustrophedon order. ``skin_field`` =
    (height_mm image, z_above_mm): where the height reaches the mid-height of the layer N above, the
    layer is covered within N layers, so infill, elsewhere skin; None: all of this layer is covered;
    ``all_skin`` for solid bottom/top layers.
    """
    empty = (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.intp))
    if geom.bbox is None:
        return empty, empty
    inner = (geom.dist_px, 1, -n_walls * w_px)
    d = np.array([math.cos(angle_rad), math.sin(angle_rad)])
    n = np.array([-d[1], d[0]])

    def runs(fields, ok, spacing, min_len_px):
        a, b, line, mid = _scan_runs(fields, ok, d, n, spacing, step_px, geom.bbox, 0.5 * spacing)
        keep = np.hypot(*(b - a).T) >= min_len_px
        a, b, line, mid = a[keep], b[keep], line[keep], mid[keep]
        xi = np.clip(np.rint(mid[:, 0]).astype(np.intp), 0, geom.labels.shape[1] - 1)
        yi = np.clip(np.rint(mid[:, 1]).astype(np.intp), 0, geom.labels.shape[0] - 1)
        lab = geom.labels[yi, xi]
        # Boustrophedon: every other scan line runs backwards, its runs in reverse order.
        odd = (line % 2) == 1
        a2 = np.where(odd[:, None], b, a)
        b2 = np.where(odd[:, None], a, b)
        idx = np.arange(len(line))
        order = np.lexsort((np.where(odd, -idx, idx), line))
        return a2[order], b2[order], lab[order]

    skin_min, fill_min = SKIN_MIN * w_px, w_px
    if all_skin:
        skin, fill = runs([inner], lambda s: s[0] > 0, w_px, skin_min), empty
    elif skin_field is None:
        skin, fill = empty, runs([inner], lambda s: s[0] > 0, infill_spacing_px, fill_min)
    else:
        height, z_above = skin_field
        skin = runs([inner, (height, -1, -z_above)], lambda s: (s[0] > 0) & (s[1] > 0), w_px, skin_min)
        fill = runs([inner, (height, 1, -z_above)], lambda s: (s[0] > 0) & (s[1] >= 0), infill_spacing_px, fill_min)
    return skin, fill


def order_layer(geom: _Geometry, skin, fill, start_px: np.ndarray):
    """Order one layer's work island by island (nearest island next): inner walls, outer wall, skin,
    infill; loops start at the vertex nearest the nozzle, line groups are run from their nearer end.

    Returns (points px (M, 2), starts (P+1,), kind (P,), flow (P,): share of a full road's material)
    and the final nozzle position."""
    by_island: dict[int, list] = {}
    for k in range(len(geom.walls) - 1, -1, -1):
        kind = WALL_OUTER if k == 0 else WALL_INNER
        for loop, lab in geom.walls[k]:
            by_island.setdefault(lab, [[], [], [], []])[0].append((kind, loop))
    for line, lab, flow in geom.gap_lines:
        by_island.setdefault(lab, [[], [], [], []])[3].append((line, flow))
    for slot, (kind, (a, b, lab)) in ((1, (SKIN, skin)), (2, (FILL, fill))):
        if len(lab) == 0:
            continue
        order = np.argsort(lab, kind="stable")
        ls = lab[order]
        cuts = np.flatnonzero(np.diff(ls)) + 1
        for sel in L.split_sizes(order, np.diff(np.concatenate([[0], cuts, [len(order)]]))):
            by_island.setdefault(int(lab[sel[0]]), [[], [], [], []])[slot].append((kind, a[sel], b[sel]))
    islands = list(by_island.values())
    anchors = np.array([(loops[0][1].mean(axis=0) if loops else sk[0][1][0] if sk else fi[0][1][0] if fi
                         else gl[0][0][0]) for loops, sk, fi, gl in islands], np.float64).reshape(-1, 2)
    pos = np.asarray(start_px, np.float64)
    done = np.zeros(len(islands), bool)
    chunks, sizes, kinds, flows = [], [], [], []
    for _ in range(len(islands)):
        dd = np.hypot(*(anchors - pos).T)
        dd[done] = np.inf
        i = int(np.argmin(dd))
        done[i] = True
        loops, sk, fi, gl = islands[i]
        pos = _emit_loops(loops, pos, chunks, sizes, kinds)
        pos = _emit_lines(gl, pos, chunks, sizes, kinds, flows)
        for group in (sk, fi):
            for kind, a, b in group:
                if np.hypot(*(b[-1] - pos)) < np.hypot(*(a[0] - pos)):
                    a, b = b[::-1], a[::-1]
                chunks.append(np.stack([a, b], axis=1).reshape(-1, 2))
                sizes.append(np.full(len(a), 2))
                kinds.append(np.full(len(a), KINDS.index(kind)))
                pos = b[-1]
    if not chunks:
        return (np.zeros((0, 2)), np.zeros(1, np.intp), np.zeros(0, np.int8), np.ones(0)), pos
    first_path = np.cumsum([0] + [len(k) for k in kinds])  # each chunk's first path
    sizes = np.concatenate(sizes)
    starts = np.concatenate([[0], np.cumsum(sizes)])
    flow = np.ones(len(sizes))
    for c, f in flows:
        flow[first_path[c]] = f
    return (np.concatenate(chunks), starts, np.concatenate(kinds).astype(np.int8), flow), pos


GREEDY_MAX = 48  # up to this many items in a group are ordered nearest-next; more go in bands
BAND_PX = 24.0  # serpentine band height (about 2 mm on the usual raster)


def _tour(anchors: np.ndarray, pos: np.ndarray, band_px: float) -> np.ndarray:
    """An order to visit ``anchors`` (M, 2) from ``pos``: nearest-next for a few (quadratic), else a
    serpentine over bands ``band_px`` tall (rows alternately left to right and back), which keeps
    travel short at n log n cost when a layer has thousands of small pieces."""
    m = len(anchors)
    if m == 1:
        return np.zeros(1, np.intp)
    if m <= GREEDY_MAX:
        done = np.zeros(m, bool)
        order = np.empty(m, np.intp)
        p = np.asarray(pos, np.float64)
        for k in range(m):
            dd = np.hypot(*(anchors - p).T)
            dd[done] = np.inf
            i = int(np.argmin(dd))
            done[i] = True
            order[k] = i
            p = anchors[i]
        return order
    band = np.floor((anchors[:, 1] - anchors[:, 1].min()) / band_px).astype(np.intp)
    x = np.where(band % 2 == 0, anchors[:, 0], -anchors[:, 0])
    order = np.lexsort((x, band))
    # Start from the end nearer the nozzle.
    if np.hypot(*(anchors[order[-1]] - pos)) < np.hypot(*(anchors[order[0]] - pos)):
        order = order[::-1]
    return order


def _emit_loops(loops, pos, chunks, sizes, kinds):
    """Loops in nearest-next order (see ``_tour``), inner walls before the outer wall, each from its
    vertex nearest the nozzle."""
    for kind in (WALL_INNER, WALL_OUTER):
        group = [lp for k, lp in loops if k == kind]
        if not group:
            continue
        kind_i = KINDS.index(kind)
        # Most islands have one loop of a kind: its tour needs no centres.
        tour = [0] if len(group) == 1 else _tour(np.array([lp.mean(axis=0) for lp in group]), pos, BAND_PX)
        for i in tour:
            lp = group[i].astype(np.float64)
            j = int(np.argmin(np.hypot(*(lp - pos).T)))
            lp = np.concatenate([lp[j:], lp[:j + 1]])
            chunks.append(lp)
            sizes.append([len(lp)])
            kinds.append([kind_i])
            pos = lp[-1]
    return pos


def _emit_lines(lines, pos, chunks, sizes, kinds, flows):
    """Open polylines (gap fill, with their flow) in nearest-next order (see ``_tour``), each from
    its nearer end (one path per chunk); ``flows`` gets (chunk index, flow) for those under a full
    road."""
    if not lines:
        return pos
    heads = np.array([ln[0] for ln, _ in lines], np.float64)
    tails = np.array([ln[-1] for ln, _ in lines], np.float64)
    skin = KINDS.index(SKIN)
    px, py = float(pos[0]), float(pos[1])
    for i in _tour(0.5 * (heads + tails), pos, BAND_PX).tolist():
        hx, hy = heads[i]
        tx, ty = tails[i]
        ln, flow = lines[i]
        ln = ln.astype(np.float64)
        if (tx - px) ** 2 + (ty - py) ** 2 < (hx - px) ** 2 + (hy - py) ** 2:
            ln = ln[::-1]
        chunks.append(ln)
        sizes.append([len(ln)])
        kinds.append([skin])
        if flow < 1.0:
            flows.append((len(kinds) - 1, flow))
        px, py = ln[-1]
    return np.array([px, py])


def mark_retractions(points: np.ndarray, starts: np.ndarray, mask: np.ndarray, start_px, res_mm: float,
                     min_travel_mm: float, comb_max_mm: float) -> np.ndarray:
    """Which travels retract: those at least ``min_travel_mm`` long that cross open space (leave the
    layer's region) or are longer than ``comb_max_mm`` (a travel within the part is left unretracted
    up to that length, as Cura's combing does)."""
    if len(starts) < 2:
        return np.zeros(0, bool)
    first = points[starts[:-1]]
    last = points[starts[1:] - 1]
    prev = np.vstack([np.asarray(start_px, np.float64)[None, :], last[:-1]])
    vec = first - prev
    length_px = np.hypot(*vec.T)
    length_mm = length_px * res_mm
    candidates = np.nonzero(length_mm >= min_travel_mm)[0]
    retract = length_mm > comb_max_mm
    check = candidates[~retract[candidates]]
    if len(check):
        n = np.ceil(length_px[check]).astype(np.intp) + 1
        which = np.repeat(np.arange(len(check)), n)
        offs = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        t = offs / np.repeat(np.maximum(n - 1, 1), n)
        pts = prev[check][which] + vec[check][which] * t[:, None]
        xi = np.clip(np.rint(pts[:, 0]).astype(np.intp), 0, mask.shape[1] - 1)
        yi = np.clip(np.rint(pts[:, 1]).astype(np.intp), 0, mask.shape[0] - 1)
        outside = ~mask[yi, xi]
        crosses = np.bincount(which, weights=outside, minlength=len(check)) > 0
        retract[check[crosses]] = True
    return retract


def skirt_loops(first_layer_pts_mm: np.ndarray, settings: SliceSettings, width_mm: float) -> list[np.ndarray]:
    """Skirt: loops around the first layer's convex hull at the skirt distance, as many as it takes to
    prime ``skirt_min_length_mm`` of line. Brim: loops hugging the outline outward."""
    if len(first_layer_pts_mm) < 3 or settings.adhesion == "none":
        return []
    hull = cv2.convexHull(first_layer_pts_mm.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    if settings.adhesion == "brim":
        offsets = [width_mm * (k + 0.5) for k in range(max(1, int(settings.brim_width_mm / width_mm)))]
    else:
        offsets = []
        total = 0.0
        k = 0
        while not offsets or total < settings.skirt_min_length_mm and k < 20:
            off = settings.skirt_distance_mm + width_mm * (k + 0.5)
            offsets.append(off)
            total += _perimeter(hull) + 2 * math.pi * off
            k += 1
    loops = []
    ang = np.linspace(0, 2 * math.pi, 33)[:-1]
    circle = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    for off in sorted(offsets, reverse=True):  # outermost first, ending next to the part
        pts = (hull[:, None, :] + off * circle[None, :, :]).reshape(-1, 2)
        loop = cv2.convexHull(pts.astype(np.float32)).reshape(-1, 2).astype(np.float64)
        loops.append(np.vstack([loop, loop[:1]]))
    return loops


def _perimeter(poly):
    return float(np.hypot(*(np.roll(poly, -1, axis=0) - poly).T).sum())
