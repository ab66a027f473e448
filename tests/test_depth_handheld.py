"""Depth from hand-held photos: the scene's own disparity range, every photo fused, borders filled
edge-aware, one answer every run, and clear refusals of photo sets that cannot give depth."""

import os
import struct
import subprocess
import sys

import cv2
import numpy as np
import pytest

from benchmarks import handheld
from fab.depth import sfm, stereo
from fab.depth.sequence import depth_from_images
from fab.errors import FabError
from fab.sample import motorcycle
from tests.conftest import REPO


@pytest.fixture(scope="module")
def pair():
    return motorcycle()


@pytest.fixture(scope="module")
def poses(pair):
    return sfm.reconstruct([pair.left_bgr, pair.right_bgr], ["left", "right"])


def affine_to(values, gt, mask):
    a, b = np.polyfit(values[mask], gt[mask], 1)
    return a * values + b


# -- the disparity range comes from the scene ---------------------------------------------------------


def test_saturated_ends_of_a_range():
    rng = np.random.default_rng(0)
    spread = rng.uniform(10, 60, 10000)
    assert stereo.saturated_ends(spread, 5, 70) == (False, False)
    piled = np.concatenate([spread, np.full(300, 69.5)])  # 3 % of the matches at the top end
    assert stereo.saturated_ends(piled, 5, 70) == (False, True)
    assert stereo.saturated_ends(np.concatenate([spread, np.full(300, 5.2)]), 5, 70) == (True, False)
    assert stereo.saturated_ends(np.concatenate([spread, np.full(300, 0.2)]), 0, 70) == (False, False)  # 0 is no limit


def test_near_end_kept_when_the_sparse_points_miss_it(pair, poses):
    """The sparse points of the far half only: the first range stops short of the motorcycle's front,
    the dense pass sees its matches pile up at that end and widens it."""
    ref_depth = poses.points_world @ poses.rotations[0].T + poses.translations[0]
    far = ref_depth[:, 2] > np.percentile(ref_depth[:, 2], 70)
    sparse_far = sfm.Poses(K=poses.K, rotations=poses.rotations, translations=poses.translations,
                           points_world=poses.points_world[far],
                           point_views=tuple(v for v, keep in zip(poses.point_views, far) if keep),
                           size_px=poses.size_px)
    first = stereo.disparity_range_px(sparse_far, 0, 1)
    gt, valid = pair.disparity_px, pair.valid
    assert first[1] < np.nanmax(gt[valid]) - 10  # the points alone would clip the near end
    R, t = poses.relative(0, 1)
    view = stereo.inverse_depth_from_neighbour(pair.left_bgr, pair.right_bgr, poses.K, R, t, first)
    assert view.range_px[1] >= np.nanmax(gt[valid])
    m = np.isfinite(view.inverse_depth) & valid
    disparity = affine_to(view.inverse_depth, gt, m)
    near = m & (gt > np.percentile(gt[valid], 97))  # the nearest 3 %: what a relief raises highest
    assert near.sum() > 0.5 * (valid & (gt > np.percentile(gt[valid], 97))).sum()
    assert (np.abs(disparity - gt)[near] > 2).mean() < 0.1


# -- borders only the reference sees ----------------------------------------------------------------


def test_border_only_the_reference_sees_is_unmeasured_and_filled_from_its_neighbours(pair):
    """The right photo does not see the left photo's left edge (wider than the disparity there): it
    is marked unmeasured and gets the depth of the scene beside it, not the far plane."""
    depth = depth_from_images([pair.left_bgr, pair.right_bgr], ["left", "right"])
    gt, valid = pair.disparity_px, pair.valid
    band = valid & (np.arange(gt.shape[1])[None, :] < np.nan_to_num(gt, nan=0.0) - 3)  # lands left of the right photo
    assert not depth.valid_mask[band].any()
    disparity = affine_to(depth.depth, gt, depth.valid_mask & valid)
    assert band.sum() > 5000
    err = np.abs(disparity - gt)[band]
    assert np.median(err) < 2.0
    assert (err > 2).mean() < 0.1
    assert depth.confidence[band].max() < depth.confidence[depth.valid_mask].min()


def test_edge_aware_fill_follows_the_photo_not_the_middle_of_the_hole():
    """A hole across a photo edge: each side takes its own side's depth, where nearest-pixel filling
    would put the depth edge in the middle of the hole."""
    h, w = 40, 120
    photo = np.full((h, w, 3), 40, np.uint8)
    photo[:, 50:] = 200  # the photo's edge at x = 50
    values = np.where(np.arange(w)[None, :] < 50, 1.0, 3.0).astype(np.float32) * np.ones((h, 1), np.float32)
    known = np.ones((h, w), bool)
    known[:, 20:100] = False  # the hole spans the edge, off-centre: its middle is at x = 60
    filled = stereo.edge_aware_fill(values, known, photo)
    assert np.abs(filled[:, 20:50] - 1.0).max() < 0.1 and np.abs(filled[:, 50:100] - 3.0).max() < 0.1
    nearest = stereo.nearest_fill(values, known)
    assert np.abs(nearest[:, 50:60] - 1.0).max() < 0.1  # the naive fill gets 10 columns wrong


