"""Depth maps that phones embed in their photos.

- Google Camera Lens Blur: GDepth XMP (Format RangeInverse/RangeLinear, Near, Far, Mime, Data as
  base64 PNG/JPEG), with the data in extended XMP over several APP1 segments.
- Android Dynamic Depth 1.0: Device/Camera/DepthMap XMP, the depth image an item of the Container
  directory appended after the primary image (dd/1.0 and GContainer namespaces).
- iPhone Portrait HEIC: the depth or disparity auxiliary image through pillow-heif (``fab[heic]``).

Every reader returns a :class:`Depth` on the reference photo's own pixel grid, with ``depth`` as
inverse distance in 1/m (larger = nearer) where the file gives distances, else the phone's own
disparity-like values, larger = nearer.
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
from pathlib import Path

import cv2
import numpy as np

from fab.depth import jpeg
from fab.depth.model import Depth
from fab.errors import FabError
from fab.progress import Progress, no_progress

NS_GDEPTH = "http://ns.google.com/photos/1.0/depthmap/"
NS_GIMAGE = "http://ns.google.com/photos/1.0/image/"
NS_DD = "http://ns.google.com/photos/dd/1.0/"
NS_DD_DEVICE = NS_DD + "device/"
NS_DD_CONTAINER = NS_DD + "container/"
NS_DD_ITEM = NS_DD + "item/"
NS_DD_CAMERA = NS_DD + "camera/"
NS_DD_DEPTHMAP = NS_DD + "depthmap/"
NS_DD_IMAGE = NS_DD + "image/"
NS_GCONTAINER = "http://ns.google.com/photos/1.0/container/"
NS_GCONTAINER_ITEM = "http://ns.google.com/photos/1.0/container/item/"

HEIC_SUFFIXES = {".heic", ".heif", ".hif"}


# -- the depth conventions ------------------------------------------------------------------------


def range_to_distance(normalised: np.ndarray, fmt: str, near: float, far: float) -> np.ndarray:
    """Distance from the GDepth / Dynamic Depth normalised value dn in [0, 1] (0 = Near, 1 = Far)."""
    dn = normalised.astype(np.float64)
    if fmt.lower() == "rangeinverse":
        return far * near / (far - dn * (far - near))
    if fmt.lower() == "rangelinear":
        return near + dn * (far - near)
    raise ValueError(fmt)


def distance_to_range(distance: np.ndarray, fmt: str, near: float, far: float) -> np.ndarray:
    """The inverse of :func:`range_to_distance` (for writers)."""
    d = distance.astype(np.float64)
    if fmt.lower() == "rangeinverse":
        return far * (d - near) / (d * (far - near))
    if fmt.lower() == "rangelinear":
        return (d - near) / (far - near)
    raise ValueError(fmt)


def _normalised(image: np.ndarray) -> np.ndarray:
    """Pixel values of a decoded depth image as fractions of their full scale."""
    if image.ndim == 3:  # some writers store the grey depth as a colour image
        image = image[..., 0]
    full = 65535.0 if image.dtype == np.uint16 else 255.0
    return image.astype(np.float64) / full


def _decode_image(blob: bytes, path, what: str, flags=cv2.IMREAD_UNCHANGED) -> np.ndarray:
    from fab import images

    try:
        return images.decode(np.frombuffer(blob, np.uint8), path, flags, what)
    except FabError:
        raise FabError(path, f"{what} is not a readable PNG or JPEG image: the file is corrupted") from None


def _b64(text: str, path, what: str) -> bytes:
    try:
        return base64.b64decode("".join(text.split()), validate=True)
    except (binascii.Error, ValueError):
        raise FabError(path, f"{what} is not valid base64: the file is corrupted") from None


def _float(props: dict, key: str, path, what: str) -> float:
    try:
        return float(props[key])
    except KeyError:
        raise FabError(path, f"{what} has no {key}") from None
    except ValueError:
        raise FabError(path, f"{what} has an unreadable {key} ({props[key]!r})") from None


def _distance(depth_image, props: dict, default_format: str, path, what: str):
    """Distances from a stored depth image and its Format/Near/Far properties (GDepth and DepthMap)."""
    fmt = props.get("Format", default_format)
    if fmt.lower() not in ("rangeinverse", "rangelinear"):
        raise FabError(path, f"{what} has an unknown Format {fmt!r} (expected RangeInverse or RangeLinear)")
    near, far = _float(props, "Near", path, what), _float(props, "Far", path, what)
    if not (0 < near < far) and fmt.lower() == "rangeinverse":
        raise FabError(path, f"{what} has Near={near}, Far={far}: need 0 < Near < Far")
    return range_to_distance(_normalised(depth_image), fmt, near, far), fmt


def _to_depth(image_bgr, distance_m, confidence, source, valid=None) -> Depth:
    """Inverse distance on the reference photo's grid."""
    h, w = image_bgr.shape[:2]
    inverse = (1.0 / np.maximum(distance_m, 1e-9)).astype(np.float32)
    valid = np.isfinite(distance_m) & (distance_m > 0) if valid is None else valid
    return _on_grid(image_bgr, inverse, valid, confidence, source)


