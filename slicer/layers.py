"""Layers straight from the heightfield: each layer's region, its distance field and its contours.

A relief on a flat base is a heightfield, so the cross-section at height z is simply the set of
points whose surface height reaches z. We sample the solid's bilinear surface (frame and holes
included) once on a fine pixel grid; a layer's region is then one comparison, its inside distance
field one Euclidean distance transform, and a wall is an iso-line of that field. Iso-lines are traced
by OpenCV and each traced point is moved onto the continuous field's level set (a Newton step along
the gradient, sub-pixel), then simplified with a maximum deviation and a minimum segment length.

Pixel grid ("px"): pixel (I, J) of a padded raster has its centre at
x = (J - 0.5)·res_mm, y = depth_mm - (I - 0.5)·res_mm; row 0/col 0 and the last row/col are a
border of "outside" pixels so every contour closes and the distance field sees the footprint edge.
Pixels tile the footprint exactly: the footprint [0, width] spans columns 1..n.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from fab.solid import Solid

OUTSIDE = np.float32(-1e9)  # the height of "no material" (outside the footprint, in a hole)
MERGE_DEV = 2.0


@dataclass(frozen=True)
class Raster:
    height_mm: np.ndarray  # float32 (rows+2, cols+2): surface height at pixel centres, OUTSIDE off the solid
    res_mm: float
    width_mm: float
    depth_mm: float
    surface_mm: np.ndarray | None = None  # the bilinear surface alone (no frame, no holes), edges replicated
    frame: object = None
    holes: tuple = ()
    cut_mm: np.ndarray | None = None  # a cut-out's signed distance to the cut (mm, + on material), like surface_mm

    def level_field_mm(self, z_mm: float, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """A continuous field whose zero level is the edge of the cross-section at ``z_mm`` (positive
        inside), at pixel coordinates: the surface minus z, raised by the frame, cut by the footprint's
        edges and holes, each exact (the footprint and frame analytically), so edges can be placed
        to a fraction of a pixel wherever they come from. 2-D coordinates are rays: each row's
        samples lie on a straight line, so its first and last sample bound it."""
        g = sample(self.surface_mm, px, py) - np.float32(z_mm)
        if self.cut_mm is not None:  # a cut-out: its edge everywhere (a distance, like the others)
            g = np.minimum(g, sample(self.cut_mm, px, py))
        if np.ndim(px) == 2 and np.shape(px)[1] > 1 and not self.holes:
            # Each row is a ray (samples along a straight line). Rays far from the footprint's edge
            # see the surface alone: the edge terms are worked out only for rays where they can
            # change a value (the surface is never more than its maximum above z).
            px_lo, px_hi = np.minimum(px[:, 0], px[:, -1]), np.maximum(px[:, 0], px[:, -1])
            py_lo, py_hi = np.minimum(py[:, 0], py[:, -1]), np.maximum(py[:, 0], py[:, -1])
            edge_lo = self._edge_mm(px_lo, px_hi, py_lo, py_hi)
            lo, hi = self._surface_range_mm
            near = edge_lo <= hi - z_mm
            if self.frame is not None and self.frame.width_mm > 0:
                near |= self.frame.width_mm - edge_lo >= lo - z_mm
            rows = np.flatnonzero(near)
            g = g.astype(np.result_type(g, px), copy=False)
            if len(rows):
                g[rows] = self._cut_mm(g[rows], z_mm, px[rows], py[rows])
            return g
        return self._cut_mm(g, z_mm, px, py)

    @functools.cached_property
    def _surface_range_mm(self):
        return float(self.surface_mm.min()), float(self.surface_mm.max())

    def _edge_mm(self, px_lo, px_hi, py_lo, py_hi):
        """The least distance to the footprint's outline over boxes of pixel coordinates."""
        x_lo, x_hi = (px_lo - 0.5) * self.res_mm, (px_hi - 0.5) * self.res_mm
        y_lo, y_hi = self.depth_mm - (py_hi - 0.5) * self.res_mm, self.depth_mm - (py_lo - 0.5) * self.res_mm
        return np.minimum(np.minimum(x_lo, self.width_mm - x_hi), np.minimum(y_lo, self.depth_mm - y_hi))

    def _cut_mm(self, g, z_mm, px, py):
        x = (px - 0.5) * self.res_mm
        y = self.depth_mm - (py - 0.5) * self.res_mm
        edge = np.minimum(np.minimum(x, self.width_mm - x), np.minimum(y, self.depth_mm - y))
        if self.frame is not None and self.frame.width_mm > 0:
            g = np.maximum(g, np.minimum(self.frame.width_mm - edge, self.frame.top_mm - z_mm))
        fp = edge
        for hole in self.holes:
            fp = np.minimum(fp, np.hypot(x - hole.center_x_mm, y - hole.center_y_mm) - hole.radius_mm)
        return np.minimum(g, fp)

    def px_to_mm(self, pts_px: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates (x=col, y=row) → (N, 2) object millimetres."""
        out = np.empty(pts_px.shape, np.float64)
        out[..., 0] = (pts_px[..., 0] - 0.5) * self.res_mm
        out[..., 1] = self.depth_mm - (pts_px[..., 1] - 0.5) * self.res_mm
        return out

    def mm_to_px(self, pts_mm: np.ndarray) -> np.ndarray:
        out = np.empty(pts_mm.shape, np.float64)
        out[..., 0] = pts_mm[..., 0] / self.res_mm + 0.5
        out[..., 1] = (self.depth_mm - pts_mm[..., 1]) / self.res_mm + 0.5
        return out


def sample(image: np.ndarray, px: np.ndarray, py: np.ndarray, border=cv2.BORDER_REPLICATE, value=0.0) -> np.ndarray:
    """Bilinear samples of ``image`` at pixel coordinates of any shape (OpenCV's remap takes maps
    under 32767 rows and columns: a 2-D map narrower than that is sampled in bands of rows, in place;
    anything else is folded into rows of 4096)."""
    shape = np.shape(px)
    px = np.asarray(px, np.float32)
    py = np.asarray(py, np.float32)
    if px.ndim == 2 and 0 < shape[1] < _REMAP_MAX and px.flags.c_contiguous and py.flags.c_contiguous:
        fx2, fy2 = px, py
    else:
        n = int(np.prod(shape))
        width = 4096
        rows = -(-n // width) if n else 0
        fx = np.zeros(rows * width, np.float32)
        fy = np.zeros(rows * width, np.float32)
        fx[:n] = np.ravel(px)
        fy[:n] = np.ravel(py)
        fx2, fy2 = fx.reshape(rows, width), fy.reshape(rows, width)
    out2 = np.empty(fx2.shape, np.float32)
    step = _REMAP_MAX - 1  # rows per call
    for r0 in range(0, fx2.shape[0], step):
        out2[r0:r0 + step] = cv2.remap(image, fx2[r0:r0 + step], fy2[r0:r0 + step], cv2.INTER_LINEAR,
                                       borderMode=border, borderValue=value)
    return out2.reshape(-1)[:int(np.prod(shape))].reshape(shape)


_REMAP_MAX = 32767


def split_sizes(a: np.ndarray, sizes) -> list[np.ndarray]:
    """``a`` cut into consecutive pieces of ``sizes`` rows (views), as ``np.split`` at the running
    sums but without its per-piece overhead (thousands of loops a layer)."""
    ends = np.cumsum(sizes).tolist()
    return [a[e - n:e] for e, n in zip(ends, np.asarray(sizes).tolist())]


def nonzero_2d(a: np.ndarray):
    """``np.nonzero`` of a 2-D array (rows, cols in row-major order), several times faster."""
    return np.divmod(np.flatnonzero(a), a.shape[1])


def raster_resolution_mm(solid: Solid, target_mm: float = 0.1) -> float:
    """The finest whole fraction of the node pitch that is still at least ``target_mm`` coarse.

    Nodes fall on pixel corners' lattice so the bilinear surface is sampled evenly; a pitch finer than
    the target is used as it is.
    """
    k = max(1, math.ceil(solid.pitch_mm / target_mm - 1e-9))
    return solid.pitch_mm / k


def bilinear_mm(solid: Solid, x_mm: np.ndarray, y_mm: np.ndarray, grid: np.ndarray | None = None) -> np.ndarray:
    """The solid's surface height (frame and holes ignored; or another node ``grid``, e.g. the
    cut) at object coordinates, exact bilinear."""
    c = np.clip(np.asarray(x_mm, np.float64) / solid.pitch_mm, 0, solid.cols - 1)
    r = np.clip((solid.rows - 1) - np.asarray(y_mm, np.float64) / solid.pitch_mm, 0, solid.rows - 1)
    c0 = np.minimum(np.floor(c).astype(np.intp), solid.cols - 2)
    r0 = np.minimum(np.floor(r).astype(np.intp), solid.rows - 2)
    tc, tr = c - c0, r - r0
    t = solid.top_mm if grid is None else grid
    return ((t[r0, c0] * (1 - tc) + t[r0, c0 + 1] * tc) * (1 - tr)
            + (t[r0 + 1, c0] * (1 - tc) + t[r0 + 1, c0 + 1] * tc) * tr)


def surface_mm(solid: Solid, x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
    """The solid's top at object coordinates: bilinear surface, raised frame, OUTSIDE off the footprint
    and in holes. This is the definition every layer and every test compares against."""
    x = np.asarray(x_mm, np.float64)
    y = np.asarray(y_mm, np.float64)
    h = bilinear_mm(solid, x, y)
    if solid.frame is not None and solid.frame.width_mm > 0:
        edge = np.minimum(np.minimum(x, solid.width_mm - x), np.minimum(y, solid.depth_mm - y))
        h = np.where(edge < solid.frame.width_mm, np.maximum(h, solid.frame.top_mm), h)
    off = (x < 0) | (x > solid.width_mm) | (y < 0) | (y > solid.depth_mm)
    if solid.cut_mm is not None:
        off |= bilinear_mm(solid, x, y, solid.cut_mm) < 0
    for hole in solid.holes:
        off |= (x - hole.center_x_mm) ** 2 + (y - hole.center_y_mm) ** 2 < hole.radius_mm ** 2
    return np.where(off, OUTSIDE, h)


def rasterize(solid: Solid, res_mm: float | None = None) -> Raster:
    """Sample the solid's top at the centre of every pixel of a padded raster (once per slice)."""
    res = res_mm or raster_resolution_mm(solid)
    n_cols = max(1, int(round(solid.width_mm / res)))
    n_rows = max(1, int(round(solid.depth_mm / res)))
    x = (np.arange(n_cols) + 0.5) * (solid.width_mm / n_cols)
    y = solid.depth_mm - (np.arange(n_rows) + 0.5) * (solid.depth_mm / n_rows)
    # Separable exact bilinear: interpolate rows, then columns.
    c = x / solid.pitch_mm
    c0 = np.minimum(np.floor(c).astype(np.intp), solid.cols - 2)
    tc = (c - c0)[None, :]
    r = (solid.rows - 1) - y / solid.pitch_mm
    r0 = np.minimum(np.floor(r).astype(np.intp), solid.rows - 2)
    tr = (r - r0)[:, None]
    def separable(grid):
        t = np.asarray(grid, np.float64)
        rows_i = t[r0] * (1 - tr) + t[r0 + 1] * tr
        return (rows_i[:, c0] * (1 - tc) + rows_i[:, c0 + 1] * tc).astype(np.float32)

    bilinear = separable(solid.top_mm)
    h = bilinear
    xx = x[None, :]
    yy = y[:, None]
    if solid.frame is not None and solid.frame.width_mm > 0:
        edge = np.minimum(np.minimum(xx, solid.width_mm - xx), np.minimum(yy, solid.depth_mm - yy))
        h = np.where(edge < solid.frame.width_mm, np.maximum(h, solid.frame.top_mm), h)
    for hole in solid.holes:
        h = np.where((xx - hole.center_x_mm) ** 2 + (yy - hole.center_y_mm) ** 2 < hole.radius_mm ** 2, OUTSIDE, h)
    cut = None
    if solid.cut_mm is not None:  # a cut-out: no material where the cut's field is negative
        cut_px = separable(solid.cut_mm)
        h = np.where(cut_px < 0, OUTSIDE, h)
        cut = np.ascontiguousarray(np.pad(cut_px, 1, mode="edge"))
    padded = np.full((n_rows + 2, n_cols + 2), OUTSIDE, np.float32)
    padded[1:-1, 1:-1] = h
    # C order: OpenCV copies any other layout on every call (the column gather above leaves it in F order).
    surface = np.ascontiguousarray(np.pad(bilinear, 1, mode="edge"))
    return Raster(padded, float(res), solid.width_mm, solid.depth_mm, surface, solid.frame, tuple(solid.holes), cut)


