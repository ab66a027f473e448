"""DOF: the layered fast version against the literal per-pixel scatter.

Tolerances: where every circle's radius is a layer radius (0, 1.5, 3 px) the fast version gives
the literal result to float rounding (1e-5). Otherwise a pixel's weight is split between the two
layers around its radius (a blend of two discs for the literal one disc between them) and layers
of radius ≥ 6 px are filtered on a coarser grid: on a smooth relief mean error < 0.01, max < 0.05.
In-focus pixels beside a blurred background change by less than ε = 1e-6.
"""

import numpy as np
import pytest

from fab.relief import dof
from fab.relief.reference import dof_literal


def scene(rows=36, cols=44):
    yy, xx = np.mgrid[0:rows, 0:cols]
    depth = np.where(xx < 15, 0.9, np.where(xx < 30, 0.5, 0.1)).astype(np.float32) + 0.02 * np.sin(yy / 3.0)
    return depth.astype(np.float32)


def test_mu_zero_is_the_identity():
    rng = np.random.default_rng(0)
    relief = rng.random((30, 40)).astype(np.float32)
    np.testing.assert_array_equal(dof.dof(relief, scene(30, 40), 0.0, 0.5, 20.0), relief)
    np.testing.assert_array_equal(dof_literal(relief, scene(30, 40), 0.0, 0.5, 20.0), relief)


@pytest.mark.parametrize("mu,cap", [(20.0, 12.0), (80.0, 30.0)])
def test_a_constant_map_stays_constant(mu, cap):
    relief = np.full((40, 50), 0.37, np.float32)
    out = dof.dof(relief, scene(40, 50), mu, 0.5, cap)
    np.testing.assert_allclose(out, 0.37, atol=1e-6)


@pytest.mark.parametrize("mu,cap", [(7.5, 20.0), (15.0, 20.0), (40.0, 3.0), (40.0, 6.0)])
def test_fast_equals_literal_when_circles_are_layer_sized(mu, cap):
    rng = np.random.default_rng(1)
    relief = rng.random((36, 44)).astype(np.float32)
    xx = np.arange(44)[None, :].repeat(36, 0)
    depth = np.where(xx < 15, 0.9, np.where(xx < 30, 0.5, 0.1)).astype(np.float32)  # |D - f| = 0.4 or 0
    fast = dof.dof(relief, depth, mu, 0.5, cap)
    np.testing.assert_allclose(fast, dof_literal(relief, depth, mu, 0.5, cap), atol=1e-5)


@pytest.mark.parametrize("mu,cap", [(8.0, 5.0), (12.0, 5.0)])
def test_fast_matches_literal_for_small_circles_on_a_smooth_relief(mu, cap):
    yy, xx = np.mgrid[0:36, 0:44]
    relief = (0.5 + 0.3 * np.sin(xx / 3.0) * np.cos(yy / 4.0)).astype(np.float32)
    err = np.abs(dof.dof(relief, scene(), mu, 0.5, cap) - dof_literal(relief, scene(), mu, 0.5, cap))
    assert err.mean() < 0.01 and err.max() < 0.05, (err.mean(), err.max())


def test_fast_matches_literal_for_large_circles_on_a_smooth_relief():
    yy, xx = np.mgrid[0:36, 0:44]
    relief = (0.5 + 0.3 * np.sin(xx / 4.0) * np.cos(yy / 5.0)).astype(np.float32)
    fast = dof.dof(relief, scene(), 30.0, 0.5, 16.0)
    err = np.abs(fast - dof_literal(relief, scene(), 30.0, 0.5, 16.0))
    assert err.mean() < 0.01 and err.max() < 0.05, (err.mean(), err.max())


@pytest.mark.parametrize("implementation", [dof.dof, dof_literal])
def test_in_focus_pixels_next_to_a_blurred_background_do_not_change(implementation):
    rng = np.random.default_rng(2)
    rows, cols = 30, 40
    depth = np.full((rows, cols), 0.1, np.float32)  # far background ...
    depth[:, :20] = 0.6  # ... beside an object in focus
    relief = np.where(depth > 0.5, 0.8 + 0.1 * rng.random((rows, cols)), 0.1 * rng.random((rows, cols))).astype(np.float32)
    out = implementation(relief, depth, 40.0, 0.6, 12.0)
    assert np.abs(out[:, :20] - relief[:, :20]).max() < 1e-6
    # the background is blurred, and takes nothing from the object in front of it
    assert out[:, 26:].std() < 0.5 * relief[:, 26:].std()
    assert out[:, 20:].max() < 0.1 + 1e-6


