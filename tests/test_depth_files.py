"""Reading photos and depth maps: formats, invalid pixels, resampling, distance maps."""

import cv2
import numpy as np
import pytest

from fab.depth.files import fill_invalid, load_image_and_depth, read_depth, read_image_gray, sample_depth
from fab.errors import FabError


def ramp(rows=24, cols=32):
    return (np.arange(cols, dtype=np.float32)[None, :] + np.arange(rows, dtype=np.float32)[:, None]) + 1.0


def write_pfm(path, values):
    """Middlebury PFM: 'Pf', width height, -1 (little-endian), rows bottom to top."""
    rows, cols = values.shape
    header = f"Pf\n{cols} {rows}\n-1.0\n".encode()
    path.write_bytes(header + np.ascontiguousarray(values[::-1], dtype="<f4").tobytes())


def write_photo(path, rows=24, cols=32):
    rng = np.random.default_rng(0)
    cv2.imwrite(str(path), (rng.random((rows, cols, 3)) * 255).astype(np.uint8))


@pytest.mark.parametrize("suffix", [".png8", ".png16", ".tiff", ".npy", ".pfm"])
def test_every_depth_format_reads_the_same_values_in_the_same_orientation(tmp_path, suffix):
    values = ramp()
    if suffix == ".png8":
        path = tmp_path / "d.png"
        cv2.imwrite(str(path), values.astype(np.uint8))
    elif suffix == ".png16":
        path = tmp_path / "d.png"
        cv2.imwrite(str(path), (values * 100).astype(np.uint16))
        values = values * 100
    elif suffix == ".tiff":
        path = tmp_path / "d.tiff"
        cv2.imwrite(str(path), values)
    elif suffix == ".npy":
        path = tmp_path / "d.npy"
        np.save(path, values.astype(np.float64))
    else:
        path = tmp_path / "d.pfm"
        write_pfm(path, values)
    got, valid = read_depth(path)
    assert valid.all()
    np.testing.assert_allclose(got, values, rtol=1e-6)
    assert got[0, 0] < got[-1, -1]  # top-left is the smallest: not flipped


def test_invalid_pixels_are_filled_from_neighbours_and_reported(tmp_path):
    values = (ramp() * 100).astype(np.uint16)
    values[5:8, 10:14] = 0  # 0 = no measurement in an integer map
    path = tmp_path / "d.png"
    cv2.imwrite(str(path), values)
    photo = tmp_path / "p.png"
    write_photo(photo)
    depth = load_image_and_depth(photo, path)
    assert not depth.valid_mask[5:8, 10:14].any() and depth.valid_mask.sum() == values.size - 12
    hole = depth.depth[5:8, 10:14]
    assert np.isfinite(depth.depth).all()
    assert hole.min() >= values[4:9, 9:15][values[4:9, 9:15] > 0].min() - 1
    assert hole.max() <= values[4:9, 9:15].max() + 1
    np.testing.assert_array_equal(depth.depth[depth.valid_mask], values[depth.valid_mask].astype(np.float32))


def test_nan_and_inf_are_invalid_in_float_maps(tmp_path):
    values = ramp()
    values[0, 0], values[3, 3], values[4, 4] = np.nan, np.inf, -np.inf
    path = tmp_path / "d.npy"
    np.save(path, values)
    got, valid = read_depth(path)
    assert valid.sum() == values.size - 3 and not valid[0, 0] and not valid[3, 3] and not valid[4, 4]
    filled = fill_invalid(got, valid)
    assert np.isfinite(filled).all()
    assert abs(filled[3, 3] - 7.0) < 1.5  # between its neighbours (ramp value 7)


def test_a_distance_map_is_flipped_to_nearness(tmp_path):
    distance = ramp()
    path = tmp_path / "d.tiff"
    cv2.imwrite(str(path), distance)
    near, _ = read_depth(path, depth_is_distance=True)
    np.testing.assert_allclose(near, 1.0 / distance, rtol=1e-6)
    assert near[0, 0] > near[-1, -1]  # the smallest distance is the nearest


def test_a_smaller_depth_map_of_the_same_aspect_is_resampled(tmp_path):
    photo = tmp_path / "p.png"
    write_photo(photo, 48, 64)
    path = tmp_path / "d.npy"
    np.save(path, ramp(24, 32))
    depth = load_image_and_depth(photo, path)
    assert depth.depth.shape == (48, 64) == depth.valid_mask.shape == depth.image_gray.shape
    assert depth.depth[0, 0] < depth.depth[-1, -1]


def test_a_different_aspect_is_a_clear_error(tmp_path):
    photo = tmp_path / "p.png"
    write_photo(photo, 48, 64)
    path = tmp_path / "d.npy"
    np.save(path, ramp(24, 34))  # 6 % wider
    with pytest.raises(FabError, match="aspect ratios differ") as err:
        load_image_and_depth(photo, path)
    assert "d.npy" in str(err.value)


def test_all_invalid_depth_is_an_error(tmp_path):
    path = tmp_path / "d.png"
    cv2.imwrite(str(path), np.zeros((10, 10), np.uint16))
    with pytest.raises(FabError, match="no valid depth"):
        read_depth(path)


def test_photo_colour_becomes_luminance_and_16_bit_scales_to_one(tmp_path):
    bgr = np.zeros((4, 4, 3), np.uint8)
    bgr[..., 1] = 255  # pure green
    path = tmp_path / "g.png"
    cv2.imwrite(str(path), bgr)
    assert read_image_gray(path)[0, 0] == pytest.approx(0.587, abs=0.01)  # luma weight of green
    path16 = tmp_path / "w.png"
    cv2.imwrite(str(path16), np.full((4, 4), 65535, np.uint16))
    assert read_image_gray(path16).max() == 1.0


@pytest.mark.parametrize("content", [b"", b"not an image at all"])
def test_unreadable_photo_is_an_error_naming_it(tmp_path, content):
    path = tmp_path / "bad.png"
    path.write_bytes(content)
    with pytest.raises(FabError) as err:
        read_image_gray(path)
    assert "bad.png" in str(err.value)


def test_the_embedded_sample():
    depth = sample_depth()
    assert depth.image_gray.shape == depth.depth.shape == (500, 741)
    assert 0.85 < depth.valid_mask.mean() < 0.99  # Middlebury marks occlusions unknown
    assert np.isfinite(depth.depth).all()
    # the motorcycle (centre) is nearer than the shelves behind it (top right)
    assert np.median(depth.depth[200:300, 300:450]) > np.median(depth.depth[20:80, 500:700])