@dataclass(frozen=True)
class LayerPlan:
    z_lo_mm: np.ndarray  # bottom of each layer
    z_hi_mm: np.ndarray  # top of each layer (the nozzle height when printing it)

    @property
    def height_mm(self) -> np.ndarray:
        return self.z_hi_mm - self.z_lo_mm

    @property
    def z_mid_mm(self) -> np.ndarray:
        return 0.5 * (self.z_lo_mm + self.z_hi_mm)

    def __len__(self) -> int:
        return len(self.z_hi_mm)


def plan_layers(top_mm: float, first_mm: float, layer_mm: float, *, base_top_mm: float = 0.0,
                base_layer_mm: float | None = None) -> LayerPlan:
    """Layer boundaries from the bed to the solid's top.

    A layer is printed when its mid-height is at or below the top, so the printed top is within half a
    layer of the relief everywhere. With ``base_layer_mm``, layers wholly below ``base_top_mm`` (the
    flat part every point of the footprint reaches) are that thick instead: variable layer height,
    thick in the flat base, thin in the relief.
    """
    if layer_mm <= 0 or first_mm <= 0:
        raise ValueError("layer heights must be positive")
    bounds = [0.0, first_mm]
    if base_layer_mm:
        # Thick layers up to a boundary that ends within the base, then thin ones.
        while bounds[-1] + base_layer_mm <= base_top_mm + 1e-9:
            bounds.append(bounds[-1] + base_layer_mm)
    while bounds[-1] + 0.5 * layer_mm <= top_mm + 1e-9:
        bounds.append(bounds[-1] + layer_mm)
    if first_mm * 0.5 > top_mm:
        bounds = [0.0, first_mm]
    z = np.round(np.array(bounds), 6)
    return LayerPlan(z[:-1], z[1:])


