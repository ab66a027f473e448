"""D_detail = β·I_contrast + γ·E (section 5), fast.

G is the Sobel gradient magnitude of the photo (the paper's 3×3 M_x, M_y), scaled so that a
black-to-white step edge is 1 and clipped there. E is G after the selective Gaussian: each pixel
becomes the Gaussian-weighted mean of those neighbours (within 2.5σ, inside the image) whose value
differs from its own by at most τ, so steps larger than τ stay sharp and noise below τ is smoothed.
I_contrast is the photo after adaptive histogram equalisation (the CLAHE of base.py with k = 0).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from fab.relief.base import depth_weighted_clahe

# Pad value outside the image: farther than any τ from every value, so it is never averaged in.
_OUTSIDE = np.float32(1e30)
# Above this σ the selective Gaussian runs on a shrunk image (selective_gaussian_scaled).
FULL_RES_SIGMA_PX = 1.2
# The kernel is the disk of this many σ (weight e^-3.1 = 4 % at its rim), and never less than the
# four nearest neighbours.
TRUNCATE = 2.5


def kernel_radius_px(sigma_px: float) -> float:
    return max(1.0, TRUNCATE * sigma_px)


def gradient_magnitude(image: np.ndarray) -> np.ndarray:
    """Sobel |∇I| of a [0, 1] image, 1 = a black/white step edge (which gives 4 raw), float32."""
    image = np.asarray(image, dtype=np.float32)
    gx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    return np.minimum(cv2.magnitude(gx, gy) * np.float32(0.25), np.float32(1.0))


def selective_gaussian(values: np.ndarray, sigma_px: float, tau: float) -> np.ndarray:
    """Gaussian mean over neighbours within τ of the centre value (the paper's selective Gaussian).

    Exact: one pass per offset pair of the disk kernel; the mask |v(q) - v(p)| ≤ τ is symmetric,
    so each pair's mask serves both of its pixels.
    """
    values = np.asarray(values, dtype=np.float32)
    if sigma_px <= 0:
        return values.copy()
    rows, cols = values.shape
    reach_px = kernel_radius_px(sigma_px)
    r = int(math.floor(reach_px))
    padded = np.full((rows + 2 * r, cols + 2 * r), _OUTSIDE, np.float32)
    padded[r : r + rows, r : r + cols] = values
    num = np.zeros_like(padded)
    den = np.zeros_like(padded)
    centre_num = num[r : r + rows, r : r + cols]
    centre_den = den[r : r + rows, r : r + cols]
    centre_den += np.float32(1.0)
    centre_num += values
    tau32 = float(np.float32(tau))
    for dy in range(0, r + 1):
        for dx in range(-r, r + 1):
            if (dy == 0 and dx <= 0) or dy * dy + dx * dx > reach_px * reach_px:
                continue  # each unordered pair once, inside the disk
            w = math.exp(-(dy * dy + dx * dx) / (2.0 * sigma_px * sigma_px))
            other = padded[r + dy : r + dy + rows, r + dx : r + dx + cols]
            diff = cv2.absdiff(other, values)
            _, mask = cv2.threshold(diff, tau32, w, cv2.THRESH_BINARY_INV)  # w where diff ≤ τ
            # p gets q = p + (dy, dx); q gets p.
            cv2.accumulate(mask, centre_den)
            cv2.accumulateProduct(mask, other, centre_num)
            cv2.accumulate(mask, den[r + dy : r + dy + rows, r + dx : r + dx + cols])
            cv2.accumulateProduct(mask, values, num[r + dy : r + dy + rows, r + dx : r + dx + cols])
    return centre_num / centre_den


def edge_map(image: np.ndarray, sigma_px: float, tau: float) -> np.ndarray:
    """E: the selective-Gaussian-smoothed Sobel magnitude of the photo, in [0, 1]."""
    return selective_gaussian(gradient_magnitude(image), sigma_px, tau)


def selective_gaussian_scaled(values: np.ndarray, sigma_px: float, tau: float) -> np.ndarray:
    """The selective Gaussian; for σ above FULL_RES_SIGMA_PX on the image shrunk ⌈σ/that⌉ times
    (area average) and enlarged back, as its cost grows with σ² (large photos, scaled sizes).

    Shrinking averages thin edges away (at 1024×768 the strongest 1 % of E fell from 0.42 to 0.31),
    while the full-resolution filter leaves every step larger than τ sharp. So what the shrink lost
    where it differs from the image by more than τ (those steps) is put back at full resolution:
    the strongest 1 % then come out at 0.41 (tests/test_relief_detail.py states the bounds)."""
    factor = max(1, math.ceil(sigma_px / FULL_RES_SIGMA_PX - 1e-9))
    if factor == 1:
        return selective_gaussian(values, sigma_px, tau)
    values = np.asarray(values, dtype=np.float32)
    rows, cols = values.shape
    small = cv2.resize(values, (max(1, -(-cols // factor)), max(1, -(-rows // factor))), interpolation=cv2.INTER_AREA)
    lost = values - cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR)
    steps = cv2.threshold(np.abs(lost), float(np.float32(tau)), 1.0, cv2.THRESH_BINARY)[1]
    smoothed = cv2.resize(selective_gaussian(small, sigma_px / factor, tau), (cols, rows), interpolation=cv2.INTER_LINEAR)
    lost *= steps
    smoothed += lost
    return smoothed


def contrast_image(image: np.ndarray, window_px: float, bins: int, clip: float) -> np.ndarray:
    """I_contrast: adaptive histogram equalisation of the photo, in [0, 1]."""
    return depth_weighted_clahe(image, window_px=window_px, bins=bins, clip=clip, spread_k=0.0)


def detail_map(i_contrast: np.ndarray, edges: np.ndarray, beta: float, gamma: float) -> np.ndarray:
    """D_detail = β·I_contrast + γ·E."""
    out = np.multiply(i_contrast, np.float32(beta), dtype=np.float32)
    out += np.float32(gamma) * edges
    return out