def test_blur_radius_grows_with_distance_from_focus():
    spread = []
    for depth_value in (0.45, 0.4, 0.3, 0.2, 0.1):  # behind focus 0.5, farther and farther
        relief = np.zeros((41, 41), np.float32)
        relief[20, 20] = 1.0
        depth = np.full((41, 41), depth_value, np.float32)
        out = dof.dof(relief, depth, 40.0, 0.5, 40.0)
        spread.append(int(np.count_nonzero(out > 1e-7)))
    assert spread[0] == 9  # CoC 2 px: radius 1, between the pixel alone and the 3×3 disc (1.5)
    assert all(a < b for a, b in zip(spread, spread[1:])), spread
    # the reference agrees on the small ones
    relief = np.zeros((21, 21), np.float32)
    relief[10, 10] = 1.0
    for depth_value in (0.425, 0.35):  # radii 1.5 and 3 (CoC 3 and 6 px): layers of their own
        depth = np.full((21, 21), depth_value, np.float32)
        np.testing.assert_allclose(dof.dof(relief, depth, 40.0, 0.5, 40.0), dof_literal(relief, depth, 40.0, 0.5, 40.0), atol=1e-6)


def test_coc_is_capped():
    coc = dof.coc_diameter_px(np.array([[0.0, 0.5, 1.0]]), 40.0, 0.5, 12.0)
    np.testing.assert_allclose(coc, [[12.0, 0.0, 12.0]])


from hypothesis import given, settings
from hypothesis import strategies as st


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    rows=st.integers(1, 40),
    cols=st.integers(1, 40),
    mu=st.floats(0.0, 80.0),
    cap=st.floats(0.0, 30.0),
    focal=st.floats(0.0, 1.0),
)
def test_dof_is_a_weighted_mean_of_the_relief(seed, rows, cols, mu, cap, focal):
    """Every output pixel is a convex combination of input pixels: within their range, and a
    constant stays that constant, whatever the depths."""
    rng = np.random.default_rng(seed)
    depth = rng.random((rows, cols)).astype(np.float32)
    relief = rng.random((rows, cols)).astype(np.float32)
    out = dof.dof(relief, depth, mu, focal, cap)
    assert out.shape == relief.shape and np.isfinite(out).all()
    assert out.min() >= relief.min() - 1e-5 and out.max() <= relief.max() + 1e-5
    np.testing.assert_allclose(dof.dof(np.full_like(relief, 0.25), depth, mu, focal, cap), 0.25, atol=1e-6)


def test_no_leak_is_a_ramp_so_noisy_depth_at_an_edge_leaves_no_dotted_outline():
    """Where a background behind focus meets pixels whose CoC jitters around half its own (a depth
    edge crossing the focal depth), a cut at one share gives each pixel all or nothing of the
    background (dots); the ramp gives neighbours nearly the same share. Fast and literal alike."""
    from fab.relief.dof import LEAK_FROM, LEAK_FULL, leak_weight

    share = np.linspace(0.0, 1.0, 101, dtype=np.float32)
    w = leak_weight(share, 1.0)
    assert w[share <= LEAK_FROM].max() == 0.0 and w[share >= LEAK_FULL].min() == 1.0
    assert np.abs(np.diff(w)).max() <= 0.01 / (LEAK_FULL - LEAK_FROM) + 1e-6  # continuous
    rng = np.random.default_rng(0)
    rows, cols = 16, 24
    relief = np.zeros((rows, cols), np.float32)
    relief[:, :12] = 1.0  # the background's value
    depth = np.full((rows, cols), 0.5 - 8 / 40, np.float32)  # behind focus 0.5: CoC 8 px
    # the receivers: CoC 4 px ± 0.4 (half the background's, jittering)
    depth[:, 12:] = (0.5 + (4.0 + 0.4 * rng.standard_normal((rows, 12))) / 40).astype(np.float32)
    for implementation in (dof.dof, dof_literal):
        out = implementation(relief, depth, 40.0, 0.5, 40.0)
        band = out[:, 12:15]  # within reach of the background
        assert band.max() > 0.05  # the background does reach them ...
        jitter = np.abs(np.diff(band, axis=0)).mean()
        assert jitter < 0.05, (implementation.__name__, jitter)  # ... evenly, not in dots (a cut: 0.07, 0.15)


