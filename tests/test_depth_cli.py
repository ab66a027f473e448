"""`fab depth`: the real command on phone depth photos and on a photo pair."""

import cv2
import numpy as np
import pytest

from fab.sample import motorcycle
from tests.conftest import assert_one_line_error
from tests.phone_files import dynamic_depth_jpeg, gdepth_jpeg, scene


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    d = tmp_path_factory.mktemp("pair")
    s = motorcycle()
    cv2.imwrite(str(d / "IMG_1.jpg"), s.left_bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
    cv2.imwrite(str(d / "IMG_2.jpg"), s.right_bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
    return d


def test_phone_depth_photo_to_depth_and_confidence(fab, tmp_path):
    image, distance = scene()
    (tmp_path / "lensblur.jpg").write_bytes(gdepth_jpeg(image, distance)[0])
    r = fab("depth", tmp_path / "lensblur.jpg", "-o", tmp_path / "out" / "depth.png")
    assert r.returncode == 0, r.stderr
    depth = cv2.imread(str(tmp_path / "out" / "depth.png"), cv2.IMREAD_UNCHANGED)
    conf = cv2.imread(str(tmp_path / "out" / "depth-confidence.png"), cv2.IMREAD_UNCHANGED)
    ref = cv2.imread(str(tmp_path / "out" / "depth-image.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == distance.shape
    assert conf.dtype == np.uint16 and conf.shape == distance.shape and ref.shape == distance.shape
    assert depth.min() == 0 and depth.max() == 65535
    # larger = nearer: the order of the pixel values is the reverse of the order of the distances
    nearest, farthest = np.unravel_index(distance.argmin(), distance.shape), np.unravel_index(distance.argmax(), distance.shape)
    assert depth[nearest] == 65535 and depth[farthest] == 0


def test_photo_pair_to_depth(fab, photos, tmp_path):
    r = fab("depth", photos, "-o", tmp_path / "d.png", "--max-side-px", "600")
    assert r.returncode == 0, r.stderr
    depth = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and max(depth.shape) == 600
    gt = cv2.resize(motorcycle().disparity_px, depth.shape[::-1], interpolation=cv2.INTER_NEAREST)
    ok = np.isfinite(gt)
    corr = np.corrcoef(depth[ok].astype(float), gt[ok])[0, 1]
    assert corr > 0.9  # depth from the photos follows the true disparity (larger = nearer)
    assert "2 photos" in r.stdout


def test_corrupt_phone_photo_is_one_line_and_writes_nothing(fab, tmp_path):
    image, distance = scene()
    data = dynamic_depth_jpeg(image, distance)
    (tmp_path / "cut.jpg").write_bytes(data[: len(data) - 200])
    r = fab("depth", tmp_path / "cut.jpg", "-o", tmp_path / "d.png")
    assert_one_line_error(r, "cut.jpg")
    assert list(tmp_path.iterdir()) == [tmp_path / "cut.jpg"]


def test_one_plain_photo(fab, photos, tmp_path):
    assert_one_line_error(fab("depth", photos / "IMG_1.jpg", "-o", tmp_path / "d.png"), "IMG_1.jpg", "no embedded depth")


def test_photos_of_different_sizes(fab, photos, tmp_path):
    small = cv2.resize(cv2.imread(str(photos / "IMG_2.jpg")), (400, 270))
    cv2.imwrite(str(tmp_path / "small.jpg"), small)
    r = fab("depth", photos / "IMG_1.jpg", tmp_path / "small.jpg", "-o", tmp_path / "d.png")
    assert_one_line_error(r, "small.jpg", "same camera and size")


def test_unregistered_photos(fab, photos, tmp_path):
    rng = np.random.default_rng(2)
    cv2.imwrite(str(tmp_path / "noise.png"), rng.integers(0, 255, (500, 741, 3), dtype=np.uint8))
    r = fab("depth", photos / "IMG_1.jpg", tmp_path / "noise.png", "-o", tmp_path / "d.png", "--max-side-px", "400")
    assert_one_line_error(r, "only 1 of 2 photos could be placed")


def test_bad_output_name(fab, photos, tmp_path):
    assert_one_line_error(fab("depth", photos, "-o", tmp_path / "d.jpg"), "d.jpg", "16-bit")


def test_demo_photo_depth_stage(tmp_path):
    from fab.demo import photo_depth_stage

    depth, paths = photo_depth_stage(tmp_path)
    assert [p.name for p in paths] == ["photos-depth.png", "photos-depth-confidence.png", "photos-depth-image.png",
                                       "photos-depth-preview.png"]
    written = cv2.imread(str(tmp_path / "photos-depth.png"), cv2.IMREAD_UNCHANGED)
    gt = motorcycle().disparity_px
    ok = np.isfinite(gt)
    assert written.dtype == np.uint16 and np.corrcoef(written[ok].astype(float), gt[ok])[0, 1] > 0.9


def test_iphone_style_heic_to_depth(fab, tmp_path):
    pytest.importorskip("pillow_heif")
    from tests.test_depth_phone import _heic_depth_file, _heic_or_skip

    _heic_or_skip()
    path, image, low, _ = _heic_depth_file(tmp_path, 1, scale=3, tile_px=64)  # iPhone-like: grid photo, small depth
    r = fab("depth", path, "-o", tmp_path / "out" / "depth.png")
    assert r.returncode == 0, r.stderr
    depth = cv2.imread(str(tmp_path / "out" / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == image.shape[:2]
    # larger = nearer: on the depth image's own pixels the order follows 1/distance
    on_low = depth[1::3, 1::3].astype(float)
    assert np.corrcoef(on_low.ravel(), (1 / low).ravel())[0, 1] > 0.99
    assert "depth of the HEIC depth image (uniform disparity) of " in r.stdout + r.stderr


def test_truncated_heic_is_one_line_and_writes_nothing(fab, tmp_path):
    pytest.importorskip("pillow_heif")
    from tests.test_depth_phone import _heic_depth_file, _heic_or_skip

    _heic_or_skip()
    path, *_ = _heic_depth_file(tmp_path, 1, name="cut.heic")
    path.write_bytes(path.read_bytes()[:-500])
    r = fab("depth", path, "-o", tmp_path / "d.png")
    assert_one_line_error(r, "cut.heic", "truncated or corrupted")
    assert list(tmp_path.iterdir()) == [path]
