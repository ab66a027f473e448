"""Triangles onto a pixel grid with a depth test, in numpy (no display, no GPU).

Used to sample a triangulated surface at grid nodes (measuring a mesh's error) and to render
previews. Pixel (r, c) samples the point x = c, y = r; a pixel on a shared edge belongs to either
triangle. Each triangle is cut into pixel rows and each row into its covered span, all in whole
arrays, so the cost is the pixels covered rather than a Python loop per triangle.
"""

from __future__ import annotations

import numpy as np

_BATCH_CANDIDATES = 1 << 22  # pixels per batch: bounds the working memory (~300 MB)


def rasterize(points_xy: np.ndarray, depth: np.ndarray, triangles: np.ndarray, shape: tuple[int, int],
              nearest: str = "max") -> np.ndarray:
    """The interpolated ``depth`` at every pixel (NaN where no triangle covers it); where triangles
    overlap, the largest depth wins (``nearest="max"``) or the smallest (``"min"``)."""
    zbuf, _ = rasterize_faces(points_xy, depth, triangles, shape, nearest)
    return zbuf


def rasterize_faces(points_xy: np.ndarray, depth: np.ndarray, triangles: np.ndarray, shape: tuple[int, int],
                    nearest: str = "max") -> tuple[np.ndarray, np.ndarray]:
    """(depth buffer, index of the visible triangle per pixel or -1)."""
    rows, cols = shape
    sign = 1.0 if nearest == "max" else -1.0
    zbuf = np.full(rows * cols, -np.inf)
    fbuf = np.full(rows * cols, -1, dtype=np.int64)
    tri = np.asarray(triangles, dtype=np.int64)
    p = np.asarray(points_xy, dtype=np.float64)[tri]  # (M, 3, 2)
    dz = sign * np.asarray(depth, dtype=np.float64)[tri]  # (M, 3)
    e = np.roll(p, -1, axis=1) - p  # edge i runs from corner i to corner i+1
    area = e[:, 0, 0] * e[:, 1, 1] - e[:, 0, 1] * e[:, 1, 0]
    orient = np.sign(area)
    length = np.hypot(e[..., 0], e[..., 1])
    # inside edge i: a·x + b·y + c >= -tol·|edge|   (inclusive, so shared edges leave no gaps)
    a = -orient[:, None] * e[..., 1]
    b = orient[:, None] * e[..., 0]
    c = orient[:, None] * (e[..., 1] * p[..., 0] - e[..., 0] * p[..., 1])
    slack = 1e-7 * length
    # depth plane z = zx·x + zy·y + z0
    zx, zy = _plane_gradient(p, dz)
    z0 = dz[:, 0] - zx * p[:, 0, 0] - zy * p[:, 0, 1]
    y_lo = np.maximum(np.ceil(p[..., 1].min(axis=1) - 1e-7), 0).astype(np.int64)
    y_hi = np.minimum(np.floor(p[..., 1].max(axis=1) + 1e-7), rows - 1).astype(np.int64)
    n_rows = np.where(np.abs(area) > 1e-12, np.maximum(y_hi - y_lo + 1, 0), 0)
    # batches of triangles whose rows and (bounding) pixels stay within the working memory
    width = np.ceil(p[..., 0].max(axis=1)) - np.floor(p[..., 0].min(axis=1)) + 1
    cost = np.cumsum(n_rows * (1 + np.clip(width, 0, cols)))
    start = 0
    while start < len(tri):
        stop = int(np.searchsorted(cost, (cost[start - 1] if start else 0) + _BATCH_CANDIDATES, side="right"))
        stop = max(stop, start + 1)
        f = np.arange(start, stop)
        start = stop
        f = f[n_rows[f] > 0]
        if len(f) == 0:
            continue
        # one entry per (triangle, pixel row)
        rf = np.repeat(f, n_rows[f])
        first_row = np.repeat(np.cumsum(n_rows[f]) - n_rows[f], n_rows[f])
        y = y_lo[rf] + (np.arange(len(rf)) - first_row)
        rhs = -slack[rf] - b[rf] * y[:, None] - c[rf]  # a·x >= rhs per edge
        ar = a[rf]
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = rhs / ar
        lower = np.where(ar > 0, bound, -np.inf).max(axis=1)
        upper = np.where(ar < 0, bound, np.inf).min(axis=1)
        flat_ok = np.where(ar == 0, rhs <= 0, True).all(axis=1)
        x_lo = np.maximum(np.ceil(lower), 0)
        x_hi = np.minimum(np.floor(upper), cols - 1)
        n_px = np.where(flat_ok & (x_hi >= x_lo), x_hi - x_lo + 1, 0).astype(np.int64)
        if n_px.sum() == 0:
            continue
        pf = np.repeat(rf, n_px)
        first_px = np.repeat(np.cumsum(n_px) - n_px, n_px)
        px = np.repeat(x_lo.astype(np.int64), n_px) + (np.arange(len(pf)) - first_px)
        py = np.repeat(y, n_px)
        zz = zx[pf] * px + zy[pf] * py + z0[pf]
        pix = py * cols + px
        order = np.lexsort((-zz, pix))  # per pixel, the largest first
        pix, zz, pf = pix[order], zz[order], pf[order]
        keep = np.ones(len(pix), bool)
        keep[1:] = pix[1:] != pix[:-1]
        pix, zz, pf = pix[keep], zz[keep], pf[keep]
        better = zz > zbuf[pix]
        zbuf[pix[better]] = zz[better]
        fbuf[pix[better]] = pf[better]
    zbuf = sign * zbuf
    zbuf[fbuf < 0] = np.nan
    return zbuf.reshape(rows, cols), fbuf.reshape(rows, cols)


def _plane_gradient(p: np.ndarray, dz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dz/dx, dz/dy) of the plane through each triangle's three points (0 for degenerate ones)."""
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = dz[:, 1] - dz[:, 0], dz[:, 2] - dz[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        gx = np.where(det != 0, (d1 * e2[:, 1] - d2 * e1[:, 1]) / det, 0.0)
        gy = np.where(det != 0, (d2 * e1[:, 0] - d1 * e2[:, 0]) / det, 0.0)
    return gx, gy