def inside_distance_px(mask: np.ndarray) -> np.ndarray:
    """Signed-ish distance to the region's edge in pixels: positive inside (distance to the nearest
    outside pixel centre minus half a pixel, so the edge itself is at 0), -0.5 outside."""
    # The 5×5 chamfer is within about 1 % of Euclidean; wall edges are placed exactly afterwards.
    d = cv2.distanceTransform(mask.view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_5)
    d -= 0.5
    return d


def iso_contours_px(field: np.ndarray, level: float, *, max_dev_px: float, min_seg_px: float,
                    min_perimeter_px: float = 0.0, surface: tuple | None = None, thorough: bool = True,
                    merge_dev_px: float | None = None) -> list[np.ndarray]:
    """Closed iso-lines ``field == level`` (field > level inside) as (N, 2) float32 pixel points.

    Traced on the thresholded field, each traced pixel centre is then moved onto the level set of
    the continuous (bilinear) field by one Newton step along the field's gradient, so contours are
    sub-pixel rather than pixel staircases; then simplified (see ``simplify_loops``).

    ``surface`` = (raster, z): ``field`` is a distance from the edge of the cross-section at z, and
    each point is moved so that it lies exactly ``level`` from where ``raster.level_field_mm`` crosses
    zero along the field's gradient: the pixel-centre distance transform knows the edge only to half
    a pixel, the height field and the footprint know it to a fraction of one. ``thorough``: see
    ``_onto_surface_edge``.
    """
    binary = (field >= level).view(np.uint8)
    contours, _ = cv2.findContours(binary, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return []
    lengths = np.fromiter((len(c) for c in contours), np.intp, len(contours))
    keep = [c for c, n in zip(contours, lengths) if n >= min_perimeter_px * 0.7]
    if not keep:
        return []
    lengths = np.fromiter((len(c) for c in keep), np.intp, len(keep))
    pts = np.concatenate(keep).reshape(-1, 2)
    refined, normal = _newton_onto_level(field, pts, level)
    if surface is not None:
        refined = _onto_surface_edge(refined, normal, level, *surface, sizes=lengths, thorough=thorough)
    return simplify_loops(split_sizes(refined, lengths), max_dev_px, min_seg_px, merge_dev_px)


def simplify_loops(loops: list[np.ndarray], max_dev_px: float, min_seg_px: float,
                   merge_dev_px: float | None = None) -> list[np.ndarray]:
    """Douglas-Peucker within ``max_dev_px``, then drop vertices that leave a segment shorter than
    ``min_seg_px`` where the merged segment stays within ``merge_dev_px`` (default twice the
    deviation) of every traced point it replaces (short segments make a USB print stutter; a sharp
    corner is kept), then fit each segment to its traced points (``_fit_segments``). Loops that
    vanish are left out."""
    loops = [np.asarray(lp, np.float32).reshape(-1, 2) for lp in loops]
    loops = [lp for lp in loops if len(lp)]
    if not loops:
        return []
    approx = [cv2.approxPolyDP(lp.reshape(-1, 1, 2), max_dev_px, True).reshape(-1, 2) for lp in loops]
    # A loop of one or two points is a spot just big enough for a road (the region holds a disc of
    # the road's width there): it is printed as a short dab rather than dropped.
    dabs = [len(a) < 2 for a in approx]
    if min_seg_px <= 0 or all(dabs):
        out = [a if len(a) >= 2 else np.vstack([a, a + np.float32(0.5)]) for a in approx]
        return [a for a in out if len(a) >= 2]
    trace_sizes = np.fromiter((len(lp) for lp in loops), np.intp, len(loops))
    trace = np.concatenate(loops).astype(np.float64)
    index = _vertex_indices(loops, approx)
    sizes = np.fromiter((len(a) for a in approx), np.intp, len(approx))
    idx = np.concatenate(index)
    merge = MERGE_DEV * max_dev_px if merge_dev_px is None else merge_dev_px
    idx, sizes = _merge_short(trace, trace_sizes, idx, sizes, min_seg_px, merge)
    pts = _fit_segments(trace, trace_sizes, idx, sizes, max_dev_px)
    parts = split_sizes(pts.astype(np.float32), sizes)
    out = []
    for part, dab in zip(parts, dabs):
        if dab:
            out.append(np.vstack([part[:1], part[:1] + np.float32(0.5)]))
        elif len(part) >= 2:
            out.append(part)
    return out


def _vertex_indices(loops: list[np.ndarray], approx: list[np.ndarray]) -> list[np.ndarray]:
    """Where each Douglas-Peucker vertex sits in its traced loop (as a global index into the
    concatenated loops): its vertices are traced points, in order. All loops at once: traced points
    and vertices are sorted together by (loop, coordinates); a vertex takes the first traced point
    of its run of equals (a pinched contour visits a point twice)."""
    n_t = sum(len(lp) for lp in loops)
    sizes_a = np.fromiter((len(a) for a in approx), np.intp, len(approx))
    pts = np.concatenate(loops + approx)
    key = np.ascontiguousarray(pts, np.float32).view(np.uint64).ravel()
    loop = np.concatenate([np.repeat(np.arange(len(loops)), [len(lp) for lp in loops]),
                           np.repeat(np.arange(len(approx)), sizes_a)])
    is_vertex = np.arange(len(key)) >= n_t
    order = np.lexsort((is_vertex, key, loop))  # stable: equal traced points in trace order
    k, lo = key[order], loop[order]
    new_run = np.ones(len(order), bool)
    new_run[1:] = (k[1:] != k[:-1]) | (lo[1:] != lo[:-1])
    run_first = order[np.maximum.accumulate(np.where(new_run, np.arange(len(order)), 0))]
    at = np.empty(len(order), np.intp)
    at[order] = run_first
    pos = at[n_t:]
    pos = pos[np.lexsort((pos, np.repeat(np.arange(len(approx)), sizes_a)))]
    return split_sizes(pos, sizes_a)


def _cyclic_neighbours(sizes: np.ndarray):
    """For loops of ``sizes`` points concatenated: each point's loop, position in it, and the
    indices of its previous and next points (wrapping round within the loop)."""
    loop = np.repeat(np.arange(len(sizes)), sizes)
    size = sizes[loop]
    i = np.arange(len(loop))
    pos = i - (np.cumsum(sizes) - sizes)[loop]
    prev_i = np.where(pos == 0, i + size - 1, i - 1)
    next_i = np.where(pos == size - 1, i - size + 1, i + 1)
    return loop, pos, prev_i, next_i


def _traced_between(trace, first, length, u, v):
    """The traced points strictly between global indices ``u`` and ``v`` of ``trace`` going forward
    (cyclic within a loop of ``length`` points starting at ``first``, each per pair): the points,
    which pair each belongs to (sorted), and how many each pair has."""
    a = u - first
    count = np.maximum(np.mod(v - first - a, length) - 1, 0)
    owner = np.repeat(np.arange(len(u)), count)
    step = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count) + 1
    return trace[np.mod(a[owner] + step, length[owner]) + first[owner]], owner, count


