"""Gap fill: the parts of a layer no wall road reaches and outside the fill area, and roads along
their middle."""

from __future__ import annotations

import math

import cv2
import numpy as np

from slicer import layers as L


# A thin part smaller than this share of a road's disc gets no road (its spill would cost more than
# it fills); one whose skeleton is shorter than GAP_DAB road widths gets a single dab.
GAP_MIN_AREA = 0.5
GAP_DAB = 1.0
# A gap road is as wide as the strip it fills, from 0.75 to 1.5 road widths (E scaled to match): a
# narrower bead does not lay down evenly, a wider one is more than the nozzle's flat can press.
GAP_FLOW_MIN = 0.75
GAP_FLOW_MAX = 1.5
# A pixel further than this share of half a road from every wall's centre line counts as uncovered
# (a centre line drawn on whole pixels is up to half a pixel off, so the full half width would
# count some uncovered pixels as covered).
GAP_REACH = 0.8
# Parts of the fill area narrower than this many road widths get skeleton roads too: fill runs
# across them would be shorter than SKIN_MIN and dropped, leaving a sliver between the inner walls.
THIN_FILL = 1.0


def gaps_walls_miss(mask, dist, walls, n_walls, w_px):
    """Parts of the region outside the fill area (or in slivers of it too thin for fill runs) that
    the walls' roads, as they will be printed, do not reach: the analytic ``gaps_between_walls`` reasons on the pixel distance field, which misplaces the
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


def gaps_between_walls(mask, dist, n_walls, w_px):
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


def gap_polylines(gap: np.ndarray, raster: L.Raster, z_mid_mm: float, w_px: float,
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
    lines, widths, across = _centre_between_edges(lines, raster, z_mid_mm, 0.5 * w_px + 1.5)
    out = []
    for line, width, acr in zip(lines, widths, across):
        # A road down a strip gets the strip's width of material (within GAP_FLOW_MIN–GAP_FLOW_MAX of
        # a road), vertex by vertex where the strip's edges are seen on both sides (the line's median
        # elsewhere): full flow in a narrower strip would spill the surplus beside it, and a wider one
        # would be left with gaps along its sides.
        flow = 1.0 if not math.isfinite(width) else min(GAP_FLOW_MAX, max(GAP_FLOW_MIN, width / w_px))
        share = np.clip(np.where(np.isfinite(acr), acr / w_px, flow), GAP_FLOW_MIN, GAP_FLOW_MAX)
        if not math.isfinite(width) or np.ptp(share) <= 0.05:
            if len(line) > 2:
                line = cv2.approxPolyDP(line.reshape(-1, 1, 2).astype(np.float32), max_dev_px, False).reshape(-1, 2)
            out.append((line.astype(np.float32), flow))
            continue
        line32 = line.astype(np.float32)
        kept = cv2.approxPolyDP(line32.reshape(-1, 1, 2), max_dev_px, False).reshape(-1, 2)
        # Its vertices are traced points, in order (a line that visits a point twice keeps one width).
        at = np.flatnonzero(np.isin(line32.view(np.uint64).ravel(), kept.view(np.uint64).ravel()))
        if len(at) != len(kept):
            out.append((kept, flow))
            continue
        # A kept vertex stands for the traced ones halfway to its neighbours: their mean.
        mid = np.concatenate([[0], (at[1:] + at[:-1]) // 2 + 1, [len(line)]])
        out.append((kept, (np.add.reduceat(share, mid[:-1]) / np.diff(mid)).astype(np.float64)))
    return out


ATLAS_WIDTH_PX = 1024


def _thin_parts(gap: np.ndarray, lab: np.ndarray, n: int, min_area_px: float):
    """The one-pixel skeletons of the parts of ``gap`` (labelled ``lab``, ``n`` labels) of at least
    ``min_area_px`` pixels: (rows, cols) of their pixels.

    OpenCV's thinning costs the whole image on every pass, and the parts are small and sparse, so
    they are thinned together in an atlas: each part's bounding box (with a blank border, so parts
    never touch) placed on shelves, tallest first. A part's skeleton depends only on its own pixels,
    so this is the same as thinning each part alone."""
    ys, xs = L.nonzero_2d(gap)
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
    ty, tx = L.nonzero_2d(cv2.ximgproc.thinning(atlas))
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
                          steps: int = 8):
    """Move each vertex across its polyline to midway between the cross-section's edges, where both
    lie within ``reach_px`` (a thin feature); elsewhere (next to a wall) it stays put. Returns the
    lines, each line's median width across (NaN if under half its vertices see both edges) and each
    vertex's width across (NaN where it does not)."""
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
    return L.split_sizes(q, sizes), widths, L.split_sizes(np.where(both, a + b, np.nan), sizes)
