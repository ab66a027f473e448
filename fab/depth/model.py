"""What every depth source produces."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Depth:
    """A reference photo and its depth map, on the same pixel grid.

    ``image_gray``: (rows, cols) float32 luminance in [0, 1].
    ``depth``: (rows, cols) float32, larger = nearer to the camera; invalid pixels already filled.
    ``valid_mask``: (rows, cols) bool, True where the depth was measured (not filled).
    ``confidence``: (rows, cols) float32 in [0, 1] (1 for a depth file with no confidence of its own).
    ``source``: a short human description ("motorcycle sample", "GDepth in IMG_1234.jpg", ...).
    ``views``: for depth from photos, (photo name, share of the reference's pixels it measured) of
    each neighbour the reference was matched against; empty otherwise.
    """

    image_gray: np.ndarray
    depth: np.ndarray
    valid_mask: np.ndarray
    confidence: np.ndarray
    source: str = ""
    views: tuple = ()

    def __post_init__(self):
        shapes = {a.shape for a in (self.image_gray, self.depth, self.valid_mask, self.confidence)}
        if len(shapes) != 1:
            raise ValueError(f"Depth arrays differ in shape: {sorted(shapes)}")