def _fit_segments(trace, trace_sizes, idx, sizes, max_move):
    """Vertices of the simplified loops moved so each segment runs through the middle of the traced
    points it stands for rather than through its two end points: a chord across a curve lies wholly
    on its inner side (up to the whole deviation), a fitted segment splits the error either side.

    Each segment is shifted along its normal by the mean signed distance of its traced points; a
    vertex goes where its two shifted neighbours meet (at most ``max_move`` from where it was)."""
    n = len(idx)
    loop, _, prev_i, next_i = _cyclic_neighbours(sizes)
    p = trace[idx]
    # The traced points strictly inside each segment.
    q, owner, count = _traced_between(trace, (np.cumsum(trace_sizes) - trace_sizes)[loop], trace_sizes[loop],
                                      idx, idx[next_i])
    d = p[next_i] - p
    length = np.hypot(*d.T)
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(length, 1e-9)[:, None]
    signed = np.einsum("ij,ij->i", q - p[owner], normal[owner])
    total = np.bincount(owner, signed, minlength=n)
    offset = np.where(count > 0, total / np.maximum(count, 1), 0.0)
    offset = np.clip(offset, -max_move, max_move)
    # Vertex i joins segment prev (shifted by offset[prev]) and segment i (shifted by offset[i]).
    n1, o1 = normal[prev_i], offset[prev_i]
    n2, o2 = normal, offset
    det = n1[:, 0] * n2[:, 1] - n1[:, 1] * n2[:, 0]
    # Solve n1·x = n1·p + o1, n2·x = n2·p + o2 for the vertex shift x - p.
    sx = (o1 * n2[:, 1] - o2 * n1[:, 1]) / np.where(np.abs(det) > 0.2, det, 1.0)
    sy = (n1[:, 0] * o2 - n2[:, 0] * o1) / np.where(np.abs(det) > 0.2, det, 1.0)
    shift = np.where((np.abs(det) > 0.2)[:, None], np.stack([sx, sy], axis=1),
                     0.5 * (n1 * o1[:, None] + n2 * o2[:, None]))
    sl = np.hypot(*shift.T)
    shift *= np.minimum(1.0, max_move / np.maximum(sl, 1e-12))[:, None]
    ok = (length[prev_i] > 1e-9) & (length > 1e-9)
    return p + np.where(ok[:, None], shift, 0.0)


