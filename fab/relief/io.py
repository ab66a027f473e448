"""Relief maps to and from files: 16-bit PNGs, the parameters, a shaded render, a contact sheet.

PNG scales (value 65535 =): D_orig 1 (nearest), D_base d_max, D_detail β + γ, D_final 1 (highest).
All files of one run appear together or not at all (fab.outputs.OutputSet).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np

from fab.depth.model import Depth
from fab.errors import FabError
from fab.outputs import OutputSet
from fab.relief import render
from fab.relief.params import ReliefParams
from fab.relief.pipeline import ReliefMaps

MAP_FILES = ("D_orig.png", "D_base.png", "D_detail.png", "D_final.png")
PARAMS_FILE = "params.toml"
SHADED_FILE = "D_final_shaded.png"
SHEET_FILE = "contact_sheet.png"


def to_png16(image: np.ndarray, full_scale: float = 1.0) -> np.ndarray:
    scale = 65535.0 / full_scale if full_scale > 0 else 0.0
    return np.clip(np.asarray(image, dtype=np.float64) * scale + 0.5, 0, 65535).astype(np.uint16)


def _imwrite(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise FabError(path, "could not be written (is the folder writable?)")


def write_relief_outputs(depth: Depth, maps: ReliefMaps, params: ReliefParams, out_dir) -> list[Path]:
    """Write the maps, the parameters used (focal depth resolved), the render and the sheet."""
    used = dataclasses.replace(params, focal_depth=maps.focal_depth)
    detail_scale = params.beta + params.gamma
    shaded = render.shaded(maps.final)
    sheet = render.contact_sheet(
        [
            ("photo", render.to_u8(depth.image_gray)),
            ("D_orig (filled depth)", render.to_u8(maps.orig)),
            ("D_base (depth-weighted CLAHE)", render.to_u8(maps.base / params.d_max)),
            ("D_detail", render.to_u8(maps.detail / detail_scale if detail_scale > 0 else maps.detail)),
            (f"D_final (focal depth {maps.focal_depth:.2f})", render.to_u8(maps.final)),
            ("D_final, shaded", shaded),
        ]
    )
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FabError(out_dir, f"cannot create the output folder ({err.strerror})") from None
    with OutputSet(out_dir) as out:
        _imwrite(out.path("D_orig.png"), to_png16(maps.orig))
        _imwrite(out.path("D_base.png"), to_png16(maps.base, params.d_max))
        _imwrite(out.path("D_detail.png"), to_png16(maps.detail, detail_scale))
        _imwrite(out.path("D_final.png"), to_png16(maps.final))
        out.path(PARAMS_FILE).write_text(f"# source: {depth.source}\n" + used.to_toml())
        _imwrite(out.path(SHADED_FILE), shaded)
        _imwrite(out.path(SHEET_FILE), sheet)
    return out.finals


def read_relief_map(path) -> np.ndarray:
    """A relief map PNG (16- or 8-bit, e.g. D_final.png) as float32 in [0, 1], larger = higher."""
    path = Path(path)
    if not path.is_file():
        raise FabError(path, "no such file")
    image = cv2.imdecode(np.fromfile(str(path), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise FabError(path, "cannot be read as a relief map image")
    if image.ndim == 3:
        image = image[..., 0]
    if image.dtype == np.uint16:
        return image.astype(np.float32) / np.float32(65535.0)
    if image.dtype == np.uint8:
        return image.astype(np.float32) / np.float32(255.0)
    image = image.astype(np.float32)
    if not np.isfinite(image).all():
        raise FabError(path, "relief map has non-finite values")
    lo, hi = float(image.min()), float(image.max())
    return ((image - lo) / (hi - lo) if hi > lo else np.zeros_like(image)).astype(np.float32)
