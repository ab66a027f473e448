"""A layer's toolpaths as the TUI draws them: from the slicer's result (Slice step) or from the G-code
file itself (Print step, any file), one picture per layer with the lower layers ghosted, travels on
request and the head's position, and a colour legend to show beside it (never drawn over it).

Layers are indexed from 0 here, as in the G-code's ``;LAYER:`` comments; people read index + 1.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np
from rich.text import Text

from slicer.paths import FILL, KINDS, SKIN, SKIRT, WALL_INNER, WALL_OUTER

TRAVEL = -1
OTHER = len(KINDS)  # an extrusion of a kind this table does not know (another slicer's file)
COLOURS_RGB = {WALL_OUTER: (230, 60, 50), WALL_INNER: (255, 150, 0), SKIN: (235, 215, 0),
               FILL: (70, 190, 70), SKIRT: (60, 140, 230), "OTHER": (200, 120, 220)}
NAMES = {WALL_OUTER: "outer wall", WALL_INNER: "inner wall", SKIN: "skin", FILL: "infill", SKIRT: "skirt",
         "OTHER": "other"}
TRAVEL_RGB = (150, 150, 150)
GHOST_RGB = (70, 70, 80)
BACKGROUND_RGB = (24, 24, 28)
HEAD_RGB = (255, 255, 255)
_KIND_INDEX = {name: i for i, name in enumerate(KINDS)}
_ALL = [*KINDS, "OTHER"]


@dataclass(frozen=True)
class LayerPaths:
    z_mm: float
    segments_mm: np.ndarray  # (n, 4): x0 y0 x1 y1, in print order
    kinds: np.ndarray  # (n,) index into KINDS, OTHER, or TRAVEL
    file_lines: np.ndarray | None = None  # (n,) the G-code file's line (1-based) of each move, if read from one

    @property
    def extruded(self) -> np.ndarray:
        return self.segments_mm[self.kinds != TRAVEL]


def from_slice(result) -> list[LayerPaths]:
    """Every layer of a ``slicer.slice_solid`` result, with the travels between its paths."""
    out = []
    for layer in result.layers:
        pts, starts = layer.points_mm, layer.starts
        if len(pts) < 2 or not len(layer.kind):
            out.append(LayerPaths(float(layer.z_mm), np.zeros((0, 4)), np.zeros(0, np.int16)))
            continue
        segments = np.concatenate([pts[:-1], pts[1:]], axis=1)
        kinds = np.repeat(np.asarray(layer.kind, np.int16), np.diff(starts))[:-1]
        kinds[starts[1:-1] - 1] = TRAVEL  # from the end of one path to the start of the next
        out.append(LayerPaths(float(layer.z_mm), segments, kinds))
    return out


_LAYER = re.compile(r";\s*LAYER\s*:\s*(-?\d+)", re.I)
_TYPE = re.compile(r";\s*TYPE\s*:\s*(\S+)", re.I)
_WORD = re.compile(r"([XYZEF])\s*([-+]?(?:\d+\.?\d*|\.\d+))", re.I)


def from_gcode(lines) -> list[LayerPaths]:
    """The layers of a G-code file (``;LAYER:`` comments, Cura's convention, as fab writes them),
    their moves split into extrusions (by ``;TYPE:``) and travels. Lines before the first layer are
    left out (the purge and the start code)."""
    layers: dict[int, tuple[float, list, list, list]] = {}
    layer, kind = None, OTHER
    x = y = z = e = 0.0
    absolute, absolute_e = True, True
    for number, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        if line[0] == ";":
            if m := _LAYER.match(line):
                layer = int(m.group(1))
                layers.setdefault(layer, (z, [], [], []))
            elif m := _TYPE.match(line):
                kind = _KIND_INDEX.get(m.group(1).upper(), OTHER)
            continue
        command = line.split(";", 1)[0].strip().upper()
        head = command.split(" ", 1)[0]
        if head in ("G0", "G1", "G00", "G01"):
            w = {k.upper(): float(v) for k, v in _WORD.findall(command)}
            nx = w.get("X", x if absolute else 0.0) + (0.0 if absolute else x)
            ny = w.get("Y", y if absolute else 0.0) + (0.0 if absolute else y)
            if "Z" in w:
                z = w["Z"] if absolute else z + w["Z"]
            extruding = False
            if "E" in w:
                ne = w["E"] if absolute_e else e + w["E"]
                extruding, e = ne > e + 1e-9, ne
            if layer is not None and (nx != x or ny != y):
                entry = layers[layer]
                if not entry[1]:
                    layers[layer] = entry = (z, *entry[1:])
                entry[1].append((x, y, nx, ny))
                entry[2].append(kind if extruding else TRAVEL)
                entry[3].append(number)
            x, y = nx, ny
        elif head == "G90":
            absolute = absolute_e = True
        elif head == "G91":
            absolute = absolute_e = False
        elif head == "M82":
            absolute_e = True
        elif head == "M83":
            absolute_e = False
        elif head == "G92":
            w = {k.upper(): float(v) for k, v in _WORD.findall(command)}
            e = w.get("E", e)
            x, y = w.get("X", x), w.get("Y", y)
        elif head == "G28":
            x = y = 0.0
    out = []
    for index in range(max(layers, default=-1) + 1):
        z_mm, segs, kinds, numbers = layers.get(index, (z, [], [], []))
        out.append(LayerPaths(z_mm, np.asarray(segs, float).reshape(-1, 4), np.asarray(kinds, np.int16),
                              np.asarray(numbers, np.int64)))
    return out


def bounds_mm(layers: list[LayerPaths]) -> tuple[np.ndarray, np.ndarray]:
    """The extruded area of all layers, with 2 mm around it (travels to the park position aside)."""
    extruded = [layer.extruded for layer in layers if len(layer.extruded)]
    if not extruded:
        return np.zeros(2), np.ones(2)
    pts = np.concatenate(extruded).reshape(-1, 2)
    return pts.min(axis=0) - 2.0, pts.max(axis=0) + 2.0


SHIFT = 4  # sub-pixel bits for cv2's anti-aliased lines


def picture(layers: list[LayerPaths], index: int, size_px: tuple[int, int], *, bounds=None, travels: bool = False,
            ghosts: int = 3, width_mm: float = 0.4, head_mm: tuple[float, float] | None = None,
            upto: int | None = None) -> np.ndarray:
    """RGB picture (rows, cols) = ``size_px`` (cols, rows) of layer ``index``: the ``ghosts`` layers
    below it dimmed, its extrusions in their kinds' colours, travels as thin grey lines if asked, the
    head as a ring. ``upto``: draw only the layer's first ``upto`` segments (what is printed so far)."""
    cols, rows = size_px
    img = np.empty((rows, cols, 3), np.uint8)
    img[:] = BACKGROUND_RGB
    if not layers or not 0 <= index < len(layers):
        return img
    lo, hi = bounds if bounds is not None else bounds_mm(layers)
    scale = min((cols - 1) / max(hi[0] - lo[0], 1e-6), (rows - 1) / max(hi[1] - lo[1], 1e-6))
    off = np.array([(cols - 1 - (hi[0] - lo[0]) * scale) / 2, (rows - 1 - (hi[1] - lo[1]) * scale) / 2])

    def to_px(segments: np.ndarray) -> list:
        p = segments.reshape(-1, 2)
        q = np.empty_like(p)
        q[:, 0] = (p[:, 0] - lo[0]) * scale + off[0]
        q[:, 1] = (hi[1] - p[:, 1]) * scale + off[1]  # +Y up in the picture
        return list(np.rint(q * (1 << SHIFT)).astype(np.int32).reshape(-1, 2, 2))

    thickness = max(1, int(round(width_mm * scale)))
    for k in range(min(ghosts, index), 0, -1):
        below = layers[index - k]
        if len(below.extruded):
            fade = 1.0 - 0.25 * (k - 1)
            colour = tuple(int(BACKGROUND_RGB[c] + (GHOST_RGB[c] - BACKGROUND_RGB[c]) * fade) for c in range(3))
            cv2.polylines(img, to_px(below.extruded), False, colour, thickness, cv2.LINE_AA, SHIFT)
    layer = layers[index]
    segments, kinds = layer.segments_mm, layer.kinds
    if upto is not None:
        segments, kinds = segments[:upto], kinds[:upto]
    if travels and np.any(kinds == TRAVEL):
        cv2.polylines(img, to_px(segments[kinds == TRAVEL]), False, TRAVEL_RGB, 1, cv2.LINE_AA, SHIFT)
    for k, name in enumerate(_ALL):
        chosen = segments[kinds == k]
        if len(chosen):
            cv2.polylines(img, to_px(chosen), False, COLOURS_RGB[name], thickness, cv2.LINE_AA, SHIFT)
    if head_mm is not None:
        cx = int(round((head_mm[0] - lo[0]) * scale + off[0]))
        cy = int(round((hi[1] - head_mm[1]) * scale + off[1]))
        radius = max(3, thickness + 2)
        cv2.circle(img, (cx, cy), radius, HEAD_RGB, max(1, radius // 3), cv2.LINE_AA)
    return img


def legend(layer: LayerPaths | None = None, *, travels: bool = False) -> Text:
    """One line per kind present in ``layer`` (all kinds without one), in its colour."""
    present = set(np.unique(layer.kinds).tolist()) if layer is not None and len(layer.kinds) else None
    text = Text()
    for k, name in enumerate(_ALL):
        if present is not None and k not in present:
            continue
        r, g, b = COLOURS_RGB[name]
        text.append("██ ", style=f"rgb({r},{g},{b})")
        text.append(NAMES[name] + "\n")
    if travels:
        text.append("── ", style="rgb(150,150,150)")
        text.append("travel\n")
    text.append("░░ ", style="rgb(110,110,120)")
    text.append("layers below")
    return text
