"""Toolpaths of one layer, stage by stage: the region and its walls (``region``), gap fill
(``gaps``), infill and skin (``fill``), their order (``order``), which travels retract
(``travel``), skirt and brim (``adhesion``); the path kinds and the layer they fill (``types``).

All geometry is computed in the layer raster's pixel coordinates (see ``slicer.layers``) and turned
into bed millimetres at the end.
"""

from slicer.paths.adhesion import skirt_loops
from slicer.paths.fill import fill_runs
from slicer.paths.gaps import _trace_skeleton  # noqa: F401  (tested on its own)
from slicer.paths.order import order_layer
from slicer.paths.region import RegionGeometry, region_geometry
from slicer.paths.travel import comb, mark_retractions
from slicer.paths.types import FILL, KINDS, SKIN, SKIRT, WALL_INNER, WALL_OUTER, Layer, Toolpath

__all__ = ["FILL", "KINDS", "SKIN", "SKIRT", "WALL_INNER", "WALL_OUTER", "Layer", "Toolpath", "RegionGeometry",
           "region_geometry", "fill_runs", "order_layer", "mark_retractions", "comb", "skirt_loops"]
