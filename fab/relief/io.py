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
PRINTABLE_FILE = "D_printable.png"
PRINTABILITY_FILE = "printability.png"


def to_png16(image: np.ndarray, full_scale: float = 1.0) -> np.ndarray:
    scale = 65535.0 / full_scale if full_scale > 0 else 0.0
    return np.clip(np.asarray(image, dtype=np.float64) * scale + 0.5, 0, 65535).astype(np.uint16)


def with_footprint(image16: np.ndarray, footprint: np.ndarray | None) -> np.ndarray:
    """A 16-bit relief PNG's pixels: grey alone, or with a cut-out's footprint as its alpha (0 = no
    material), the way `fab mesh` and `fab slice` read it (``read_relief``)."""
    if footprint is None:
        return image16
    alpha = np.where(footprint, np.uint16(65535), np.uint16(0))
    return np.dstack([image16, image16, image16, alpha])


def _imwrite(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise FabError(path, "could not be written (is the folder writable?)")


def write_relief_outputs(depth: Depth, maps: ReliefMaps, params: ReliefParams, out_dir) -> list[Path]:
    """Write the maps, the parameters used (focal depth resolved), the render and the sheet.

    With a printable relief (``maps.printable``) also D_printable.png and printability.png, the
    shaded render shows the printable relief (what will print), and params.toml gets a [print]
    table with every size in mm and layers beside the pixels."""
    used = dataclasses.replace(params, focal_depth=maps.focal_depth)
    used = maps.params.replace(focal_depth=maps.focal_depth) if maps.params is not None else used
    params = used  # β and γ as they came to from heights on the print
    detail_scale = abs(params.beta) + abs(params.gamma)
    printable = maps.printable
    shown = printable.relief if printable is not None else maps.final
    footprint = maps.footprint
    shaded = render.shaded(shown)
    if footprint is not None:
        shaded[~footprint] = 0  # the cut-out: nothing there
    sheet = render.contact_sheet(
        [
            ("photo", render.to_u8(depth.image_gray)),
            ("D_orig (filled depth)", render.to_u8(maps.orig)),
            ("D_base (depth-weighted CLAHE)", render.to_u8(maps.base / params.d_max)),
            ("D_detail", render.to_u8(maps.detail / detail_scale if detail_scale > 0 else maps.detail)),
            (f"D_final (focal depth {maps.focal_depth:.2f})", render.to_u8(maps.final)),
            ("printable D_final, shaded" if printable is not None else "D_final, shaded", shaded),
        ]
    )
    with OutputSet(Path(out_dir)) as out:
        _imwrite(out.path("D_orig.png"), to_png16(maps.orig))
        _imwrite(out.path("D_base.png"), to_png16(maps.base, params.d_max))
        _imwrite(out.path("D_detail.png"), to_png16(maps.detail, detail_scale))
        _imwrite(out.path("D_final.png"), with_footprint(to_png16(maps.final), footprint))
        toml = used.to_toml() + (print_table(used, printable.geometry, maps) if printable is not None else "")
        out.path(PARAMS_FILE).write_text(f"# source: {depth.source}\n" + toml)
        if printable is not None:
            _imwrite(out.path(PRINTABLE_FILE), with_footprint(to_png16(np.nan_to_num(printable.relief)), footprint))
            _imwrite(out.path(PRINTABILITY_FILE), render.printability(printable))
        _imwrite(out.path(SHADED_FILE), shaded)
        _imwrite(out.path(SHEET_FILE), sheet)
    return out.finals


def read_relief_map(path) -> np.ndarray:
    """A relief map (16/8-bit PNG such as D_final.png, float TIFF or .npy) as float32 in [0, 1],
    larger = higher; NaN where an alpha channel is 0 (outside the footprint)."""
    return read_relief(path)[0]


def read_relief(path) -> tuple[np.ndarray, np.ndarray | None]:
    """(``read_relief_map``, the footprint): where an alpha channel is 0 there is no material (a
    cut-out relief, bool False); None when the whole rectangle is material."""
    path = Path(path)
    if not path.is_file():
        raise FabError(path, "no such file")
    if path.suffix.lower() == ".npy":
        try:
            image = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise FabError(path, f"cannot be read as a .npy relief map ({err})") from None
    else:
        from fab import images

        image = images.read(path, cv2.IMREAD_UNCHANGED, "relief map (8/16-bit PNG, float TIFF or .npy)")
    alpha = None
    if image.ndim == 3:
        if image.shape[2] == 4:
            alpha = image[..., 3]
        if image.shape[2] >= 3 and (image[..., 0] == image[..., 1]).all() and (image[..., 0] == image[..., 2]).all():
            image = np.ascontiguousarray(image[..., 0])  # grey written as colour: exact, no weighting
        else:
            image = cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_BGR2GRAY) if image.shape[2] >= 3 else image[..., 0]
    if image.ndim != 2:
        raise FabError(path, f"is not a 2-D relief map (shape {image.shape})")
    if image.dtype == np.uint16:
        relief = image.astype(np.float32) / np.float32(65535.0)
    elif image.dtype == np.uint8:
        relief = image.astype(np.float32) / np.float32(255.0)
    elif np.issubdtype(image.dtype, np.floating) or np.issubdtype(image.dtype, np.integer):
        relief = image.astype(np.float32)
        finite = np.isfinite(relief)
        if not finite.any():
            raise FabError(path, "relief map has no finite values")
        lo, hi = float(relief[finite].min()), float(relief[finite].max())
        if lo < 0.0 or hi > 1.0:  # other ranges: stretched to [0, 1]
            relief = (relief - lo) / (hi - lo) if hi > lo else np.zeros_like(relief)
    else:
        raise FabError(path, f"pixel type {image.dtype} is not a relief map")
    footprint = None
    if alpha is not None and (alpha == 0).any():
        footprint = alpha != 0
        if not footprint.any():
            raise FabError(path, "its alpha channel is 0 everywhere: nothing to print")
        relief[~footprint] = np.nan
    return relief.astype(np.float32), footprint


def print_table(params: ReliefParams, geometry, maps: ReliefMaps) -> str:
    """The [print] table of params.toml: the print's geometry and every size in both spellings
    (pixels of this image, and mm on the print; heights in mm and layers: what α·D_base, β·I_contrast
    and γ·E at full strength rise on this print). Informative: --params reads only the top-level keys."""
    from fab.relief.params import _SPATIAL

    width_px = maps.final.shape[1]
    mm = geometry.pixel_mm
    layer = geometry.layer_mm
    lines = ["", "# the print these maps were made printable for (sizes in both spellings)", "[print]"]
    for key, value in geometry.to_dict().items():
        lines.append(f"{key} = {round(value, 6)!r}")
    lines.append(f"relief_layers = {round(geometry.relief_mm / layer, 3)!r}")
    blend = np.float32(params.alpha) * maps.base + maps.detail
    span = float(np.nanmax(blend) - np.nanmin(blend))
    per_unit_mm = geometry.relief_mm / span if span > 0 else 0.0
    for name, weight in (("alpha_d_max", params.alpha * params.d_max), ("beta", params.beta), ("gamma", params.gamma)):
        lines.append(f"{name}_mm = {round(weight * per_unit_mm, 4)!r}")
        lines.append(f"{name}_layers = {round(weight * per_unit_mm / layer, 2)!r}")
    for name in _SPATIAL:
        px = params.px(name, width_px)
        lines.append(f"{name.removesuffix('_px')}_image_px = {round(px, 3)!r}")
        lines.append(f"{name.removesuffix('_px')}_mm = {round(px * mm, 4)!r}")
    return "\n".join(lines) + "\n"
