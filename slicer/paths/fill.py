"""Infill and skin: straight scan lines sampled against the layer's distance field (and, for skins,
the height field N layers up), each run's ends placed on the level set by linear interpolation
between samples."""

from __future__ import annotations

import math

import cv2
import numpy as np

from slicer import layers as L
from slicer.paths.region import RegionGeometry


# Skin runs shorter than this many road widths are left to the walls and neighbouring runs' ends:
# they are mostly sub-0.5-mm moves and add little cover.
SKIN_MIN = 1.0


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
    sl, sj = L.nonzero_2d(dif == 1)  # sample sj false, sj+1 true
    el, ej = L.nonzero_2d(dif == -1)  # sample ej true, ej+1 false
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


def fill_runs(geom: RegionGeometry, skin_field: np.ndarray | None, *, all_skin: bool, n_walls: int, w_px: float,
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
