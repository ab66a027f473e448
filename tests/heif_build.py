"""A writer of HEIF photos with a depth auxiliary image, for the tests (pillow-heif cannot write one).

Follows ISO/IEC 14496-12 (ISOBMFF boxes) and ISO/IEC 23008-12 (HEIF): ftyp, then meta with hdlr 'pict',
pitm, iinf/infe (version 2), iloc (version 1: extents in mdat, or in idat for a grid's ImageGrid),
iref ('auxl' from each auxiliary item to the primary, 'dimg' from a grid to its tiles), iprp with
ipco/ipma, idat; then mdat. As on iPhones, the primary may be a 'grid' item over hidden hvc1 tiles.
The HEVC bitstreams come from pillow-heif's own encoder: its output is parsed here and each image's
hvcC/ispe/colr/pixi properties and coded data are reused.

A depth item is an 'hvc1' item with an auxC property. Its aux_type is "urn:mpeg:hevc:2015:auxid:2"
(HEIF's HEVC depth, also what iPhones write) or "urn:mpeg:mpegB:cicp:systems:auxiliary:depth" (the
codec-independent MIAF type). Its aux_subtype carries the depth representation info, laid out as
libheif reads it and as iPhones write it: a 32-bit byte count, then a 32-bit NAL unit size and a
prefix SEI NAL unit (type 39) holding one depth_representation_info message (payloadType 177,
ISO/IEC 23008-2 Annex F: z_near/z_far/d_min/d_max flags, representation type ue(v), the values as
sign/exponent/mantissa elements). libheif takes it from there, not from the coded stream. iPhones
also attach Apple's mattes and gain map as auxiliary items with their own URNs
(urn:com:apple:photo:2018:aux:portraiteffectsmatte, ...:2020:aux:hdrgainmap): those are not depth.
"""

from __future__ import annotations

import io
import math
import struct
from dataclasses import dataclass, field

import numpy as np

from fab.depth import spatial

URN_HEVC_DEPTH = "urn:mpeg:hevc:2015:auxid:2"
URN_MIAF_DEPTH = "urn:mpeg:mpegB:cicp:systems:auxiliary:depth"
URN_APPLE_MATTE = "urn:com:apple:photo:2018:aux:portraiteffectsmatte"
URN_APPLE_GAIN_MAP = "urn:com:apple:photo:2020:aux:hdrgainmap"


# -- boxes ---------------------------------------------------------------------------------------


def box(kind: str, payload: bytes) -> bytes:
    return struct.pack(">I4s", 8 + len(payload), kind.encode("ascii")) + payload


def full_box(kind: str, version: int, flags: int, payload: bytes) -> bytes:
    return box(kind, struct.pack(">I", (version << 24) | flags) + payload)


def read_boxes(data: bytes, start: int = 0, end: int | None = None) -> list[tuple[str, int, int, int]]:
    """(type, box start, payload start, box end) of the boxes in data[start:end]."""
    return list(spatial.read_boxes(data, start, end))


def _child(data, start, end, kind):
    return next((b for b in read_boxes(data, start, end) if b[0] == kind), None)


# -- taking an image apart from pillow-heif's output -----------------------------------------------


@dataclass
class Coded:
    """One HEVC image: its item properties (whole boxes) and its coded data."""

    properties: list[bytes] = field(default_factory=list)
    data: bytes = b""


def _uint(data: bytes, pos: int, size: int) -> int:
    return int.from_bytes(data[pos : pos + size], "big") if size else 0


