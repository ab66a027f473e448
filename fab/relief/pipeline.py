"""Photo + depth -> the paper's maps: D_final = DOF(α·D_base + D_detail).

``compute_relief`` is the one entry point the CLI, the demo and the TUI share; the individual maps
live in base.py, detail.py and dof.py as pure array functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import cv2
import numpy as np

from fab.errors import FabError
from fab.progress import Progress, no_progress
from fab.relief import base, detail, dof
from fab.relief.params import ReliefParams


@dataclass(frozen=True)
class ReliefMaps:
    """All maps float32 (rows, cols). ``orig``: the filled depth scaled to [0, 1] (1 = nearest);
    ``base`` in [0, d_max]; ``detail`` = β·I_contrast + γ·E; ``final`` in [0, 1], larger = higher.
    ``focal_depth`` is the focal depth used (resolved when the parameters left it unset)."""

    orig: np.ndarray
    base: np.ndarray
    detail: np.ndarray
    final: np.ndarray
    focal_depth: float
    contrast: Optional[np.ndarray] = None  # I_contrast
    edges: Optional[np.ndarray] = None  # E
    printable: Optional[object] = None  # fab.relief.printable.Printable of ``final``, with a printer
    params: Optional[ReliefParams] = None  # the parameters used: focal depth, β and γ resolved
    footprint: Optional[np.ndarray] = None  # bool, a cut-out relief's material (None: all of it)


def normalize_depth(depth: np.ndarray, valid_mask: Optional[np.ndarray] = None) -> np.ndarray:
    """Depth scaled so the farthest measured pixel is 0 and the nearest 1 (float32, clipped)."""
    depth = np.asarray(depth, dtype=np.float32)
    measured = np.isfinite(depth)
    if valid_mask is not None and (valid_mask & measured).any():
        measured &= valid_mask
    if measured.all():
        lo, hi = float(depth.min()), float(depth.max())
    elif measured.any():
        sample = depth[measured]
        lo, hi = float(sample.min()), float(sample.max())
    else:
        raise FabError("depth", "has no finite values")
    if hi <= lo:
        return np.zeros_like(depth)
    out = np.subtract(depth, np.float32(lo))
    out *= np.float32(1.0 / (hi - lo))
    return np.clip(out, 0.0, 1.0, out=out)


def auto_focal_depth(depth01: np.ndarray, valid_mask: Optional[np.ndarray] = None) -> float:
    """Median depth of the central third of the picture (where a photographer puts the subject)."""
    rows, cols = depth01.shape
    ys, xs = slice(rows // 3, max(rows // 3 + 1, 2 * rows // 3)), slice(cols // 3, max(cols // 3 + 1, 2 * cols // 3))
    centre = depth01[ys, xs]
    if valid_mask is not None and valid_mask[ys, xs].any():
        centre = centre[valid_mask[ys, xs]]
    return float(np.median(centre))


def focal_depth_at(depth01: np.ndarray, x_px: int, y_px: int, radius_px: int = 2) -> float:
    """The focal depth (in [0, 1]) of image point (x, y): the median normalised depth around it."""
    rows, cols = depth01.shape
    if not (0 <= x_px < cols and 0 <= y_px < rows):
        raise FabError("--focus", f"point {x_px},{y_px} lies outside the {cols}×{rows} image")
    patch = depth01[max(0, y_px - radius_px) : y_px + radius_px + 1, max(0, x_px - radius_px) : x_px + radius_px + 1]
    return float(np.median(patch))


def smooth(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """The paper's 'basic smoothing of intermediate maps' against equalisation noise."""
    if sigma_px <= 0:
        return image
    return cv2.GaussianBlur(image, (0, 0), sigmaX=sigma_px, borderType=cv2.BORDER_REPLICATE)


def normalize01(image: np.ndarray) -> np.ndarray:
    lo, hi = float(image.min()), float(image.max())
    if hi <= lo:
        return np.zeros_like(image, dtype=np.float32)
    out = np.subtract(image, np.float32(lo), dtype=np.float32)
    out *= np.float32(1.0 / (hi - lo))
    return out


