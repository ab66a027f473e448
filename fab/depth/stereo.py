"""Dense depth of the reference photo on the CPU: rectify, semi-global matching, fuse, fill.

The reference is matched against every usable neighbour. For each, both photos are rotated to a
common orientation whose x axis runs along the baseline (so the neighbour always sits to the right
and rows are epipolar lines), brought to the same exposure and white balance (from the colours at
their shared sparse points), lightly denoised (a bilateral filter: sensor noise and JPEG blocks are
not texture), and matched by OpenCV's StereoSGBM both ways at twice the width (a pixel of
disparity is then two: finer sub-pixel steps, and near edges fattened half as far). The search
range starts from the sparse points with a margin of their spread; where matches pile up on an
end of it and more lie beyond once it is widened, it is widened, and matches left on an end count
as saturated, not measured. A left-right check cleans the result, which is turned into inverse
depth in the reference's grid.

Neighbours are fused per pixel: a weighted median (weight (f·B)², the inverse variance of an inverse
depth seen over baseline B), then the weighted mean of the views within a pixel of disparity of it;
where two or more views saw a pixel and fewer than two agree, nobody is trusted. Only pixels some
neighbour measured (inside its view, past the left-right check) count as measured: borders only the
reference sees never do. Holes along a rectified row take the farther of their matched ends (most
are occlusions), or at a border their one matched end; what no row reaches is filled edge-aware
from the measured neighbours (a fast global smoother guided by the photo, normalised by the
measured share, cv2.ximgproc). A weighted median guided by the photo then cleans the whole map, so
depth edges follow the photo's outlines. Confidence says which pixels were filled.

All inverse depths are in 1 / (SfM units): the scale of a reconstruction is arbitrary.
"""

from __future__ import annotations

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
        # P2 half OpenCV's suggested 32: a softer jump penalty fattens the near side of depth edges less
        # and keeps the gaps between near parts (chosen of 8–32 on seeds 1 and 2 of the hand-held
        # sequence: 8.3 → 6.8 % bad-2.0 there; the Motorcycle pair 6.67 → 6.12 %).
        P1=8 * channels * block_px**2, P2=16 * channels * block_px**2,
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
    background behind the occluding edge: the smaller disparity of the nearest matched pixels. A run
    open at one end of the row (a border only the reference sees) takes its one matched end, the
    scene beside it; rows with no match at all stay unknown (NaN) for the edge-aware fill.
    """
    h, w = disparity.shape
    cols = np.arange(w)[None, :]
    rows = np.arange(h)[:, None]
    left = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    from_left = disparity[rows, np.clip(left, 0, w - 1)]
    from_right = disparity[rows, np.clip(right, 0, w - 1)]
    from_left = np.where(left >= 0, from_left, np.inf)
    from_right = np.where(right < w, from_right, np.inf)
    far = np.minimum(from_left, from_right)
    far = np.where(np.isfinite(far), far, np.nan)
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


# A disparity range is saturated when more than this share of a view's matches sit at one end of it.
SATURATED_SHARE = 0.005
# Pairs are matched on images STRETCH times as wide.
STRETCH = 2
# Views within this many of their own pixels of disparity of the fused value agree with it.
AGREE_PX = 1.0
# The bilateral filter before matching: its diameter (px) and its range (grey levels).
DENOISE_PX = 5
DENOISE_GREYS = 10.0


@dataclass(frozen=True)
class ViewDepth:
    """One neighbour's inverse depth on the reference grid (NaN where it measured nothing)."""

    inverse_depth: np.ndarray
    occlusion_fill: np.ndarray  # holes between matches filled from their farther side (NaN at borders)
    weight: float  # (f·B)²: inverse variance of an inverse depth, up to the matching noise
    f_baseline: float  # f·B (px · SfM units): a pixel of disparity is 1 / (f·B) of inverse depth
    range_px: tuple  # the disparity range searched in the end


