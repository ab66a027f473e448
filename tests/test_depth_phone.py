"""Phone depth photos: GDepth (extended XMP), Dynamic Depth 1.0 (dd/1.0 and GContainer), HEIC."""

import cv2
import numpy as np
import pytest

from fab.depth import jpeg, phone
from fab.errors import FabError
from tests import heif_build as hb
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


# -- HEIC with a depth auxiliary image (files made by tests/heif_build.py) --------------------------

# The depth of the scene as each representation stores it: v in [0, 1] from the distance, and the fab
# depth (1/m) as a function of v. Ranges enclose the scene's 0.9..4 m; the values avoid SEI bytes that
# would need emulation prevention (which libheif does not undo).
REPRESENTATIONS = {
    0: (dict(z_near=0.6, z_far=4.5), lambda d: (1 / d - 1 / 4.5) / (1 / 0.6 - 1 / 4.5),
        lambda v: v * (1 / 0.6 - 1 / 4.5) + 1 / 4.5),
    1: (dict(d_min=0.2, d_max=1.25), lambda d: (1 / d - 0.2) / (1.25 - 0.2), lambda v: 0.2 + v * (1.25 - 0.2)),
    2: (dict(z_near=0.7, z_far=4.3), lambda d: (d - 0.7) / (4.3 - 0.7), lambda v: 1 / (0.7 + v * (4.3 - 0.7))),
}


def _heic_or_skip():
    pillow_heif = pytest.importorskip("pillow_heif")
    if not pillow_heif.libheif_info().get("HEIF"):
        pytest.skip("libheif has no HEVC encoder here")