def _merge_short(trace: np.ndarray, trace_sizes: np.ndarray, idx: np.ndarray, sizes: np.ndarray,
                 min_seg: float, max_dev: float):
    """All loops at once: ``idx`` (global indices into ``trace``, the traced loops concatenated,
    ``trace_sizes`` points each) lists ``sizes`` vertices per loop. Each pass may remove vertices of
    one parity only, so two neighbours never go together; a removal is allowed when the chord between
    its surviving neighbours stays within ``max_dev`` of every traced point between them, so
    deviations never stack up over passes."""
    trace_first = np.cumsum(trace_sizes) - trace_sizes
    # A removal once refused is refused again while the vertex keeps the same two neighbours: the
    # verdict is kept per vertex with the neighbours it was judged between.
    judged_prev = np.full(len(trace), -1, np.intp)
    judged_next = np.full(len(trace), -1, np.intp)
    judged_ok = np.zeros(len(trace), bool)
    for k in range(8):
        n = len(idx)
        loop, pos, prev_i, next_i = _cyclic_neighbours(sizes)
        size = sizes[loop]
        p = trace[idx]
        prev, nxt = p[prev_i], p[next_i]
        seg_in = np.hypot(*(p - prev).T)
        seg_out = np.hypot(*(nxt - p).T)
        cand = (np.minimum(seg_in, seg_out) < min_seg) & (pos % 2 == k % 2)
        cand &= ~((size % 2 == 1) & (pos == size - 1))  # last and first share a parity
        cand &= size > 3
        c = np.flatnonzero(cand)
        if len(c):
            v, a, b = idx[c], idx[prev_i[c]], idx[next_i[c]]
            ok = judged_ok[v].copy()
            new = np.flatnonzero((judged_prev[v] != a) | (judged_next[v] != b))
            if len(new):
                cn = c[new]
                # Traced points strictly between the neighbours.
                q, owner, count = _traced_between(trace, trace_first[loop[cn]], trace_sizes[loop[cn]], a[new], b[new])
                pa, pb = prev[cn][owner], nxt[cn][owner]
                chord = pb - pa
                clen = np.hypot(*chord.T)
                cross = np.abs(chord[:, 0] * (q[:, 1] - pa[:, 1]) - chord[:, 1] * (q[:, 0] - pa[:, 0]))
                d = np.where(clen > 1e-9, cross / np.maximum(clen, 1e-9), np.hypot(*(q - pa).T))
                dev = np.zeros(len(cn))
                has = count > 0
                if has.any():  # owner is sorted: one reduceat over the runs of each candidate
                    dev[has] = np.maximum.reduceat(d, (np.cumsum(count) - count)[has])
                ok[new] = dev <= max_dev
                judged_prev[v[new]], judged_next[v[new]], judged_ok[v[new]] = a[new], b[new], ok[new]
            removable = np.zeros(n, bool)
            removable[c[ok]] = True
            cnt = np.bincount(loop[removable], minlength=len(sizes))
            removable &= (sizes - cnt >= 3)[loop]  # a loop keeps at least a triangle
        else:
            removable = np.zeros(n, bool)
        if not removable.any():
            if k % 2:
                break
            continue
        idx = idx[~removable]
        sizes = sizes - np.bincount(loop[removable], minlength=len(sizes))
    return idx, sizes


