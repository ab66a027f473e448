"""D_detail: Sobel magnitude, the selective Gaussian (fast = literal to float rounding), I_contrast."""

import cv2
import numpy as np
import pytest

from fab.relief import detail
from fab.relief.reference import clahe_literal, selective_gaussian_literal


def noisy_step(rows=30, cols=36, step=0.5, noise=0.01, seed=0):
    rng = np.random.default_rng(seed)
    image = np.where(np.arange(cols)[None, :] >= cols // 2, step, 0.0) + noise * rng.standard_normal((rows, cols))
    return image.astype(np.float32)


@pytest.mark.parametrize("sigma,tau", [(0.6, 0.02), (1.0, 0.1), (1.7, 0.3), (1.0, 10.0)])
def test_fast_selective_gaussian_equals_literal(sigma, tau):
    rng = np.random.default_rng(1)
    values = np.clip(noisy_step(24, 28, 0.4, 0.05) + 0.2 * rng.random((24, 28)), 0, 1).astype(np.float32)
    fast = detail.selective_gaussian(values, sigma, tau)
    np.testing.assert_allclose(fast, selective_gaussian_literal(values, sigma, tau), atol=2e-6)


def test_selective_gaussian_keeps_steps_above_tau_and_smooths_noise_below():
    image = noisy_step(step=0.5, noise=0.02)
    half = image.shape[1] // 2
    kept = detail.selective_gaussian(image, 1.5, tau=0.1)
    plain = detail.selective_gaussian(image, 1.5, tau=10.0)  # every neighbour: a plain Gaussian
    # the step stays: the columns either side keep their full difference
    assert kept[:, half].mean() - kept[:, half - 1].mean() > 0.48
    assert plain[:, half].mean() - plain[:, half - 1].mean() < 0.3
    # noise (below τ) is smoothed on both sides
    inner = np.s_[5:-5, 5 : half - 5]
    assert kept[inner].std() < 0.5 * image[inner].std()
    # with τ below the noise nothing is averaged
    assert np.abs(detail.selective_gaussian(image, 1.5, tau=1e-6) - image).max() == 0


def test_gradient_magnitude_of_a_black_white_step_is_one():
    image = np.zeros((10, 12), np.float32)
    image[:, 6:] = 1.0
    g = detail.gradient_magnitude(image)
    assert g[:, 5:7].min() == pytest.approx(1.0)
    assert g[:, :4].max() == 0 and g[:, 8:].max() == 0
    # the paper's Sobel: a ramp of slope s per pixel gives 8·s/4 = 2·s
    ramp = np.tile(np.arange(12, dtype=np.float32) * 0.01, (10, 1))
    assert detail.gradient_magnitude(ramp)[5, 5] == pytest.approx(0.02, rel=1e-4)


def test_contrast_image_is_the_literal_ahe_of_the_photo():
    rng = np.random.default_rng(2)
    photo = cv2.GaussianBlur(rng.random((26, 30)).astype(np.float32), (0, 0), 2.0)
    fast = detail.contrast_image(photo, window_px=9, bins=64, clip=0.05)
    np.testing.assert_allclose(fast, clahe_literal(photo, 9, bins=64, clip=0.05), atol=1e-5)


def test_detail_map_blends_contrast_and_edges():
    rng = np.random.default_rng(3)
    a, b = rng.random((5, 6)).astype(np.float32), rng.random((5, 6)).astype(np.float32)
    np.testing.assert_allclose(detail.detail_map(a, b, 0.3, 0.7), 0.3 * a + 0.7 * b, rtol=1e-6)


def test_shrunk_selective_gaussian_matches_the_full_resolution_one_on_the_sample():
    """Above σ = 1.2 px (photos wider than 768 px) the filter runs on a shrunk image with the steps
    larger than τ put back; on a crop of the sample at 1024 px wide (σ = 1.6 px, shrunk 2×) against
    the exact full-resolution filter (itself equal to the literal one, above): the strongest 1 % of
    edges within 5 %, 99 % of pixels within 0.08, none off by more than 0.15. The plain shrink
    missed these (0.31 against 0.42, 0.11, 0.34)."""
    import cv2

    from fab.depth.files import sample_depth
    from fab.relief.detail import gradient_magnitude, selective_gaussian, selective_gaussian_scaled

    photo = cv2.resize(sample_depth().image_gray, (1024, 691), interpolation=cv2.INTER_LINEAR)[200:456, 300:556]
    g = gradient_magnitude(photo)
    sigma, tau = 1.6, 0.08
    full = selective_gaussian(g, sigma, tau)
    shrunk = selective_gaussian_scaled(g, sigma, tau)
    strongest = full >= np.percentile(full, 99)
    error = np.abs(shrunk - full)
    assert abs(shrunk[strongest].mean() / full[strongest].mean() - 1) < 0.05
    assert np.percentile(error, 99) < 0.08 and error.max() < 0.15
