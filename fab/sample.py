"""The embedded sample: Middlebury 2014 "Motorcycle", as scikit-image ships it (no download).

The left photo is the reference image; its ground-truth disparity is the depth (larger = nearer,
unknown pixels are ``inf``). The right photo is there for the photo-sequence path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StereoSample:
    left_rgb: np.ndarray  # (rows, cols, 3) uint8, RGB as scikit-image gives it
    right_rgb: np.ndarray
    disparity_px: np.ndarray  # (rows, cols) float32, larger = nearer, inf where unknown
    name: str = "motorcycle"

    @property
    def left_bgr(self) -> np.ndarray:
        return np.ascontiguousarray(self.left_rgb[..., ::-1])

    @property
    def right_bgr(self) -> np.ndarray:
        return np.ascontiguousarray(self.right_rgb[..., ::-1])

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.disparity_px)


def motorcycle() -> StereoSample:
    import skimage.data

    left, right, disparity = skimage.data.stereo_motorcycle()
    return StereoSample(left_rgb=left, right_rgb=right, disparity_px=disparity.astype(np.float32))