# -- every photo, fused ---------------------------------------------------------------------------


def test_weighted_median_matches_a_slow_reference():
    rng = np.random.default_rng(2)
    stack = rng.uniform(0, 1, (4, 6, 7)).astype(np.float32)
    stack[rng.random(stack.shape) < 0.3] = np.nan
    weights = np.array([1.0, 3.0, 0.5, 2.0])
    fast = stereo.weighted_median(stack, weights)
    for y in range(6):
        for x in range(7):
            vals = [(stack[k, y, x], weights[k]) for k in range(4) if np.isfinite(stack[k, y, x])]
            if not vals:
                assert np.isnan(fast[y, x])
                continue
            vals.sort()
            total, run = sum(wt for _, wt in vals), 0.0
            for v, wt in vals:
                run += wt
                if run >= total / 2 - 1e-12:
                    assert fast[y, x] == v
                    break


def test_fusion_trusts_the_long_baseline_and_drops_disagreement():
    h, w = 4, 5
    long_view = stereo.ViewDepth(np.full((h, w), 2.0, np.float32), np.full((h, w), np.nan, np.float32), 100.0**2, 100.0, (0, 64))
    short = np.full((h, w), 2.005, np.float32)
    short[0, 0] = 5.0  # far off: this view mismatched the pixel
    short_view = stereo.ViewDepth(short, np.full((h, w), np.nan, np.float32), 10.0**2, 10.0, (0, 16))
    fused, measured, share, agreeing = stereo.fuse([long_view, short_view])
    # Within a pixel of disparity of each other (0.005 · 10 < 1): the mean weighted 100:1.
    assert fused[1, 1] == pytest.approx((2.0 * 100**2 + 2.005 * 10**2) / (100**2 + 10**2))
    assert not measured[0, 0]  # two views saw it and only one agrees with the median
    assert share[1, 1] == 1.0 and share[0, 0] == 0.5
    assert agreeing[1][0, 0] == 0 and agreeing[1][1, 1] == 1


def test_every_photo_is_matched_and_its_coverage_reported(pair):
    views = handheld.handheld_views(pair.left_bgr, pair.disparity_px, n_views=4, seed=3)
    depth = depth_from_images([v.image_bgr for v in views], [f"IMG_{k}.jpg" for k in range(4)],
                              focal_35mm=handheld.focal_35mm(), max_side_px=480)
    assert "4 of 4 photos placed" in depth.source
    assert [name for name, _ in depth.views] and {name for name, _ in depth.views} <= {"IMG_1.jpg", "IMG_2.jpg", "IMG_3.jpg"}
    assert len(depth.views) >= 2 and all(0.3 < share <= 1.0 for _, share in depth.views)
    assert depth.valid_mask.mean() > max(share for _, share in depth.views)  # together more than any one


# -- one answer every run ---------------------------------------------------------------------------


def test_same_photos_same_bytes_with_one_or_two_cores(pair, tmp_path):
    views = handheld.handheld_views(pair.left_bgr, pair.disparity_px, n_views=4, seed=1)
    paths = handheld.write_views(views, tmp_path)
    outputs = []
    for cores, threads in (({0}, "1"), (None, "2")):
        out = tmp_path / f"run{threads}" / "d.png"
        env = dict(os.environ, PYTHONPATH=str(REPO), OPENCV_FOR_THREADS_NUM=threads)
        r = subprocess.run([sys.executable, "-m", "fab", "depth", *map(str, paths), "-o", str(out), "--max-side-px", "360"],
                           capture_output=True, text=True, env=env, cwd=REPO, timeout=600,
                           preexec_fn=(lambda: os.sched_setaffinity(0, cores)) if cores else None)
        assert r.returncode == 0, r.stderr
        outputs.append([p.read_bytes() for p in sorted(out.parent.iterdir())])
    assert len(outputs[0]) == 4 and outputs[0] == outputs[1]


# -- photo sets that cannot give depth ----------------------------------------------------------------


def test_photos_without_parallax_are_refused_before_sfm(pair, monkeypatch):
    crops = [pair.left_bgr[2 + k % 3 : 480 + k % 3, 5 + 3 * k : 700 + 3 * k] for k in range(12)]

    def no_sfm(*args, **kwargs):
        raise AssertionError("structure from motion ran")

    monkeypatch.setattr("pycolmap.extract_features", no_sfm)
    with pytest.raises(FabError, match="the photos show no parallax: all 12 look like one view"):
        sfm.reconstruct(crops, [f"crop{k}.jpg" for k in range(12)])


