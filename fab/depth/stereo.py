"""Dense depth of the reference photo on the CPU: rectify, semi-global matching, fuse, fill.

For each chosen neighbour the reference and the neighbour are rotated to a common orientation whose
x axis runs along the baseline (so the neighbour always sits to the right and rows are epipolar
lines), matched by OpenCV's StereoSGBM both ways, cleaned by a left-right check, and turned into
inverse depth in the reference camera's own grid. Unmatched pixels along a rectified row are
filled from the farther of their two ends (most are occlusions, which belong to the background).
Neighbours are fused by the median (pixels where they disagree are not trusted), rows nobody matched
take the nearest value, and a weighted median guided by the photo's colours (cv2.ximgproc) puts the
depth edges where the photo has edges.

All inverse depths are in 1 / (SfM units): the scale of a reconstruction is arbitrary.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from fab.progress import Progress, no_progress

INVALID = np.float32(np.nan)


@dataclass(frozen=True)
class Rectification:
    """A rectified pair: reference pixels p map to H_ref @ p, neighbour pixels to H_nb @ p."""

    H_ref: np.ndarray
    H_nb: np.ndarray
    K: np.ndarray  # shared intrinsics of both rectified images
    R_rect: np.ndarray  # rectified-from-reference rotation
    size_px: tuple  # (width, height) of the rectified images
    baseline: float  # in SfM units


def rectify_pair(K: np.ndarray, R: np.ndarray, t: np.ndarray, size_px: tuple, max_growth: float = 1.5) -> Rectification:
    """Rectify the reference (identity pose) against a neighbour at x_nb = R · x_ref + t.

    Both images keep the reference focal length; the canvas is the bounding box of the warped
    reference, at most ``max_growth`` times the original size on each side.
    """
    w, h = size_px
    centre = -R.T @ t  # neighbour's centre in reference coordinates
    baseline = float(np.linalg.norm(centre))
    x = centre / baseline
    z_old = np.array([0.0, 0.0, 1.0])
    y = np.cross(z_old, x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    R_rect = np.stack([x, y, z])  # rows: new axes in reference coordinates
    K_inv = np.linalg.inv(K)
    f = K[0, 0]
    # Bounding box of the warped reference with the principal point at the origin.
    corners = np.array([[0, 0, 1], [w, 0, 1], [0, h, 1], [w, h, 1]], float).T
    K0 = np.array([[f, 0, 0], [0, f, 0], [0, 0, 1]])
    warped = K0 @ R_rect @ K_inv @ corners
    warped = warped[:2] / warped[2]
    lo, hi = warped.min(axis=1), warped.max(axis=1)
    out_w = int(min(np.ceil(hi[0] - lo[0]), max_growth * w))
    out_h = int(min(np.ceil(hi[1] - lo[1]), max_growth * h))
    # Whole-pixel principal point: a pair that is already rectified is then copied, not resampled.
    cx = K[0, 2] + np.round(-lo[0] - max(0.0, (hi[0] - lo[0]) - out_w) / 2 - K[0, 2])
    cy = K[1, 2] + np.round(-lo[1] - max(0.0, (hi[1] - lo[1]) - out_h) / 2 - K[1, 2])
    K_new = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]])
    H_ref = K_new @ R_rect @ K_inv
    H_nb = K_new @ R_rect @ R.T @ K_inv
    return Rectification(H_ref, H_nb, K_new, R_rect, (out_w, out_h), baseline)


def sgbm(left: np.ndarray, right: np.ndarray, min_disp_px: int, num_disp_px: int, block_px: int = 5):
    """Disparities of ``left`` against ``right`` and of ``right`` against ``left`` (float px, NaN = none)."""
    channels = 1 if left.ndim == 2 else left.shape[2]
    num_disp_px = int(16 * max(1, int(np.ceil(num_disp_px / 16))))
    params = dict(
        numDisparities=num_disp_px, blockSize=block_px,
        P1=8 * channels * block_px**2, P2=32 * channels * block_px**2,
        disp12MaxDiff=-1, uniquenessRatio=5, speckleWindowSize=100, speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    matcher = cv2.StereoSGBM_create(minDisparity=int(min_disp_px), **params)
    # SGBM gives up on the first min+num columns; pad both views on that side so the border matches.
    pad = int(min_disp_px) + num_disp_px

    def match(a, b):
        a = cv2.copyMakeBorder(a, 0, 0, pad, 0, cv2.BORDER_CONSTANT, value=0)
        b = cv2.copyMakeBorder(b, 0, 0, pad, 0, cv2.BORDER_CONSTANT, value=0)
        return matcher.compute(a, b)[:, pad:].astype(np.float32) / 16.0

    d_left = match(left, right)
    # The right view's disparities: match the mirrored pair, so the same matcher looks the other way.
    d_right = match(right[:, ::-1].copy(), left[:, ::-1].copy())[:, ::-1]
    d_left[d_left < min_disp_px] = INVALID
    d_right[d_right < min_disp_px] = INVALID
    return d_left, d_right


def left_right_check(d_left: np.ndarray, d_right: np.ndarray, max_diff_px: float = 1.0) -> np.ndarray:
    """True where the left disparity, looked up in the right view, comes back within ``max_diff_px``."""
    h, w = d_left.shape
    cols = np.arange(w)[None, :] - np.nan_to_num(d_left, nan=0.0)
    xr = np.rint(cols).astype(int)
    inside = (xr >= 0) & (xr < w) & np.isfinite(d_left)
    xr = np.clip(xr, 0, w - 1)
    back = d_right[np.arange(h)[:, None], xr]
    with np.errstate(invalid="ignore"):
        return inside & np.isfinite(back) & (np.abs(back - d_left) <= max_diff_px)


def background_fill(disparity: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill each run of unmatched pixels along a rectified row with the farther of its two ends.

    Most holes left by the left-right check are occlusions, and an occluded pixel belongs to the
    background behind the occluding edge: the smaller disparity of the nearest matched pixels.
    """
    h, w = disparity.shape
    cols = np.arange(w)[None, :]
    rows = np.arange(h)[:, None]
    left = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    from_left = np.where(left >= 0, disparity[rows, np.clip(left, 0, w - 1)], np.inf)
    from_right = np.where(right < w, disparity[rows, np.clip(right, 0, w - 1)], np.inf)
    far = np.minimum(from_left, from_right)
    far = np.where(np.isfinite(far), far, np.nan)  # rows with no match at all stay unknown
    return np.where(valid, disparity, far).astype(np.float32)


