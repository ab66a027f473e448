"""JPEG metadata segments: XMP (standard and extended, Adobe XMP part 3) and XMP properties.

Only what the phone depth formats need: the APP1 segments before the image data, the standard XMP
packet, the extended XMP reassembled from its chunks (GUID, full length, offset), and a namespace-aware
property lookup that accepts both RDF attribute and element forms.
"""

from __future__ import annotations

import hashlib
import struct
import xml.etree.ElementTree as ET

from fab.errors import FabError

XMP_HEADER = b"http://ns.adobe.com/xap/1.0/\x00"
EXTENDED_XMP_HEADER = b"http://ns.adobe.com/xmp/extension/\x00"
EXIF_HEADER = b"Exif\x00\x00"
NS_XMP_NOTE = "http://ns.adobe.com/xmp/note/"
NS_RDF = "http://www.w3.org/1999/02/22-rdf-syntax-ns#"

# An APP1 payload is at most 65533 bytes (the 2 length bytes count too).
MAX_SEGMENT_PAYLOAD = 65533
MAX_STANDARD_XMP = MAX_SEGMENT_PAYLOAD - len(XMP_HEADER)
MAX_EXTENDED_CHUNK = MAX_SEGMENT_PAYLOAD - len(EXTENDED_XMP_HEADER) - 32 - 8


def is_jpeg(data: bytes) -> bool:
    return data[:3] == b"\xff\xd8\xff"


def app_segments(data: bytes, path) -> list[tuple[int, bytes]]:
    """(marker, payload) of every segment before the image data (start of scan)."""
    if not is_jpeg(data):
        raise FabError(path, "not a JPEG file (no start-of-image marker)")
    segments = []
    pos = 2
    while True:
        if pos + 4 > len(data):
            raise FabError(path, f"JPEG is truncated at byte {pos}: the file ends inside its headers")
        if data[pos] != 0xFF:
            raise FabError(path, f"JPEG is corrupted at byte {pos}: expected a segment marker")
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a payload
            pos += 2
            continue
        if marker == 0xDA or marker == 0xD9:  # start of scan / end of image: metadata is over
            return segments
        (length,) = struct.unpack(">H", data[pos + 2 : pos + 4])
        end = pos + 2 + length
        if length < 2 or end > len(data):
            raise FabError(path, f"JPEG segment at byte {pos} claims {length} bytes but the file is truncated")
        segments.append((marker, data[pos + 4 : end]))
        pos = end


def xmp_packets(data: bytes, path) -> tuple[bytes | None, bytes | None]:
    """The standard XMP packet and the reassembled extended XMP (either may be None)."""
    standard = None
    chunks: dict[bytes, list[tuple[int, int, bytes]]] = {}
    for marker, payload in app_segments(data, path):
        if marker != 0xE1:
            continue
        if payload.startswith(XMP_HEADER) and standard is None:
            standard = payload[len(XMP_HEADER):]
        elif payload.startswith(EXTENDED_XMP_HEADER):
            body = payload[len(EXTENDED_XMP_HEADER):]
            if len(body) < 40:
                raise FabError(path, "extended XMP segment is too short to hold its GUID, length and offset")
            guid = body[:32]
            full_length, offset = struct.unpack(">II", body[32:40])
            chunks.setdefault(guid, []).append((full_length, offset, body[40:]))
    if standard is None:
        return None, None
    guid = xmp_property(parse_xmp(standard, path), NS_XMP_NOTE, "HasExtendedXMP")
    if not guid:
        return standard, None
    parts = chunks.get(guid.encode("ascii", "replace"))
    if not parts:
        raise FabError(path, f"XMP announces extended XMP {guid} but no segment of it is in the file")
    return standard, _assemble(parts, guid, path)