def split_heif(data: bytes) -> Coded:
    """The primary image's properties and coded data from a single-image HEIF file."""
    meta = _child(data, 0, len(data), "meta")
    m0, m1 = meta[2] + 4, meta[3]  # meta is a full box
    pitm = _child(data, m0, m1, "pitm")
    primary = struct.unpack(">H", data[pitm[2] + 4 : pitm[2] + 6])[0]
    iprp = _child(data, m0, m1, "iprp")
    ipco = _child(data, iprp[2], iprp[3], "ipco")
    props = [data[b[1] : b[3]] for b in read_boxes(data, ipco[2], ipco[3])]
    ipma = _child(data, iprp[2], iprp[3], "ipma")
    p = ipma[2]
    version, flags = data[p], _uint(data, p + 1, 3)
    count, p = _uint(data, p + 4, 4), p + 8
    coded = Coded()
    for _ in range(count):
        item_size = 4 if version >= 1 else 2
        item, n = _uint(data, p, item_size), data[p + item_size]
        p += item_size + 1
        for _ in range(n):
            wide = flags & 1
            raw = _uint(data, p, 2 if wide else 1)
            p += 2 if wide else 1
            index = raw & (0x7FFF if wide else 0x7F)
            if item == primary:
                coded.properties.append(props[index - 1])
    iloc = _child(data, m0, m1, "iloc")
    p = iloc[2]
    version = data[p]
    offset_size, length_size = data[p + 4] >> 4, data[p + 4] & 15
    base_size, index_size = data[p + 5] >> 4, (data[p + 5] & 15 if version in (1, 2) else 0)
    p += 6
    count_size = 4 if version == 2 else 2
    count, p = _uint(data, p, count_size), p + count_size
    for _ in range(count):
        item, p = _uint(data, p, count_size), p + count_size
        if version in (1, 2):
            assert data[p + 1] & 15 == 0, "only file-offset extents are taken apart here"
            p += 2
        p += 2  # data_reference_index
        base, p = _uint(data, p, base_size), p + base_size
        extents, p = _uint(data, p, 2), p + 2
        chunks = []
        for _ in range(extents):
            p += index_size
            offset, p = _uint(data, p, offset_size), p + offset_size
            length, p = _uint(data, p, length_size), p + length_size
            chunks.append(data[base + offset : base + offset + length])
        if item == primary:
            coded.data = b"".join(chunks)
    assert coded.data and coded.properties, "pillow-heif wrote an image this reader does not understand"
    return coded


def encode(image: np.ndarray, quality: int = 95) -> Coded:
    """HEVC-coded image by pillow-heif's encoder: BGR colour, 8-bit grey (uint8) or 10-bit grey
    (uint16 holding 0..1023); quality -1 = lossless."""
    import pillow_heif

    if image.ndim == 3:
        mode, raw = "RGB", np.ascontiguousarray(image[..., ::-1]).tobytes()
    elif image.dtype == np.uint16:  # pillow-heif takes 16-bit samples and keeps their top 10 bits
        mode, raw = "I;16", np.ascontiguousarray(image.astype("<u2") << 6).tobytes()
    else:
        mode, raw = "L", np.ascontiguousarray(image.astype(np.uint8)).tobytes()
    out = io.BytesIO()
    pillow_heif.from_bytes(mode=mode, size=(image.shape[1], image.shape[0]), data=raw).save(out, quality=quality)
    return split_heif(out.getvalue())


# -- depth representation info (ISO/IEC 23008-2 Annex F) ----------------------------------------------


class _Bits:
    def __init__(self):
        self.bits: list[int] = []

    def u(self, value: int, n: int):
        self.bits += [(value >> (n - 1 - k)) & 1 for k in range(n)]

    def ue(self, value: int):  # Exp-Golomb
        code = value + 1
        n = code.bit_length()
        self.u(0, n - 1)
        self.u(code, n)

    def element(self, x: float, mantissa_bits: int = 24):
        """x = (-1)^s * 2^(e-31) * (1 + n / 2^v), with 0 < e < 127."""
        sign, a = int(x < 0), abs(x)
        e = math.floor(math.log2(a)) + 31
        n = round((a / 2.0 ** (e - 31) - 1) * 2**mantissa_bits)
        if n == 2**mantissa_bits:
            e, n = e + 1, 0
        assert 0 < e < 127
        self.u(sign, 1)
        self.u(e, 7)
        self.u(mantissa_bits - 1, 5)
        self.u(n, mantissa_bits)

    def bytes(self) -> bytes:
        bits = self.bits + [1] + [0] * (-(len(self.bits) + 1) % 8)  # payload_bit_equal_to_one, then zeros
        return bytes(int("".join(map(str, bits[k : k + 8])), 2) for k in range(0, len(bits), 8))


def element_value(x: float, mantissa_bits: int = 24) -> float:
    """The value an element written by :meth:`_Bits.element` stands for (what a reader must get)."""
    a = abs(x)
    e = math.floor(math.log2(a)) + 31
    n = round((a / 2.0 ** (e - 31) - 1) * 2**mantissa_bits)
    return math.copysign(2.0 ** (e - 31) * (1 + n / 2**mantissa_bits), x)


