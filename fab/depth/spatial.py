"""Spatial photos: a stereo pair in one HEIC (recent iPhones, Vision Pro), read as two photos.

The pair is a 'ster' entity group (ISO/IEC 23008-12, grpl box; the left view first), which
pillow-heif lists in ``info["entity_groups"]``. Each view's camera position may be stored in a
'cmex' item property (camera extrinsic matrix, a full box in ipco: flags 0x1/0x2/0x4 say which of
pos_x, pos_y, pos_z follow, as signed 32-bit micrometres; then the orientation, 0x8, and a coordinate
system id, 0x20, which are not needed here). That layout was checked against libheif's reader
(box.cc, Box_cmex::parse) and SharpISOBMFF's transcription of the standard's syntax. The distance
between the two positions is the stored baseline; with it the depth is in 1/m, without it it keeps
the photo path's arbitrary scale.
"""

from __future__ import annotations

import struct

import numpy as np

from fab.errors import FabError


def read_boxes(data: bytes, start: int = 0, end: int | None = None):
    """(type, box start, payload start, box end) of the ISOBMFF boxes in data[start:end]."""
    end = len(data) if end is None else end
    while start + 8 <= end:
        size, kind = struct.unpack(">I4s", data[start : start + 8])
        header = 8
        if size == 1:
            size, header = struct.unpack(">Q", data[start + 8 : start + 16])[0], 16
        elif size == 0:
            size = end - start
        if size < header or start + size > end:
            return
        yield kind.decode("latin-1"), start, start + header, start + size
        start += size


def _child(data: bytes, start: int, end: int, kind: str):
    return next(((p, e) for k, _, p, e in read_boxes(data, start, end) if k == kind), None)


def camera_positions_um(data: bytes) -> dict[int, tuple[float, float, float]]:
    """Item id → camera position (µm) from the 'cmex' properties of a HEIF file's items."""
    meta = _child(data, 0, len(data), "meta")
    if meta is None:
        return {}
    m0, m1 = meta[0] + 4, meta[1]  # meta is a full box
    iprp = _child(data, m0, m1, "iprp")
    if iprp is None:
        return {}
    ipco, ipma = _child(data, *iprp, "ipco"), _child(data, *iprp, "ipma")
    if ipco is None or ipma is None:
        return {}
    positions = []  # per property index (1-based in ipma): a position, or None
    for kind, _, p, e in read_boxes(data, *ipco):
        pos = None
        if kind == "cmex" and e - p >= 4:
            flags = int.from_bytes(data[p + 1 : p + 4], "big")
            q, xyz = p + 4, []
            for bit in (0x1, 0x2, 0x4):
                if flags & bit:
                    xyz.append(float(struct.unpack(">i", data[q : q + 4])[0]))
                    q += 4
                else:
                    xyz.append(0.0)
            pos = tuple(xyz) if flags & 0x7 else None
        positions.append(pos)
    p = ipma[0]
    version, flags = data[p], int.from_bytes(data[p + 1 : p + 4], "big")
    count, p = int.from_bytes(data[p + 4 : p + 8], "big"), p + 8
    out = {}
    for _ in range(count):
        id_size = 4 if version >= 1 else 2
        item, n = int.from_bytes(data[p : p + id_size], "big"), data[p + id_size]
        p += id_size + 1
        for _ in range(n):
            wide = flags & 1
            raw = int.from_bytes(data[p : p + (2 if wide else 1)], "big")
            p += 2 if wide else 1
            index = raw & (0x7FFF if wide else 0x7F)
            if 0 < index <= len(positions) and positions[index - 1] is not None:
                out[item] = positions[index - 1]
    return out


def stereo_views(heif, data: bytes, path):
    """(left BGR, right BGR, baseline in m or None) of a spatial photo, or None if it holds no pair."""
    group = next((g for g in heif.info.get("entity_groups") or [] if g.get("type") == "ster"), None)
    if group is None or len(group.get("images") or []) < 2:
        return None
    left_i, right_i = group["images"][:2]
    try:
        views = [np.asarray(heif[i].to_pillow().convert("RGB"))[..., ::-1].copy() for i in (left_i, right_i)]
    except (ValueError, EOFError, RuntimeError, OSError) as err:
        raise FabError(path, f"the stereo pair in this HEIC cannot be decoded ({' '.join(str(err).split())})") from None
    positions = camera_positions_um(data)
    left_id, right_id = group["entities"][:2]
    baseline_m = None
    if left_id in positions and right_id in positions:
        baseline_m = float(np.linalg.norm(np.subtract(positions[right_id], positions[left_id]))) * 1e-6
        baseline_m = baseline_m if baseline_m > 0 else None
    return views[0], views[1], baseline_m