def _assemble(parts, guid: str, path) -> bytes:
    full_length = parts[0][0]
    if any(p[0] != full_length for p in parts):
        raise FabError(path, "extended XMP segments disagree about the total length: the file is corrupted")
    buf = bytearray(full_length)
    covered = 0
    for _, offset, chunk in sorted(parts, key=lambda p: p[1]):
        if offset != covered or offset + len(chunk) > full_length:
            break
        buf[offset : offset + len(chunk)] = chunk
        covered = offset + len(chunk)
    if covered != full_length:
        raise FabError(path, f"extended XMP is incomplete: {covered} of {full_length} bytes (truncated or corrupted file)")
    # The GUID is the MD5 of the whole extended packet: a cheap, exact corruption check.
    if hashlib.md5(bytes(buf)).hexdigest().upper() != guid.upper():
        raise FabError(path, "extended XMP does not match its GUID (MD5): the file is corrupted")
    return bytes(buf)


def parse_xmp(packet: bytes, path) -> ET.Element:
    start = packet.find(b"<x:xmpmeta")
    end = packet.rfind(b"</x:xmpmeta>")
    if start < 0 or end < 0:
        # Extended XMP may be a bare rdf:RDF or x:xmpmeta without prefix; try the whole packet.
        start, end = 0, len(packet) - len(b"</x:xmpmeta>")
    text = packet[start : end + len(b"</x:xmpmeta>")]
    try:
        return ET.fromstring(text)
    except ET.ParseError as err:
        raise FabError(path, f"XMP metadata is not well-formed XML ({err}): the file is corrupted") from None


def xmp_property(root: ET.Element, ns: str, name: str, within: ET.Element | None = None) -> str | None:
    """The first value of property ``ns:name``, written as an attribute or as a simple element."""
    key = f"{{{ns}}}{name}"
    for el in (within if within is not None else root).iter():
        if key in el.attrib:
            return el.attrib[key]
        if el.tag == key and el.text and el.text.strip() and len(el) == 0:
            return el.text.strip()
    return None


def properties(el: ET.Element, namespaces: tuple[str, ...]) -> dict[str, str]:
    """Local name → value for the attributes (and simple child elements) of ``el`` in ``namespaces``."""
    out = {}
    for key, value in el.attrib.items():
        ns, _, local = key[1:].partition("}")
        if ns in namespaces:
            out[local] = value
    for child in el:
        ns, _, local = child.tag[1:].partition("}")
        if ns in namespaces and len(child) == 0 and child.text:
            out.setdefault(local, child.text.strip())
    return out


def exif_payload(data: bytes, path) -> bytes | None:
    for marker, payload in app_segments(data, path):
        if marker == 0xE1 and payload.startswith(EXIF_HEADER):
            return payload[len(EXIF_HEADER):]
    return None


# -- writing (used by fab's own test generators and the demo; follows the same specs) --------------


def segment(marker: int, payload: bytes) -> bytes:
    if len(payload) > MAX_SEGMENT_PAYLOAD:
        raise ValueError(f"segment payload of {len(payload)} bytes does not fit in one JPEG segment")
    return bytes([0xFF, marker]) + struct.pack(">H", len(payload) + 2) + payload


def extended_xmp_segments(extended: bytes, chunk_bytes: int = MAX_EXTENDED_CHUNK) -> tuple[str, list[bytes]]:
    """The GUID (MD5, 32 upper-case hex digits) and the APP1 segments carrying ``extended``."""
    guid = hashlib.md5(extended).hexdigest().upper()
    segs = []
    for offset in range(0, len(extended), chunk_bytes):
        body = guid.encode() + struct.pack(">II", len(extended), offset) + extended[offset : offset + chunk_bytes]
        segs.append(segment(0xE1, EXTENDED_XMP_HEADER + body))
    return guid, segs


def insert_after_soi(jpeg: bytes, segments_bytes: bytes) -> bytes:
    """Insert segments right after the start-of-image marker (and an APP0/JFIF segment if present)."""
    pos = 2
    if jpeg[2:4] == b"\xff\xe0":
        (length,) = struct.unpack(">H", jpeg[4:6])
        pos = 4 + length
    return jpeg[:pos] + segments_bytes + jpeg[pos:]
