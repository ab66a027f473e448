"""Camera poses of a short phone sweep: structure from motion with pycolmap on the CPU.

One shared pinhole camera (one focal length) for all photos, SIFT features, exhaustive matching
(sequential for long sequences), incremental mapping with options relaxed for small baselines, and
pycolmap's global mapper when the incremental one gives up.

Why the relaxed options (found by trying on phone sweeps): with COLMAP's defaults two-view tracks are
ignored, so two photos never initialise; the initial pair needs a 16° triangulation angle, while a
15 cm sweep at 2–5 m gives 2–4°; and models smaller than 10 photos are thrown away.
"""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from fab.errors import FabError
from fab.progress import Progress, no_progress

log = logging.getLogger(__name__)

# Beyond this many photos, match each photo only with its neighbours in the sequence.
EXHAUSTIVE_MAX_PHOTOS = 12
SEQUENTIAL_OVERLAP = 8
# Without an EXIF prior, COLMAP's own guess: f = 1.2 · max(w, h) (a ~53° field of view).
DEFAULT_FOCAL_FACTOR = 1.2

NOT_PLACED_HINT = "move the phone sideways or upward by a few centimetres between shots"
# Photos whose matches all fit one homography to within this (at PARALLAX_SIDE_PX) show no depth.
MIN_PARALLAX_PX = 0.5
PARALLAX_SIDE_PX = 480
# A model that places photos of one hand-held sweep this far apart in angle, or on fewer points, is
# not a sweep: SfM made something up (seen: 47 points, 105° between two photos of a table).
MAX_TURN_DEG = 30.0
MIN_MODEL_POINTS = 100


