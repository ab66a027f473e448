"""Dense depth with pycolmap's PatchMatch stereo, where pycolmap was built with CUDA.

The CPU path (fab.depth.stereo) is what runs on a machine without a GPU; this one is tried first when
``pycolmap.has_cuda`` is True and falls back to it on any failure. Options are relaxed for short
sweeps the same way as the mapper's (small triangulation angles).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from fab.depth import stereo
from fab.progress import Progress, no_progress

log = logging.getLogger(__name__)


def available() -> bool:
    try:
        import pycolmap
    except ImportError:
        return False
    return bool(pycolmap.has_cuda)


def patch_match_options(pycolmap, max_side_px: int):
    opts = pycolmap.PatchMatchOptions()
    opts.max_image_size = max_side_px
    opts.geom_consistency = True
    opts.min_triangulation_angle = 0.25  # default 1°; a hand sweep gives 2–4° in all
    opts.filter_min_triangulation_angle = 0.5  # default 3°
    opts.filter_min_num_consistent = 1  # two photos: the one neighbour is all there is
    return opts


def read_depth_map(path) -> np.ndarray:
    """A COLMAP depth map (``*.geometric.bin``) as float32 rows × cols, 0 where unknown."""
    import pycolmap

    depth_map = pycolmap.DepthMap()
    depth_map.read(str(path))
    return np.asarray(depth_map.to_array(), np.float32)


def reference_depth(images_bgr, workdir, max_side_px: int = 1600, progress: Progress = no_progress):
    """Like :func:`fab.depth.stereo.reference_depth`, from the model ``sfm.reconstruct`` left in
    ``workdir``; returns None where PatchMatch cannot run (no CUDA) or fails."""
    import pycolmap

    workdir = Path(workdir)
    dense = workdir / "dense"
    try:
        progress("dense matching (PatchMatch, GPU)", None)
        pycolmap.undistort_images(dense, workdir / "model", workdir / "images")
        pycolmap.patch_match_stereo(dense, options=patch_match_options(pycolmap, max_side_px))
        depth = read_depth_map(dense / "stereo" / "depth_maps" / "000.png.geometric.bin")
    except Exception as err:  # no CUDA after all, or a failed run: the CPU path takes over
        log.info("PatchMatch stereo did not run: %s", err)
        return None
    return from_depth_map(depth, images_bgr[0])


def from_depth_map(depth: np.ndarray, ref_bgr: np.ndarray):
    """(inverse depth filled, measured mask, confidence, coverage) from a depth map with 0 = unknown."""
    import cv2

    h, w = ref_bgr.shape[:2]
    if depth.shape != (h, w):
        depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
    measured = depth > 0
    if not measured.any():
        return None
    inverse = np.where(measured, 1.0 / np.maximum(depth, 1e-12), np.nan).astype(np.float32)
    filled = stereo.edge_aware_fill(inverse, measured, ref_bgr)
    return filled, measured, stereo.confidence_map(measured, 1.0), {}