def exposure_gain(ref_bgr: np.ndarray, nb_bgr: np.ndarray, poses, ref: int, nb: int, patch_px: int = 5) -> np.ndarray:
    """Per-channel gain that brings photo ``nb`` to the reference's exposure and white balance,
    from the colours both photos see at their shared sparse points (the median ratio of 5×5 means).
    Hand-held shots differ by several per cent; SGBM's cost compares raw intensities. Whole-image
    medians would not do: the two photos frame different content."""
    both = np.array([ref in v and nb in v for v in poses.point_views], bool)
    if both.sum() < 20:
        return np.ones(3, np.float32)
    X = poses.points_world[both]
    blur = [cv2.blur(im.astype(np.float32), (patch_px, patch_px)) for im in (ref_bgr, nb_bgr)]
    samples = []
    for i, img in zip((ref, nb), blur):
        cam = X @ poses.rotations[i].T + poses.translations[i]
        p = cam @ poses.K.T
        uv = p[:, :2] / p[:, 2:3]
        h, w = img.shape[:2]
        ok = (cam[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] < h - 1)
        samples.append((img[np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1), np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)], ok))
    (a, oka), (b, okb) = samples
    ok = oka & okb & (b > 8).all(axis=1) & (a > 8).all(axis=1) & (a < 250).all(axis=1) & (b < 250).all(axis=1)
    if ok.sum() < 20:
        return np.ones(3, np.float32)
    ratios = np.median(a[ok] / b[ok], axis=0)
    return ratios.astype(np.float32)


def saturated_ends(disparity: np.ndarray, lo_px: float, hi_px: float) -> tuple[bool, bool]:
    """Whether the matches pile up at the low or the high end of the searched range: more than
    SATURATED_SHARE of them in its last pixel, and over twice as dense there as just inside it
    (a scene that reaches further is flattened onto the end; one that stops there is not)."""
    d = disparity[np.isfinite(disparity)]
    if d.size == 0:
        return False, False

    def piled(end_share, inside_share):
        return end_share > SATURATED_SHARE and end_share > 2.0 * inside_share / 3.0

    at_lo = lo_px > 0 and piled(float((d <= lo_px + 1).mean()), float(((d > lo_px + 1) & (d <= lo_px + 4)).mean()))
    at_hi = piled(float((d >= hi_px - 1).mean()), float(((d < hi_px - 1) & (d >= hi_px - 4)).mean()))
    return at_lo, at_hi


