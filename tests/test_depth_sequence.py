"""Depth from photos: SfM on the Motorcycle pair, the stereo stages against slow references, errors."""

import cv2
import numpy as np
import pytest

from fab.depth import sfm, stereo
from fab.depth.sequence import depth_from_images
from fab.errors import FabError
from fab.sample import motorcycle


@pytest.fixture(scope="module")
def pair():
    s = motorcycle()
    return s


@pytest.fixture(scope="module")
def two_view(pair):
    return depth_from_images([pair.left_bgr, pair.right_bgr], ["left", "right"])


@pytest.fixture(scope="module")
def poses(pair):
    return sfm.reconstruct([pair.left_bgr, pair.right_bgr], ["left", "right"])


def rotation_deg(R):
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def test_sfm_registers_both_photos_with_identity_rotation(poses):
    assert poses.placed == [0, 1]
    R, t = poses.relative(0, 1)
    assert rotation_deg(R) < 0.5  # the pair is rectified: the true relative rotation is identity
    direction = -R.T @ t / np.linalg.norm(t)  # the right camera's centre seen from the left one
    assert direction[0] > 0.99  # ... lies along +x
    assert len(poses.points_world) > 200


def test_focal_prior_from_35mm_equivalent():
    assert sfm.focal_prior_px(4000, 3000, 26.0) == pytest.approx(26 / 36 * 4000)
    assert sfm.focal_prior_px(3000, 4000, None) == pytest.approx(1.2 * 4000)


def test_rectification_of_a_rectified_pair_is_a_pure_shift():
    K = np.array([[900.0, 0, 370.5], [0, 900.0, 250], [0, 0, 1]])
    rect = stereo.rectify_pair(K, np.eye(3), np.array([-1.0, 0, 0]), (741, 500))
    H = rect.H_ref / rect.H_ref[2, 2]
    assert np.allclose(H[:2, :2], np.eye(2)) and np.allclose(H[2, :2], 0)
    assert np.allclose(H[:2, 2], np.round(H[:2, 2]))  # whole pixels: no resampling


def test_rectification_makes_epipolar_lines_rows():
    rng = np.random.default_rng(3)
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    R = cv2.Rodrigues(np.array([0.02, -0.05, 0.01]))[0]
    centre = np.array([0.3, 0.1, 0.02])  # neighbour up and to the right
    t = -R @ centre
    X = rng.uniform([-2, -2, 4], [2, 2, 9], (50, 3))
    rect = stereo.rectify_pair(K, R, t, (640, 480))

    def project(H, Xc):
        p = K @ Xc.T
        p = p / p[2]
        q = H @ p
        return (q[:2] / q[2]).T

    a = project(rect.H_ref, X)
    b = project(rect.H_nb, X @ R.T + t)
    assert np.abs(a[:, 1] - b[:, 1]).max() < 1e-6  # same row
    d = a[:, 0] - b[:, 0]
    z_rect = (X @ rect.R_rect.T)[:, 2]
    assert np.allclose(d, rect.K[0, 0] * rect.baseline / z_rect)  # disparity = f·B/Z, positive


def test_left_right_check_matches_a_slow_reference():
    rng = np.random.default_rng(0)
    dl = rng.uniform(0, 6, (12, 20)).astype(np.float32)
    dr = rng.uniform(0, 6, (12, 20)).astype(np.float32)
    dl[rng.random(dl.shape) < 0.2] = np.nan
    dr[rng.random(dr.shape) < 0.2] = np.nan
    dr = np.where(rng.random(dr.shape) < 0.5, np.roll(dl, -3, axis=1), dr)
    fast = stereo.left_right_check(dl, dr, 1.0)
    slow = np.zeros_like(fast)
    for y in range(12):
        for x in range(20):
            if np.isnan(dl[y, x]):
                continue
            xr = int(round(x - dl[y, x]))
            if 0 <= xr < 20 and not np.isnan(dr[y, xr]):
                slow[y, x] = abs(dr[y, xr] - dl[y, x]) <= 1.0
    assert fast.sum() > 10 and np.array_equal(fast, slow)


def test_background_fill_matches_a_slow_reference():
    rng = np.random.default_rng(1)
    d = rng.uniform(1, 9, (8, 30)).astype(np.float32)
    valid = rng.random(d.shape) > 0.4
    valid[3] = False  # a row with nothing measured stays unknown
    fast = stereo.background_fill(d, valid)
    for y in range(8):
        for x in range(30):
            if valid[y, x]:
                assert fast[y, x] == d[y, x]
                continue
            left = [d[y, i] for i in range(x - 1, -1, -1) if valid[y, i]][:1]
            right = [d[y, i] for i in range(x + 1, 30) if valid[y, i]][:1]
            if not left and not right:
                assert np.isnan(fast[y, x])
            else:
                assert fast[y, x] == min(left + right)