def _newton_onto_level(field: np.ndarray, pts: np.ndarray, level: float) -> np.ndarray:
    """Move integer pixel centres onto field == level along the local gradient (clamped to 1 px)."""
    h, w = field.shape
    x = pts[:, 0].astype(np.intp)
    y = pts[:, 1].astype(np.intp)
    xm, xp = np.maximum(x - 1, 0), np.minimum(x + 1, w - 1)
    ym, yp = np.maximum(y - 1, 0), np.minimum(y + 1, h - 1)
    f = field[y, x].astype(np.float64)
    gx = 0.5 * (field[y, xp].astype(np.float64) - field[y, xm])
    gy = 0.5 * (field[yp, x].astype(np.float64) - field[ym, x])
    g2 = gx * gx + gy * gy
    step = np.where(g2 > 1e-6, (level - f) / np.maximum(g2, 1e-6), 0.0)
    dx = np.clip(step * gx, -1.0, 1.0)
    dy = np.clip(step * gy, -1.0, 1.0)
    g = np.sqrt(np.maximum(g2, 1e-12))
    normal = np.stack([gx / g, gy / g], axis=1)  # towards the inside
    return np.stack([x + dx, y + dy], axis=1).astype(np.float32), normal


def _first_exit(p: np.ndarray, ray: np.ndarray, start: np.ndarray, offs: np.ndarray, raster: "Raster",
                z: float) -> np.ndarray:
    """Along each ray from ``p`` (outward direction ``ray``), where the cross-section at ``z`` is first
    left among samples at distances ``start + offs`` (linear between samples); inf where it is not."""
    t = start[:, None] + offs[None, :]
    # float32 samples (what OpenCV's remap takes anyway): half the memory of the largest arrays here.
    px = (p[:, 0:1] - ray[:, 0:1] * t).astype(np.float32)
    py = (p[:, 1:2] - ray[:, 1:2] * t).astype(np.float32)
    f = raster.level_field_mm(z, px, py)
    inside = f >= 0
    change = inside[:, :-1] & ~inside[:, 1:]  # the first inside→outside change going outward
    has = change.any(axis=1)
    j = np.argmax(change, axis=1)
    rows = np.arange(len(ray))
    fa = f[rows, j].astype(np.float64)
    fb = f[rows, j + 1].astype(np.float64)
    frac = np.where(fa - fb > 1e-12, fa / np.maximum(fa - fb, 1e-12), 0.5)
    return np.where(has, t[rows, j] + frac * (offs[1] - offs[0]), np.inf)


