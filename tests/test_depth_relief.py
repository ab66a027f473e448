"""A phone depth photo and a photo sequence go through the same relief pipeline."""

import cv2
import numpy as np
import pytest

from fab.depth import load_inputs
from fab.relief.io import read_relief_map
from fab.relief.params import ReliefParams
from fab.relief.pipeline import compute_relief
from fab.sample import motorcycle
from tests.conftest import assert_one_line_error
from tests.phone_files import gdepth_jpeg


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """The Motorcycle twice: as a Lens Blur photo (GDepth from the ground truth) and as a photo pair."""
    d = tmp_path_factory.mktemp("inputs")
    s = motorcycle()
    disparity = np.where(s.valid, s.disparity_px, np.nanmin(s.disparity_px[s.valid]))
    distance_m = 995.0 * 0.193 / disparity  # f·B/d with the dataset's calibration
    data, _ = gdepth_jpeg(s.left_bgr, distance_m, near=float(distance_m.min()), far=float(distance_m.max()))
    (d / "lensblur.jpg").write_bytes(data)
    cv2.imwrite(str(d / "IMG_1.jpg"), s.left_bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
    cv2.imwrite(str(d / "IMG_2.jpg"), s.right_bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
    return d


def test_phone_and_sequence_depth_make_the_same_relief(inputs):
    phone = load_inputs([inputs / "lensblur.jpg"])
    sequence = load_inputs([inputs / "IMG_1.jpg", inputs / "IMG_2.jpg"])
    assert phone.depth.shape == sequence.depth.shape == (500, 741)
    params = ReliefParams()
    a = compute_relief(phone.image_gray, phone.depth, params, phone.valid_mask)
    b = compute_relief(sequence.image_gray, sequence.depth, params, sequence.valid_mask)
    for name, least in (("base", 0.85), ("final", 0.85)):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and np.isfinite(x).all() and np.isfinite(y).all()
        corr = np.corrcoef(x.ravel(), y.ravel())[0, 1]
        assert corr > least, (name, corr)  # the same scene from two depth sources: nearly the same relief


@pytest.mark.parametrize("which", ["phone", "sequence"])
def test_fab_relief_photos(fab, inputs, tmp_path, which):
    args = [inputs / "lensblur.jpg"] if which == "phone" else [inputs / "IMG_1.jpg", inputs / "IMG_2.jpg"]
    r = fab("relief", "--photos", *args, "-o", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    final = read_relief_map(tmp_path / "out" / "D_final.png")
    assert final.shape == (500, 741) and np.nanmax(final) > np.nanmin(final)


def test_fab_relief_photos_bad_input_is_one_line(fab, inputs, tmp_path):
    data = (inputs / "lensblur.jpg").read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[: len(data) // 3])
    r = fab("relief", "--photos", tmp_path / "cut.jpg", "-o", tmp_path / "out")
    assert_one_line_error(r, "cut.jpg")
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