def nearest_fill(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Each unknown pixel takes the value of the nearest known one (Euclidean)."""
    if known.all() or not known.any():
        return values.astype(np.float32)
    _, labels = cv2.distanceTransformWithLabels((~known).astype(np.uint8), cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    lut = np.concatenate([[np.nan], values[known]]).astype(np.float32)  # labels: known pixels in raster order
    return np.where(known, values, lut[labels]).astype(np.float32)


def guided_median(values: np.ndarray, guide_bgr: np.ndarray, radius_px: int = 7, sigma: float = 25.5) -> np.ndarray:
    """Edge-aware clean-up of a filled map: a weighted median whose weights follow the photo's colours."""
    finite = np.isfinite(values)
    if not finite.all():
        values = np.where(finite, values, np.nanmedian(values) if finite.any() else 0.0)
    scale = float(np.max(np.abs(values))) or 1.0  # the filter quantises: work near unit range
    out = cv2.ximgproc.weightedMedianFilter(guide_bgr, (values / scale).astype(np.float32), radius_px, sigma)
    return (out * scale).astype(np.float32)


def inverse_depth_from_neighbour(ref_bgr, nb_bgr, K, R, t, disparity_range_px, block_px: int = 3):
    """Inverse depth (1/SfM units) of every reference pixel from one neighbour.

    Returns (measured, filled): ``measured`` is NaN where the pair did not match or the left-right
    check failed; ``filled`` has those pixels filled from the background along the rectified rows.
    """
    h, w = ref_bgr.shape[:2]
    rect = rectify_pair(K, R, t, (w, h))
    size = rect.size_px
    left = cv2.warpPerspective(ref_bgr, rect.H_ref, size, flags=cv2.INTER_LINEAR)
    right = cv2.warpPerspective(nb_bgr, rect.H_nb, size, flags=cv2.INTER_LINEAR)
    lo, hi = disparity_range_px
    d_left, d_right = sgbm(left, right, int(np.floor(lo)), int(np.ceil(hi - np.floor(lo))) + 1, block_px)
    good = left_right_check(d_left, d_right)
    # Depth along the reference axis of the point seen at rectified pixel (u, v) with disparity d:
    # Z_rect = f·B/d, and Z_ref = Z_rect · (R_rectᵀ K⁻¹ [u, v, 1])_z.
    u, v = np.meshgrid(np.arange(size[0], dtype=np.float64), np.arange(size[1], dtype=np.float64))
    ray = np.linalg.inv(rect.K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    z_factor = (rect.R_rect.T @ ray)[2].reshape(u.shape)
    f = rect.K[0, 0]
    filled = background_fill(d_left, good)
    to_inverse_depth = 1.0 / (f * rect.baseline * z_factor)

    def back(disparity):  # back to the reference grid: dst(p) = src(H_ref · p)
        return cv2.warpPerspective((disparity * to_inverse_depth).astype(np.float32), rect.H_ref, (w, h),
                                   flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))

    return back(np.where(good, d_left, np.nan)), back(filled)


def disparity_range_px(poses, ref: int, nb: int, margin: float = 0.1) -> tuple[float, float]:
    """Search range in the rectified pair from the sparse points both photos see."""
    R, t = poses.relative(ref, nb)
    rect = rectify_pair(poses.K, R, t, poses.size_px)
    both = np.array([ref in v and nb in v for v in poses.point_views], bool)
    pts = poses.points_world[both] @ poses.rotations[ref].T + poses.translations[ref]
    pts = pts[pts[:, 2] > 0]
    if len(pts) < 8:
        return 0.0, 64.0
    z_rect = (pts @ rect.R_rect.T)[:, 2]
    d = poses.K[0, 0] * rect.baseline / z_rect
    lo, hi = np.percentile(d, [0.5, 99.5])
    span = hi - lo
    # The far background often has few sparse points: search well beyond the farthest of them.
    return max(0.0, min(lo - margin * span - 2, 0.6 * lo)), hi + margin * span + 2


def choose_neighbours(poses, ref: int = 0, max_neighbours: int = 4) -> list[int]:
    """The placed photos that see most of the reference's points with a useful baseline."""
    scores = []
    depth_ref = np.median(poses.depths_in(ref)) if len(poses.depths_in(ref)) else 1.0
    for j in poses.placed:
        if j == ref:
            continue
        shared = sum(1 for v in poses.point_views if ref in v and j in v)
        ratio = np.linalg.norm(poses.centre(j) - poses.centre(ref)) / max(depth_ref, 1e-9)
        # Baselines of 2–20 % of the depth triangulate well; shorter ones are noisy, longer ones occlude.
        usefulness = min(1.0, ratio / 0.02) * min(1.0, 0.2 / max(ratio, 1e-9))
        scores.append((shared * usefulness, ratio, j))
    longest = max(r for _, r, _ in scores)
    # A near-duplicate shot (baseline a small part of the longest) only adds noise to the median.
    useful = sorted((s for s in scores if s[1] >= 0.25 * longest and s[0] > 0), reverse=True)
    return [j for _, _, j in useful[:max_neighbours]] or [max(scores, key=lambda s: s[1])[2]]


def reference_depth(images_bgr, poses, ref: int = 0, max_neighbours: int = 4, block_px: int = 3,
                    progress: Progress = no_progress):
    """Fused inverse depth of photo ``ref`` (filled), the measured mask and a confidence in [0, 1]."""
    neighbours = choose_neighbours(poses, ref, max_neighbours)
    ref_bgr = images_bgr[ref]
    measured_layers, filled_layers = [], []
    for k, j in enumerate(neighbours):
        progress("dense matching", k / len(neighbours))
        R, t = poses.relative(ref, j)
        measured, filled = inverse_depth_from_neighbour(ref_bgr, images_bgr[j], poses.K, R, t,
                                                        disparity_range_px(poses, ref, j), block_px)
        measured_layers.append(measured)
        filled_layers.append(filled)
    progress("dense matching", 1.0)
    progress("fusing and filling holes", None)
    stack = np.stack(measured_layers)
    count = np.isfinite(stack).sum(axis=0)
    if len(neighbours) == 1:  # nothing to fuse (and nanmedian is slow)
        fused, fill = measured_layers[0], filled_layers[0]
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels are expected here
            fused = np.nanmedian(stack, axis=0)
            fill = np.nanmedian(np.stack(filled_layers), axis=0)
    with np.errstate(invalid="ignore"):
        agree = (np.abs(stack - fused) <= 0.05 * np.abs(fused)).sum(axis=0)
    measured = count > 0
    if len(neighbours) > 1:  # where neighbours saw the pixel differently, no one of them is trusted
        measured &= (agree >= np.minimum(2, count))
    if not measured.any():
        return None
    combined = np.where(measured, fused, fill)
    combined = nearest_fill(combined, np.isfinite(combined))  # rows no neighbour matched at all
    result = guided_median(combined, ref_bgr)
    return result, measured, confidence_map(measured, agree / len(neighbours))


def confidence_map(measured: np.ndarray, agreement) -> np.ndarray:
    """Measured pixels: the share of views that agree (at least 0.5: the consistency check passed);
    filled pixels: fading from 0.5 with the distance to the nearest measured pixel."""
    dist_px = cv2.distanceTransform((~measured).astype(np.uint8), cv2.DIST_L2, 3)
    return np.where(measured, np.maximum(agreement, 0.5), 0.5 * np.exp(-dist_px / 8.0)).astype(np.float32)
