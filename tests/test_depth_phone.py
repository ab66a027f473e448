"""Phone depth photos: GDepth (extended XMP), Dynamic Depth 1.0 (dd/1.0 and GContainer), HEIC."""

import cv2
import numpy as np
import pytest

from fab.depth import jpeg, phone
from fab.errors import FabError
from tests.phone_files import dynamic_depth_jpeg, gdepth_jpeg, scene


def quantisation_bound(distance, fmt, near, far, bits):
    """Largest distance error a half-step of the stored value can make (the slope of the mapping)."""
    step = 0.5 / ((1 << bits) - 1)
    if fmt == "RangeInverse":
        slope = distance**2 * (far - near) / (far * near)  # |d distance / d dn|
    else:
        slope = np.full_like(distance, far - near)
    return slope * step * 1.01 + 1e-9


def read(tmp_path, data, name="photo.jpg"):
    path = tmp_path / name
    path.write_bytes(data)
    return phone.read_phone_depth(path)


@pytest.mark.parametrize("fmt,bits", [("RangeInverse", 16), ("RangeLinear", 8), ("RangeInverse", 8)])
def test_gdepth_round_trip_within_quantisation(tmp_path, fmt, bits):
    image, distance = scene()
    data, _ = gdepth_jpeg(image, distance, fmt=fmt, near=0.5, far=8.0, bits=bits)
    depth = read(tmp_path, data)
    assert depth.depth.shape == distance.shape
    back = 1.0 / depth.depth.astype(np.float64)  # fab keeps inverse distance: larger = nearer
    err = np.abs(back - distance)
    assert np.all(err <= quantisation_bound(distance, fmt, 0.5, 8.0, bits) + 1e-4 * distance)
    assert depth.valid_mask.all() and "GDepth" in depth.source
    # the reference is GImage:Data (the sharp photo), not the blurred primary
    gray = image.astype(np.float64) @ [0.114, 0.587, 0.299] / 255
    assert np.abs(depth.image_gray - gray).mean() < 0.03


def test_gdepth_extended_xmp_over_64k_split_over_segments(tmp_path):
    image, distance = scene(360, 480, seed=1)
    data, n_segments = gdepth_jpeg(image, distance, bits=16)
    standard, extended = jpeg.xmp_packets(data, "x")
    assert len(extended) > 65536 and n_segments >= 2
    depth = read(tmp_path, data)
    err = np.abs(1.0 / depth.depth - distance)
    assert np.all(err <= quantisation_bound(distance, "RangeInverse", 0.5, 8.0, 16) + 1e-4 * distance)


def test_gdepth_confidence_and_resize_to_the_photo(tmp_path):
    image, distance = scene(120, 160)
    import cv2

    small = cv2.resize(distance, (80, 60), interpolation=cv2.INTER_AREA)
    confidence = np.linspace(0, 1, 80 * 60).reshape(60, 80)
    data, _ = gdepth_jpeg(image, small, confidence=confidence)
    depth = read(tmp_path, data)
    assert depth.depth.shape == (120, 160)  # on the photo's grid
    assert 0 <= depth.confidence.min() < 0.05 and depth.confidence.max() > 0.95
    near = depth.depth[40:55, 50:75].mean()
    far = depth.depth[100:, 120:].mean()
    assert near > far  # the box at 0.9 m is nearer than the back wall: larger = nearer


@pytest.mark.parametrize("gcontainer", [False, True])
@pytest.mark.parametrize("fmt", ["RangeLinear", "RangeInverse"])
def test_dynamic_depth_round_trip(tmp_path, fmt, gcontainer):
    image, distance = scene()
    confidence = np.full(distance.shape, 0.75)
    data = dynamic_depth_jpeg(image, distance, fmt=fmt, near=0.3, far=5.0, bits=16, padding=5,
                              confidence=None if gcontainer else confidence, gcontainer=gcontainer)
    depth = read(tmp_path, data)
    err = np.abs(1.0 / depth.depth - distance)
    assert np.all(err <= quantisation_bound(distance, fmt, 0.3, 5.0, 16) + 1e-4 * distance)
    assert "Dynamic Depth" in depth.source
    if not gcontainer:
        assert np.allclose(depth.confidence, round(0.75 * 255) / 255, atol=1e-6)