def _on_grid(image_bgr, depth, valid, confidence, source) -> Depth:
    h, w = image_bgr.shape[:2]
    if depth.shape != (h, w):
        depth = cv2.resize(depth.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
        valid = cv2.resize(valid.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    if confidence is None:
        confidence = np.ones((h, w), np.float32)
    elif confidence.shape != (h, w):
        confidence = cv2.resize(confidence.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    if not valid.any():
        raise ValueError("no valid depth")
    fill = float(np.median(depth[valid]))
    depth = np.where(valid, depth, fill).astype(np.float32)
    gray = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY) if image_bgr.ndim == 3 else image_bgr
    gray = gray.astype(np.float32) / (65535.0 if gray.dtype == np.uint16 else 255.0)
    return Depth(image_gray=gray, depth=depth, valid_mask=valid, confidence=np.clip(confidence, 0, 1).astype(np.float32),
                 source=source)


# -- Google Camera Lens Blur (GDepth) -------------------------------------------------------------


def read_gdepth(data: bytes, path, root=None, extended=None) -> Depth | None:
    """The GDepth depth map of a Lens Blur JPEG, or None when the file has no GDepth metadata."""
    standard, ext = (None, extended) if root is not None else jpeg.xmp_packets(data, path)
    if root is None:
        if standard is None:
            return None
        root = jpeg.parse_xmp(standard, path)
    trees = [root] + ([jpeg.parse_xmp(ext, path)] if ext else [])
    props: dict[str, str] = {}
    image_props: dict[str, str] = {}
    for tree in trees:
        for el in tree.iter():
            for k, v in jpeg.properties(el, (NS_GDEPTH,)).items():
                props.setdefault(k, v)
            for k, v in jpeg.properties(el, (NS_GIMAGE,)).items():
                image_props.setdefault(k, v)
    if "Format" not in props and "Data" not in props:
        return None
    what = "GDepth depth map"
    if "Data" not in props:
        raise FabError(path, f"{what} has no Data (its extended XMP is missing): the file is truncated")
    depth_image = _decode_image(_b64(props["Data"], path, "GDepth:Data"), path, "GDepth:Data")
    distance, fmt = _distance(depth_image, props, "", path, what)
    confidence = None
    if props.get("Confidence"):
        confidence = _normalised(_decode_image(_b64(props["Confidence"], path, "GDepth:Confidence"), path,
                                               "GDepth:Confidence"))
    # Lens Blur's primary JPEG is the blurred result; GImage:Data keeps the photo as taken.
    if image_props.get("Data"):
        image = _decode_image(_b64(image_props["Data"], path, "GImage:Data"), path, "GImage:Data", cv2.IMREAD_COLOR)
    else:
        image = _decode_image(data, path, "the primary image", cv2.IMREAD_COLOR)
    return _to_depth(image, distance, confidence, f"GDepth ({fmt}) in {Path(str(path)).name}")


# -- Android Dynamic Depth 1.0 ---------------------------------------------------------------------


def _container_items(root) -> list[dict]:
    """The Container directory items, in order, from either namespace family."""
    items = []
    for el in root.iter():
        if el.tag in (f"{{{NS_DD_CONTAINER}}}Item", f"{{{NS_GCONTAINER}}}Item"):
            items.append(jpeg.properties(el, (NS_DD_ITEM, NS_GCONTAINER_ITEM)))
    return items


def _item_bytes(data: bytes, items: list[dict], path) -> list[bytes | None]:
    """The bytes of each secondary item. They are appended after the primary image in directory
    order, each Length bytes followed by Padding bytes, so they end exactly at the end of the file."""
    sizes = []
    for k, item in enumerate(items):
        try:
            length = int(item.get("Length", "0") or 0)
            padding = int(item.get("Padding", "0") or 0)
        except ValueError:
            raise FabError(path, f"Container item {k + 1} has an unreadable Length/Padding: the file is corrupted") from None
        if length < 0 or padding < 0:
            raise FabError(path, f"Container item {k + 1} has a negative Length/Padding: the file is corrupted")
        sizes.append((length, padding))
    secondary = sizes[1:]  # the first item is the primary image itself
    total = sum(length + padding for length, padding in secondary)
    start = len(data) - total
    primary_end = data.rfind(b"\xff\xd9", 0, max(start, 0) + 2)
    if total > len(data) or start < 2 or primary_end < 0:
        raise FabError(path, f"the Container directory lists {total} bytes of items but the file is too short: it is truncated")
    out: list[bytes | None] = [None]
    pos = start
    for length, padding in secondary:
        out.append(data[pos : pos + length])
        pos += length + padding
    return out


def read_dynamic_depth(data: bytes, path, root=None) -> Depth | None:
    """The depth map of an Android Dynamic Depth 1.0 JPEG, or None without Dynamic Depth metadata."""
    if root is None:
        standard, _ = jpeg.xmp_packets(data, path)
        if standard is None:
            return None
        root = jpeg.parse_xmp(standard, path)
    depth_el = None
    for el in root.iter():
        if el.tag == f"{{{NS_DD_CAMERA}}}DepthMap" or el.tag == f"{{{NS_DD_DEPTHMAP}}}DepthMap":
            depth_el = el
            break
    items = _container_items(root)
    gdepth = {}
    if depth_el is None:  # the GContainer variant: GDepth attributes, an item with Semantic="Depth"
        for el in root.iter():
            gdepth.update(jpeg.properties(el, (NS_GDEPTH,)))
        if not items or not any(i.get("Semantic") == "Depth" for i in items):
            return None
    props = jpeg.properties(depth_el, (NS_DD_DEPTHMAP,)) if depth_el is not None else gdepth
    if depth_el is not None:
        for child in depth_el.iter():  # the properties may sit on a nested rdf:Description
            for k, v in jpeg.properties(child, (NS_DD_DEPTHMAP,)).items():
                props.setdefault(k, v)
    what = "Dynamic Depth depth map"
    if not items:
        raise FabError(path, f"{what} has no Container directory to find its data in")
    blobs = _item_bytes(data, items, path)

    def find(uri: str | None, semantic: str) -> bytes | None:
        for item, blob in zip(items, blobs):
            if uri and item.get("DataURI") == uri:
                return blob
        for item, blob in zip(items, blobs):
            if item.get("Semantic") == semantic:
                return blob
        return None

    blob = find(props.get("DepthURI"), "Depth")
    if blob is None:
        raise FabError(path, f"{what} names item {props.get('DepthURI')!r}, which the Container directory does not list")
    distance, fmt = _distance(_decode_image(blob, path, "the depth item"), props, "RangeInverse", path, what)
    if props.get("Units", "Meters").lower() == "diopters":  # values are 1/m already
        distance = 1.0 / np.maximum(distance, 1e-9)
    confidence = None
    conf_blob = find(props.get("ConfidenceURI"), "Confidence") if props.get("ConfidenceURI") else None
    if conf_blob:
        confidence = _normalised(_decode_image(conf_blob, path, "the confidence item"))
    # The camera's Image element may name an item other than the primary (e.g. the unedited photo).
    camera_el = next((el for el in root.iter() if depth_el in list(el)), None) if depth_el is not None else None
    image_uri = jpeg.xmp_property(root, NS_DD_IMAGE, "ItemURI", within=camera_el) if camera_el is not None else None
    image_blob = find(image_uri, "") if image_uri else None
    if image_blob:
        image = _decode_image(image_blob, path, f"the image item {image_uri!r}", cv2.IMREAD_COLOR)
    else:
        image = _decode_image(data, path, "the primary image", cv2.IMREAD_COLOR)
    return _to_depth(image, distance, confidence, f"Dynamic Depth ({fmt}) in {Path(str(path)).name}")


# -- iPhone Portrait HEIC ------------------------------------------------------------------------------


def heic_values_to_depth(values: np.ndarray, metadata: dict) -> np.ndarray:
    """Larger = nearer from a HEIF depth image's normalised values and its representation info.

    ISO/IEC 23002-3 representations: 0 uniform inverse Z, 1 uniform disparity, 2 uniform Z,
    3 non-uniform disparity (treated as uniform: its model is rarely present).
    """
    kind = int(metadata.get("representation_type", 1) or 0)
    # libheif's depth representation info: z_near/z_far for the Z kinds, d_min/d_max for disparity.
    lo, hi = (metadata.get("z_near"), metadata.get("z_far")) if kind in (0, 2) else (metadata.get("d_min"), metadata.get("d_max"))
    v = values.astype(np.float64)
    if kind == 2:  # Z: larger = farther
        if lo is not None and hi is not None and lo > 0:
            return (1.0 / (lo + v * (hi - lo))).astype(np.float32)
        return (1.0 - v).astype(np.float32)
    if kind == 0 and lo is not None and hi is not None and lo > 0:  # inverse Z between 1/far and 1/near
        return (v * (1.0 / lo - 1.0 / hi) + 1.0 / hi).astype(np.float32)
    if kind in (1, 3) and lo is not None and hi is not None:
        return (lo + v * (hi - lo)).astype(np.float32)
    return v.astype(np.float32)


# What libheif lists as a depth image: HEIF's HEVC depth (also what iPhones write, with a disparity
# depth_representation_info SEI in the auxC property) and MIAF's codec-independent type. Apple's own
# auxiliary URNs (urn:com:apple:photo:...:aux:portraiteffectsmatte, ...semanticskinmatte, ...hdrgainmap)
# are mattes and gain maps, never depth; they stay in info["aux"].
HEIC_DEPTH_TYPES = ("urn:mpeg:hevc:2015:auxid:2", "urn:mpeg:mpegB:cicp:systems:auxiliary:depth")
HEIC_REPRESENTATIONS = {0: "uniform inverse Z", 1: "uniform disparity", 2: "uniform Z", 3: "non-uniform disparity"}


def _heic_values(depth_image) -> np.ndarray:
    """Stored depth samples as fractions of their full scale. pillow-heif gives 10/12-bit samples
    shifted to the top of 16 bits, so full scale is (2^bits - 1) << (16 - bits), not 65535; the bit
    depth of a depth image is only on its C image (no public attribute)."""
    stored = np.asarray(depth_image)
    if stored.ndim == 3:
        stored = stored[..., 0]
    if stored.dtype == np.uint8:
        return stored.astype(np.float64) / 255.0
    bits = int(getattr(getattr(depth_image, "_c_image", None), "bit_depth", 16) or 16)
    bits = min(max(bits, 9), 16)
    return (stored.astype(np.float64) / (1 << (16 - bits))) / ((1 << bits) - 1)


def _one_line(err: Exception) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def read_heic(path) -> Depth:
    """The depth of an iPhone Portrait (or any HEIF) photo from its depth auxiliary image."""
    try:
        import pillow_heif
    except ImportError:
        raise FabError(path, "reading HEIC photos needs the optional extra: pip install 'fab[heic]'") from None
    name = Path(str(path)).name
    try:  # libheif reports bad files as ValueError/EOFError/RuntimeError, at opening or at decoding
        heif = pillow_heif.open_heif(str(path), convert_hdr_to_8bit=True)
        image = np.asarray(heif.to_pillow().convert("RGB"))[..., ::-1].copy()
        depth_images = heif.info.get("depth_images") or []
        values = _heic_values(depth_images[0]) if depth_images else None
    except (ValueError, EOFError, SyntaxError, RuntimeError, OSError) as err:
        raise FabError(path, f"not a readable HEIC file, it is truncated or corrupted ({_one_line(err)})") from None
    if values is None:
        pair = _stereo_pair(heif, path)
        if pair is not None:
            return pair
        aux_types = sorted(heif.info.get("aux") or {})
        if any(t in HEIC_DEPTH_TYPES for t in aux_types):
            raise FabError(path, "this pillow-heif cannot read the photo's depth image: pip install -U pillow-heif")
        others = f" (only {', '.join(aux_types)})" if aux_types else ""
        raise FabError(path, f"this HEIC photo has no depth or disparity image{others}: take it in Portrait mode")
    h, w = image.shape[:2]
    dh, dw = values.shape
    if abs(dw * h - dh * w) > 0.02 * dh * w:  # resizing would stretch it: rotated or cropped apart
        raise FabError(path, f"the depth image ({dw}x{dh} px) does not have the photo's shape ({w}x{h} px)")
    metadata = depth_images[0].info.get("metadata") or {}
    depth = heic_values_to_depth(values, metadata)
    if metadata:
        kind = int(metadata.get("representation_type", 1) or 0)
        what = HEIC_REPRESENTATIONS.get(kind, f"representation {kind}")
    else:
        what = "no representation info: values taken as disparity"
    return _on_grid(image, depth, np.isfinite(depth), None, f"the HEIC depth image ({what}) of {name}")


def _stereo_pair(heif, path) -> Depth | None:
    """A spatial photo's left/right pair as a two-photo sequence, scaled by its stored baseline."""
    from fab.depth.sequence import depth_from_images
    from fab.depth.spatial import stereo_views

    views = stereo_views(heif, Path(path).read_bytes(), path)
    if views is None:
        return None
    left, right, baseline_m = views
    name = Path(str(path)).name
    depth = depth_from_images([left, right], [f"{name} (left)", f"{name} (right)"], baseline_m=baseline_m)
    what = f"baseline {baseline_m * 1000:.1f} mm, depth in 1/m" if baseline_m else "no stored baseline: depth unscaled"
    return dataclasses.replace(depth, source=f"the stereo pair of {name} ({what})")


# -- one entry point ---------------------------------------------------------------------------------


def read_phone_depth(path, progress: Progress = no_progress) -> Depth:
    """The embedded depth of a phone photo (GDepth, Dynamic Depth or HEIC), else a clear FabError."""
    path = Path(path)
    progress("reading the phone depth photo", None)
    if path.suffix.lower() in HEIC_SUFFIXES:
        return read_heic(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise FabError(path, f"cannot read the file ({err.strerror})") from None
    depth = find_phone_depth(data, path)
    if depth is None:
        raise FabError(path, "this photo has no embedded depth map (GDepth or Dynamic Depth): "
                             "give 2 or more photos of the scene instead")
    return depth


def find_phone_depth(data: bytes, path) -> Depth | None:
    """The embedded depth of a JPEG's bytes, or None when it carries none (a plain photo)."""
    if not jpeg.is_jpeg(data):
        return None
    standard, extended = jpeg.xmp_packets(data, path)
    if standard is None:
        return None
    root = jpeg.parse_xmp(standard, path)
    try:
        depth = read_dynamic_depth(data, path, root)
        if depth is None:
            depth = read_gdepth(data, path, root, extended)
    except ValueError:
        raise FabError(path, "the embedded depth map has no valid pixel") from None
    return depth
