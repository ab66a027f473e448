"""Depth of the first photo of a short phone sequence (2–30 photos): SfM poses, then dense stereo
(pycolmap PatchMatch where it has CUDA, else fab.depth.stereo on the CPU)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np

from fab.depth import patchmatch, sfm, stereo
from fab.depth.model import Depth
from fab.errors import FabError
from fab.progress import Progress, no_progress

MAX_PHOTOS = 30
PHOTO_SUFFIXES = {".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp", ".heic", ".heif"}

# EXIF tags (TIFF/EXIF 2.3): Make, Model, the Exif sub-IFD pointer, FocalLengthIn35mmFilm.
_MAKE, _MODEL, _EXIF_IFD, _FOCAL_35MM = 0x010F, 0x0110, 0x8769, 0xA405


def camera_info(path) -> tuple[str | None, float | None]:
    """(camera "make model", EXIF FocalLengthIn35mmFilm in mm) of a photo, None where absent."""
    try:
        from PIL import Image  # Pillow comes with scikit-image; it reads EXIF of JPEG, PNG, TIFF, WebP

        if Path(path).suffix.lower() in {".heic", ".heif"}:
            _heif_opener()
        with Image.open(path) as im:
            exif = im.getexif()
            camera = " ".join(str(exif.get(t, "")).strip("\x00 ") for t in (_MAKE, _MODEL)).strip() or None
            focal = exif.get_ifd(_EXIF_IFD).get(_FOCAL_35MM)
            return camera, (float(focal) if focal else None)
    except Exception:  # no EXIF, or a format Pillow does not know: no prior, no camera check
        return None, None


def _heif_opener():
    """Let Pillow open HEIC (iPhone photos) when the optional extra is installed."""
    try:
        import pillow_heif
    except ImportError:
        return None
    pillow_heif.register_heif_opener()
    return pillow_heif


def read_photo(path) -> np.ndarray:
    """A photo as BGR uint8, turned upright by its EXIF orientation (OpenCV's default)."""
    if Path(path).suffix.lower() in {".heic", ".heif"}:
        if _heif_opener() is None:
            raise FabError(path, "reading HEIC photos needs the optional extra: pip install 'fab[heic]'")
        from PIL import Image, ImageOps

        try:
            with Image.open(path) as im:
                return np.asarray(ImageOps.exif_transpose(im).convert("RGB"))[..., ::-1].copy()
        except Exception as err:
            raise FabError(path, f"not a readable HEIC photo ({err})") from None
    from fab import images  # a truncated or damaged photo is refused here, naming it

    return images.read(path, cv2.IMREAD_COLOR, "photo (JPEG, PNG, TIFF, BMP or WebP)")


def downscale(image: np.ndarray, max_side_px: int) -> np.ndarray:
    h, w = image.shape[:2]
    scale = max_side_px / max(h, w)
    if scale >= 1:
        return image
    return cv2.resize(image, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)


def depth_from_images(images_bgr: list[np.ndarray], names: list[str] | None = None, focal_35mm: float | None = None,
                      progress: Progress = no_progress, max_side_px: int = 1600, source: str = "",
                      baseline_m: float | None = None) -> Depth:
    """Depth of ``images_bgr[0]`` from the sequence (arrays in, :class:`Depth` out, at ≤ max_side_px).

    SfM has no scale: the depth is 1.0 at the median measured pixel, unless ``baseline_m`` (the
    distance between the first two cameras, as a stereo camera stores it) makes it 1/m."""
    names = names or [f"photo {i + 1}" for i in range(len(images_bgr))]
    if len(images_bgr) < 2:
        raise FabError(names[0] if names else None, "need at least 2 photos of the scene, taken a few centimetres apart")
    if len(images_bgr) > MAX_PHOTOS:
        raise FabError(names[0], f"{len(images_bgr)} photos given: refused, depth from photos takes 2 to "
                                 f"{MAX_PHOTOS} (more only slow structure from motion down): pick at most {MAX_PHOTOS}")
    sizes = {img.shape[:2] for img in images_bgr}
    if len(sizes) > 1:
        odd = next(n for n, img in zip(names, images_bgr) if img.shape[:2] != images_bgr[0].shape[:2])
        raise FabError(odd, f"photo is {_size(images_bgr, names, odd)} but {names[0]} is "
                            f"{images_bgr[0].shape[1]}×{images_bgr[0].shape[0]}: take all photos with the same camera and size")
    small = [downscale(img, max_side_px) for img in images_bgr]
    result = None
    if patchmatch.available():  # pycolmap built with CUDA: its PatchMatch, the CPU path as fallback
        with tempfile.TemporaryDirectory(prefix="fab-dense-") as work:
            poses = sfm.reconstruct(small, names, focal_35mm=focal_35mm, progress=progress, workdir=work)
            result = patchmatch.reference_depth(small, work, max_side_px, progress)
    else:
        poses = sfm.reconstruct(small, names, focal_35mm=focal_35mm, progress=progress)
    if result is None:
        result = stereo.reference_depth(small, poses, progress=progress)
    if result is None:
        raise FabError(names[0], "no pixel could be matched between the photos: "
                                 "photograph a textured scene and " + sfm.NOT_PLACED_HINT)
    inverse_depth, measured, confidence, coverage = result
    # A few stray matches must not set the range a relief is scaled to: clip the extreme 0.1 %.
    lo, hi = np.percentile(inverse_depth[measured], [0.1, 99.9])
    measured = measured & (inverse_depth >= lo) & (inverse_depth <= hi)
    inverse_depth = np.clip(inverse_depth, lo, hi)
    confidence = stereo.confidence_map(measured, confidence)  # the clipped ones count as filled
    if baseline_m and poses.rotations[1] is not None:  # 1/Z in metres = 1/Z in SfM units · B_sfm / B_m
        scale = float(np.linalg.norm(poses.centre(1) - poses.centre(0))) / baseline_m
    else:  # SfM has no scale: 1.0 is the median depth of the measured pixels, larger = nearer
        scale = 1.0 / float(np.median(inverse_depth[measured]))
    depth = (inverse_depth * scale).astype(np.float32)
    gray = cv2.cvtColor(small[0], cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
    placed = len(poses.placed)
    source = source or f"{placed} of {len(images_bgr)} photos placed, reference {Path(names[0]).name}"
    views = tuple((Path(names[j]).name, share) for j, share in coverage.items())
    return Depth(image_gray=gray, depth=depth, valid_mask=measured, confidence=confidence, source=source,
                 views=views)


def _size(images, names, name):
    img = images[names.index(name)]
    return f"{img.shape[1]}×{img.shape[0]}"


def photos_in(paths) -> list[Path]:
    """The photo files named by ``paths`` (files, or folders whose photos are taken in name order)."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in PHOTO_SUFFIXES and not q.name.startswith("."))
            if not found:
                raise FabError(p, "folder holds no photos (JPEG, PNG, TIFF, BMP or WebP)")
            out.extend(found)
        else:
            out.append(p)
    return out


def depth_from_photos(paths, progress: Progress = no_progress, max_side_px: int = 1600) -> Depth:
    """Depth of the first of 2–30 photos (files or a folder), from their own SfM and stereo."""
    files = photos_in(paths)
    if len(files) < 2:
        raise FabError(files[0] if files else None,
                       "need at least 2 photos of the scene, taken a few centimetres apart")
    progress("reading photos", 0.0)
    images, cameras, focals = [], set(), []
    for k, f in enumerate(files):
        images.append(read_photo(f))
        camera, focal = camera_info(f)
        if camera:
            cameras.add(camera)
        focals.append(focal)
        progress("reading photos", (k + 1) / len(files))
    if len(cameras) > 1:
        raise FabError(files[0], f"photos come from different cameras ({', '.join(sorted(cameras))}): "
                                 "take the whole sequence with one phone and one lens")
    if len({f for f in focals if f}) > 1:
        raise FabError(files[0], "photos were taken at different zoom settings (EXIF focal lengths differ): "
                                 "keep the zoom fixed for the whole sequence")
    focal_35mm = focals[0] if focals[0] and all(f == focals[0] for f in focals) else None
    return depth_from_images(images, [str(f) for f in files], focal_35mm, progress, max_side_px)