def depth_representation_subtype(kind: int, z_near=None, z_far=None, d_min=None, d_max=None) -> bytes:
    """auxC aux_subtype: byte count, NAL size, then a prefix SEI NAL unit with depth_representation_info.

    kind: 0 uniform inverse Z, 1 uniform disparity, 2 uniform Z, 3 non-uniform disparity.
    """
    b = _Bits()
    for v in (z_near, z_far, d_min, d_max):
        b.u(v is not None, 1)
    b.ue(kind)
    if d_min is not None or d_max is not None:
        b.ue(0)  # disparity_ref_view_id
    for v in (z_near, z_far, d_min, d_max):
        if v is not None:
            b.element(v)
    payload = b.bytes()
    assert len(payload) < 255
    rbsp = bytes([177, len(payload)]) + payload + b"\x80"  # sei_message, rbsp_trailing_bits
    # libheif reads this SEI without removing emulation-prevention bytes: refuse values that need them
    assert all(rbsp[k : k + 2] != b"\0\0" or rbsp[k + 2] > 3 for k in range(len(rbsp) - 2)), \
        "these values need emulation prevention: choose others"
    nal = bytes([39 << 1, 1]) + rbsp  # nal_unit_type 39 (prefix SEI), layer 0, temporal_id_plus1 1
    return struct.pack(">II", 4 + len(nal), len(nal)) + nal


def auxc(urn: str, subtype: bytes = b"") -> bytes:
    return full_box("auxC", 0, 0, urn.encode("ascii") + b"\0" + subtype)


# -- the file --------------------------------------------------------------------------------------


@dataclass
class Item:
    coded: Coded
    aux_type: str | None = None  # None: the primary image
    subtype: bytes = b""
    extra: list[bytes] = field(default_factory=list)  # further property boxes (e.g. irot)
    tiles: list[Item] = field(default_factory=list)  # a 'grid' item: its tiles, in rows
    shown: bool = False  # a second image shown on its own (the right view of a stereo pair), not hidden


