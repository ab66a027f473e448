"""The kinds of path and the layer of ordered toolpaths the slicer hands to ``slicer.gcode``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


WALL_OUTER = "WALL-OUTER"
WALL_INNER = "WALL-INNER"
SKIN = "SKIN"
FILL = "FILL"
SKIRT = "SKIRT"
KINDS = (WALL_OUTER, WALL_INNER, SKIN, FILL, SKIRT)


@dataclass(slots=True)
class Toolpath:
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
    via_mm: np.ndarray | None = None  # per path: (x, y) the travel to it passes first, NaN: straight (None: all)
    point_flow: np.ndarray | None = None  # per point: share of its path's width there (None: all 1); a segment takes its ends' mean

    def segment_flow(self) -> np.ndarray:
        """Per point: the share of its path's width on the segment that ends there (1 at a path's start)."""
        if self.point_flow is None:
            return np.ones(len(self.points_mm))
        f = np.ones(len(self.points_mm))
        f[1:] = 0.5 * (self.point_flow[1:] + self.point_flow[:-1])
        f[self.starts[:-1]] = 1.0
        return f

    def path_widths_mm(self) -> np.ndarray:
        w = np.full(len(self.kind), self.width_mm)
        return w if self.flow is None else w * self.flow

    @property
    def paths(self) -> list[Toolpath]:
        s = self.starts
        w = self.path_widths_mm()
        return [Toolpath(KINDS[self.kind[j]], self.points_mm[s[j]:s[j + 1]], float(w[j]), bool(self.retract[j]))
                for j in range(len(self.kind))]

    def prepend(self, paths: list[Toolpath]) -> None:
        if not paths:
            return
        pts = [p.points_mm for p in paths]
        sizes = np.array([len(p) for p in pts])
        self.points_mm = np.concatenate(pts + [self.points_mm])
        self.starts = np.concatenate([[0], np.cumsum(sizes), self.starts[1:] + sizes.sum()])
        self.kind = np.concatenate([[KINDS.index(p.kind) for p in paths], self.kind]).astype(np.int8)
        self.retract = np.concatenate([[p.retract for p in paths], self.retract]).astype(bool)
        if self.via_mm is not None:
            self.via_mm = np.concatenate([np.full((len(paths), 2), np.nan), self.via_mm])
        if self.flow is not None:
            self.flow = np.concatenate([[p.width_mm / self.width_mm for p in paths], self.flow])
        if self.point_flow is not None:
            self.point_flow = np.concatenate([np.ones(sizes.sum()), self.point_flow])
