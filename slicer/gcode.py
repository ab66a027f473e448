"""G-code for a ``SliceResult`` in the printer's two dialects.

- ``usb`` (Marlin/RepRap): the file drives everything: temperatures (M140/M190/M104/M109), the
  profile's start and end sequences, absolute E (M82) in millimetres of filament, retraction as the
  profile says (G10/G11 for firmware retraction, else G1 E moves).
- ``sd`` (UltiGCode): first line ``;FLAVOR:UltiGCode``, then ``;TIME:``, ``;MATERIAL:`` (mm³),
  ``;MATERIAL2:``, ``;NOZZLE_DIAMETER:``; E is a volume in mm³; G10/G11; no temperature or start/end
  commands (the printer heats and primes from its material menu); at least 512 bytes after the last
  move (the UM2 firmware can abort a file that ends before the planner has drained).
Both carry the comments Cura, PrusaSlicer and OctoPrint viewers read: ``;LAYER_COUNT:``,
``;LAYER:n``, ``;TYPE:``, ``;TIME_ELAPSED:``, ``;Filament used:``, ``;MINX:``…``;MAXZ:``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path as FsPath

import numpy as np

from fab.errors import FabError
from fab.outputs import write_atomic
from slicer import estimate, thumbnail
from slicer.paths import SKIRT, WALL_INNER, WALL_OUTER, SKIN, FILL

FLAVORS = ("usb", "sd")
SD_TAIL_BYTES = 512

TRAVEL, EXTRUDE, RETRACT, UNRETRACT, ZMOVE = range(5)


@dataclass(frozen=True)
class GcodeStats:
    time_s: float
    filament_mm: float
    volume_mm3: float
    mass_g: float
    lines: int
    layer_count: int
    layer_times_s: tuple


def _speeds(printer):
    s = printer.speeds
    return {WALL_OUTER: s.wall_outer_mm_s, WALL_INNER: s.wall_inner_mm_s, SKIN: s.skin_mm_s,
            FILL: s.infill_mm_s, SKIRT: s.first_layer_mm_s}


@dataclass
class _Job:
    """The whole print as parallel arrays, one entry per move (before it is written as text)."""

    op: np.ndarray
    xyz: np.ndarray  # target of each move (N, 3)
    vol: np.ndarray  # mm³ extruded by each move (extrude moves), 0 otherwise
    speed: np.ndarray  # mm/s
    layer: np.ndarray
    kind: np.ndarray  # index into KIND_NAMES, -1 for non-printing moves


KIND_NAMES = (WALL_OUTER, WALL_INNER, SKIN, FILL, SKIRT)


def build_job(result) -> _Job:
    """Every move of the print, vectorised: each path is a travel to its first point and extruding
    moves to the rest; retracting travels get retract / Z-hop / unretract moves around them, and
    every layer starts with a retraction and a Z move."""
    p = result.printer
    layers = [layer for layer in result.layers if len(layer.kind)]
    if not layers:
        raise FabError("solid", "nothing to print: the sliced solid has no toolpaths")
    hop = _hop(result)
    flow = result.material.material.flow_percent / 100.0
    pts = np.concatenate([layer.points_mm for layer in layers])
    sizes = np.concatenate([np.diff(layer.starts) for layer in layers])
    n_paths = len(sizes)
    path_kind = np.concatenate([layer.kind for layer in layers]).astype(np.int8)
    path_layer = np.concatenate([np.full(len(layer.kind), layer.index, np.int32) for layer in layers])
    path_z = np.concatenate([np.full(len(layer.kind), layer.z_mm) for layer in layers])
    path_h = np.concatenate([np.full(len(layer.kind), layer.height_mm) for layer in layers])
    path_w = np.concatenate([layer.path_widths_mm() for layer in layers])
    retract = np.concatenate([layer.retract for layer in layers]).astype(bool)
    first_in_layer = np.zeros(n_paths, bool)
    first_in_layer[np.cumsum([0] + [len(layer.kind) for layer in layers[:-1]])] = True
    retract |= first_in_layer
    retract[0] = False

    row_path = np.repeat(np.arange(n_paths), sizes)
    path_first_row = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    n = len(pts)
    op = np.full(n, EXTRUDE, np.int8)
    op[path_first_row] = TRAVEL
    z = path_z[row_path]
    travel_z = np.where(retract & (hop > 0), path_z + hop, path_z)
    z[path_first_row] = travel_z
    xyz = np.column_stack([pts, z])
    seg = np.zeros(n)
    seg[1:] = np.hypot(*np.diff(pts, axis=0).T)
    seg[path_first_row] = 0.0
    vol = seg * (path_w * path_h)[row_path] * flow
    speeds = _speeds(p)
    kind_speed = np.array([speeds[k] for k in KIND_NAMES])
    v_path = kind_speed[path_kind]
    v_path = np.where(path_layer == 0, np.minimum(v_path, p.speeds.first_layer_mm_s), v_path)
    speed = v_path[row_path]
    speed[path_first_row] = p.speeds.travel_mm_s
    kind = path_kind[row_path].copy()
    kind[path_first_row] = -1
    layer_of = path_layer[row_path]

    # Moves inserted around travels: (insert-before row index, op, xyz, speed, layer).
    ins_idx, ins_op, ins_xyz, ins_v, ins_layer = [], [], [], [], []

    def add(idx, o, where, v, lay):
        ins_idx.append(idx); ins_op.append(np.full(len(idx), o, np.int8)); ins_xyz.append(where)
        ins_v.append(np.full(len(idx), v)); ins_layer.append(lay)

    r_paths = np.flatnonzero(retract)
    t_rows = path_first_row[r_paths]
    prev_xyz = xyz[t_rows - 1]
    rv = p.retraction.speed_mm_s
    zv = p.speeds.z_mm_s
    lay = path_layer[r_paths]
    # Before each retracting travel: retract where the nozzle is, then lift (hop) or move to the new
    # layer's height, then travel; after it: lower, unretract.
    add(t_rows, RETRACT, prev_xyz, rv, lay)
    up = np.column_stack([prev_xyz[:, :2], np.maximum(travel_z[r_paths], prev_xyz[:, 2] * (hop > 0))])
    move_z = up[:, 2] != prev_xyz[:, 2]
    add(t_rows[move_z], ZMOVE, up[move_z], zv, lay[move_z])
    down = np.column_stack([pts[t_rows], path_z[r_paths]])
    lowered = travel_z[r_paths] != path_z[r_paths]
    add(t_rows[lowered] + 1, ZMOVE, down[lowered], zv, lay[lowered])
    add(t_rows + 1, UNRETRACT, down, rv, lay)
    # The very first move: to the start point at the first layer's height.
    add(np.array([0]), ZMOVE, xyz[:1], zv, path_layer[:1])
    idx = np.concatenate(ins_idx)
    # Stable order: same index keeps the order added (retract, lift, first move; lower, unretract).
    group = np.concatenate([np.full(len(a), g) for g, a in enumerate(ins_idx)])
    order = np.lexsort((group, idx))
    # As np.insert(array, idx[order], values) for each array, with the positions worked out once.
    at = idx[order] + np.arange(len(idx))  # where each inserted move lands
    kept = np.ones(n + len(idx), bool)
    kept[at] = False

    def merged(moves, inserted):
        out = np.empty((len(kept),) + moves.shape[1:], moves.dtype)
        out[at] = inserted
        out[kept] = moves
        return out

    return _Job(merged(op, np.concatenate(ins_op)[order]), merged(xyz, np.concatenate(ins_xyz)[order]),
                merged(vol, 0.0), merged(speed, np.concatenate(ins_v)[order]),
                merged(layer_of, np.concatenate(ins_layer)[order]), merged(kind, -1))


def _hop(result) -> float:
    s = result.settings
    return s.z_hop_mm if s.z_hop_mm is not None else result.printer.retraction.z_hop_mm


def _filament_area_mm2(printer) -> float:
    return math.pi * (printer.machine.filament_mm / 2) ** 2


def _displacements(job: _Job, printer) -> np.ndarray:
    """(N, 4) X, Y, Z, E (mm of filament) of each move, for ``estimate.move_times_s``."""
    area = _filament_area_mm2(printer)
    start = np.vstack([[0.0, 0.0, job.xyz[0, 2]], job.xyz[:-1]])
    d = np.zeros((len(job.op), 4), order="F")  # column by column is how the planner reads it
    d[:, :3] = job.xyz - start
    d[:, 3] = job.vol / area
    r = printer.retraction.length_mm
    d[job.op == RETRACT, :3] = 0
    d[job.op == RETRACT, 3] = -r
    d[job.op == UNRETRACT, :3] = 0
    d[job.op == UNRETRACT, 3] = r
    return d


def job_times(job: _Job, printer) -> np.ndarray:
    """Seconds per move by the planner model of ``slicer.estimate``."""
    return estimate.move_times_s(_displacements(job, printer), job.speed, **estimate.printer_limits(printer))


def apply_min_layer_time(job: _Job, printer, material, min_speed_mm_s: float) -> np.ndarray:
    """Slow each layer's printing moves so the layer takes at least the material's minimum layer time
    (the layer below must cool), never below ``min_speed_mm_s``. Returns the final move times."""
    d = _displacements(job, printer)  # speeds change below, displacements do not
    limits = estimate.printer_limits(printer)
    t = estimate.move_times_s(d, job.speed, **limits)
    t_min = material.material.min_layer_time_s
    if t_min <= 0:
        return t
    n_layers = int(job.layer.max()) + 1
    printing = job.op == EXTRUDE
    floor = np.minimum(min_speed_mm_s, job.speed)
    for _ in range(8):  # acceleration makes time not quite inverse to speed: a few rounds converge
        per_layer = np.bincount(job.layer, weights=t, minlength=n_layers)
        slowable = printing & (job.speed > floor + 1e-9)
        slow_time = np.bincount(job.layer[slowable], weights=t[slowable], minlength=n_layers)
        slow = (per_layer < t_min * 0.999) & (slow_time > 0)
        if not slow.any():
            break
        # Stretch the moves that can still go slower by the missing seconds.
        factor = np.ones(n_layers)
        factor[slow] = slow_time[slow] / (slow_time[slow] + (t_min - per_layer[slow]))
        sel = printing & slow[job.layer]
        job.speed[sel] = np.maximum(job.speed[sel] * factor[job.layer[sel]], floor[sel])
        # Only the slowed layers are planned again (each starts from a standstill).
        redo = slow[job.layer]
        t = t.copy()
        t[redo] = estimate.move_times_s(d[redo], job.speed[redo], **limits)
    return t


def _check_temperatures(printer, material) -> None:
    m, lim = material.material, printer.limits
    checks = [("hotend_c", m.hotend_c, lim.max_hotend_c), ("first_layer_hotend_c", m.first_layer_hotend_c, lim.max_hotend_c)]
    if printer.machine.heated_bed:  # an unheated bed is never set
        checks += [("bed_c", m.bed_c, lim.max_bed_c), ("first_layer_bed_c", m.first_layer_bed_c, lim.max_bed_c)]
    for name, value, high in checks:
        if value > high:
            raise FabError(material.path, f"material.{name} = {value:g} °C is above the printer's maximum {high:g} °C")


def _fmt(v: float) -> str:
    s = f"{v:.3f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def render(result, flavor: str = "usb") -> tuple[str, GcodeStats]:
    """The whole G-code text and its figures."""
    if flavor not in FLAVORS:
        raise FabError("--flavor", f"unknown flavour '{flavor}' (use usb or sd)")
    printer, material = result.printer, result.material
    _check_temperatures(printer, material)
    job = build_job(result)
    t = apply_min_layer_time(job, printer, material, result.settings.min_layer_speed_mm_s)
    area = _filament_area_mm2(printer)
    n_layers = result.layer_count
    layer_t = np.bincount(job.layer, weights=t, minlength=n_layers)
    total_s = float(t.sum())
    volume = float(job.vol.sum())
    filament_mm = volume / area
    mass_g = volume / 1000.0 * material.material.density_g_cm3
    sd = flavor == "sd"
    e_scale = 1.0 if sd else 1.0 / area
    e_abs = np.cumsum(job.vol) * e_scale
    firmware = sd or printer.retraction.firmware
    r_len = printer.retraction.length_mm * (area if sd else 1.0)
    ext = job.op == EXTRUDE
    (lo, hi) = _bounds(job, ext)
    nozzle = printer.machine.nozzle_mm
    fan = int(round(255 * material.material.fan_percent / 100))
    fan_layer = result.settings.fan_from_layer

    out: list[str] = []
    w = out.append
    if sd:
        w(";FLAVOR:UltiGCode")
        w(f";TIME:{int(math.ceil(total_s))}")
        w(f";MATERIAL:{int(round(volume))}")
        w(";MATERIAL2:0")
        w(f";NOZZLE_DIAMETER:{nozzle:g}")
    else:
        w(";FLAVOR:Marlin")
        w(f";TIME:{int(math.ceil(total_s))}")
    w(f";Filament used: {filament_mm / 1000:.5f}m")
    w(f";Layer height: {result.layers[-1].height_mm if result.layers else 0:g}")
    for axis, a, b in (("X", lo[0], hi[0]), ("Y", lo[1], hi[1]), ("Z", lo[2], hi[2])):
        w(f";MIN{axis}:{a:.3f}")
    for axis, b in (("X", hi[0]), ("Y", hi[1]), ("Z", hi[2])):
        w(f";MAX{axis}:{b:.3f}")
    w(f";Generated with fab (heightfield slicer) for {printer.printer.display_name}, {material.material.display_name}")
    out.extend(thumbnail.gcode_lines(result))
    if not sd:
        m = material.material
        if printer.machine.heated_bed:
            w(f"M140 S{m.first_layer_bed_c:g}")
        w("M105")
        if printer.machine.heated_bed:
            w(f"M190 S{m.first_layer_bed_c:g}")
        w(f"M104 S{m.first_layer_hotend_c:g}")
        w("M105")
        w(f"M109 S{m.first_layer_hotend_c:g}")
        w("M82 ;absolute extrusion mode")
        out.extend(printer.gcode.start_usb)
        w("G92 E0")
    else:
        w("M107")
    w(f";LAYER_COUNT:{n_layers}")
    body = _body_text(job, result, flavor, e_abs, layer_t, firmware, r_len, fan, fan_layer)
    tail = [";End of Gcode", "M107"]
    if not sd:
        tail.extend(printer.gcode.end_usb)
    tail += [f"; filament used [mm] = {filament_mm:.2f}",
             f"; filament used [cm3] = {volume / 1000:.3f}",
             f"; filament used [g] = {mass_g:.2f}",
             f"; estimated printing time (normal mode) = {estimate.format_duration(total_s)}"]
    if sd:
        # The firmware must not reach the end of the file while moves are still planned.
        size = sum(len(line) + 1 for line in tail)
        if size < SD_TAIL_BYTES:
            pad = SD_TAIL_BYTES - size - 2  # ';' + newline
            tail.append(";" + " " * max(pad, 0))
    text = "\n".join(out) + "\n" + body + "\n".join(tail) + "\n"
    stats = GcodeStats(total_s, filament_mm, volume, mass_g, text.count("\n"), n_layers, tuple(float(v) for v in layer_t))
    return text, stats


# Moves are written as whole columns of text rather than one f-string per move (several times
# faster): each line is a row of big-endian 64-bit words holding its ASCII bytes. Each piece of text
# (a command, a label with a number's leading digits, more digits) is an integer of up to eight
# bytes, one per row, with zero bytes before its text where it is shorter or absent; G-code has no
# zero bytes, so they are all dropped from the whole text at once.

def _text_value(text: str) -> int:
    return int.from_bytes(text.encode(), "big")


@functools.lru_cache(maxsize=None)
def _digits_table(width: int, pad: bool) -> np.ndarray:
    """ASCII of 0 … 10**width - 1 as big-endian integers, zero-padded to ``width`` digits or not."""
    return np.array([_text_value(f"{i:0{width}d}" if pad else str(i)) for i in range(10 ** width)], np.uint64)


@functools.lru_cache(maxsize=None)
def _group_table() -> np.ndarray:
    """Three digits of a number, indexed by value + 1000 × (0 above the number's leading group:
    nothing, 1 its leading group: unpadded, 2 below it: zero-padded)."""
    return np.concatenate([np.zeros(1000, np.uint64), _digits_table(3, False), _digits_table(3, True)])


def _int_pieces(v: np.ndarray) -> list:
    """Decimal digits of each integer ``v`` >= 0 as ``str`` writes them, three digits a piece (from
    the right)."""
    if int(v.max(initial=0)) < 1000:
        return [(_digits_table(3, False)[v], 3)]
    groups = 1
    while int(v.max()) >= 1000 ** groups:
        groups += 1
    pieces = []
    for k in reversed(range(groups)):
        padded = v >= 1000 ** (k + 1)  # below the leading group
        empty = v < 1000 ** k if k else np.zeros(len(v), bool)  # above it (0 itself is "0")
        state = 1 + padded.astype(np.int64) - empty
        pieces.append((_group_table()[v // 1000 ** k % 1000 + 1000 * state], 3))
    return pieces


def _number_pieces(label: str, v: np.ndarray, decimals: int) -> list:
    """``f"{label}{v:.{decimals}f}"`` of each value, as pieces.

    Python's formatting is correctly rounded. ``|v| * 10**decimals`` is within half a unit in the
    last place (2**-53 relative) of the exact product, so rounding it to an integer gives the same
    digits unless it lies that close to a half: those few values take Python's own formatting."""
    scaled = np.abs(v) * 10.0 ** decimals
    largest = float(scaled.max(initial=0.0))
    if not largest < 2.0 ** 53:  # no printer position or extrusion comes near; NaN neither
        raise ValueError(f"cannot write {largest / 10 ** decimals} as G-code")
    q = np.rint(scaled)
    tol = max(largest, 1.0) * 2.0 ** -48  # well above the product's error
    for i in np.flatnonzero(np.abs(scaled - q) >= 0.5 - tol).tolist():
        q[i] = int(f"{abs(float(v[i])):.{decimals}f}".replace(".", ""))
    whole, frac = np.divmod(q.astype(np.int64), 10 ** decimals)
    pieces = _int_pieces(whole)
    # The label (and the sign: Python writes "-0.000" for small negatives and -0.0 too) leads.
    head, width = pieces[0]
    negative = np.signbit(v)
    if negative.any():
        sign = np.where(negative, ord("-"), 0).astype(np.uint64)
        prefix, prefix_width = (_text_value(label) << 8) | sign, len(label) + 1
    else:
        prefix, prefix_width = np.uint64(_text_value(label)), len(label)
    pieces[0] = ((prefix << np.uint64(8 * width)) | head, prefix_width + width)
    if decimals:
        # The point and the fraction's digits, zero-padded, in pieces of up to three.
        widths = [decimals % 3] * (decimals % 3 > 0) + [3] * (decimals // 3)
        rest = decimals
        for i, w in enumerate(widths):
            rest -= w
            text = _digits_table(w, True)[frac // 10 ** rest % 10 ** w]
            if i == 0:
                text, w = text | np.uint64(ord(".") << 8 * w), w + 1
            pieces.append((text, w))
    return pieces


def _number_field(label: str, v: np.ndarray, decimals: int, present: np.ndarray) -> list:
    """``f"{label}{v:.{decimals}f}"`` where ``present``, nothing elsewhere, as pieces."""
    rows = np.flatnonzero(present)
    pieces = []
    for text, width in _number_pieces(label, v[rows], decimals):
        full = np.zeros(len(v), np.uint64)
        full[rows] = text
        pieces.append((full, width))
    return pieces


def _table_pieces(texts: list[str], index: np.ndarray) -> list:
    """``texts[index[i]]`` in row i, as pieces of up to eight bytes."""
    width = max(len(t) for t in texts)
    padded = [t.encode().rjust(width, b"\0") for t in texts]  # zero bytes are dropped
    pieces = []
    for at in range(0, width, 8):
        table = np.array([int.from_bytes(p[at:at + 8], "big") for p in padded], np.uint64)
        pieces.append((table[index], min(8, width - at)))
    return pieces


def _lines_bytes(pieces) -> bytes:
    """Each row's pieces one after another, the rows one after another."""
    words, word, used = [], None, 0  # the row's full 8-byte words; the one being filled
    for text, width in pieces:
        assert width <= 8
        width = min(width, (int(text.max(initial=0)).bit_length() + 7) // 8)  # bytes in use
        if width == 0:
            continue
        if used + width > 8:  # the piece's first bytes end this word, the rest start the next
            rest = used + width - 8
            words.append((word << np.uint64(8 * (width - rest))) | (text >> np.uint64(8 * rest)))
            word, used = text & np.uint64((1 << 8 * rest) - 1), rest
        else:
            word = text if word is None else (word << np.uint64(8 * width)) | text
            used += width
        if used == 8:
            words.append(word)
            word, used = None, 0
    if word is not None:
        words.append(word)
    rows = np.empty((len(pieces[0][0]), len(words)), ">u8")
    for i, word in enumerate(words):
        rows[:, i] = word
    return rows.tobytes().translate(None, b"\0")


def _body_text(job, result, flavor, e_abs, layer_t, firmware, r_len, fan, fan_layer) -> str:
    """The moves as text, one line each (each ends in a newline), with layer and type comments.
    Written in whole columns (see ``_lines_bytes``): the same text as an f-string per move."""
    printer, m = result.printer, result.material.material
    sd = flavor == "sd"
    op, xyz, lay, kind = job.op, job.xyz, job.layer, job.kind
    n = len(op)
    moving = (op == TRAVEL) | (op == EXTRUDE) | (op == ZMOVE)
    # F only where the speed changes from the previous G0/G1 (a G1 E retraction resets it).
    f = np.rint(job.speed * 60.0)
    mv = np.flatnonzero(moving)
    prev_f = np.concatenate([[-1.0], f[mv][:-1]])
    show_f = np.zeros(n, bool)
    show_f[mv] = f[mv] != prev_f
    if not firmware:
        after_e = np.flatnonzero((op[:-1] == RETRACT) | (op[:-1] == UNRETRACT)) + 1
        show_f[after_e] = moving[after_e]
    # Lines: EXTRUDE "G1 F X Y E", TRAVEL "G0 F X Y", ZMOVE "G0 F Z" (the first move "G0 F X Y Z"),
    # RETRACT / UNRETRACT "G10" / "G11" or "G1 F<retraction> E<e ∓ length>"; F only where shown.
    rspeed = f"F{printer.retraction.speed_mm_s * 60:.0f}"
    commands = ["G0", "G1", "G10", "G11", "G0"] if firmware else ["G0", "G1", f"G1 {rspeed}", f"G1 {rspeed}", "G0"]
    has_xy = (op == EXTRUDE) | (op == TRAVEL)
    has_xy[0] |= op[0] == ZMOVE
    has_z = op == ZMOVE
    has_e = op == EXTRUDE
    e = e_abs
    if not firmware:
        sign = np.where(op == RETRACT, -1.0, 0.0)
        retracting = (op == RETRACT) | (op == UNRETRACT)
        e = np.where(retracting, e_abs + sign * r_len, e_abs)
        has_e |= retracting
    raw = _lines_bytes(
        _table_pieces(commands, op)
        + _number_field(" F", f, 0, show_f)
        + _number_field(" X", xyz[:, 0], 3, has_xy)
        + _number_field(" Y", xyz[:, 1], 3, has_xy)
        + _number_field(" Z", xyz[:, 2], 3, has_z)
        + _number_field(" E", e, 5, has_e)
        + [(np.full(n, ord("\n"), np.uint64), 1)])
    # Where each line starts: after the newline that ends the one before.
    starts = np.concatenate([[0], np.flatnonzero(np.frombuffer(raw, np.uint8) == 10) + 1])
    moves = raw.decode("ascii")
    # Comments, inserted where a line starts (in this order where several meet): ;TIME_ELAPSED: after
    # a layer's last move, the layer header before its first, ;TYPE: where the extrusion type changes
    # within a layer.
    inserts = []
    ext = op == EXTRUDE
    ei = np.flatnonzero(ext)
    prev_kind = np.concatenate([[-2], kind[ei][:-1]])
    prev_layer = np.concatenate([[-2], lay[ei][:-1]])
    tchange = ei[(kind[ei] != prev_kind) | (lay[ei] != prev_layer)]
    inserts += [(i, 2, f";TYPE:{KIND_NAMES[k]}\n") for i, k in zip(tchange.tolist(), kind[tchange].tolist())]
    layer_starts = np.flatnonzero(np.diff(np.concatenate([[-1], lay])) != 0)
    layer_ends = np.concatenate([layer_starts[1:] - 1, [n - 1]])
    elapsed = np.cumsum(layer_t)
    by_index = {layer.index: layer for layer in result.layers}
    for s, e_ in zip(layer_starts.tolist(), layer_ends.tolist()):
        li = int(lay[s])
        layer = by_index[li]
        head = [f";LAYER:{li}", ";LAYER_CHANGE", f";Z:{layer.z_mm:.3f}", f";HEIGHT:{layer.height_mm:.3f}",
                f";WIDTH:{layer.width_mm:.3f}"]
        if li == fan_layer and fan > 0:
            head.append(f"M106 S{fan}")
        if li == 1 and not sd:
            if m.hotend_c != m.first_layer_hotend_c:
                head.append(f"M104 S{m.hotend_c:g}")
            if printer.machine.heated_bed and m.bed_c != m.first_layer_bed_c:
                head.append(f"M140 S{m.bed_c:g}")
        inserts.append((s, 1, "\n".join(head) + "\n"))
        inserts.append((e_ + 1, 0, f";TIME_ELAPSED:{elapsed[li]:.3f}\n"))
    inserts.sort(key=lambda item: item[:2])
    pieces, done = [], 0
    for row, _, text in inserts:
        at = int(starts[row])
        pieces += [moves[done:at], text]
        done = at
    pieces.append(moves[done:])
    return "".join(pieces)


def _bounds(job, ext):
    if not ext.any():
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    axes = [job.xyz[:, k][ext] for k in range(3)]  # a column at a time: much faster than axis=0
    return tuple(a.min() for a in axes), tuple(a.max() for a in axes)


def write_gcode(result, path, flavor: str = "usb") -> GcodeStats:
    """Write ``result`` as G-code of ``flavor`` ("usb" Marlin, "sd" UltiGCode) to ``path``, whole or
    not at all. Returns time, filament, mass and line count."""
    text, stats = render(result, flavor)
    write_atomic(FsPath(path), text)
    return stats