def test_sequence_depth_scores_against_ground_truth(pair, two_view):
    depth = two_view
    gt, valid = pair.disparity_px, pair.valid
    m = valid & depth.valid_mask
    a, b = np.polyfit(depth.depth[m], gt[m], 1)  # SfM has no scale: disparity is affine in fab's depth
    err = np.abs(a * depth.depth + b - gt)[valid]
    # 6.1 % when long baselines were matched at their own width (near edges fattened into the gaps
    # between spokes and slats), 5.75 % at twice the width
    assert (err > 2).mean() < 0.06 and depth.valid_mask[valid].mean() > 0.8
    assert a > 0  # larger = nearer
    assert depth.confidence[depth.valid_mask].mean() > depth.confidence[~depth.valid_mask].mean()


def test_errors_for_too_few_and_mismatched_photos(pair):
    with pytest.raises(FabError, match="at least 2 photos"):
        depth_from_images([pair.left_bgr], ["a.jpg"])
    with pytest.raises(FabError, match="same camera and size") as info:
        depth_from_images([pair.left_bgr, pair.right_bgr[:400]], ["a.jpg", "b.jpg"])
    assert "b.jpg" in str(info.value)


def test_photos_that_do_not_register(pair):
    rng = np.random.default_rng(5)
    noise = cv2.GaussianBlur(rng.integers(0, 255, (300, 400, 3), dtype=np.uint8), (3, 3), 0)
    left = cv2.resize(pair.left_bgr, (400, 300))
    with pytest.raises(FabError, match="only 1 of 2 photos could be placed: move the phone sideways"):
        sfm.reconstruct([left, noise], ["a.jpg", "b.jpg"])


def test_neighbours_skip_near_duplicate_shots():
    rng = np.random.default_rng(4)
    points = rng.uniform([-1, -1, 4], [1, 1, 6], (100, 3))
    centres = [np.zeros(3), np.array([0.3, 0, 0]), np.array([0.005, 0, 0]), np.array([0, 0.25, 0])]
    poses = sfm.Poses(
        K=np.eye(3), rotations=tuple(np.eye(3) for _ in centres), translations=tuple(-c for c in centres),
        points_world=points, point_views=tuple(frozenset(range(4)) for _ in points), size_px=(640, 480),
    )
    assert stereo.choose_neighbours(poses) == [1, 3]  # photo 2 is a near-duplicate of the reference
    assert stereo.choose_neighbours(poses, max_neighbours=1) == [1]


def synth_view(image, disparity_px, dx, dy):
    """The reference photo seen from a camera moved by (dx, dy) times the pair's baseline: each pixel
    moves by -(dx, dy)·disparity, nearer pixels win (z-buffer), disocclusions are inpainted."""
    h, w = disparity_px.shape
    d = np.where(np.isfinite(disparity_px), disparity_px, 0).astype(np.float32)
    d = np.where(d > 0, d, cv2.dilate(d, np.ones((15, 15), np.uint8)))
    ys, xs = np.mgrid[0:h, 0:w]
    xt, yt = np.rint(xs - dx * d).astype(int), np.rint(ys - dy * d).astype(int)
    ok = (xt >= 0) & (xt < w) & (yt >= 0) & (yt < h)
    order = np.argsort(d[ok], kind="stable")  # far first, so near pixels overwrite
    out = np.zeros_like(image)
    hit = np.zeros((h, w), np.uint8)
    out[yt[ok][order], xt[ok][order]] = image[ys[ok][order], xs[ok][order]]
    hit[yt[ok][order], xt[ok][order]] = 1
    return cv2.inpaint(out, 1 - hit, 3, cv2.INPAINT_TELEA)


def bad2(depth, pair):
    gt, valid = pair.disparity_px, pair.valid
    m = valid & depth.valid_mask
    a, b = np.polyfit(depth.depth[m], gt[m], 1)
    return float((np.abs(a * depth.depth + b - gt)[valid] > 2).mean())


@pytest.mark.parametrize("dx,dy", [(0.0, 0.8), (-0.8, 0.0)], ids=["upward", "to the left"])
def test_other_directions_of_motion(pair, dx, dy):
    other = synth_view(pair.left_bgr, pair.disparity_px, dx, dy)
    depth = depth_from_images([pair.left_bgr, other])
    assert bad2(depth, pair) < 0.2


def test_three_photos_fuse_better_than_two(pair, two_view):
    up = synth_view(pair.left_bgr, pair.disparity_px, 0.0, 0.8)
    three = depth_from_images([pair.left_bgr, pair.right_bgr, up])
    two = two_view
    assert "3 of 3" in three.source
    assert three.valid_mask.mean() > two.valid_mask.mean() + 0.02
    assert bad2(three, pair) < bad2(two, pair) + 0.005


