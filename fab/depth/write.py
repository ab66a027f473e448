"""Writing a depth map: 16-bit PNG (larger = nearer), its confidence and its reference photo."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fab.depth.model import Depth
from fab.errors import FabError


def sidecar_paths(out: Path) -> tuple[Path, Path]:
    """Where the confidence map and the reference image go, beside the depth map."""
    return out.with_name(f"{out.stem}-confidence.png"), out.with_name(f"{out.stem}-image.png")


def preview_path(out: Path) -> Path:
    return out.with_name(f"{out.stem}-preview.png")


def preview(depth: Depth) -> np.ndarray:
    """Photo | depth | confidence side by side (8-bit BGR), for a look before making a relief:
    depth brighter = nearer, confidence brighter = surer, pixels that were filled, not measured,
    tinted red in the depth and confidence panels."""
    import cv2

    photo = np.round(np.clip(depth.image_gray, 0, 1) * 255).astype(np.uint8)
    near = (depth_to_u16(depth.depth, depth.valid_mask) >> 8).astype(np.uint8)
    sure = np.round(np.clip(depth.confidence, 0, 1) * 255).astype(np.uint8)
    filled = ~depth.valid_mask

    def tinted(gray):
        bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
        bgr[filled] = (0.5 * bgr[filled] + np.array([0, 0, 127])).astype(np.uint8)
        return bgr

    gap = np.full((photo.shape[0], 4, 3), 255, np.uint8)
    return np.hstack([cv2.cvtColor(photo, cv2.COLOR_GRAY2BGR), gap, tinted(near), gap, tinted(sure)])


def depth_to_u16(depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Full 16-bit range over the measured depths (filled pixels clipped into it); larger = nearer."""
    ref = depth[valid] if valid.any() else depth.ravel()
    lo, hi = float(ref.min()), float(ref.max())
    scaled = (depth - lo) / (hi - lo) if hi > lo else np.zeros_like(depth)
    return np.round(np.clip(scaled, 0, 1) * 65535).astype(np.uint16)


def write_depth(depth: Depth, out: Path) -> list[Path]:
    """Write the depth map, its confidence, its reference image and the preview, all or none."""
    import cv2

    from fab.outputs import OutputSet

    conf_path, image_path = sidecar_paths(out)
    with OutputSet(out.parent) as outputs:
        for name, array in (
            (out.name, depth_to_u16(depth.depth, depth.valid_mask)),
            (conf_path.name, np.round(np.clip(depth.confidence, 0, 1) * 65535).astype(np.uint16)),
            (image_path.name, np.round(np.clip(depth.image_gray, 0, 1) * 255).astype(np.uint8)),
            (preview_path(out).name, preview(depth)),
        ):
            tmp = outputs.path(name)
            if not cv2.imwrite(str(tmp), array):
                raise FabError(out.parent / name, "could not write the file (is the folder writable?)")
        return outputs.finals
