"""A synthetic hand-held phone sequence from the Motorcycle photo and its ground-truth depth.

The Middlebury pair is rectified lab data; a phone sweep is not. :func:`handheld_views` renders what
a hand-held phone would see from a few poses around the reference: small rotations (1–3°) and
translations (1–5 cm), exposure and white-balance changes between shots, sensor noise and JPEG at
phone quality, at the photo's own size (741×500) with its EXIF focal length. The scene is the
ground truth made metric with the dataset's calibration (f = 3979.911 px, baseline 193.001 mm,
doffs 124.343 px at full size; the scikit-image pair is a quarter of it). Each view is a forward
warp with a z-buffer; disocclusions stay holes (black, then noise), as nothing in the reference
says what lies behind an edge.

Used by ``python -m benchmarks depth`` and the tests (they render fewer, smaller views).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

# Middlebury 2014 Motorcycle calibration, at the quarter size scikit-image ships.
FOCAL_PX = 3979.911 / 4
CX_PX, CY_PX = 1244.772 / 4, 1019.507 / 4
DOFFS_PX = 124.343 / 4
BASELINE_M = 0.193001
JPEG_QUALITY = 85  # what phones save at, roughly (most sit between 80 and 92)


@dataclass(frozen=True)
class View:
    image_bgr: np.ndarray  # the JPEG-compressed photo, decoded
    jpeg: bytes
    R: np.ndarray  # x_view = R · x_ref + t (metres)
    t_m: np.ndarray


def scene_depth_m(disparity_px: np.ndarray) -> np.ndarray:
    """Metric depth of the reference pixels (unknown ground truth filled from the farther side)."""
    d = np.asarray(disparity_px, np.float32)
    known = np.isfinite(d)
    # Unknown pixels are mostly occluded background: take the smallest known disparity nearby.
    filled = np.where(known, d, np.inf).astype(np.float32)
    for _ in range(64):
        if np.isfinite(filled).all():
            break
        eroded = cv2.erode(np.where(np.isfinite(filled), filled, 1e9).astype(np.float32), np.ones((3, 3), np.uint8))
        grow = ~np.isfinite(filled) & (eroded < 1e9)
        filled[grow] = eroded[grow]
    filled[~np.isfinite(filled)] = float(np.nanmin(d[known]))
    return FOCAL_PX * BASELINE_M / (filled + DOFFS_PX)


def intrinsics() -> np.ndarray:
    return np.array([[FOCAL_PX, 0, CX_PX], [0, FOCAL_PX, CY_PX], [0, 0, 1]])


def render(image_bgr: np.ndarray, depth_m: np.ndarray, R: np.ndarray, t_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The reference photo seen from x_view = R · x_ref + t: (image, seen mask). Nearer points win;
    pixels nothing lands on (disocclusions, more than a crack wide) stay black and unseen."""
    h, w = depth_m.shape
    K = intrinsics()
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.linalg.inv(K) @ np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    X = rays * depth_m.ravel()
    Xv = R @ X + t_m.reshape(3, 1)
    p = K @ Xv
    u, v, z = p[0] / p[2], p[1] / p[2], Xv[2]
    ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
    ok = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h) & (z > 0)
    idx = np.nonzero(ok)[0]
    idx = idx[np.argsort(-z[idx], kind="stable")]  # far first: near points overwrite
    src_x = np.full((h, w), np.nan, np.float32)
    src_y = np.full((h, w), np.nan, np.float32)
    near = np.zeros((h, w), np.float32)
    # Sub-pixel source position: the splat's rounding moved the point by (ui - u, vi - v).
    src_x[vi[idx], ui[idx]] = xs.ravel()[idx] + (ui[idx] - u[idx])
    src_y[vi[idx], ui[idx]] = ys.ravel()[idx] + (vi[idx] - v[idx])
    near[vi[idx], ui[idx]] = 1.0 / z[idx]
    # Cracks (one pixel nothing rounded onto): take the nearest-depth neighbour's source, offset.
    for _ in range(2):
        hole = np.isnan(src_x)
        best = np.zeros((h, w), np.float32)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dx == dy == 0:
                    continue
                nx = np.roll(np.roll(src_x, dy, 0), dx, 1)
                ny = np.roll(np.roll(src_y, dy, 0), dx, 1)
                nn = np.roll(np.roll(near, dy, 0), dx, 1)
                take = hole & np.isfinite(nx) & (nn > best)
                # the neighbour at (y - dy, x - dx) maps to source s; this pixel is one step further
                src_x[take], src_y[take] = nx[take] - dx, ny[take] - dy
                best[take] = nn[take]
        near = np.where(np.isnan(near) | (near == 0), best, near)
        if _ == 0:
            # a hole wider than a crack after one pass is a disocclusion: keep it a hole
            closed = cv2.morphologyEx(np.isnan(src_x).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
            src_x[closed > 0] = np.nan
            src_y[closed > 0] = np.nan
    seen = np.isfinite(src_x)
    out = cv2.remap(image_bgr, np.nan_to_num(src_x, nan=-10).astype(np.float32),
                    np.nan_to_num(src_y, nan=-10).astype(np.float32), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    out[~seen] = 0
    return out, seen


def phone_look(image_bgr: np.ndarray, rng, gain: float, white_balance, noise_dn: float = 2.0,
               quality: int = JPEG_QUALITY) -> tuple[np.ndarray, bytes]:
    """Exposure and white balance, shot and read noise, then JPEG: (decoded image, JPEG bytes)."""
    x = image_bgr.astype(np.float32) * gain * np.asarray(white_balance, np.float32)[None, None, :]
    # Photon noise grows with the signal (√), read noise is flat.
    x = x + rng.normal(0.0, 1.0, x.shape).astype(np.float32) * np.sqrt(noise_dn**2 + 0.15 * np.maximum(x, 0))
    x = np.clip(np.rint(x), 0, 255).astype(np.uint8)
    ok, data = cv2.imencode(".jpg", x, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return cv2.imdecode(data, cv2.IMREAD_COLOR), data.tobytes()


def handheld_poses(n_views: int, rng) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses of ``n_views`` shots around the reference: rotations 1–3°, translations 1–5 cm, spread
    over directions the way a hand sweeps (mostly sideways and up, a little forward)."""
    poses = []
    for k in range(n_views):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R = cv2.Rodrigues(axis * np.radians(rng.uniform(1.0, 3.0)))[0]
        angle = 2 * np.pi * (k + rng.uniform(-0.25, 0.25)) / n_views
        direction = np.array([np.cos(angle), 0.6 * np.sin(angle), rng.uniform(-0.2, 0.2)])
        centre = direction / np.linalg.norm(direction) * rng.uniform(0.01, 0.05)
        poses.append((R, -R @ centre))  # x_view = R (x_ref - centre)
    return poses


def handheld_views(image_bgr: np.ndarray, disparity_px: np.ndarray, n_views: int = 6, seed: int = 0,
                   quality: int = JPEG_QUALITY) -> list[View]:
    """The reference (index 0, as a phone saved it) and ``n_views - 1`` hand-held views of it."""
    rng = np.random.default_rng(seed)
    depth_m = scene_depth_m(disparity_px)
    shots = [(np.eye(3), np.zeros(3))] + handheld_poses(n_views - 1, rng)
    views = []
    for k, (R, t) in enumerate(shots):
        seen_image = image_bgr if k == 0 else render(image_bgr, depth_m, R, t)[0]
        gain = 1.0 if k == 0 else rng.uniform(0.8, 1.2)
        wb = (1.0, 1.0, 1.0) if k == 0 else rng.uniform(0.94, 1.06, 3)
        decoded, data = phone_look(seen_image, rng, gain, wb, quality=quality)
        views.append(View(decoded, data, R, t))
    return views


def focal_35mm(width_px: int = 741) -> int:
    """The EXIF FocalLengthIn35mmFilm of the camera (36 mm across the long side), whole mm."""
    return round(FOCAL_PX / width_px * 36)


def write_views(views: list[View], folder, make: str = "Synthetic", model: str = "Hand-held") -> list:
    """The views as JPEG files (with EXIF Make, Model and FocalLengthIn35mmFilm) in ``folder``."""
    from PIL import Image  # Pillow comes with scikit-image

    folder = Path(folder)
    paths = []
    w = views[0].image_bgr.shape[1]
    for k, view in enumerate(views):
        path = folder / f"IMG_{k + 1:04d}.jpg"
        with Image.open(io.BytesIO(view.jpeg)) as im:
            exif = Image.Exif()
            exif[0x010F], exif[0x0110] = make, model
            exif.get_ifd(0x8769)[0xA405] = focal_35mm(w)
            im.save(path, exif=exif, quality="keep")  # the same JPEG data, EXIF added
        paths.append(path)
    return paths
