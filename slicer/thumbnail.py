"""Thumbnails: the shaded relief as the small PNG that hosts and printer screens show.

    lines = gcode_lines(result)          # "; thumbnail begin 300x300 N" … "; thumbnail end", twice
    data = with_3mf_thumbnail(data, png) # a 3MF (zip bytes) with Metadata/thumbnail.png in it
    png = mesh_png(vertices, triangles)  # a top view of a mesh, shaded, as PNG bytes

The G-code block is PrusaSlicer's (and Cura's): a comment line ``; thumbnail begin WxH N`` where N
is the length of the base64 text, that text in comment lines of at most 78 characters, then
``; thumbnail end``. OctoPrint's thumbnail plugins, Moonraker (Mainsail, Fluidd) and printer screens
read it; 300×300 for the hosts, 32×32 for small screens (Moonraker shows that one in lists).
"""

from __future__ import annotations

import base64
import io
import zipfile

import cv2
import numpy as np

SIZES_PX = (300, 32)
LINE_CHARS = 78  # PrusaSlicer's line length
# The relief in the colour of filament under a light from the upper left (BGR).
CLAY_BGR = np.array([70, 150, 235], dtype=np.float32) / 255.0
LIGHT = np.array([-1.0, 1.0, 1.2]) / np.linalg.norm([-1.0, 1.0, 1.2])
THUMB_PATH_3MF = "Metadata/thumbnail.png"
THUMB_REL_TYPE = "http://schemas.openxmlformats.org/package/2006/relationships/metadata/thumbnail"


