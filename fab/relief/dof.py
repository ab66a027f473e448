"""DOF (section 6): each pixel's value spread evenly over its circle of confusion, fast.

CoC = μ·|D_orig - focalDepth| (diameter, px), capped at ``coc_max_px``. Pixel p spreads value/n_p
over the n_p pixels within radius CoC/2; the output at q is what q received divided by the weight
it received. No leaking: a pixel behind the focal plane does not spread onto a pixel whose circle
of confusion is less than half its own (a clearly sharper pixel, which is then in front of it: an
in-focus object is never veiled by the background behind it, while background pixels of nearly
the same depth still blur into each other). Pixels in front of the focal plane do spread over
sharper ones behind them, as a blurred foreground does.

Fast version: pixels are grouped by their disc radius into layers (exact disc shapes up to
radius 2, then about four layers per octave; a pixel takes the largest layer radius not above its
own). Each layer is one multi-channel disc filter of (value·w, w) for the pixels in front of and
behind focus; the no-leak rule is a mask on the receiving pixels (radius ≥ half the layer's).
Layers of radius ≥ 5 px are filtered at a coarser grid (2, 4, ... times), where the disc keeps at
least 2.5 px radius, and upsampled. Value and weight go through the same filters, so a constant
map stays exactly constant, and μ = 0 is exactly the identity.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

# Disc radii of the layers (px). Below 2 every distinct discrete disc is a layer.
_EXACT_RADII = (0.0, 1.0, math.sqrt(2.0), 2.0, math.sqrt(5.0), math.sqrt(8.0), 3.0)
_COARSE_FROM_PX = 5.0
# A pixel behind focus does not spread onto pixels whose CoC is below this share of its own.
SHARPER = 0.5


def coc_diameter_px(depth, mu_px: float, focal_depth: float, coc_max_px: float) -> np.ndarray:
    """Circle-of-confusion diameter per pixel: min(μ·|D - f|, cap), float32."""
    away = np.abs(np.asarray(depth, dtype=np.float32) - np.float32(focal_depth))
    return np.minimum(np.float32(mu_px) * away, np.float32(coc_max_px))


def layer_radii(max_radius_px: float) -> list[float]:
    """Layer radii (px) up to ``max_radius_px``: every distinct disc up to 3 px, then coarser."""
    radii = list(_EXACT_RADII) + [4.0, 5.0, 6.0, 7.0, 8.0]
    while radii[-1] <= max_radius_px:
        radii.append(radii[-1] * 2.0 ** 0.25)
    keep = [r for r in radii if r <= max_radius_px + 1e-6]
    if keep[-1] >= _EXACT_RADII[-1] and keep[-1] < max_radius_px - 1e-6:
        keep.append(radii[len(keep)])  # the layer above, to blend towards
    return keep


def disc_kernel(radius_px: float) -> np.ndarray:
    """The pixels within ``radius_px`` of the centre, each 1/n (n = their number)."""
    ri = int(math.floor(radius_px + 1e-6))
    yy, xx = np.mgrid[-ri : ri + 1, -ri : ri + 1]
    disc = (yy * yy + xx * xx <= (radius_px + 1e-6) ** 2).astype(np.float32)
    return disc / disc.sum()


def dof(relief: np.ndarray, depth: np.ndarray, mu_px: float, focal_depth: float, coc_max_px: float) -> np.ndarray:
    """The DOF-blurred ``relief`` (float32, same shape) for depths ``depth`` (larger = nearer)."""
    relief = np.asarray(relief, dtype=np.float32)
    depth = np.asarray(depth, dtype=np.float32)
    radius = coc_diameter_px(depth, mu_px, focal_depth, coc_max_px) / np.float32(2.0)
    max_radius = float(radius.max()) if radius.size else 0.0
    if max_radius < 1.0:
        return relief.copy()
    radii = layer_radii(max_radius)
    lower, upper_share = _layer_shares(radius, radii)
    behind = depth < np.float32(focal_depth)

    rows, cols = relief.shape
    num = np.zeros((rows, cols), np.float32)
    den = np.zeros((rows, cols), np.float32)
    in_layer0 = lower == 0
    num[in_layer0] = relief[in_layer0]  # radius 0: only the pixel itself, weight 1
    den[in_layer0] = 1.0
    for index in range(1, len(radii)):
        share = np.where(lower == index, np.float32(1.0) - upper_share, np.float32(0.0))
        share += np.where(lower == index - 1, upper_share, np.float32(0.0))
        front = np.where(behind, np.float32(0.0), share)
        back = np.where(behind, share, np.float32(0.0))
        planes, parts = [], []
        for name, w in (("front", front), ("back", back)):
            if w.any():
                planes += [relief * w, w]
                parts.append(name)
        if not planes:
            continue
        spread = _disc_filter(cv2.merge(planes), radii[index]).reshape(rows, cols, -1)
        for k, name in enumerate(parts):
            if name == "front":
                num += spread[..., 2 * k]
                den += spread[..., 2 * k + 1]
            else:
                # no leaking onto clearly sharper pixels (radius below half the layer's)
                receives = (radius >= np.float32(radii[index] * SHARPER)).astype(np.float32)
                num += spread[..., 2 * k] * receives
                den += spread[..., 2 * k + 1] * receives
    out = relief.copy()
    ok = den > 0
    out[ok] = num[ok] / den[ok]
    return out


def _layer_shares(radius: np.ndarray, radii: list[float]):
    """Per pixel: the layer at or below its radius, and the share it gives the layer above.

    Up to 3 px every disc shape is a layer, so the pixel goes whole into its own; beyond, its
    weight is split linearly between the two layers around its radius.
    """
    edges = np.asarray(radii, dtype=np.float32)
    lower = np.searchsorted(edges, radius + np.float32(1e-6), side="right") - 1
    upper_share = np.zeros(radius.shape, np.float32)
    coarse = (edges[lower] >= np.float32(_EXACT_RADII[-1])) & (lower + 1 < len(radii))
    if coarse.any():
        lo = edges[lower[coarse]]
        hi = edges[lower[coarse] + 1]
        upper_share[coarse] = np.clip((radius[coarse] - lo) / (hi - lo), 0.0, 1.0)
    return lower, upper_share


def _disc_filter(image: np.ndarray, radius_px: float) -> np.ndarray:
    """Scatter (= correlate, the disc is symmetric) ``image`` with a normalised disc; zero outside."""
    rows, cols = image.shape[:2]
    factor = 1
    while radius_px / (factor * 2) >= _COARSE_FROM_PX / 2:
        factor *= 2
    if factor == 1:
        return cv2.filter2D(image, -1, disc_kernel(radius_px), borderType=cv2.BORDER_CONSTANT)
    small_size = (max(1, -(-cols // factor)), max(1, -(-rows // factor)))
    small = cv2.resize(image, small_size, interpolation=cv2.INTER_AREA)
    small = cv2.filter2D(small, -1, disc_kernel(radius_px / factor), borderType=cv2.BORDER_CONSTANT)
    return cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR)
