"""D_base: the fast depth-weighted CLAHE against the literal per-pixel-window reference.

Tolerances (values in [0, 1]):
* every pixel a window centre (window ≤ 13 px), k = 0: equal to 1e-5;
* every pixel a centre, k > 0 (thresholds tabulated at 3 levels, RankRatio binned): max 0.03;
* centres every window/5 pixels (bilinear between them): mean 0.015, 99th percentile 0.06.
"""

import numpy as np
import pytest

from fab.relief import base
from fab.relief.reference import clahe_literal, depth_weighted_clahe_literal, rank_ratio_literal


def smooth_depth(rows=40, cols=52, seed=1, noise=0.03):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:rows, 0:cols]
    d = 0.5 + 0.3 * np.sin(xx / 7.0) + 0.2 * np.cos(yy / 5.0) + noise * rng.standard_normal((rows, cols))
    return ((d - d.min()) / (d.max() - d.min())).astype(np.float32)


def test_window_is_odd_cells_of_odd_pixels():
    for window in (3, 7, 9, 15, 25, 64, 129, 161, 500):
        cell, cells = base.window_cells(window)
        assert cell % 2 == 1 and cells % 2 == 1
        assert abs(cell * cells - window) <= max(cell, 2)


def test_literal_ahe_with_a_window_over_everything_is_the_papers_global_equalisation():
    d = smooth_depth(20, 24)
    bins = 32
    index, frac = base.quantize(d, bins)
    h = np.bincount(index.ravel(), minlength=bins).astype(float)
    c = np.cumsum(h)
    below = np.where(index > 0, c[np.maximum(index - 1, 0)], 0.0)
    expected = np.maximum(0.0, (below + frac * h[index] - c[0]) / (c[-1] - c[0]))
    got = clahe_literal(d, window_px=99, bins=bins, clip=1.0)
    np.testing.assert_allclose(got, expected, atol=1e-6)
    # at the top of its bin a pixel gets exactly the paper's (c_i - c_1) / (c_B - c_1)
    top = frac > 0.999
    np.testing.assert_allclose(got[top], ((c[index] - c[0]) / (c[-1] - c[0]))[top], atol=2e-3)


def test_clipping_limits_the_share_of_the_output_range_a_crowded_bin_takes():
    rng = np.random.default_rng(0)
    d = (0.5 + 0.0624 * rng.random((30, 30))).astype(np.float32)  # 90 % inside bin 8 of 16
    d[:, :3] = np.linspace(0, 1, 30)[:, None]
    crowded = np.ones(d.shape, bool)
    crowded[:, :3] = False
    span = {}
    for clip in (1.0, 0.1):
        out = clahe_literal(d, 99, bins=16, clip=clip)
        span[clip] = out[crowded].max() - out[crowded].min()
    assert span[1.0] > 0.85  # AHE: the crowded bin takes ~90 % of the range
    # CLAHE: at most θ plus its share of the redistributed excess (0.9 - 0.1 + ...)/16
    assert span[0.1] < 0.1 + 0.9 / 16 + 0.01, span


@pytest.mark.parametrize("clip", [1.0, 0.05])
def test_k0_depth_weighted_equals_plain_clahe_of_the_reference(clip):
    d = smooth_depth(24, 30)
    plain = clahe_literal(d, 9, bins=64, clip=clip)
    for focal in (0.1, 0.5, 0.9):
        weighted = depth_weighted_clahe_literal(d, 9, bins=64, clip=clip, spread_k=0.0, focal_depth=focal)
        np.testing.assert_array_equal(weighted, plain)
    # and the per-pixel-threshold path with Θ = θ everywhere gives the same
    same = clahe_literal(d, 9, bins=64, clip=clip, thresholds=np.full(d.shape, clip))
    np.testing.assert_allclose(same, plain, atol=1e-7)


@pytest.mark.parametrize("clip", [1.0, 0.05])
def test_fast_equals_literal_when_every_pixel_is_a_window_centre(clip):
    d = smooth_depth()
    for window in (5, 9, 11):
        assert base.window_cells(window)[0] == 1
        fast = base.depth_weighted_clahe(d, window, bins=64, clip=clip)
        np.testing.assert_allclose(fast, clahe_literal(d, window, bins=64, clip=clip), atol=1e-5)