def inverse_depth_from_neighbour(ref_bgr, nb_bgr, K, R, t, disparity_range_px, block_px: int = 3,
                                 max_widenings: int = 3) -> ViewDepth:
    """Inverse depth (1/SfM units) of the reference pixels one neighbour measured (NaN elsewhere:
    unmatched, failed the left-right check, or outside the neighbour's view)."""
    h, w = ref_bgr.shape[:2]
    rect = rectify_pair(K, R, t, (w, h))
    size = rect.size_px
    left = cv2.warpPerspective(ref_bgr, rect.H_ref, size, flags=cv2.INTER_LINEAR)
    right = cv2.warpPerspective(nb_bgr, rect.H_nb, size, flags=cv2.INTER_LINEAR)
    lo, hi = float(np.floor(disparity_range_px[0])), float(np.ceil(disparity_range_px[1]))
    # Rectified reference pixels outside the rectified neighbour have nothing to match.
    inside = cv2.warpPerspective(np.ones(nb_bgr.shape[:2], np.uint8), rect.H_nb, size, flags=cv2.INTER_NEAREST) > 0
    cols = np.arange(size[0])[None, :]
    # SGBM's sub-pixel estimate is coarse, and its blocks and smoothness carry a near surface a pixel
    # or two past its edge (into the gaps between spokes and slats): match at twice the width along
    # the rows, where a pixel is half of one. Short baselines (a few pixels over the whole scene) were
    # always matched so; long ones too since (the Motorcycle pair 6.11 → 5.75 % bad-2.0, fab better
    # than plain SGBM where both measure; the hand-held sequence has short baselines, unchanged).
    stretch = STRETCH
    # Sensor noise and JPEG blocks are matched as if they were texture: a light bilateral filter
    # (differences under ~10 grey levels, within 2 px) takes them out and keeps the photo's edges.
    # Hand-held bad-2.0 8.3–8.9 → 7.1–7.7 % on the benchmark's sequence at seeds 1–3 (10 of 10–30 chosen on
    # seeds 1 and 2); the noiseless lab pair is unchanged (6.38 → 6.42 %).
    smooth_l, smooth_r = (cv2.bilateralFilter(im, DENOISE_PX, DENOISE_GREYS, DENOISE_PX / 2) for im in (left, right))
    wide_l, wide_r = ((cv2.resize(im, (size[0] * stretch, size[1]), interpolation=cv2.INTER_CUBIC) for im in (smooth_l, smooth_r))
                      if stretch > 1 else (smooth_l, smooth_r))
    def match(lo, hi):
        d_left, d_right = sgbm(wide_l, wide_r, int(lo) * stretch, (int(hi - lo) + 1) * stretch, block_px)
        d_left, d_right = d_left[:, ::stretch] / stretch, d_right[:, ::stretch] / stretch
        good = left_right_check(d_left, d_right)
        x_nb = np.rint(cols - np.nan_to_num(d_left, nan=0.0)).astype(int)
        good &= (x_nb >= 0) & inside[np.arange(size[1])[:, None], np.clip(x_nb, 0, size[0] - 1)]
        return d_left, good

    d_left, good = match(lo, hi)
    for _ in range(max_widenings):
        d = np.where(good, d_left, np.nan)
        at_lo, at_hi = saturated_ends(d, lo, hi)
        if not (at_lo or at_hi):
            break
        # Matches piled on an end: the scene may reach beyond the range the sparse points gave.
        span = max(16.0, 0.5 * (hi - lo))
        lo2, hi2 = (max(0.0, lo - span) if at_lo else lo), (hi + span if at_hi else hi)
        d_left2, good2 = match(lo2, hi2)
        d2 = d_left2[good2]
        piled = (at_hi and (d[np.isfinite(d)] >= hi - 1).mean()) or (d[np.isfinite(d)] <= lo + 1).mean()
        beyond = float(((d2 > hi) | (d2 < lo)).sum()) / max(1, int(np.isfinite(d).sum()))
        if beyond < 0.5 * piled:
            break  # nothing much lies beyond: the pile was SGBM's unmatched pixels, not the scene
        lo, hi, d_left, good = lo2, hi2, d_left2, good2
    d = np.where(good, d_left, np.nan)
    # Matches on an end of the range are saturated, not measured: the scene may go on past it.
    with np.errstate(invalid="ignore"):
        d = np.where((d >= hi - 0.5) | ((lo > 0) & (d <= lo + 0.5)), np.nan, d)
    # Depth along the reference axis of the point seen at rectified pixel (u, v) with disparity d:
    # Z_rect = f·B/d, and Z_ref = Z_rect · (R_rectᵀ K⁻¹ [u, v, 1])_z.
    u, v = np.meshgrid(np.arange(size[0], dtype=np.float64), np.arange(size[1], dtype=np.float64))
    ray = np.linalg.inv(rect.K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    z_factor = (rect.R_rect.T @ ray)[2].reshape(u.shape)
    f_baseline = float(rect.K[0, 0] * rect.baseline)
    to_inverse_depth = 1.0 / (f_baseline * z_factor)

    def back(disparity):  # back to the reference grid: dst(p) = src(H_ref · p)
        return cv2.warpPerspective((disparity * to_inverse_depth).astype(np.float32), rect.H_ref, (w, h),
                                   flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))

    return ViewDepth(back(d), back(background_fill(d_left, good)), f_baseline**2, f_baseline, (lo, hi))


def disparity_range_px(poses, ref: int, nb: int, margin: float = 0.25) -> tuple[float, float]:
    """First search range in the rectified pair, from the sparse points both photos see, with a margin
    of their spread (the dense pass widens it where the scene reaches further)."""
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
    return max(0.0, min(lo - margin * span - 2, 0.6 * lo)), hi + margin * span + 2


def choose_neighbours(poses, ref: int = 0, max_neighbours: int = 7) -> list[int]:
    """The placed photos that see the reference's points over a useful baseline, best first."""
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
    # A near-duplicate shot (baseline a small part of the longest) only adds noise.
    useful = sorted((s for s in scores if s[1] >= 0.25 * longest and s[0] > 0), reverse=True)
    return [j for _, _, j in useful[:max_neighbours]] or [max(scores, key=lambda s: s[1])[2]]