def shaded(height_mm: np.ndarray, pitch_mm: float, size_px: int, exaggerate: float = 3.0) -> np.ndarray:
    """A square BGRA image (``size_px``) of a height map seen from above: lit from the upper
    left, the map fitted in the middle; NaN pixels (no material) are transparent. Row 0 is the
    map's back edge (its top), as a top view shows it."""
    h = np.asarray(height_mm, dtype=np.float64)
    on = np.isfinite(h)
    if not on.any():
        return np.zeros((size_px, size_px, 4), np.uint8)
    filled = np.where(on, h, np.nanmin(h))
    scale = 2 * size_px / max(h.shape)
    if scale < 1:  # shade at twice the thumbnail's size, not the slicer's raster (a third of render's time)
        dsize = (max(int(round(h.shape[1] * scale)), 1), max(int(round(h.shape[0] * scale)), 1))
        filled = cv2.resize(filled, dsize, interpolation=cv2.INTER_AREA)
        on = cv2.resize(on.astype(np.float32), dsize, interpolation=cv2.INTER_AREA) > 0.5
        pitch_mm = pitch_mm * h.shape[1] / dsize[0]
        h = np.where(on, filled, np.nan)
    gy, gx = np.gradient(filled * exaggerate, pitch_mm)
    normal = np.dstack([-gx, gy, np.ones_like(filled)])
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    light = np.clip(normal @ LIGHT, 0.0, 1.0)
    bgr = CLAY_BGR[None, None, :] * (0.3 + 0.7 * light[..., None])
    image = np.dstack([bgr * 255.0, on[..., None] * 255.0])
    rows, cols = h.shape
    scale = size_px / max(rows, cols)
    new_w, new_h = max(int(round(cols * scale)), 1), max(int(round(rows * scale)), 1)
    small = cv2.resize(image.astype(np.float32), (new_w, new_h), interpolation=cv2.INTER_AREA)
    out = np.zeros((size_px, size_px, 4), np.float32)
    y0, x0 = (size_px - new_h) // 2, (size_px - new_w) // 2
    out[y0:y0 + new_h, x0:x0 + new_w] = small
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def png_bytes(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise RuntimeError("OpenCV could not encode the thumbnail")
    return data.tobytes()


def result_heights_mm(result) -> np.ndarray:
    """The sliced solid's top surface (NaN off the solid), from the raster the layers were cut from."""
    from slicer.layers import OUTSIDE

    h = result.raster.height_mm[1:-1, 1:-1].astype(np.float64)
    return np.where(h > OUTSIDE / 2, h, np.nan)


def block(png: bytes, width_px: int, height_px: int) -> list[str]:
    """One thumbnail as G-code comment lines."""
    text = base64.b64encode(png).decode("ascii")
    out = [";", f"; thumbnail begin {width_px}x{height_px} {len(text)}"]
    out += ["; " + text[i:i + LINE_CHARS] for i in range(0, len(text), LINE_CHARS)]
    out += ["; thumbnail end", ";"]
    return out


def gcode_lines(result, sizes_px=SIZES_PX) -> list[str]:
    """The thumbnails of a slice result, largest first, as lines for the G-code header."""
    largest = shaded(result_heights_mm(result), result.raster.res_mm, max(sizes_px))
    out = []
    for size in sorted(sizes_px, reverse=True):  # the smaller ones from the largest: one shading
        image = largest if size == largest.shape[0] else cv2.resize(largest, (size, size), interpolation=cv2.INTER_AREA)
        out += block(png_bytes(image), size, size)
    return out


def read_gcode_thumbnails(text: str) -> dict[tuple[int, int], bytes]:
    """{(width, height): PNG bytes} of every thumbnail block in G-code text; a block whose length
    does not match its header is an error (it would be shown broken)."""
    found = {}
    lines = iter(text.splitlines())
    for line in lines:
        if not line.startswith("; thumbnail begin "):
            continue
        size, length = line.split()[3:5]
        w, h = (int(v) for v in size.split("x"))
        data = []
        for body in lines:
            if body.startswith("; thumbnail end"):
                break
            data.append(body[2:])
        joined = "".join(data)
        if len(joined) != int(length):
            raise ValueError(f"thumbnail {size}: {len(joined)} base64 characters, the header says {length}")
        found[(w, h)] = base64.b64decode(joined)
    return found


def mesh_png(vertices: np.ndarray, triangles: np.ndarray, size_px: int = 300) -> bytes:
    """A top view of a mesh (millimetres, Z up), shaded, as a square PNG."""
    from fab.raster import rasterize

    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v[:, :2].min(axis=0), v[:, :2].max(axis=0)
    span = max(float((hi - lo).max()), 1e-9)
    pitch = span / (size_px - 1)
    cols = int(np.ceil((hi[0] - lo[0]) / pitch)) + 1
    rows = int(np.ceil((hi[1] - lo[1]) / pitch)) + 1
    xy = np.column_stack([(v[:, 0] - lo[0]) / pitch, (hi[1] - v[:, 1]) / pitch])  # row 0 at the back
    z = rasterize(xy, v[:, 2], triangles, (rows, cols), nearest="max")
    z = np.where(np.isfinite(z), z, np.nan)
    return png_bytes(shaded(z, pitch, size_px))


def with_3mf_thumbnail(data: bytes, png: bytes) -> bytes:
    """The 3MF package ``data`` with ``png`` as its thumbnail: the part, its content type and the
    package relationship that points to it (3MF core spec, OPC thumbnail relationship)."""
    src = zipfile.ZipFile(io.BytesIO(data))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            if item.filename == THUMB_PATH_3MF:
                continue
            body = src.read(item.filename)
            if item.filename == "[Content_Types].xml" and b'Extension="png"' not in body:
                body = body.replace(b"</Types>", b'<Default Extension="png" ContentType="image/png"/></Types>')
            elif item.filename == "_rels/.rels" and THUMB_REL_TYPE.encode() not in body:
                rel = (f'<Relationship Target="/{THUMB_PATH_3MF}" Id="rel-thumbnail" '
                       f'Type="{THUMB_REL_TYPE}"/>').encode()
                body = body.replace(b"</Relationships>", rel + b"</Relationships>")
            dst.writestr(item.filename, body)
        dst.writestr(THUMB_PATH_3MF, png)
    return out.getvalue()