def grid_item(image_bgr: np.ndarray, tile_px: int, quality: int = 95) -> Item:
    """The photo as iPhones store it: a 'grid' item (its ImageGrid in idat) over hidden hvc1 tiles,
    the right and bottom tiles padded and the output cropped to the photo's size."""
    h, w = image_bgr.shape[:2]
    rows, cols = -(-h // tile_px), -(-w // tile_px)
    padded = np.pad(image_bgr, ((0, rows * tile_px - h), (0, cols * tile_px - w), (0, 0)), mode="edge")
    tiles = [Item(encode(padded[r * tile_px : (r + 1) * tile_px, c * tile_px : (c + 1) * tile_px], quality))
             for r in range(rows) for c in range(cols)]
    grid = struct.pack(">BBBBHH", 0, 0, rows - 1, cols - 1, w, h)  # version 0, 16-bit output size
    return Item(Coded([full_box("ispe", 0, 0, struct.pack(">II", w, h))], grid), tiles=tiles)


def heif_file(items: list[Item], groups: tuple[tuple[str, tuple[int, ...]], ...] = ()) -> bytes:
    """ftyp + meta + mdat. items[0] is the primary image (an hvc1 item or a grid), the others are its
    auxiliary images or further shown images; a grid's ImageGrid goes in idat (iloc construction
    method 1), all else in mdat. ``groups``: entity groups for grpl, (type, item indexes in
    ``items``), e.g. ("ster", (0, 1)): a stereo pair, the left view first (ISO/IEC 23008-12)."""
    items = items + [t for t in items[0].tiles]
    ids = list(range(1, len(items) + 1))
    tile_ids = ids[len(items) - len(items[0].tiles) :]
    ipco, assoc = [], []
    for item in items:
        props = list(item.coded.properties) + item.extra
        if item.aux_type is not None:
            props.append(auxc(item.aux_type, item.subtype))
        first = len(ipco) + 1
        ipco += props
        # hvcC and auxC are essential; the others descriptive
        assoc.append([(first + k) | (0x80 if p[4:8] in (b"hvcC", b"auxC") else 0) for k, p in enumerate(props)])
    ipma = struct.pack(">I", len(items)) + b"".join(
        struct.pack(">HB", i, len(a)) + bytes(a) for i, a in zip(ids, assoc))
    iprp = box("iprp", box("ipco", b"".join(ipco)) + full_box("ipma", 0, 0, ipma))
    # flags 1: hidden (auxiliary images and tiles are not shown on their own)
    infes = b"".join(
        full_box("infe", 2, int(i != ids[0] and not item.shown), struct.pack(">HH4s", i, 0, b"grid" if item.tiles else b"hvc1") + b"\0")
        for i, item in zip(ids, items))
    iinf = full_box("iinf", 0, 0, struct.pack(">H", len(items)) + infes)
    refs = [box("auxl", struct.pack(">HHH", i, 1, ids[0])) for i, item in zip(ids, items) if item.aux_type]
    if tile_ids:
        refs.append(box("dimg", struct.pack(">HH", ids[0], len(tile_ids)) + struct.pack(f">{len(tile_ids)}H", *tile_ids)))
    iref = full_box("iref", 0, 0, b"".join(refs))
    hdlr = full_box("hdlr", 0, 0, struct.pack(">I4s12x", 0, b"pict") + b"\0")
    # EntityToGroupBox: group_id, num_entities_in_group, entity_id each (ids after the items').
    grpl = box("grpl", b"".join(
        full_box(kind, 0, 0, struct.pack(">II", len(items) + 1 + g, len(members)) + b"".join(struct.pack(">I", ids[m]) for m in members))
        for g, (kind, members) in enumerate(groups))) if groups else b""
    pitm = full_box("pitm", 0, 0, struct.pack(">H", ids[0]))
    ftyp = box("ftyp", b"heic" + struct.pack(">I", 0) + b"mif1heic")
    in_idat = [bool(item.tiles) for item in items]
    idat = box("idat", b"".join(item.coded.data for item, i in zip(items, in_idat) if i)) if any(in_idat) else b""

    def meta(offsets):
        iloc = struct.pack(">BBH", 0x44, 0x00, len(items)) + b"".join(  # 4-byte offsets and lengths, no base
            struct.pack(">HHHHII", i, int(idat_), 0, 1, off, len(item.coded.data))
            for i, item, off, idat_ in zip(ids, items, offsets, in_idat))
        return full_box("meta", 0, 0, hdlr + pitm + full_box("iloc", 1, 0, iloc) + iinf + iref + iprp + grpl + idat)

    start = len(ftyp) + len(meta([0] * len(items))) + 8  # the mdat payload
    offsets, pos, pos_idat = [], start, 0
    for item, i in zip(items, in_idat):
        offsets.append(pos_idat if i else pos)  # idat offsets count from the start of idat's payload
        pos_idat, pos = (pos_idat + len(item.coded.data), pos) if i else (pos_idat, pos + len(item.coded.data))
    mdat = b"".join(item.coded.data for item, i in zip(items, in_idat) if not i)
    return ftyp + meta(offsets) + box("mdat", mdat)


def depth_heic(image_bgr: np.ndarray, stored: np.ndarray, urn: str = URN_HEVC_DEPTH, subtype: bytes = b"",
               mattes: tuple[tuple[str, np.ndarray], ...] = (), quality: int = 95, depth_quality: int = 95,
               tile_px: int | None = None) -> bytes:
    """A Portrait-style HEIC: the photo (one hvc1 item, or a grid of tile_px tiles as iPhones write it),
    its depth image (8 or 10-bit, any size) and further auxiliary images (URN, 8-bit grey), all hidden
    and linked to the photo by 'auxl' references."""
    primary = grid_item(image_bgr, tile_px, quality) if tile_px else Item(encode(image_bgr, quality))
    items = [primary, Item(encode(stored, depth_quality), urn, subtype)]
    items += [Item(encode(m, quality), u) for u, m in mattes]
    return heif_file(items)


def cmex(position_um: tuple[int, int, int]) -> bytes:
    """A camera extrinsic matrix property (ISO/IEC 23008-12 'cmex'): the camera's position in µm,
    flags pos_x/pos_y/pos_z present (0x1, 0x2, 0x4), no orientation (the views are parallel)."""
    return full_box("cmex", 0, 0x7, struct.pack(">iii", *position_um))


def stereo_heic(left_bgr: np.ndarray, right_bgr: np.ndarray, baseline_um: int | None = 19_200,
                quality: int = 95) -> bytes:
    """A spatial photo as recent iPhones and Vision Pro store it: two shown images, the left one the
    primary, grouped by a 'ster' entity group (left first), each with its camera position in a
    'cmex' property (the right camera baseline_um to the right); no cmex with baseline_um None."""
    extra = (lambda x: [cmex((x, 0, 0))]) if baseline_um is not None else (lambda x: [])
    left = Item(encode(left_bgr, quality), extra=extra(0))
    right = Item(encode(right_bgr, quality), extra=extra(baseline_um or 0), shown=True)
    return heif_file([left, right], groups=(("ster", (0, 1)),))