def test_fast_rank_ratio_thresholds_match_literal():
    d = smooth_depth()
    fast = base.depth_weighted_clahe(d, 9, bins=64, clip=0.05, spread_k=0.7, focal_depth=0.6)
    ref = depth_weighted_clahe_literal(d, 9, bins=64, clip=0.05, spread_k=0.7, focal_depth=0.6)
    assert np.abs(fast - ref).max() < 0.03


@pytest.mark.parametrize("clip,k", [(1.0, 0.0), (0.05, 0.0), (0.05, 0.8)])
def test_fast_matches_literal_between_window_centres(clip, k):
    d = smooth_depth()
    fast = base.depth_weighted_clahe(d, 25, bins=64, clip=clip, spread_k=k, focal_depth=0.6, d_max=2.0)
    ref = depth_weighted_clahe_literal(d, 25, bins=64, clip=clip, spread_k=k, focal_depth=0.6, d_max=2.0)
    err = np.abs(fast - ref) / 2.0
    assert err.mean() < 0.015 and np.percentile(err, 99) < 0.06, (err.mean(), np.percentile(err, 99))
    assert fast.min() >= 0 and fast.max() <= 2.0


def test_rank_ratio_is_one_for_the_pixel_nearest_focus():
    d = smooth_depth(20, 20)
    rank = rank_ratio_literal(d, 99, focal_depth=0.3)
    nearest = np.unravel_index(np.argmin(np.abs(d - 0.3)), d.shape)
    farthest = np.unravel_index(np.argmax(np.abs(d - 0.3)), d.shape)
    assert rank[nearest] == 1.0
    assert rank[farthest] == pytest.approx(1.0 / d.size)


def local_std(image, size=5):
    import cv2

    mean = cv2.blur(image, (size, size))
    sq = cv2.blur(image * image, (size, size))
    return np.sqrt(np.maximum(sq - mean * mean, 0))


@pytest.mark.parametrize("implementation", ["fast", "literal"])
def test_k_gives_in_focus_regions_more_local_contrast(implementation):
    rng = np.random.default_rng(3)
    texture = (0.05 * rng.random((32, 20))).astype(np.float32)
    d = np.hstack([0.70 + texture, 0.20 + texture])  # same relief, near focus (left) and far (right)
    fn = base.depth_weighted_clahe if implementation == "fast" else depth_weighted_clahe_literal
    ratio = {}
    for k in (0.0, 0.9):
        out = fn(d, 81, bins=128, clip=0.03, spread_k=k, focal_depth=0.72)
        s = local_std(out)
        left, right = s[4:-4, 4:16].mean(), s[4:-4, 24:36].mean()
        ratio[k] = left / right
        if k > 0:
            assert left > 1.3 * right, (left, right)
    assert ratio[0.9] > 1.3 * ratio[0.0], ratio


def test_d_max_scales_the_output_range():
    d = smooth_depth()
    one = base.depth_weighted_clahe(d, 25, bins=64, clip=0.05)
    three = base.depth_weighted_clahe(d, 25, bins=64, clip=0.05, d_max=3.0)
    np.testing.assert_allclose(three, 3.0 * one, rtol=1e-5, atol=1e-6)
    assert one.max() > 0.95


from hypothesis import given, settings
from hypothesis import strategies as st


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    rows=st.integers(1, 50),
    cols=st.integers(1, 50),
    window=st.floats(1.0, 120.0),
    bins=st.integers(2, 300),
    clip=st.floats(0.001, 1.0),
    k=st.floats(0.0, 1.0),
    focal=st.floats(0.0, 1.0),
)
def test_fast_clahe_stays_in_range_for_any_input(seed, rows, cols, window, bins, clip, k, focal):
    d = np.random.default_rng(seed).random((rows, cols)).astype(np.float32)
    out = base.depth_weighted_clahe(d, window, bins=bins, clip=clip, spread_k=k, focal_depth=focal, d_max=2.0)
    assert out.shape == d.shape and np.isfinite(out).all()
    assert out.min() >= 0.0 and out.max() <= 2.0 + 1e-5
