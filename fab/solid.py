"""The single description of the printed object, shared by the mesher and the slicer.

The mesh (fab/mesh.py) and the G-code (slicer/) are both derived from a ``Solid`` and nothing else,
so the STL and the G-code always describe the same object.

Geometry (millimetres, object coordinates; placing it on the bed is the slicer's job):
- ``top_mm[r, c]`` is the height above the bed of the top surface at grid node (r, c), base
  included (every value >= ``base_mm``). Node (r, c) sits at x = c·pitch_mm, y = (rows-1-r)·pitch_mm:
  columns run along +X, rows along -Y, so the relief reads upright on the bed. Between nodes the
  surface is the bilinear interpolation of the nodes.
- The footprint is the rectangle [0, width_mm] × [0, depth_mm], minus the ``holes`` (vertical
  cylinders through the whole solid), with vertical side walls and a flat bottom at z = 0.
- A ``frame`` (optional) is a raised border of ``width_mm`` along the outer edge whose top is at
  ``top_mm`` above the bed; the solid there is max(surface, frame top).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Hole:
    center_x_mm: float
    center_y_mm: float
    radius_mm: float


@dataclass(frozen=True)
class Frame:
    width_mm: float
    top_mm: float


@dataclass(frozen=True)
class Solid:
    top_mm: np.ndarray
    pitch_mm: float
    base_mm: float
    frame: Frame | None = None
    holes: tuple[Hole, ...] = field(default_factory=tuple)

    @property
    def rows(self) -> int:
        return int(self.top_mm.shape[0])

    @property
    def cols(self) -> int:
        return int(self.top_mm.shape[1])

    @property
    def width_mm(self) -> float:
        return (self.cols - 1) * self.pitch_mm

    @property
    def depth_mm(self) -> float:
        return (self.rows - 1) * self.pitch_mm

    @property
    def height_mm(self) -> float:
        top = float(np.max(self.top_mm))
        return max(top, self.frame.top_mm) if self.frame else top
