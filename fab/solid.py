"""The single description of the printed object, shared by the mesher and the slicer.

The mesh (fab/mesh.py) and the G-code (slicer/) are both derived from a ``Solid`` and nothing else,
so the STL and the G-code always describe the same object.

Geometry (millimetres, object coordinates; placing it on the bed is the slicer's job):
- ``top_mm[r, c]`` is the height above the bed of the top surface at grid node (r, c), base
  included (every value >= ``base_mm``). Node (r, c) sits at x = c·pitch_mm, y = (rows-1-r)·pitch_mm:
  columns run along +X, rows along -Y, so the relief reads upright on the bed. Between nodes the
  surface is the bilinear interpolation of the nodes.
- The footprint is the rectangle [0, width_mm] × [0, depth_mm], minus the ``holes`` (vertical
  cylinders through the whole solid), with vertical side walls and a flat bottom at z = 0.
- A cut-out relief (``cut_mm``, optional) keeps only the footprint where the bilinear interpolation
  of ``cut_mm`` (per node: signed distance to the cut in mm, positive on the material) is >= 0; its
  walls go straight down along that line. Frame and hole apply within it.
- A ``frame`` (optional) is a raised border of ``width_mm`` along the outer edge whose top is at
  ``top_mm`` above the bed; the solid there is max(surface, frame top).

``make_solid`` builds one from a relief map and a printer profile; ``solid_warnings`` says what the
printer will make of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fab.errors import FabError
from fab.progress import Progress, no_progress

# Fewer layers than this across the relief and the print shows terraces rather than a surface.
MIN_RELIEF_LAYERS = 10
DEFAULT_WIDTH_MM = 100.0
DEFAULT_MARGIN_MM = 10.0  # keeps --fit clear of the UM2 family's clipped bed corners
HOLE_EDGE_MM = 2.0  # least material between a hanging hole and the solid's edge


@dataclass(frozen=True)
class Hole:
    center_x_mm: float
    center_y_mm: float
    radius_mm: float


@dataclass(frozen=True)
class Frame:
    width_mm: float
    top_mm: float


@dataclass(frozen=True)
class Solid:
    top_mm: np.ndarray
    pitch_mm: float
    base_mm: float
    frame: Frame | None = None
    holes: tuple[Hole, ...] = field(default_factory=tuple)
    # the printer-aware step's result (fab.relief.printable.Printable) when it shaped the top
    printable: object = field(default=None, compare=False, repr=False)
    cut_mm: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def rows(self) -> int:
        return int(self.top_mm.shape[0])

    @property
    def cols(self) -> int:
        return int(self.top_mm.shape[1])

    @property
    def width_mm(self) -> float:
        return (self.cols - 1) * self.pitch_mm

    @property
    def depth_mm(self) -> float:
        return (self.rows - 1) * self.pitch_mm

    @property
    def height_mm(self) -> float:
        top = float(np.max(self.top_mm))
        return max(top, self.frame.top_mm) if self.frame else top

    def node_xy_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """x (per column) and y (per row) of the grid nodes, in mm."""
        x = np.arange(self.cols) * self.pitch_mm
        y = (self.rows - 1 - np.arange(self.rows)) * self.pitch_mm
        return x, y


def make_solid(
    relief: np.ndarray,
    printer,
    *,
    width_mm: float | None = None,
    fit: bool = False,
    margin_mm: float = DEFAULT_MARGIN_MM,
    relief_mm: float = 3.0,
    base_mm: float = 2.0,
    frame_width_mm: float = 0,
    frame_height_mm: float = 0,
    hole_diameter_mm: float = 0,
    pitch_mm: float | None = None,
    layer_mm: float | None = None,
    keep_clear_mm: float | None = None,
    progress: Progress = no_progress,
    printer_aware: bool = False,
    first_layer_mm: float | None = None,
    base_layer_mm: float | None = None,
    footprint: np.ndarray | None = None,
) -> Solid:
    """A relief map (float, 0 = base level … 1 = ``relief_mm`` above the base; NaN = unknown, filled
    from the nearest known pixel) as a solid sized for ``printer`` (a ``profiles`` printer).

    Size: ``width_mm`` (default 100 mm) or ``fit`` = as large as the bed allows less ``margin_mm``
    on every side, with the part and ``keep_clear_mm`` around it (its skirt or brim; default: the
    default skirt's reach) off the bed's disallowed areas; the depth (Y) follows the map's aspect ratio. With a frame the map fills the
    inside of the frame and the frame adds ``frame_width_mm`` on every side of it, within the
    requested width; the frame's top is ``frame_height_mm`` above the base. A hanging hole of
    ``hole_diameter_mm`` goes through the solid at the top middle (in the frame if it is wide enough).

    The map is resampled so the node spacing is no finer than ``pitch_mm`` (default: half the
    nozzle width, the finest detail the nozzle can draw) and never upsampled. A solid that does not
    fit the build volume is a ``FabError`` saying by how much on which axis. ``layer_mm`` (default:
    the profile's) is only checked here; ``solid_warnings`` reports what it means for the print.

    ``printer_aware``: the resampled map goes through fab.relief.printable (no ridge or pit narrower
    than a road, terraces on the layers the slicer will use: ``layer_mm``, ``first_layer_mm``,
    ``base_layer_mm`` as the slicer gets them); ``Solid.printable`` then says what changed.

    ``footprint`` (bool, the map's shape; e.g. a relief PNG's alpha): a cut-out relief, material
    only where it is True (``Solid.cut_mm``); printer-aware, nothing of it narrower than a road.
    """
    progress("sizing the solid", None)
    relief = _checked_relief(relief)
    _check_positive("relief_mm", relief_mm, allow_zero=True)
    _check_positive("base_mm", base_mm)
    _check_positive("margin_mm", margin_mm, allow_zero=True)
    if frame_width_mm < 0 or frame_height_mm < 0 or (frame_width_mm > 0) != (frame_height_mm > 0):
        raise FabError("--frame-mm", f"frame {frame_width_mm:g},{frame_height_mm:g} mm: give a positive width and height (W,H), or neither")
    _check_positive("hole_mm", hole_diameter_mm, allow_zero=True)
    layer_mm = _checked_layer(printer, layer_mm)
    machine = printer.machine
    pitch_min_mm = machine.nozzle_mm / 2 if pitch_mm is None else pitch_mm
    _check_positive("pitch_mm", pitch_min_mm)

    src_rows, src_cols = relief.shape
    aspect = (src_rows - 1) / (src_cols - 1)  # depth / width of the picture, node to node
    fw = float(frame_width_mm)
    if fit and width_mm is not None:
        raise FabError("--fit", "give either a width (--width-mm) or --fit, not both")
    if fit:
        free_w = machine.width_mm - 2 * margin_mm - 2 * fw
        free_d = machine.depth_mm - 2 * margin_mm - 2 * fw
        if free_w <= 0 or free_d <= 0:
            raise FabError("--fit", f"no room on the {machine.width_mm:g}×{machine.depth_mm:g} mm bed with a {margin_mm:g} mm margin and a {fw:g} mm frame")
        width_mm = min(free_w, free_d / aspect) + 2 * fw
        width_mm = _clear_of_clips_mm(printer, width_mm, lambda w: (w - 2 * fw) * aspect + 2 * fw, keep_clear_mm,
                                      slack_mm=pitch_min_mm)
    elif width_mm is None:
        width_mm = DEFAULT_WIDTH_MM
    _check_positive("width_mm", width_mm)
    if width_mm - 2 * fw <= 0:
        raise FabError("--frame-mm", f"a {fw:g} mm frame on both sides leaves nothing of a {width_mm:g} mm wide solid")

    inner_cols, frame_nodes, pitch = _grid_across(src_cols, width_mm, fw, pitch_min_mm)
    inner_rows = max(2, round((inner_cols - 1) * aspect) + 1)
    rows, cols = inner_rows + 2 * frame_nodes, inner_cols + 2 * frame_nodes

    progress("sizing the solid", 0.3)
    if footprint is not None:
        footprint = _checked_footprint(footprint, relief.shape)
        relief = np.where(footprint, relief, np.float32(np.nan))
    filled = fill_unknown(relief)
    inner = _resample(filled, inner_rows, inner_cols)
    inner_footprint = None if footprint is None else _resample(footprint.astype(np.float32), inner_rows, inner_cols) >= 0.5
    printable = None
    if printer_aware:
        from fab.relief.printable import geometry_for, printable_relief

        geometry = geometry_for(printer, inner_cols, (inner_cols - 1) * pitch, relief_mm, base_mm, layer_mm,
                                first_layer_mm, base_layer_mm)
        printable = printable_relief(inner, geometry, footprint=inner_footprint)
        inner = printable.relief
        inner_footprint = printable.footprint
    cut = None
    if inner_footprint is not None and not inner_footprint.all():
        if not inner_footprint.any():
            raise FabError("relief", "the cut-out leaves no material at this size (its footprint is narrower than the grid)")
        full = np.zeros((rows, cols), bool)
        full[frame_nodes:rows - frame_nodes, frame_nodes:cols - frame_nodes] = inner_footprint
        if fw > 0:  # the frame stays whole around a cut-out picture
            full[:frame_nodes], full[-frame_nodes:], full[:, :frame_nodes], full[:, -frame_nodes:] = True, True, True, True
        cut = signed_distance_mm(full, pitch)
    level = np.zeros((rows, cols), np.float32)
    level[frame_nodes:rows - frame_nodes, frame_nodes:cols - frame_nodes] = inner
    top = (base_mm + relief_mm * np.clip(level, 0.0, 1.0)).astype(np.float64)
    frame = Frame(width_mm=fw, top_mm=base_mm + frame_height_mm) if fw > 0 else None
    solid = Solid(top_mm=top, pitch_mm=pitch, base_mm=float(base_mm), frame=frame, printable=printable, cut_mm=cut)
    if hole_diameter_mm > 0:
        solid = Solid(top_mm=top, pitch_mm=pitch, base_mm=float(base_mm), frame=frame,
                      holes=(_hanging_hole(solid, hole_diameter_mm),), printable=printable, cut_mm=cut)
    _check_fits(solid, printer)
    progress("sizing the solid", 1.0)
    return solid


def solid_warnings(solid: Solid, printer, layer_mm: float | None = None) -> list[str]:
    """What will not print as the solid says, one sentence each (empty when all is well)."""
    layer_mm = _checked_layer(printer, layer_mm)
    warnings = []
    span_mm = float(np.max(solid.top_mm) - np.min(solid.top_mm))
    layers = span_mm / layer_mm
    if layers < MIN_RELIEF_LAYERS:
        warnings.append(
            f"relief spans only {layers:.1f} layers at {layer_mm:g} mm (fewer than {MIN_RELIEF_LAYERS}): "
            f"it will print as terraces; use a thinner layer (the printer goes down to {printer.layers.min_mm:g} mm) or a deeper relief")
    first_mm = max(printer.layers.first_mm, layer_mm)
    if solid.base_mm < first_mm + layer_mm:
        warnings.append(f"base of {solid.base_mm:g} mm is less than the first layer ({first_mm:g} mm) and one more layer: the relief starts on a bare first layer")
    nozzle = printer.machine.nozzle_mm
    if solid.frame and solid.frame.width_mm < 2 * nozzle:
        warnings.append(f"frame of {solid.frame.width_mm:g} mm is narrower than two nozzle widths ({2 * nozzle:g} mm): it prints as a single weak wall")
    if solid.frame and solid.frame.top_mm < float(np.max(solid.top_mm)):
        warnings.append(f"frame top ({solid.frame.top_mm:g} mm) is below the relief's highest point ({float(np.max(solid.top_mm)):g} mm)")
    return warnings


def _checked_relief(relief) -> np.ndarray:
    relief = np.asarray(relief)
    if relief.ndim != 2 or min(relief.shape) < 2:
        raise FabError("relief", f"a relief map must be a 2-D array of at least 2×2 pixels, not shape {relief.shape}")
    if not np.issubdtype(relief.dtype, np.floating):
        raise FabError("relief", f"a relief map must be floats in [0, 1], not {relief.dtype}")
    known = np.isfinite(relief)
    if not known.any():
        raise FabError("relief", "the relief map has no known pixels (all NaN)")
    lo, hi = float(relief[known].min()), float(relief[known].max())
    if lo < -1e-6 or hi > 1 + 1e-6:
        raise FabError("relief", f"relief values run from {lo:g} to {hi:g}; they must lie in [0, 1]")
    return relief.astype(np.float32)


def _checked_footprint(footprint, shape) -> np.ndarray:
    footprint = np.asarray(footprint, bool)
    if footprint.shape != shape:
        raise FabError("relief", f"the footprint ({footprint.shape}) and the relief map ({shape}) differ in size")
    if not footprint.any():
        raise FabError("relief", "the footprint is empty: nothing to print")
    return footprint


def signed_distance_mm(material: np.ndarray, pitch_mm: float) -> np.ndarray:
    """Per node: distance to the cut between material and none, positive on the material (mm). The
    cut lies halfway between a material node and its empty neighbour, smoothed over a node so that
    it runs straight where the nodes make a staircase; the grid's outside counts as material, so
    the rectangle's own sides stay where they are."""
    import cv2

    inside = cv2.distanceTransform(np.pad(material, 1, constant_values=True).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    outside = cv2.distanceTransform(np.pad(~material, 1, constant_values=True).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    signed = np.where(material, inside[1:-1, 1:-1] - 0.5, 0.5 - outside[1:-1, 1:-1]).astype(np.float32)
    signed = cv2.GaussianBlur(signed, (0, 0), 1.0, borderType=cv2.BORDER_REPLICATE)
    return signed.astype(np.float64) * pitch_mm


def _check_positive(name: str, value, allow_zero: bool = False) -> None:
    ok = value is not None and math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise FabError(f"--{name.replace('_', '-')}", f"{value!r} mm: must be {'zero or more' if allow_zero else 'more than zero'}")


def _checked_layer(printer, layer_mm) -> float:
    layers = printer.layers
    if layer_mm is None:
        return float(layers.default_mm)
    if not layers.min_mm - 1e-9 <= layer_mm <= layers.max_mm + 1e-9:
        raise FabError("--layer-mm", f"{layer_mm:g} mm: {printer.printer.display_name} prints layers from {layers.min_mm:g} to {layers.max_mm:g} mm")
    return float(layer_mm)


def fill_unknown(relief: np.ndarray) -> np.ndarray:
    """Unknown (non-finite) pixels take the value of the nearest known pixel."""
    import cv2

    unknown = ~np.isfinite(relief)
    if not unknown.any():
        return relief
    # distance to the nearest zero pixel (= known); its label tells which one it is
    _, labels = cv2.distanceTransformWithLabels(unknown.astype(np.uint8), cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    values = np.zeros(int(labels.max()) + 1, np.float32)
    values[labels[~unknown]] = relief[~unknown]
    return values[labels]


def _grid_across(src_cols: int, width_mm: float, frame_mm: float, pitch_min_mm: float) -> tuple[int, int, float]:
    """(picture nodes, frame nodes on each side, pitch) across the solid: exactly ``width_mm`` wide,
    pitch no finer than ``pitch_min_mm``, no more picture nodes than the map has (no upsampling),
    and the frame's nodes covering at least ``frame_mm`` so the frame hides none of the picture."""
    inner_w = width_mm - 2 * frame_mm
    n = min(src_cols, max(2, math.floor(inner_w / pitch_min_mm + 1e-9) + 1))
    while True:
        pitch = inner_w / (n - 1)
        k = 0
        for _ in range(64):  # k and the pitch settle in a step or two
            k = math.ceil(frame_mm / pitch - 1e-9) if frame_mm > 0 else 0
            pitch = width_mm / (n - 1 + 2 * k)
            if k * pitch >= frame_mm - 1e-9:
                break
        if pitch >= pitch_min_mm * (1 - 1e-9) or n == 2:
            return n, k, pitch
        n -= 1


def _resample(image: np.ndarray, rows: int, cols: int) -> np.ndarray:
    import cv2

    if image.shape == (rows, cols):
        return image
    shrinking = rows < image.shape[0] or cols < image.shape[1]
    # INTER_AREA averages the pixels each node stands for, so detail finer than the nozzle does
    # not alias into false texture.
    return cv2.resize(image, (cols, rows), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)


def _hanging_hole(solid: Solid, diameter_mm: float) -> Hole:
    r = diameter_mm / 2
    fw = solid.frame.width_mm if solid.frame else 0.0
    if solid.frame and fw >= diameter_mm + 2 * HOLE_EDGE_MM:
        edge_to_center = fw / 2  # in the middle of the frame's band
    else:
        edge_to_center = r + max(HOLE_EDGE_MM, r)
    if 2 * edge_to_center > solid.depth_mm or diameter_mm + 2 * HOLE_EDGE_MM > solid.width_mm:
        raise FabError("--hole-mm", f"a {diameter_mm:g} mm hole does not fit in a {solid.width_mm:.1f}×{solid.depth_mm:.1f} mm solid with {HOLE_EDGE_MM:g} mm of material around it")
    return Hole(center_x_mm=solid.width_mm / 2, center_y_mm=solid.depth_mm - edge_to_center, radius_mm=r)


def _clear_of_clips_mm(printer, width_mm: float, depth_of, keep_clear_mm: float | None, slack_mm: float) -> float:
    """The largest width up to ``width_mm`` whose part, centred on the bed with ``keep_clear_mm``
    around it and ``depth_of(width)`` deep, stays off every disallowed area of the bed, with
    ``slack_mm`` to spare each way (the grid of nodes rounds the size by up to a pitch)."""
    from profiles import bed

    if keep_clear_mm is None:
        import slicer

        keep_clear_mm = slicer.adhesion_margin_mm(slicer.SliceSettings(), printer.machine.nozzle_mm, width_mm,
                                                  depth_of(width_mm))
    areas = bed.disallowed_areas_mm(printer)
    m = printer.machine
    lo_x, lo_y = (-m.width_mm / 2, -m.depth_mm / 2) if m.origin_at_center else (0.0, 0.0)

    def touches(w):
        w, d = w + slack_mm, depth_of(w) + slack_mm
        x0, y0 = lo_x + (m.width_mm - w) / 2 - keep_clear_mm, lo_y + (m.depth_mm - d) / 2 - keep_clear_mm
        return bed.rect_touches(areas, (x0, y0), (x0 + w + 2 * keep_clear_mm, y0 + d + 2 * keep_clear_mm)) is not None

    if not touches(width_mm):
        return width_mm
    small, big = 0.0, width_mm
    for _ in range(40):  # to well under a micrometre
        mid = 0.5 * (small + big)
        small, big = (mid, big) if not touches(mid) else (small, mid)
    return small


def _check_fits(solid: Solid, printer) -> None:
    m = printer.machine
    over = []
    for axis, size, room in (("X", solid.width_mm, m.width_mm), ("Y", solid.depth_mm, m.depth_mm),
                             ("Z", solid.height_mm, m.height_mm)):
        if size > room + 1e-6:
            over.append(f"{size - room:.2f} mm too {'tall' if axis == 'Z' else 'large'} on {axis} ({size:.2f} > {room:g} mm)")
    if over:
        culprit = "--width-mm" if len(over) > 1 or "on Z" not in over[0] else "--relief-mm/--base-mm"
        raise FabError(culprit, f"the solid ({solid.width_mm:.2f}×{solid.depth_mm:.2f}×{solid.height_mm:.2f} mm) does not fit the build volume of the {printer.printer.display_name}: "
                       + "; ".join(over) + " — choose a smaller size, or --fit")