def _heic_depth_file(tmp_path, kind, urn=hb.URN_HEVC_DEPTH, scale=1, bits=8, quality=95, mattes=(), tile_px=None,
                     name="IMG_0001.HEIC"):
    """A HEIC of scene() whose depth image (1/scale of the photo's size) stores representation kind."""
    image, distance = scene(180, 240, seed=3)
    # sample the low-resolution depth at the photo pixels its pixel centres fall on (3i + 1 for scale 3)
    low = distance[scale // 2 :: scale, scale // 2 :: scale]
    params, to_v, _ = REPRESENTATIONS[kind]
    full = (1 << bits) - 1
    stored = np.round(np.clip(to_v(low), 0, 1) * full).astype(np.uint8 if bits == 8 else np.uint16)
    subtype = hb.depth_representation_subtype(kind, **params)
    path = tmp_path / name
    path.write_bytes(hb.depth_heic(image, stored, urn, subtype, mattes=mattes, depth_quality=quality, tile_px=tile_px))
    return path, image, low, stored


@pytest.mark.parametrize("case", [
    # iPhone layout: the photo a grid of tiles, the HEVC depth URN with uniform disparity at a third of
    # the photo's size, Apple's portrait matte and gain map beside it
    dict(kind=1, scale=3, apple=True),
    dict(kind=0, urn=hb.URN_MIAF_DEPTH),
    dict(kind=2),
    dict(kind=0, bits=10),
    dict(kind=1, quality=-1),  # lossless: only the quantisation of v remains
    dict(kind=0, bits=10, quality=-1),  # 10-bit samples come back shifted to 16 bits: full scale 1023 << 6
], ids=["iphone-disparity-small", "miaf-inverse-z", "uniform-z", "10-bit-inverse-z", "lossless-disparity",
        "lossless-10-bit"])
def test_heic_depth_round_trip(tmp_path, case):
    _heic_or_skip()
    kind, scale, bits, quality = case["kind"], case.get("scale", 1), case.get("bits", 8), case.get("quality", 95)
    mattes = ()
    if case.get("apple"):  # aux images that are not depth: a reader taking them would read constants
        mattes = ((hb.URN_APPLE_MATTE, np.full((60, 80), 230, np.uint8)),
                  (hb.URN_APPLE_GAIN_MAP, np.full((90, 120), 40, np.uint8)))
    path, image, low, stored = _heic_depth_file(tmp_path, kind, case.get("urn", hb.URN_HEVC_DEPTH), scale, bits, quality,
                                                mattes, tile_px=64 if case.get("apple") else None)
    depth = phone.read_phone_depth(path)
    assert depth.depth.shape == image.shape[:2]  # on the photo's grid
    assert f"the HEIC depth image ({phone.HEIC_REPRESENTATIONS[kind]}) of {path.name}" == depth.source
    on_low = depth.depth[scale // 2 :: scale, scale // 2 :: scale].astype(np.float64)
    assert on_low.shape == low.shape
    # tolerance: half a step of v (quantisation) plus the HEVC coding error at quality 95, measured at
    # <= 1 level of 255 for 8 bits and <= 3 of 1023 for 10 bits: allowed 2 and 6; lossless: none
    full = (1 << bits) - 1
    levels = 0.5 + (0 if quality == -1 else (2 if bits == 8 else 6))
    _, to_v, from_v = REPRESENTATIONS[kind]
    v = to_v(low)
    slope = np.abs(from_v(np.clip(v + 1e-4, 0, 1)) - from_v(np.clip(v - 1e-4, 0, 1))) / 2e-4
    slope = np.maximum(slope, np.abs(from_v(np.clip(v + levels / full, 0, 1)) - from_v(v)) / (levels / full))
    err = np.abs(on_low - 1 / low)  # fab keeps inverse distance in 1/m: larger = nearer
    assert np.all(err <= slope * levels / full * 1.01 + 1e-6), err.max()
    if quality == -1:
        assert np.allclose(on_low, from_v(stored / full), atol=1e-5)
    box, wall = depth.depth[50:85, 65:115].mean(), depth.depth[140:, 200:].mean()
    assert box > wall  # the box at 0.9 m is nearer than the back wall
    gray = image.astype(np.float64) @ [0.114, 0.587, 0.299] / 255
    assert np.abs(depth.image_gray - gray).mean() < 0.05


def test_heic_depth_without_representation_info(tmp_path):
    _heic_or_skip()
    image, distance = scene(seed=4)
    stored = np.round(np.clip((1 / distance - 0.2) / 1.05, 0, 1) * 255).astype(np.uint8)
    path = tmp_path / "IMG_0003.heic"
    path.write_bytes(hb.depth_heic(image, stored, depth_quality=-1))
    depth = phone.read_phone_depth(path)
    assert np.allclose(depth.depth, stored / 255.0, atol=1e-6)  # as stored, larger = nearer
    assert "no representation info" in depth.source


def test_heic_with_only_apple_mattes_has_no_depth(tmp_path):
    _heic_or_skip()
    image, _ = scene()
    matte = np.zeros((60, 80), np.uint8)
    matte[15:30, 20:40] = 255
    items = [hb.Item(hb.encode(image)), hb.Item(hb.encode(matte), hb.URN_APPLE_MATTE)]
    path = tmp_path / "IMG_0004.HEIC"
    path.write_bytes(hb.heif_file(items))
    with pytest.raises(FabError, match="no depth or disparity image .*portraiteffectsmatte") as info:
        phone.read_phone_depth(path)
    assert "IMG_0004.HEIC" in str(info.value)


def test_heic_depth_rotated_against_the_photo_is_refused(tmp_path):
    # libheif applies each item's own irot: a photo rotated by its irot and a depth item without one
    # no longer line up, and resizing one onto the other would stretch the depth
    _heic_or_skip()
    image, distance = scene()
    stored = np.round(np.clip((1 / distance - 0.2) / 1.05, 0, 1) * 255).astype(np.uint8)
    sub = hb.depth_representation_subtype(1, **REPRESENTATIONS[1][0])
    irot_90 = hb.box("irot", b"\x01")  # 90 degrees anticlockwise
    items = [hb.Item(hb.encode(image), extra=[irot_90]), hb.Item(hb.encode(stored), hb.URN_HEVC_DEPTH, sub)]
    path = tmp_path / "IMG_0005.HEIC"
    path.write_bytes(hb.heif_file(items))
    with pytest.raises(FabError, match=r"depth image \(160x120 px\) does not have the photo's shape \(120x160 px\)"):
        phone.read_phone_depth(path)
    # with the same irot on both items, the depth turns with the photo
    items[1].extra = [irot_90]
    path.write_bytes(hb.heif_file(items))
    depth = phone.read_phone_depth(path)
    assert depth.depth.shape == (160, 120)
    assert np.allclose(1 / depth.depth, np.rot90(distance), rtol=0.03)


def _heic_corrupt_cases(tmp_path):
    path, *_ = _heic_depth_file(tmp_path, 1)
    data = path.read_bytes()
    meta = next(b for b in hb.read_boxes(data) if b[0] == "meta")
    bad_iloc = bytearray(data)
    iloc = data.index(b"iloc", meta[1])
    bad_iloc[iloc + 18 : iloc + 22] = b"\x7f\xff\xff\xff"  # the first extent's offset, far past the end
    return {
        "truncated in the depth data": data[: len(data) - 500],
        "truncated in the photo data": data[: meta[3] + 1000],
        "truncated in meta": data[: meta[1] + 100],
        "iloc offset past the end": bytes(bad_iloc),
        "not HEIF": b"\x00\x00\x00\x18ftypheic" + bytes(64),
    }


@pytest.mark.parametrize("case", ["truncated in the depth data", "truncated in the photo data", "truncated in meta",
                                  "iloc offset past the end", "not HEIF"])
def test_corrupt_heic_gives_a_clear_one_line_error(tmp_path, case):
    _heic_or_skip()
    data = _heic_corrupt_cases(tmp_path)[case]
    path = tmp_path / "IMG_0006.HEIC"
    path.write_bytes(data)
    with pytest.raises(FabError, match="not a readable HEIC file, it is truncated or corrupted") as info:
        phone.read_phone_depth(path)
    assert "IMG_0006.HEIC" in str(info.value) and "\n" not in str(info.value)