def _converging_turns(pts: np.ndarray, normal: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Indices of the points (in loops of ``sizes``) where the contour turns by more than ~15° over
    a few points and the inward normals on either side converge."""
    n = len(pts)
    loop = np.repeat(np.arange(len(sizes)), sizes)
    first = (np.cumsum(sizes) - sizes)[loop]
    i = np.arange(n)
    before = first + np.mod(i - first - 2, sizes[loop])
    after = first + np.mod(i - first + 2, sizes[loop])
    nb, na = normal[before], normal[after]
    turn = np.minimum(np.einsum("ij,ij->i", normal, nb), np.einsum("ij,ij->i", normal, na)) < 0.966
    chord = pts[before].astype(np.float64) - pts[after]
    spread = nb - na
    turn &= 2 * np.einsum("ij,ij->i", chord, spread) + np.einsum("ij,ij->i", spread, spread) < 0
    return np.flatnonzero(turn)


def _onto_surface_edge(pts: np.ndarray, normal: np.ndarray, level: float, raster: "Raster", z: float,
                       sizes: np.ndarray | None = None, thorough: bool = True, reach_px: float = 1.5,
                       steps: int = 7) -> np.ndarray:
    """Move each point along its normal so it is ``level`` px from the cross-section's edge.

    The distance to the edge is the shortest of three rays (along the outward normal and 45° to
    either side): along the normal alone, a sharp corner of the offset curve would see the edge √2
    too far. The offset curve has sharp corners only where the region's edge has a convex corner,
    where the inward normals on either side converge; where the contour turns little (its normal
    within ~15° over a few points) or its normals diverge, the side rays cannot be shorter, so only
    points at a converging turn sample them. ``sizes``: the points form loops of these lengths
    (default: one loop). Not ``thorough``: the normal ray alone, within a pixel of the point (a
    point that finds no edge there stays where it is).
    """
    n = len(pts)
    if n == 0:
        return pts
    if thorough:
        side = _converging_turns(pts, normal, np.array([n]) if sizes is None else np.asarray(sizes))
    else:
        side = np.zeros(0, np.intp)
    rays, owners, lv = [normal], [np.arange(n)], [np.full(n, level)]
    for angle in (math.pi / 4, -math.pi / 4):
        c, s_ = math.cos(angle), math.sin(angle)
        ns = normal[side]
        rays.append(np.stack([ns[:, 0] * c - ns[:, 1] * s_, ns[:, 0] * s_ + ns[:, 1] * c], axis=1))
        owners.append(side)
        lv.append(np.full(len(side), level / c))
    ray = np.concatenate(rays)
    owner = np.concatenate(owners)
    start = np.concatenate(lv)
    offs = np.linspace(-reach_px, reach_px, steps)
    # Nearly every edge is within a pixel of where the distance field put it: search there first,
    # and over the whole reach only along the rays that found no edge.
    near = np.abs(offs) <= reach_px / 1.5 + 1e-9
    base = pts[owner].astype(np.float64)
    t_edge = _first_exit(base, ray, start, offs[near], raster, z)
    again = np.flatnonzero(~np.isfinite(t_edge))
    if len(again) and thorough:
        t_edge[again] = _first_exit(base[again], ray[again], start[again], offs, raster, z)
    best = np.full(n, np.inf)
    np.minimum.at(best, owner, t_edge)  # any ray is at least the distance
    shift = np.where(np.isfinite(best), best - level, 0.0)
    return (pts - normal * shift[:, None]).astype(np.float32)
