"""pycolmap's PatchMatch path (CUDA only): the parts that run on any machine, and the CPU fallback."""

import cv2
import numpy as np
import pytest

from fab.depth import patchmatch, sfm
from fab.depth.sequence import depth_from_images
from fab.sample import motorcycle


@pytest.fixture(scope="module")
def small_pair():
    s = motorcycle()
    return [cv2.resize(im, (444, 300), interpolation=cv2.INTER_AREA) for im in (s.left_bgr, s.right_bgr)]


def test_workspace_is_built_and_the_cpu_takes_over_without_cuda(small_pair, tmp_path, monkeypatch):
    sfm.reconstruct(small_pair, workdir=tmp_path)
    assert (tmp_path / "model" / "images.bin").exists()
    result = patchmatch.reference_depth(small_pair, tmp_path)
    assert (tmp_path / "dense" / "images" / "000.png").exists()  # undistorted for PatchMatch
    if patchmatch.available():
        pytest.skip("this pycolmap has CUDA: PatchMatch ran")
    assert result is None  # PatchMatch needs CUDA; the caller falls back
    monkeypatch.setattr(patchmatch, "available", lambda: True)  # as if CUDA were there but failed
    depth = depth_from_images(small_pair)
    assert depth.valid_mask.mean() > 0.8


def test_depth_map_file_and_conversion(tmp_path):
    import pycolmap

    rng = np.random.default_rng(0)
    depth = rng.uniform(2.0, 5.0, (30, 40)).astype(np.float32)
    depth[5:9, 10:20] = 0  # unknown
    pycolmap.DepthMap.from_array(depth, 2.0, 5.0).write(str(tmp_path / "d.geometric.bin"))
    back = patchmatch.read_depth_map(tmp_path / "d.geometric.bin")
    np.testing.assert_array_equal(back, depth)
    photo = np.full((30, 40, 3), 128, np.uint8)
    inverse, measured, confidence, _ = patchmatch.from_depth_map(back, photo)
    assert np.array_equal(measured, depth > 0)
    assert np.all(np.isfinite(inverse)) and confidence[measured].min() == 1.0 and confidence[~measured].max() < 0.5
    # a flat photo: the guided median is a plain median; it keeps inverse depth within its range
    assert inverse.min() >= 1 / 5.0 - 1e-4 and inverse.max() <= 1 / 2.0 + 1e-4
