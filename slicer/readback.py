"""Read G-code back into extruding segments (any slicer's Marlin or UltiGCode file).

Used to check a file against the solid (tests), to compare fab with other slicers on equal terms
(benchmarks) and to draw previews of a file. Understands G0/G1 (X Y Z E F), G90/G91, M82/M83,
G92, G10/G11 (firmware retraction: no net material).
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass

import numpy as np

_WORD = re.compile(r"([XYZEF])(-?\d*\.?\d+(?:[eE][-+]?\d+)?)")


@dataclass(frozen=True)
class Moves:
    """Extruding segments: start (x0, y0), end (x1, y1), nozzle height z, material e (E units) and the
    ``;TYPE:`` in force (or ""). ``travel_mm`` sums non-extruding XY motion; ``max_xyz`` and
    ``min_xyz`` bound every commanded position, extruding or not."""

    x0: np.ndarray
    y0: np.ndarray
    x1: np.ndarray
    y1: np.ndarray
    z: np.ndarray
    e: np.ndarray
    kind: np.ndarray
    travel_mm: float
    min_xyz: tuple
    max_xyz: tuple
    retractions: int

    @property
    def length(self) -> np.ndarray:
        return np.hypot(self.x1 - self.x0, self.y1 - self.y0)


def read_moves(text: str) -> Moves:
    x = y = z = e = 0.0
    absolute = True
    e_absolute = True
    kind = ""
    rows = []
    kinds = []
    travel = 0.0
    lo = [np.inf] * 3
    hi = [-np.inf] * 3
    retractions = 0
    started = False
    for raw in text.splitlines():
        if raw.startswith(";"):
            if raw.startswith(";TYPE:"):
                kind = raw[6:].strip()
            continue
        line = raw.split(";", 1)[0].strip()
        if not line:
            continue
        head = line.split(None, 1)[0].upper()
        if head in ("G0", "G1"):
            words = dict((k, float(v)) for k, v in _WORD.findall(line[len(head):].upper()))
            nx, ny, nz = x, y, z
            if absolute:
                nx, ny, nz = words.get("X", x), words.get("Y", y), words.get("Z", z)
            else:
                nx, ny, nz = x + words.get("X", 0.0), y + words.get("Y", 0.0), z + words.get("Z", 0.0)
            de = 0.0
            if "E" in words:
                de = words["E"] - e if (e_absolute and absolute) else words["E"]
                e = words["E"] if (e_absolute and absolute) else e + words["E"]
            moved = (nx, ny) != (x, y)
            if moved or nz != z:
                started = True
            if started and absolute:
                for i, v in enumerate((nx, ny, nz)):
                    lo[i] = min(lo[i], v)
                    hi[i] = max(hi[i], v)
            if de > 0 and moved:
                rows.append((x, y, nx, ny, nz, de))
                kinds.append(kind)
            elif moved:
                travel += float(np.hypot(nx - x, ny - y))
            if de < 0:
                retractions += 1
            x, y, z = nx, ny, nz
        elif head == "G90":
            absolute = True
        elif head == "G91":
            absolute = False
        elif head == "M82":
            e_absolute = True
        elif head == "M83":
            e_absolute = False
        elif head == "G92":
            words = dict((k, float(v)) for k, v in _WORD.findall(line[3:].upper()))
            e = words.get("E", e)
            x, y, z = words.get("X", x), words.get("Y", y), words.get("Z", z)
        elif head == "G10":
            retractions += 1
    a = np.array(rows, np.float64).reshape(-1, 6)
    return Moves(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5], np.array(kinds, object),
                 travel, tuple(lo), tuple(hi), retractions)


def road_widths_mm(moves: Moves, filament_mm: float | None) -> np.ndarray:
    """The width each extruding segment's material makes as a road of its layer's height:
    volume / (length × height), E read as mm of ``filament_mm`` filament (None: E is mm³, as in
    UltiGCode). A layer's height is its Z less the Z of the layer below (the first layer's, its Z)."""
    area = 1.0 if filament_mm is None else math.pi * (filament_mm / 2) ** 2
    zs = np.round(moves.z, 4)
    levels = np.unique(zs)
    below = np.concatenate([[0.0], levels[:-1]])
    height = (levels - below)[np.searchsorted(levels, zs)]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(moves.length > 0, moves.e * area / (moves.length * height), 0.0)


def rasterize_roads(moves: Moves, select: np.ndarray, width_mm, res_mm: float, shape: tuple,
                    origin_mm: tuple) -> np.ndarray:
    """The area covered by the selected extruding segments, each drawn as a road of ``width_mm`` (one
    width, or one per segment) with round ends, on a (rows, cols) grid of ``res_mm`` pixels whose
    pixel (0, 0) centre is at ``origin_mm`` (x grows with columns, y with rows)."""
    import cv2

    img = np.zeros(shape, np.uint8)
    if not np.any(select):
        return img.astype(bool)
    shift = 4
    scale = (1 << shift) / res_mm
    ox, oy = origin_mm
    p0 = np.stack([(moves.x0[select] - ox) * scale, (moves.y0[select] - oy) * scale], axis=1)
    p1 = np.stack([(moves.x1[select] - ox) * scale, (moves.y1[select] - oy) * scale], axis=1)
    segs = np.rint(np.stack([p0, p1], axis=1)).astype(np.int32)
    widths = np.broadcast_to(np.asarray(width_mm, np.float64), moves.x0.shape)[select]
    # OpenCV draws one thickness per call: segments are drawn in groups of the same whole-pixel width.
    px = np.round(widths / res_mm * 2) / 2  # to half a pixel: few distinct widths to fit a thickness to
    values, which = np.unique(px, return_inverse=True)
    thickness = np.array([_thickness_for(float(v)) for v in values])[which]
    for t in np.unique(thickness).tolist():
        if t > 0:
            cv2.polylines(img, list(segs[thickness == t]), False, 1, thickness=t, lineType=cv2.LINE_8, shift=shift)
    return img.astype(bool)


@functools.lru_cache(maxsize=None)
def _thickness_for(width_px: float) -> int:
    """The OpenCV line thickness whose drawn width, averaged over directions, is closest to
    ``width_px`` (OpenCV draws thick lines one or two pixels wider than asked); 0 for no road."""
    import cv2

    if not width_px > 0.5:
        return 0

    best, best_err = 1, np.inf
    half = int(width_px * 4 + 20)
    for t in range(1, int(width_px) + 3):
        widths = []
        for angle in np.linspace(0, math.pi / 2, 5):
            img = np.zeros((2 * half + 1, 2 * half + 1), np.uint8)
            d = np.array([math.cos(angle), math.sin(angle)]) * (half - width_px)
            p = np.rint((np.array([half, half]) + np.array([-d, d])) * 16).astype(np.int32)
            cv2.polylines(img, [p], False, 1, thickness=t, lineType=cv2.LINE_8, shift=4)
            widths.append((img.sum() - math.pi * (t / 2) ** 2) / (2 * np.hypot(*d)))
        err = abs(float(np.mean(widths)) - width_px)
        if err < best_err:
            best, best_err = t, err
    return best