def nonsense_poses(turn_deg, n_points):
    R = cv2.Rodrigues(np.array([0.0, np.radians(turn_deg), 0.0]))[0]
    points = np.random.default_rng(0).uniform([-1, -1, 4], [1, 1, 6], (n_points, 3))
    return sfm.Poses(K=np.eye(3), rotations=(np.eye(3), R, np.eye(3)), translations=(np.zeros(3), np.array([-0.3, 0, 0]), np.array([0, -0.2, 0])),
                     points_world=points, point_views=tuple(frozenset({0, 1, 2}) for _ in points), size_px=(640, 480))


def test_a_model_that_makes_no_sense_is_refused_about_the_photos():
    poses = nonsense_poses(105.0, 47)
    with pytest.raises(FabError, match=r"no credible camera positions \(47 points, 105° between a.jpg and b.jpg"):
        sfm.check_model(poses, ["a.jpg", "b.jpg", "c.jpg"])
    kept = sfm.check_model(nonsense_poses(105.0, 500), ["a.jpg", "b.jpg", "c.jpg"])
    assert kept.placed == [0, 2]  # the photo turned beyond any hand-held sweep is dropped
    assert sfm.check_model(nonsense_poses(3.0, 500), ["a", "b", "c"]).placed == [0, 1, 2]


def test_too_many_photos_are_refused_saying_so():
    tiny = [np.zeros((8, 8, 3), np.uint8)] * 31
    with pytest.raises(FabError, match="31 photos given: refused, depth from photos takes 2 to 30"):
        depth_from_images(tiny, [f"p{k}.jpg" for k in range(31)])


def test_summary_says_how_many_photos_were_placed(fab, pair, tmp_path):
    size = (444, 300)
    rng = np.random.default_rng(5)
    noise = cv2.GaussianBlur(rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8), (3, 3), 0)
    for name, image in (("a.jpg", pair.left_bgr), ("b.jpg", pair.right_bgr), ("c.jpg", noise)):
        cv2.imwrite(str(tmp_path / name), cv2.resize(image, size, interpolation=cv2.INTER_AREA) if image is not noise else noise)
    r = fab("depth", tmp_path / "a.jpg", tmp_path / "b.jpg", tmp_path / "c.jpg", "-o", tmp_path / "d.png")
    assert r.returncode == 0, r.stderr
    assert "depth of 2 of 3 photos placed, reference a.jpg" in r.stdout
    assert "measured by each photo: b.jpg " in r.stdout