def weighted_median(stack: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per pixel, the weighted median of the finite values of ``stack`` (views × rows × cols)."""
    finite = np.isfinite(stack)
    w = np.where(finite, weights[:, None, None], 0.0)
    order = np.argsort(np.where(finite, stack, np.inf), axis=0, kind="stable")
    values = np.take_along_axis(stack, order, axis=0)
    cum = np.cumsum(np.take_along_axis(w, order, axis=0), axis=0)
    half = cum[-1] / 2
    pick = np.argmax(cum >= half[None] - 1e-12, axis=0)
    out = np.take_along_axis(values, pick[None], axis=0)[0]
    return np.where(cum[-1] > 0, out, np.nan).astype(np.float32)


def fuse(views: list[ViewDepth]) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
    """(fused inverse depth, measured mask, share of views that agree, each view's agreeing mask).
    Unmeasured pixels hold the views' occlusion fill where they have one (NaN elsewhere)."""
    stack = np.stack([v.inverse_depth for v in views])
    weights = np.array([v.weight for v in views], np.float64)
    median = weighted_median(stack, weights)
    tolerance = np.array([AGREE_PX / v.f_baseline for v in views], np.float32)[:, None, None]
    with np.errstate(invalid="ignore"):
        agree = np.abs(stack - median[None]) <= tolerance
    w = agree * weights[:, None, None]
    total = w.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        fused = (np.where(agree, stack, 0.0) * w).sum(axis=0) / total
    seen = np.isfinite(stack).sum(axis=0)
    agreeing = agree.sum(axis=0)
    # One view is trusted alone only where no other saw the pixel (it passed the left-right check).
    measured = (agreeing >= 1) & ((seen < 2) | (agreeing >= 2))
    share = np.where(seen > 0, agreeing / np.maximum(seen, 1), 0.0)
    occluded = weighted_median(np.stack([v.occlusion_fill for v in views]), weights)
    return np.where(measured, fused, occluded).astype(np.float32), measured, share.astype(np.float32), list(agree & measured[None])


def edge_aware_fill(values: np.ndarray, known: np.ndarray, guide_bgr: np.ndarray, lambda_: float = 50.0,
                    sigma_color: float = 8.0) -> np.ndarray:
    """Unknown pixels from their known neighbours, spread along the photo and stopped at its edges:
    the fast global smoother (cv2.ximgproc) of the known values divided by that of the known mask."""
    if known.all() or not known.any():
        return values.astype(np.float32)
    scale = float(np.nanmax(np.abs(values[known]))) or 1.0
    data = np.where(known, values / scale, 0.0).astype(np.float32)
    weight = known.astype(np.float32)
    num = cv2.ximgproc.fastGlobalSmootherFilter(guide_bgr, data, lambda_, sigma_color)
    den = cv2.ximgproc.fastGlobalSmootherFilter(guide_bgr, weight, lambda_, sigma_color)
    filled = np.where(den > 1e-4, num / np.maximum(den, 1e-4), np.nan) * scale
    filled = nearest_fill(filled.astype(np.float32), np.isfinite(filled))  # what the smoother did not reach
    return np.where(known, values, filled).astype(np.float32)


def reference_depth(images_bgr, poses, ref: int = 0, max_neighbours: int = 7, block_px: int = 3,
                    progress: Progress = no_progress):
    """Fused inverse depth of photo ``ref`` (filled), the measured mask, a confidence in [0, 1], and
    the share of the reference each neighbour measured (index → fraction), or None if nothing matched."""
    neighbours = choose_neighbours(poses, ref, max_neighbours)
    ref_bgr = images_bgr[ref]
    views = []
    for k, j in enumerate(neighbours):
        progress("dense matching", k / len(neighbours))
        R, t = poses.relative(ref, j)
        gain = exposure_gain(ref_bgr, images_bgr[j], poses, ref, j)
        nb_bgr = np.clip(images_bgr[j].astype(np.float32) * gain, 0, 255).astype(np.uint8)
        views.append(inverse_depth_from_neighbour(ref_bgr, nb_bgr, poses.K, R, t,
                                                  disparity_range_px(poses, ref, j), block_px))
    progress("dense matching", 1.0)
    progress("fusing and filling holes", None)
    fused, measured, share, agreeing = fuse(views)
    if not measured.any():
        return None
    coverage = {j: float(a.mean()) for j, a in zip(neighbours, agreeing)}
    # The weighted median then cleans measured and filled pixels alike: on short baselines SGBM's
    # noise is a large share of the range, and the photo's edges say where depth may jump.
    result = guided_median(edge_aware_fill(fused, np.isfinite(fused), ref_bgr), ref_bgr, radius_px=9)
    return result, measured, confidence_map(measured, share), coverage


def confidence_map(measured: np.ndarray, agreement) -> np.ndarray:
    """Measured pixels: the share of views that agree (at least 0.5: the consistency check passed);
    filled pixels: fading from 0.5 with the distance to the nearest measured pixel."""
    dist_px = cv2.distanceTransform((~measured).astype(np.uint8), cv2.DIST_L2, 3)
    return np.where(measured, np.maximum(agreement, 0.5), 0.5 * np.exp(-dist_px / 8.0)).astype(np.float32)
