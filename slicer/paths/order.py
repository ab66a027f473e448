"""The order of one layer's work: island by island, nearest next, each path from its nearer end."""

from __future__ import annotations

import numpy as np

from slicer import layers as L
from slicer.paths.region import RegionGeometry
from slicer.paths.types import KINDS, SKIN, FILL, WALL_INNER, WALL_OUTER


def order_layer(geom: RegionGeometry, skin, fill, start_px: np.ndarray):
    """Order one layer's work island by island (nearest island next): inner walls, outer wall, skin,
    infill; loops start at the vertex nearest the nozzle, line groups are run from their nearer end.

    Returns (points px (M, 2), starts (P+1,), kind (P,), flow (P,): share of a full road's material,
    point flow (M,) or None: each point's share of its path's width, the segment to a point taking
    the mean of its ends') and the final nozzle position."""
    by_island: dict[int, list] = {}
    shares = geom.wall_flow or [[None] * len(group) for group in geom.walls]
    for k in range(len(geom.walls) - 1, -1, -1):
        kind = WALL_OUTER if k == 0 else WALL_INNER
        for (loop, lab), share in zip(geom.walls[k], shares[k]):
            by_island.setdefault(lab, [[], [], [], []])[0].append((kind, loop, share))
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
    chunks, sizes, kinds, flows, pflows = [], [], [], [], []
    for _ in range(len(islands)):
        dd = np.hypot(*(anchors - pos).T)
        dd[done] = np.inf
        i = int(np.argmin(dd))
        done[i] = True
        loops, sk, fi, gl = islands[i]
        pos = _emit_loops(loops, pos, chunks, sizes, kinds, pflows)
        pos = _emit_lines(gl, pos, chunks, sizes, kinds, flows, pflows)
        for group in (sk, fi):
            for kind, a, b in group:
                if np.hypot(*(b[-1] - pos)) < np.hypot(*(a[0] - pos)):
                    a, b = b[::-1], a[::-1]
                chunks.append(np.stack([a, b], axis=1).reshape(-1, 2))
                sizes.append(np.full(len(a), 2))
                kinds.append(np.full(len(a), KINDS.index(kind)))
                pflows.append(None)
                pos = b[-1]
    if not chunks:
        return (np.zeros((0, 2)), np.zeros(1, np.intp), np.zeros(0, np.int8), np.ones(0), None), pos
    first_path = np.cumsum([0] + [len(k) for k in kinds])  # each chunk's first path
    sizes = np.concatenate(sizes)
    starts = np.concatenate([[0], np.cumsum(sizes)])
    flow = np.ones(len(sizes))
    for c, f in flows:
        flow[first_path[c]] = f
    point_flow = None
    if any(pf is not None for pf in pflows):
        point_flow = np.concatenate([np.ones(len(c)) if pf is None else pf for c, pf in zip(chunks, pflows)])
    return (np.concatenate(chunks), starts, np.concatenate(kinds).astype(np.int8), flow, point_flow), pos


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


def _emit_loops(loops, pos, chunks, sizes, kinds, pflows):
    """Loops in nearest-next order (see ``_tour``), inner walls before the outer wall, each from its
    vertex nearest the nozzle (with its per-vertex width shares, if any, in ``pflows``)."""
    for kind in (WALL_INNER, WALL_OUTER):
        group = [lp for k, lp, _ in loops if k == kind]
        group_share = [sh for k, _, sh in loops if k == kind]
        if not group:
            continue
        kind_i = KINDS.index(kind)
        # Most islands have one loop of a kind: its tour needs no centres.
        tour = [0] if len(group) == 1 else _tour(np.array([lp.mean(axis=0) for lp in group]), pos, BAND_PX)
        for i in tour:
            lp = group[i].astype(np.float64)
            j = int(np.argmin(np.hypot(*(lp - pos).T)))
            lp = np.concatenate([lp[j:], lp[:j + 1]])
            sh = group_share[i]
            pflows.append(None if sh is None or (sh == 1).all() else np.concatenate([sh[j:], sh[:j + 1]]))
            chunks.append(lp)
            sizes.append([len(lp)])
            kinds.append([kind_i])
            pos = lp[-1]
    return pos


def _emit_lines(lines, pos, chunks, sizes, kinds, flows, pflows):
    """Open polylines (gap fill, with their flow) in nearest-next order (see ``_tour``), each from
    its nearer end (one path per chunk); ``flows`` gets (chunk index, flow) for those not of a full
    road's width."""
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
        reverse = (tx - px) ** 2 + (ty - py) ** 2 < (hx - px) ** 2 + (hy - py) ** 2
        if reverse:
            ln = ln[::-1]
        chunks.append(ln)
        if np.ndim(flow):  # a width per vertex
            pflows.append(flow[::-1] if reverse else flow)
        else:
            pflows.append(None)
            if flow != 1.0:
                flows.append((len(kinds), flow))
        sizes.append([len(ln)])
        kinds.append([skin])
        px, py = ln[-1]
    return np.array([px, py])