def test_plain_jpeg_has_no_depth(tmp_path):
    import cv2

    image, _ = scene()
    path = tmp_path / "plain.jpg"
    cv2.imwrite(str(path), image)
    with pytest.raises(FabError, match="no embedded depth map"):
        phone.read_phone_depth(path)


def _corrupt_cases():
    image, distance = scene(360, 480, seed=2)
    gd, _ = gdepth_jpeg(image, distance)
    first_ext = gd.find(jpeg.EXTENDED_XMP_HEADER)
    second_ext = gd.find(jpeg.EXTENDED_XMP_HEADER, first_ext + 1)
    flipped = bytearray(gd)
    flipped[second_ext + 2000] ^= 0x55
    # drop the second extended chunk (segment header starts 4 bytes before its payload)
    seg_len = int.from_bytes(gd[second_ext - 2 : second_ext], "big")
    missing = gd[: second_ext - 4] + gd[second_ext - 4 + 2 + seg_len :]
    dd = dynamic_depth_jpeg(image, distance)
    return {
        "truncated inside extended XMP": (gd[: second_ext + 100], "truncated"),
        "flipped byte in extended XMP": (bytes(flipped), "corrupted"),
        "missing extended chunk": (missing, "incomplete"),
        "truncated Dynamic Depth items": (dd[:-3000], "corrupted|truncated"),
        "not a JPEG": (b"GIF89a" + bytes(100), "no embedded depth map"),
    }


@pytest.mark.parametrize("case", list(_corrupt_cases()))
def test_corrupt_phone_photos_give_a_clear_error(tmp_path, case):
    data, fragment = _corrupt_cases()[case]
    with pytest.raises(FabError, match=fragment) as info:
        read(tmp_path, data)
    assert "photo.jpg" in str(info.value)


def test_heic_representations():
    v = np.array([0.0, 0.5, 1.0])
    inv_z = phone.heic_values_to_depth(v, {"representation_type": 0, "z_near": 0.5, "z_far": 4.0, "d_min": 9.0})
    assert np.allclose(1 / inv_z, [4.0, 1 / (0.5 * (2 - 0.25) + 0.25), 0.5])
    z = phone.heic_values_to_depth(v, {"representation_type": 2, "z_near": 1.0, "z_far": 3.0})
    assert np.allclose(1 / z, [1.0, 2.0, 3.0])  # larger stored Z = farther = smaller fab depth
    disparity = phone.heic_values_to_depth(v, {"representation_type": 1, "d_min": 2.0, "d_max": 6.0, "z_near": 0.1})
    assert np.allclose(disparity, [2.0, 4.0, 6.0])


def test_heic_without_depth_is_a_clear_error(tmp_path):
    pillow_heif = pytest.importorskip("pillow_heif")
    image, _ = scene()
    path = tmp_path / "IMG_0001.HEIC"
    try:
        pillow_heif.from_bytes(mode="RGB", size=(160, 120), data=image[..., ::-1].tobytes()).save(str(path), quality=90)
    except Exception as err:  # libheif built without an encoder: write nothing, test the reader's error
        path.write_bytes(b"\x00\x00\x00\x18ftypheic" + bytes(64))
    with pytest.raises(FabError, match="HEIC"):
        phone.read_phone_depth(path)


def test_heic_photo_reads_for_a_sequence(tmp_path):
    pillow_heif = pytest.importorskip("pillow_heif")
    from fab.depth.sequence import read_photo

    image, _ = scene(120, 160)
    path = tmp_path / "IMG_0002.heic"
    try:
        pillow_heif.from_bytes(mode="RGB", size=(160, 120), data=image[..., ::-1].tobytes()).save(str(path), quality=95)
    except Exception:
        pytest.skip("libheif has no HEVC encoder here")
    back = read_photo(path)
    assert back.shape == image.shape and np.abs(back.astype(int) - image).mean() < 8


def test_dynamic_depth_reference_image_from_its_item(tmp_path):
    image, distance = scene()
    depth = read(tmp_path, dynamic_depth_jpeg(image, distance, image_item=True))
    gray = image.astype(np.float64) @ [0.114, 0.587, 0.299] / 255
    blurred = cv2.GaussianBlur(image, (9, 9), 3).astype(np.float64) @ [0.114, 0.587, 0.299] / 255
    assert np.abs(depth.image_gray - gray).mean() < 0.5 * np.abs(blurred - gray).mean()