@dataclass(frozen=True)
class Poses:
    """The camera of every photo, in the pixel grid of the images given to :func:`reconstruct`.

    ``K``: (3, 3) shared intrinsics. ``rotations[i]``/``translations[i]``: camera-from-world of photo
    ``i`` (``None`` where the photo could not be placed). ``points_world``: (N, 3) sparse 3-D points,
    ``point_views``: for each point, the indices of the photos that see it. The scale is arbitrary.
    """

    K: np.ndarray
    rotations: tuple
    translations: tuple
    points_world: np.ndarray
    point_views: tuple
    size_px: tuple  # (width, height)
    mapper: str = "incremental"

    @property
    def placed(self) -> list[int]:
        return [i for i, r in enumerate(self.rotations) if r is not None]

    def relative(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Pose of photo ``j`` relative to photo ``i``: x_j = R · x_i + t."""
        Ri, ti = self.rotations[i], self.translations[i]
        Rj, tj = self.rotations[j], self.translations[j]
        R = Rj @ Ri.T
        return R, tj - R @ ti

    def centre(self, i: int) -> np.ndarray:
        return -self.rotations[i].T @ self.translations[i]

    def depths_in(self, i: int) -> np.ndarray:
        """Depths (along the optical axis) of the sparse points seen by photo ``i``."""
        seen = np.array([i in views for views in self.point_views], bool)
        if not seen.any():
            return np.zeros(0)
        cam = self.points_world[seen] @ self.rotations[i].T + self.translations[i]
        return cam[:, 2]


def focal_prior_px(width_px: int, height_px: int, focal_35mm: float | None) -> float:
    """The focal-length prior from EXIF FocalLengthIn35mmFilm (36 mm across the long side)."""
    if focal_35mm and focal_35mm > 0:
        return float(focal_35mm) / 36.0 * max(width_px, height_px)
    return DEFAULT_FOCAL_FACTOR * max(width_px, height_px)


# From this many photos on, bundle adjustment also refines the principal point. A photo's may sit
# off its centre (a crop, a lab rectification: 59 px of 741 in the Middlebury views), and a fixed
# wrong one is absorbed into the rotations: 0.05–0.14° off, 1–2 px of disparity on a sweep that
# sees only a few. Three or more views of a 3-D scene pin it (it came within 2 px); two do not.
REFINE_PRINCIPAL_POINT_MIN_PHOTOS = 3


def mapper_options(pycolmap, seed: int = 0, n_photos: int = 2):
    """Incremental-mapper options relaxed for a short sweep of a few photos."""
    opts = pycolmap.IncrementalPipelineOptions()
    opts.min_model_size = 2
    opts.multiple_models = False
    opts.extract_colors = False
    opts.random_seed = seed
    opts.num_threads = 1  # bundle adjustment and RANSAC in threads come out in a different order each run
    opts.ba_refine_principal_point = n_photos >= REFINE_PRINCIPAL_POINT_MIN_PHOTOS
    opts.ba_refine_extra_params = False
    opts.mapper.init_min_tri_angle = 1.0  # default 16°: a hand sweep gives 2–4°
    opts.mapper.init_min_num_inliers = 50
    opts.mapper.filter_min_tri_angle = 0.25
    opts.mapper.ba_local_min_tri_angle = 1.0
    opts.mapper.random_seed = seed
    opts.triangulation.ignore_two_view_tracks = False  # else two photos never initialise
    opts.triangulation.min_angle = 0.25
    opts.triangulation.random_seed = seed
    return opts


def global_options(pycolmap, seed: int = 0, n_photos: int = 2):
    opts = pycolmap.GlobalPipelineOptions()
    opts.min_model_size = 2
    opts.multiple_models = False
    opts.random_seed = seed
    opts.num_threads = 1
    opts.mapper.bundle_adjustment.refine_principal_point = n_photos >= REFINE_PRINCIPAL_POINT_MIN_PHOTOS
    opts.mapper.bundle_adjustment.refine_extra_params = False
    # GLOMAP's defaults want tracks of 3 views and 1° of triangulation: a pair has neither.
    opts.mapper.track_min_num_views_per_track = 2
    opts.mapper.min_tri_angle_deg = 0.25
    opts.mapper.bundle_adjustment.min_track_length = 2
    opts.mapper.global_positioning.min_num_view_per_track = 2
    opts.mapper.global_positioning.use_gpu = False
    opts.mapper.retriangulation.ignore_two_view_tracks = False
    opts.mapper.retriangulation.min_angle = 0.25
    return opts


def _features(img, side_px: int = PARALLAX_SIDE_PX):
    scale = min(1.0, side_px / max(img.shape[:2]))
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    if scale < 1:
        gray = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return cv2.SIFT_create(nfeatures=800).detectAndCompute(gray, None)


def parallax_px(ref_features, other_features) -> float | None:
    """How far the matches of two photos (their :func:`_features`) stray from the best homography
    between them (90th percentile, px at PARALLAX_SIDE_PX): near 0 for one view turned or cropped,
    a pixel or more for a real sideways step. None when too few features match to tell."""
    (ka, da), (kb, db) = ref_features, other_features
    if da is None or db is None or len(ka) < 20 or len(kb) < 20:
        return None
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [m for m, n in (p for p in pairs if len(p) == 2) if m.distance < 0.75 * n.distance]
    if len(good) < 20:
        return None
    a = np.float32([ka[m.queryIdx].pt for m in good])
    b = np.float32([kb[m.trainIdx].pt for m in good])
    H, inliers = cv2.findHomography(a, b, cv2.RANSAC, 3.0)
    if H is None:
        return None
    # The matches the epipolar geometry accepts, measured against the homography: their parallax.
    _, ok = cv2.findFundamentalMat(a, b, cv2.FM_RANSAC, 1.0, 0.999)
    keep = (ok.ravel() > 0) if ok is not None else inliers.ravel() > 0
    p = cv2.perspectiveTransform(a[keep].reshape(-1, 1, 2), H).reshape(-1, 2)
    return float(np.percentile(np.linalg.norm(p - b[keep], axis=1), 90))


def check_parallax(images_bgr: list[np.ndarray], names: list[str]) -> None:
    """Refuse, within seconds, a set where no photo shows parallax against the reference (copies,
    crops or turns of one view): structure from motion would work for minutes to place them."""
    cv2.setRNGSeed(0)  # OpenCV's RANSAC: one answer every run
    ref = _features(images_bgr[0])
    measured = []
    for other in images_bgr[1:]:
        p = parallax_px(ref, _features(other))
        if p is not None and p >= MIN_PARALLAX_PX:
            return  # one photo with parallax is enough to go on
        if p is not None:
            measured.append(p)
    if measured and max(measured) < MIN_PARALLAX_PX:
        raise FabError(names[0], f"the photos show no parallax: all {len(images_bgr)} look like one view "
                                 f"shifted, cropped or turned (at most {max(measured):.2f} px of depth "
                                 f"difference); {NOT_PLACED_HINT}")


def check_model(poses: "Poses", names: list[str]) -> "Poses":
    """Drop photos the model turned further than a hand-held sweep does; refuse a model with too
    few points or nothing left beside the reference (:class:`FabError` about the photos)."""
    turned = {}
    for j in poses.placed:
        if j != 0:
            R, _ = poses.relative(0, j)
            turned[j] = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    kept = [j for j, a in turned.items() if a <= MAX_TURN_DEG]
    n_points = len(poses.points_world)
    if n_points < MIN_MODEL_POINTS or not kept:
        worst = max(turned, key=turned.get) if turned else None
        what = f"{n_points} points" + (f", {turned[worst]:.0f}° between {names[0]} and {names[worst]}" if worst is not None else "")
        raise FabError(names[0], f"structure from motion found no credible camera positions ({what}; a "
                                 f"hand-held sweep turns a few degrees over a textured scene): photograph "
                                 f"a textured scene and {NOT_PLACED_HINT}")
    if len(kept) == len(turned):
        return poses
    rotations = tuple(r if (i == 0 or i in kept) else None for i, r in enumerate(poses.rotations))
    translations = tuple(t if (i == 0 or i in kept) else None for i, t in enumerate(poses.translations))
    return Poses(K=poses.K, rotations=rotations, translations=translations, points_world=poses.points_world,
                 point_views=poses.point_views, size_px=poses.size_px, mapper=poses.mapper)


def reconstruct(
    images_bgr: list[np.ndarray],
    names: list[str] | None = None,
    focal_35mm: float | None = None,
    max_features: int = 4096,
    feature_side_px: int = 1024,
    progress: Progress = no_progress,
    seed: int = 0,
    workdir=None,
) -> Poses:
    """Poses of ``images_bgr`` (all the same size, photo 0 the reference) in one shared camera.

    With ``workdir``, the images (``images/000.png``, ...) and the model (``model/``) stay there for
    pycolmap's dense stereo. Raises :class:`FabError` when fewer than 2 photos (or not the
    reference) can be placed.
    """
    import pycolmap

    n = len(images_bgr)
    names = names or [f"photo {i + 1}" for i in range(n)]
    if n < 2:
        raise FabError(names[0] if names else None, "need at least 2 photos for depth from photos")
    check_parallax(images_bgr, names)
    h, w = images_bgr[0].shape[:2]
    f0 = focal_prior_px(w, h, focal_35mm)
    pycolmap.set_random_seed(seed)
    if not os.environ.get("FAB_DEBUG"):
        pycolmap.logging.minloglevel = 3  # COLMAP's log would bury the operator's progress bar
    with tempfile.TemporaryDirectory(prefix="fab-sfm-") as scratch:
        tmp = Path(workdir) if workdir is not None else Path(scratch)
        image_dir = tmp / "images"
        image_dir.mkdir()
        files = []
        for i, img in enumerate(images_bgr):
            name = f"{i:03d}.png"  # lossless, and the index gives the sequence order
            cv2.imwrite(str(image_dir / name), img)
            files.append(name)
        db = tmp / "database.db"

        progress("finding features", None)
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "SIMPLE_PINHOLE"
        reader.camera_params = f"{f0},{w / 2},{h / 2}"
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.sift.max_num_features = max_features
        # Poses need no more than ~1000 px of features (COLMAP scales keypoints back); at 1600 px
        # with its default doubled first octave, extraction was 10× slower and took a gigabyte.
        extraction.max_image_size = feature_side_px
        extraction.sift.first_octave = 0  # COLMAP doubles the image first: 4× the work for a few more points
        extraction.use_gpu = False
        extraction.num_threads = 1  # in threads, one run in five placed the cameras differently
        pycolmap.extract_features(
            db, image_dir, image_names=files, camera_mode=pycolmap.CameraMode.SINGLE,
            reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu,
        )
        progress("matching features", None)
        matching = pycolmap.FeatureMatchingOptions()
        matching.use_gpu = False
        matching.num_threads = 1  # RANSAC draws from per-thread generators: pairs must meet them in one order
        if n <= EXHAUSTIVE_MAX_PHOTOS:
            pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
        else:
            pairing = pycolmap.SequentialPairingOptions()
            pairing.overlap = SEQUENTIAL_OVERLAP
            pycolmap.match_sequential(db, matching_options=matching, pairing_options=pairing,
                                      device=pycolmap.Device.cpu)

        progress("placing the cameras", None)
        out = tmp / "sparse"
        out.mkdir()
        models, fallback, mapper = {}, {}, "incremental"
        try:
            models = pycolmap.incremental_mapping(db, image_dir, out, options=mapper_options(pycolmap, seed, n))
        except Exception as err:  # pycolmap raises plain RuntimeErrors on degenerate input
            log.info("incremental mapping failed: %s", err)
        best = _best_model(models, files)
        if best is None or best.num_reg_images() < n:
            try:
                fallback = pycolmap.global_mapping(db, image_dir, tmp / "global", options=global_options(pycolmap, seed, n))
            except Exception as err:
                log.info("global mapping failed: %s", err)
                fallback = {}
            other = _best_model(fallback, files)
            if other is not None and (best is None or other.num_reg_images() > best.num_reg_images()):
                best, mapper = other, "global"
        progress("placing the cameras", 1.0)
        if best is not None and workdir is not None:
            (tmp / "model").mkdir(exist_ok=True)
            best.write(tmp / "model")
        if best is None:
            others = max((r.num_reg_images() for r in list((models or {}).values()) + list(fallback.values())), default=0)
            if others >= 2:
                raise FabError(names[0], f"{others} of {n} photos could be placed, but not this first one, the "
                                         "reference: put the photo you want the depth of first, taken like the others")
        return check_model(_poses(best, files, names, (w, h), mapper), names)


def _registered_names(rec) -> set[str]:
    return {rec.image(i).name for i in rec.reg_image_ids()}


def _best_model(models, files):
    """The reconstruction that places the reference photo and the most photos."""
    best = None
    for rec in (models or {}).values():
        if files[0] not in _registered_names(rec):
            continue
        if best is None or rec.num_reg_images() > best.num_reg_images():
            best = rec
    return best


def _poses(rec, files, names, size_px, mapper) -> Poses:
    n = len(files)
    placed = 1 if rec is None else rec.num_reg_images()  # the reference is where everything starts
    if rec is None or placed < 2:
        raise FabError(names[0], f"only {placed} of {n} photos could be placed: {NOT_PLACED_HINT}")
    rotations, translations = [None] * n, [None] * n
    image_index = {}
    for image_id in rec.reg_image_ids():
        image = rec.image(image_id)
        i = files.index(image.name)
        pose = image.cam_from_world()
        rotations[i] = np.asarray(pose.rotation.matrix(), float)
        translations[i] = np.asarray(pose.translation, float)
        image_index[image_id] = i
    camera = rec.cameras[rec.image(next(iter(image_index))).camera_id]
    K = np.asarray(camera.calibration_matrix(), float)
    ids = list(rec.points3D.keys())
    points = np.array([rec.points3D[p].xyz for p in ids], float).reshape(-1, 3)
    views = tuple(
        frozenset(image_index[el.image_id] for el in rec.points3D[p].track.elements) for p in ids
    )
    return Poses(K=K, rotations=tuple(rotations), translations=tuple(translations),
                 points_world=points, point_views=views, size_px=tuple(size_px), mapper=mapper)