def compute_relief(
    image_gray: np.ndarray,
    depth: np.ndarray,
    params: ReliefParams = ReliefParams(),
    valid_mask: Optional[np.ndarray] = None,
    progress: Progress = no_progress,
    maps: Optional[Callable] = None,
    printer=None,
    heights=None,
) -> ReliefMaps:
    """The paper's relief maps for a photo (float [0, 1]) and its filled depth (larger = nearer).

    ``depth`` may be in any units; it is scaled to [0, 1] over the measured (``valid_mask``) pixels.
    ``maps`` swaps in other implementations of the three maps (the literal reference, in tests).
    ``printer`` (a fab.relief.printable.PrintGeometry for this image's width): the γ·E edges are
    raised to a layer or dropped, and ``ReliefMaps.printable`` is the printable D_final.
    ``heights`` (a fab.relief.heights.PrintHeights; a ``printer`` brings its own): the print's
    vertical scale, for β and γ given in mm or layers (``detail_mm`` ...).

    D_final is scaled to [0, 1] by the range of the blend before the DOF: the blur only averages,
    so in-focus pixels keep the height they have without DOF.
    """
    image = np.asarray(image_gray, dtype=np.float32)
    if image.ndim != 2 or image.shape != np.shape(depth):
        raise ValueError(f"image {image.shape} and depth {np.shape(depth)} must be 2-D of one shape")
    impl = maps or FAST
    width = image.shape[1]
    px = lambda name: params.px(name, width)  # noqa: E731 - sizes for this image's width

    orig = normalize_depth(depth, valid_mask)
    focal = params.focal_depth if params.focal_depth is not None else auto_focal_depth(orig, valid_mask)

    progress("depth-weighted CLAHE", 0.0)
    d_base = smooth(impl.base(orig, px("window_px"), params.bins, params.clip, params.spread_k, focal, params.d_max), px("smooth_sigma_px"))
    progress("depth-weighted CLAHE", 1.0)
    progress("detail map", 0.0)
    # in this thread: the photo's maps in a second one measured slower (OpenCV threads itself)
    contrast, edges = detail_inputs(image, params, width, impl)
    if params.spelled_as("beta") or params.spelled_as("gamma"):
        # solved on the maps as they are, so that the unitless β and γ written down give this relief
        # again; raising the edges below (printer-aware) then takes ~1-2 % off every height
        from fab.relief.heights import PrintHeights, resolve_weights

        heights = PrintHeights(printer.relief_mm, printer.layer_mm) if printer is not None else heights
        params = resolve_weights(params, d_base, contrast, edges, heights)
    d_detail = detail.detail_map(contrast, edges, params.beta, params.gamma)
    blended = np.multiply(d_base, np.float32(params.alpha))
    blended += d_detail
    if printer is not None and params.gamma != 0:
        from fab.relief.printable import printable_edges

        span = float(blended.max() - blended.min())
        if span > 0:
            edges = printable_edges(edges, params.gamma, printer.relief_mm / span, printer.layer_mm)
            d_detail = detail.detail_map(contrast, edges, params.beta, params.gamma)
            blended = np.multiply(d_base, np.float32(params.alpha))
            blended += d_detail
    progress("detail map", 1.0)

    progress("depth of field", 0.0)
    blurred = impl.dof(blended, orig, px("dof_mu_px"), focal, px("coc_max_px"))
    final = normalize_like(blurred, blended)
    footprint = None
    if params.background_depth is not None:  # beyond it, a flat background of its own height, or none
        background = orig < np.float32(params.background_depth)
        final[background] = np.float32(params.background_height)
        if params.cutout:
            footprint = ~background
            if not footprint.any():
                raise FabError("--background-depth", f"{params.background_depth:g}: the cut-out leaves nothing (every pixel is farther)")
    progress("depth of field", 1.0)
    printable = None
    if printer is not None:
        from fab.relief.printable import printable_relief

        progress("printer-aware relief", None)
        printable = printable_relief(final, printer, footprint=footprint)
    return ReliefMaps(orig=orig, base=d_base, detail=d_detail, final=final, focal_depth=float(focal), contrast=contrast,
                      edges=edges, printable=printable, params=params.replace(focal_depth=float(focal)),
                      footprint=footprint if printable is None else printable.footprint)


def normalize_like(image: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``image`` scaled by the range of ``reference`` to [0, 1] (clipped): the DOF's output by its
    input's range, so that pixels the blur leaves alone keep their height."""
    lo, hi = float(np.nanmin(reference)), float(np.nanmax(reference))
    if hi <= lo:
        return normalize01(image)
    out = np.subtract(image, np.float32(lo), dtype=np.float32)
    out *= np.float32(1.0 / (hi - lo))
    return np.clip(out, 0.0, 1.0, out=out)


def detail_inputs(image: np.ndarray, params: ReliefParams, width: int, impl=None):
    """I_contrast (equalised, lightly smoothed) and E (selective-Gaussian Sobel) of the photo."""
    impl = impl or FAST
    px = lambda name: params.px(name, width)  # noqa: E731
    contrast = impl.base(image, px("photo_window_px"), params.bins, params.photo_clip, 0.0, 0.5, 1.0)
    contrast = smooth(contrast, px("smooth_sigma_px"))
    edges = impl.selective(detail.gradient_magnitude(image), px("edge_sigma_px"), params.edge_tau)
    return contrast, edges


@dataclass(frozen=True)
class MapImplementations:
    base: Callable
    selective: Callable
    dof: Callable


FAST = MapImplementations(base=base.depth_weighted_clahe, selective=detail.selective_gaussian_scaled, dof=dof.dof)