def write_jpeg_with_exif(path, image_bgr, make, model, focal_35mm):
    from PIL import Image

    im = Image.fromarray(np.ascontiguousarray(image_bgr[..., ::-1]))
    exif = Image.Exif()
    exif[0x010F], exif[0x0110] = make, model
    exif.get_ifd(0x8769)[0xA405] = focal_35mm
    im.save(path, exif=exif, quality=90)


def test_exif_camera_and_focal_prior(tmp_path, pair):
    from fab.depth.sequence import camera_info, depth_from_photos

    small = cv2.resize(pair.left_bgr, (200, 135))
    write_jpeg_with_exif(tmp_path / "a.jpg", small, "Google", "Pixel 7", 24)
    write_jpeg_with_exif(tmp_path / "b.jpg", small, "Apple", "iPhone 13", 26)
    write_jpeg_with_exif(tmp_path / "c.jpg", small, "Google", "Pixel 7", 48)
    assert camera_info(tmp_path / "a.jpg") == ("Google Pixel 7", 24.0)
    with pytest.raises(FabError, match="different cameras"):
        depth_from_photos([tmp_path / "a.jpg", tmp_path / "b.jpg"])
    with pytest.raises(FabError, match="different zoom"):
        depth_from_photos([tmp_path / "a.jpg", tmp_path / "c.jpg"])


def test_long_sequences_match_sequentially(pair, monkeypatch):
    monkeypatch.setattr(sfm, "EXHAUSTIVE_MAX_PHOTOS", 2)  # as if 3 photos were a long sweep
    up = synth_view(pair.left_bgr, pair.disparity_px, 0.0, 0.8)
    images = [cv2.resize(im, (444, 300), interpolation=cv2.INTER_AREA) for im in (pair.left_bgr, pair.right_bgr, up)]
    poses = sfm.reconstruct(images)
    assert poses.placed == [0, 1, 2]
    baseline = np.linalg.norm(poses.centre(1) - poses.centre(0))
    moved = (poses.centre(2) - poses.centre(0)) / baseline
    assert moved[1] == pytest.approx(0.8, abs=0.1) and abs(moved[0]) < 0.1  # the third camera moved along y


def test_reference_that_does_not_register(pair):
    rng = np.random.default_rng(6)
    size = (444, 300)
    noise = rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)
    images = [noise] + [cv2.resize(im, size, interpolation=cv2.INTER_AREA) for im in (pair.left_bgr, pair.right_bgr)]
    with pytest.raises(FabError, match="2 of 3 photos could be placed, but not this first one") as info:
        sfm.reconstruct(images, ["noise.jpg", "l.jpg", "r.jpg"])
    assert str(info.value).startswith("noise.jpg")


def test_rotated_camera_with_the_focal_prior(pair):
    K = np.array([[995.0, 0, 370.5], [0, 995.0, 250], [0, 0, 1]])  # the dataset's focal length
    R_true = cv2.Rodrigues(np.radians([1.0, -2.0, 1.5]))[0]
    turned = cv2.warpPerspective(pair.right_bgr, K @ R_true @ np.linalg.inv(K), (741, 500))  # the right camera, turned
    poses = sfm.reconstruct([pair.left_bgr, turned], focal_35mm=995.0 / 741 * 36)
    R, _ = poses.relative(0, 1)
    assert rotation_deg(R.T @ R_true) < 0.3
    assert poses.K[0, 0] == pytest.approx(995.0, rel=0.02)


def test_nearest_fill_matches_a_slow_reference():
    rng = np.random.default_rng(7)
    values = rng.uniform(0, 1, (9, 13)).astype(np.float32)
    known = rng.random(values.shape) > 0.7
    fast = stereo.nearest_fill(values, known)
    ky, kx = np.nonzero(known)
    for y in range(9):
        for x in range(13):
            dist = (ky - y) ** 2 + (kx - x) ** 2
            nearest = values[ky[dist == dist.min()], kx[dist == dist.min()]]
            assert fast[y, x] in nearest  # ties may go either way


def test_global_mapping_when_incremental_gives_up(pair, monkeypatch):
    incremental = sfm.mapper_options

    def impossible(pycolmap, seed=0, n_photos=2):  # no initial pair can have this many inliers
        options = incremental(pycolmap, seed, n_photos)
        options.mapper.init_min_num_inliers = 10**6
        return options

    monkeypatch.setattr(sfm, "mapper_options", impossible)
    images = [cv2.resize(im, (444, 300), interpolation=cv2.INTER_AREA) for im in (pair.left_bgr, pair.right_bgr)]
    poses = sfm.reconstruct(images)
    assert poses.mapper == "global" and poses.placed == [0, 1]
    R, t = poses.relative(0, 1)
    assert rotation_deg(R) < 0.5 and (-R.T @ t / np.linalg.norm(t))[0] > 0.99