def test_preview_shows_photo_depth_and_confidence(fab, pair, tmp_path):
    for name, image in (("a.jpg", pair.left_bgr), ("b.jpg", pair.right_bgr)):
        cv2.imwrite(str(tmp_path / name), image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    r = fab("depth", tmp_path / "a.jpg", tmp_path / "b.jpg", "-o", tmp_path / "d.png")
    assert r.returncode == 0, r.stderr
    preview = cv2.imread(str(tmp_path / "d-preview.png"), cv2.IMREAD_COLOR)
    depth = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    photo = cv2.imread(str(tmp_path / "d-image.png"), cv2.IMREAD_UNCHANGED)
    conf = cv2.imread(str(tmp_path / "d-confidence.png"), cv2.IMREAD_UNCHANGED)
    h, w = depth.shape
    assert preview.shape == (h, 3 * w + 8, 3)
    assert np.array_equal(preview[:, :w, 1], photo)
    panel_depth, panel_conf = preview[:, w + 4 : 2 * w + 4], preview[:, 2 * w + 8 :]
    measured = conf > 32767  # measured pixels are at least 0.5 sure, filled ones below
    assert np.array_equal(panel_depth[measured][:, 1], (depth[measured] >> 8).astype(np.uint8))
    red = panel_conf[..., 2].astype(int) - panel_conf[..., 1]
    assert (red[~measured] > 60).all() and (red[measured] == 0).all()  # filled pixels tinted red


def test_renderer_moves_pixels_by_the_true_parallax(pair):
    depth_m = handheld.scene_depth_m(pair.disparity_px)
    same, seen = handheld.render(pair.left_bgr, depth_m, np.eye(3), np.zeros(3))
    assert seen.all() and np.abs(same.astype(int) - pair.left_bgr).max() <= 1
    t = np.array([-0.05, 0.0, 0.0])  # the camera 5 cm to the right: points move left by f·B/Z
    moved, seen = handheld.render(pair.left_bgr, depth_m, np.eye(3), t)
    y, x = 250, 400
    shift = handheld.FOCAL_PX * 0.05 / depth_m[y, x]
    xt = int(round(x - shift))
    assert seen[y, xt]
    patch = pair.left_bgr[y - 3 : y + 4, x - 3 : x + 4].astype(float)
    best = min(range(-2, 3), key=lambda k: np.abs(moved[y - 3 : y + 4, xt + k - 3 : xt + k + 4] - patch).sum())
    assert best == 0
    assert not seen.all()  # disocclusions stay holes


# -- spatial photos: a stereo pair in one HEIC --------------------------------------------------------


@pytest.fixture(scope="module")
def spatial(pair, tmp_path_factory):
    pytest.importorskip("pillow_heif")
    from tests.heif_build import stereo_heic

    depth_m = handheld.scene_depth_m(pair.disparity_px)
    right, _ = handheld.render(pair.left_bgr, depth_m, np.eye(3), np.array([-0.05, 0.0, 0.0]))  # 5 cm to the right
    # At half size (370×250): HEVC encoding and the pair's SfM and matching take a quarter of the time.
    left, right = (cv2.resize(im, (370, 250), interpolation=cv2.INTER_AREA) for im in (pair.left_bgr, right))
    depth_m = cv2.resize(depth_m, (370, 250), interpolation=cv2.INTER_NEAREST)
    folder = tmp_path_factory.mktemp("spatial")
    (folder / "spatial.heic").write_bytes(stereo_heic(left, right, baseline_um=50_000))
    (folder / "no-baseline.heic").write_bytes(stereo_heic(left, right, baseline_um=None))
    return folder, depth_m


def test_camera_positions_of_a_spatial_photo(spatial):
    from fab.depth.spatial import camera_positions_um

    folder, _ = spatial
    assert camera_positions_um((folder / "spatial.heic").read_bytes()) == {1: (0.0, 0.0, 0.0), 2: (50000.0, 0.0, 0.0)}
    assert camera_positions_um((folder / "no-baseline.heic").read_bytes()) == {}


def test_camera_positions_with_the_other_cmex_fields():
    """The cmex layout of ISO/IEC 23008-12 (as libheif and SharpISOBMFF read it): pos_x, pos_y, pos_z
    as signed 32-bit micrometres where flags 0x1, 0x2, 0x4 say so, then the orientation (0x8: three
    quaternion components, 32-bit with 0x10, else 16-bit) and a coordinate system id (0x20). The
    positions come first, so what follows them must not move them; an absent one is 0."""
    from fab.depth.spatial import camera_positions_um
    from tests.heif_build import box, full_box

    quaternion32 = struct.pack(">iii", 1 << 20, -(1 << 21), 3)
    props = [
        full_box("cmex", 0, 0x1 | 0x2 | 0x4 | 0x8 | 0x10 | 0x20, struct.pack(">iii", -32_000, 7, 1) + quaternion32 + struct.pack(">I", 9)),
        full_box("cmex", 0, 0x4 | 0x8, struct.pack(">i", 64_000) + struct.pack(">hhh", 100, -200, 300)),  # 16-bit orientation
        full_box("cmex", 0, 0x8, struct.pack(">hhh", 1, 2, 3)),  # an orientation alone: no position
        full_box("cmex", 0, 0x2, struct.pack(">i", -5)),
    ]
    ipma = struct.pack(">I", 4) + b"".join(struct.pack(">HBB", item, 1, 0x80 | index) for item, index in
                                           ((10, 1), (11, 2), (12, 3), (13, 4)))
    meta = full_box("meta", 0, 0, box("iprp", box("ipco", b"".join(props)) + full_box("ipma", 0, 0, ipma)))
    assert camera_positions_um(box("ftyp", b"heic") + meta) == {
        10: (-32000.0, 7.0, 1.0), 11: (0.0, 0.0, 64000.0), 13: (0.0, -5.0, 0.0)}


def test_spatial_photo_is_read_as_a_two_photo_sequence_with_its_baseline(fab, spatial, tmp_path):
    from fab.depth.phone import read_phone_depth

    folder, depth_m = spatial
    depth = read_phone_depth(folder / "spatial.heic")
    assert depth.source == "the stereo pair of spatial.heic (baseline 50.0 mm, depth in 1/m)"
    m = depth.valid_mask
    assert m.mean() > 0.8
    assert np.corrcoef(depth.depth[m], 1 / depth_m[m])[0, 1] > 0.9
    # In 1/m from the stored baseline (the focal length is SfM's guess without EXIF or cmin: ±20 %).
    assert np.median(depth.depth[m]) == pytest.approx(np.median(1 / depth_m[m]), rel=0.2)
    r = fab("depth", folder / "no-baseline.heic", "-o", tmp_path / "d.png")
    assert r.returncode == 0, r.stderr
    assert "depth of the stereo pair of no-baseline.heic (no stored baseline: depth unscaled)" in r.stdout