def test_fast_and_coarse_grid_dof_against_the_literal_on_a_crop_of_the_sample(monkeypatch):
    """On real data (the sample's blend and depth, focal depth 0.5, the demo's sizes at 741 px): the
    fast DOF and its coarse grid (used above 640 px wide; forced here on a crop by a narrower
    GRID_WIDTH_PX) against the literal scatter, errors as shares of the relief's range. Bounds:
    mean < 0.01, 99th percentile < 0.06, max < 0.2 (measured 0.003-0.006, 0.03-0.05, 0.15-0.16:
    the layers blend two discs around each radius where the literal uses the one, and the grid
    averages 2×2 cells' layers and sides of focus)."""
    from fab.depth.files import sample_depth
    from fab.relief.params import ReliefParams
    from fab.relief.pipeline import compute_relief

    sample = sample_depth()
    params = ReliefParams(focal_depth=0.5)
    maps = compute_relief(sample.image_gray, sample.depth, params, sample.valid_mask)
    width = sample.depth.shape[1]
    mu, cap = params.px("dof_mu_px", width), params.px("coc_max_px", width)
    crop = (slice(300, 356), slice(450, 530))
    relief = (params.alpha * maps.base + maps.detail)[crop].astype(np.float32)
    depth = maps.orig[crop]
    literal = dof_literal(relief, depth, mu, 0.5, cap)
    span = float(relief.max() - relief.min())
    fast = dof.dof(relief, depth, mu, 0.5, cap)
    monkeypatch.setattr(dof, "GRID_WIDTH_PX", 40)  # 80 px wide: a grid 2× coarser, as at 741-1280 px
    grid = dof.dof(relief, depth, mu, 0.5, cap)
    for name, out in (("fast", fast), ("grid", grid)):
        error = np.abs(out - literal) / span
        assert error.mean() < 0.01 and np.percentile(error, 99) < 0.06 and error.max() < 0.2, (name, error.mean(), error.max())
    assert np.abs(grid - fast).max() > 1e-4  # the grid path did run


def test_the_coc_closing_is_the_literal_one_and_keeps_wide_sharp_regions():
    from fab.relief.reference import closing_literal

    rng = np.random.default_rng(3)
    coc = (rng.random((17, 23)) * 8).astype(np.float32)
    np.testing.assert_array_equal(dof.closed_coc(coc), closing_literal(coc, dof.THIN_FOCUS_PX / 2))
    step = np.zeros((12, 20), np.float32)
    step[:, 10:] = 6.0
    np.testing.assert_array_equal(dof.closed_coc(step), step)  # a sharp region's edge stays where it is


@pytest.mark.parametrize("implementation", [dof.dof, dof_literal])
@pytest.mark.parametrize("line_px", [1, 2])
def test_a_depth_edge_crossing_focus_leaves_no_sharp_ridge_along_it(implementation, line_px):
    """Background behind focus on the left, foreground in front on the right, and between them the
    depth map passing through focus in ``line_px`` columns: those blur with their neighbours
    instead of standing as a sharp line that takes nothing from behind (the dotted ridge of issue 13)."""
    rows, cols = 14, 30
    depth = np.full((rows, cols), 0.3, np.float32)  # behind focus 0.5: CoC 8 px
    depth[:, 15 + line_px:] = 0.7  # in front: CoC 8 px
    depth[:, 15:15 + line_px] = 0.5  # the edge's pixels, in focus
    relief = np.where(depth < 0.5, 0.2, np.where(depth > 0.5, 0.9, 0.55)).astype(np.float32)
    out = implementation(relief, depth, 40.0, 0.5, 8.0)
    row = out[rows // 2, 8:24]
    # one smooth rise from background to foreground: no kink where the line is (without the
    # closing the line jumps by 0.23 of the relief between its neighbours' 0.02 and 0.12 steps)
    assert np.all(np.diff(row) >= -1e-6)
    assert np.abs(np.diff(row, 2)).max() < 0.06, np.round(row, 3)
