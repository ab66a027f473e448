"""A reference photo and a depth map from files (or the embedded sample) -> ``Depth``.

Photo: anything OpenCV reads, 8 or 16 bit (or float), colour -> grayscale by luminance.
Depth: 8/16-bit PNG (or any OpenCV image), float TIFF, ``.npy`` and Middlebury ``.pfm``.
Invalid pixels: NaN and ±inf anywhere, 0 in integer images, and ≤ 0 in a distance map; they are
filled from their valid neighbours and reported in ``valid_mask``. Larger = nearer; with
``depth_is_distance`` the map holds distances and is turned into nearness 1/distance (what a
lens's blur is linear in). A depth map of another size is resampled to the photo when the aspect
ratios agree within 1 %.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from fab.depth.model import Depth
from fab.errors import FabError

ASPECT_TOLERANCE = 0.01
# Below this the relief maps' windows (CLAHE tiles, blurs of a few pixels) have nothing to work on.
MIN_SIDE_PX = 16


def read_image_gray(path, max_pixels: int | None = None) -> np.ndarray:
    """The photo as float32 luminance in [0, 1] (shrunk to at most ``max_pixels``)."""
    path = Path(path)
    raw = _imread(path, what="image", max_pixels=max_pixels)
    if raw.ndim == 3:
        if raw.shape[2] == 4:
            raw = cv2.cvtColor(raw, cv2.COLOR_BGRA2BGR)
        if raw.shape[2] == 3:
            raw = cv2.cvtColor(raw, cv2.COLOR_BGR2GRAY)
        else:
            raw = raw[..., 0]
    return _to_unit(raw, path)


def read_depth(path, depth_is_distance: bool = False, max_pixels: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Raw depth (float32, larger = nearer, invalid pixels NaN) and its valid mask (at most
    ``max_pixels``: a larger map is read reduced)."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        try:
            raw = np.load(path, allow_pickle=False, mmap_mode="r")
        except FileNotFoundError:
            raise FabError(path, "no such file") from None
        except (OSError, ValueError) as err:
            raise FabError(path, f"cannot be read as a .npy depth map ({err})") from None
        raw = np.squeeze(raw)
        if raw.ndim != 2 or raw.size == 0 or not (np.issubdtype(raw.dtype, np.number) or raw.dtype == bool):
            raise FabError(path, f"is not a 2-D numeric depth map (shape {raw.shape}, {raw.dtype})")
        if max_pixels and raw.size > max_pixels:  # every k-th sample of the mapped file, never all of it
            k = int(np.ceil((raw.size / max_pixels) ** 0.5))
            raw = raw[::k, ::k]
        raw = np.array(raw)
    else:
        raw = _imread(path, what="depth map", max_pixels=max_pixels)
        if raw.ndim == 3:
            raw = raw[..., 0]  # a depth map stored in a colour image: channels repeat the value
    integer = np.issubdtype(raw.dtype, np.integer) or raw.dtype == bool
    values = raw.astype(np.float32)
    valid = np.isfinite(values)
    if integer:
        valid &= values != 0
    if depth_is_distance:
        valid &= values > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            values = np.where(valid, 1.0 / values, np.nan).astype(np.float32)
    values[~valid] = np.nan
    if not valid.any():
        raise FabError(path, "has no valid depth pixels (all are 0, NaN or infinite)")
    return values, valid


def fill_invalid(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Invalid pixels get a smooth blend of their valid neighbours (push-pull over a pyramid)."""
    values = np.asarray(values, dtype=np.float32)
    if valid.all():
        return values.copy()
    weight = valid.astype(np.float32)
    data = np.where(valid, values, 0.0).astype(np.float32)
    levels = [(data, weight)]
    while min(levels[-1][0].shape) > 1 and levels[-1][1].min() == 0:
        d, w = levels[-1]
        size = (max(1, (d.shape[1] + 1) // 2), max(1, (d.shape[0] + 1) // 2))
        levels.append((cv2.resize(d, size, interpolation=cv2.INTER_AREA), cv2.resize(w, size, interpolation=cv2.INTER_AREA)))
    d, w = levels[-1]
    filled = np.where(w > 0, d / np.maximum(w, 1e-12), float(values[valid].mean())).astype(np.float32)
    for d, w in reversed(levels[:-1]):
        up = cv2.resize(filled, (d.shape[1], d.shape[0]), interpolation=cv2.INTER_LINEAR)
        filled = (d + (1.0 - w) * up).astype(np.float32)  # measured share keeps its own value
    return np.where(valid, values, filled).astype(np.float32)


def resample_to(depth: np.ndarray, valid: np.ndarray, shape, depth_path, image_path) -> tuple[np.ndarray, np.ndarray]:
    """Resample a filled depth map (and its mask) to ``shape`` when the aspect ratios match."""
    rows, cols = depth.shape
    if (rows, cols) == tuple(shape):
        return depth, valid
    want_rows, want_cols = shape
    aspect_depth, aspect_image = cols / rows, want_cols / want_rows
    mismatch = abs(aspect_depth / aspect_image - 1.0)
    if mismatch > ASPECT_TOLERANCE:
        raise FabError(
            depth_path,
            f"is {cols}×{rows} but the image {Path(image_path).name} is {want_cols}×{want_rows}: aspect ratios "
            f"differ by {mismatch * 100:.1f} % (at most 1 %); crop one to match the other",
        )
    shrink = want_cols < cols
    resized = cv2.resize(depth, (want_cols, want_rows), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    mask = cv2.resize(valid.astype(np.uint8), (want_cols, want_rows), interpolation=cv2.INTER_NEAREST) > 0
    return resized.astype(np.float32), mask


def load_image_and_depth(image_path, depth_path, depth_is_distance: bool = False,
                         max_pixels: int | None = None) -> Depth:
    """Read, fill and align a photo and its depth map (``FabError`` naming the file on bad input),
    both at most ``max_pixels``; a photo too small to make a relief of is refused."""
    image = read_image_gray(image_path, max_pixels)
    check_size(image.shape, image_path)
    raw, valid = read_depth(depth_path, depth_is_distance, max_pixels)
    check_size(raw.shape, depth_path)
    filled = fill_invalid(raw, valid)
    filled, valid = resample_to(filled, valid, image.shape, depth_path, image_path)
    return Depth(
        image_gray=image,
        depth=filled,
        valid_mask=valid,
        confidence=np.ones_like(image),
        source=f"{Path(image_path).name} + {Path(depth_path).name}",
    )


def check_size(shape, path) -> None:
    """A picture smaller than ``MIN_SIDE_PX`` on a side has too few pixels for a relief."""
    rows, cols = shape[:2]
    if min(rows, cols) < MIN_SIDE_PX:
        raise FabError(path, f"is {cols}×{rows} px: too small to make a relief of (at least {MIN_SIDE_PX} px a side)")


def sample_depth() -> Depth:
    """The embedded sample: Middlebury 2014 Motorcycle, left photo and ground-truth disparity."""
    from fab.sample import motorcycle

    sample = motorcycle()
    image = cv2.cvtColor(sample.left_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32) / np.float32(255.0)
    valid = sample.valid.copy()
    raw = np.where(valid, sample.disparity_px, np.nan).astype(np.float32)
    return Depth(
        image_gray=image,
        depth=fill_invalid(raw, valid),
        valid_mask=valid,
        confidence=np.ones_like(image),
        source="Middlebury 2014 Motorcycle (scikit-image sample)",
    )


def _imread(path: Path, what: str, max_pixels: int | None = None) -> np.ndarray:
    from fab import images

    return images.read(path, cv2.IMREAD_UNCHANGED, what, max_pixels)


def _to_unit(raw: np.ndarray, path: Path) -> np.ndarray:
    if raw.dtype == np.uint8:
        return raw.astype(np.float32) / np.float32(255.0)
    if raw.dtype == np.uint16:
        return raw.astype(np.float32) / np.float32(65535.0)
    image = raw.astype(np.float32)
    finite = np.isfinite(image)
    if not finite.any():
        raise FabError(path, "has no finite pixel values")
    image[~finite] = 0.0
    if np.issubdtype(raw.dtype, np.floating) and image.max() <= 1.0 and image.min() >= 0.0:
        return image
    lo, hi = float(image.min()), float(image.max())  # other integer or float ranges: stretch
    return ((image - lo) / (hi - lo) if hi > lo else np.zeros_like(image)).astype(np.float32)
