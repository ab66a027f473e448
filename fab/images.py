"""Image files read whole and intact, or refused naming the file.

OpenCV hands back a truncated JPEG with libjpeg's grey fill (and libjpeg's own "Premature end of
JPEG file" on stderr), asserts on an empty buffer, and lets libpng print its complaints. Here the
codec's messages are caught (never shown) and read: a warning of damaged data refuses the file.
A large image can be decoded reduced (libjpeg scales while decoding) so its pixels never all sit
in memory at once.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import struct
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from fab.errors import FabError

# What libjpeg and libpng say about damaged data (they say other, harmless things too).
DAMAGE = ("premature end", "corrupt jpeg", "invalid jpeg", "bogus", "incomplete", "libpng error",
          "crc error", "read error", "not a jpeg", "truncated", "can't read data")
# 16-bit grey at this size is 1 GB decoded: the most a 2 GiB budget can hold beside the work
MAX_DECODED_PIXELS = 500_000_000
_REDUCED = {2: (cv2.IMREAD_REDUCED_GRAYSCALE_2, cv2.IMREAD_REDUCED_COLOR_2),
            4: (cv2.IMREAD_REDUCED_GRAYSCALE_4, cv2.IMREAD_REDUCED_COLOR_4),
            8: (cv2.IMREAD_REDUCED_GRAYSCALE_8, cv2.IMREAD_REDUCED_COLOR_8)}


def read(path, flags: int = cv2.IMREAD_UNCHANGED, what: str = "image", max_pixels: int | None = None) -> np.ndarray:
    """The decoded image of ``path`` (OpenCV ``flags``); one of more than ``max_pixels`` pixels is
    decoded reduced (by 2, 4 or 8, not below ``max_pixels``; grey unless colour was asked for) and
    then shrunk to fit. The file is decoded from disk, never held whole in memory."""
    path = Path(path)
    article = "an" if what[0] in "aeiou" else "a"
    if not path.exists():
        raise FabError(path, "no such file")
    if path.is_dir():
        raise FabError(path, f"is a folder, not {article} {what} file")
    try:
        with open(path, "rb") as f:
            head, complete = f.read(65536), True
            with contextlib.suppress(ValueError, OSError):  # ValueError: an empty file cannot be mapped
                with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
                    complete = _jpeg_complete(data)
    except OSError as err:
        raise FabError(path, f"cannot be read ({err.strerror})") from None
    if not head:
        raise FabError(path, f"is empty (0 bytes), not {article} {what}")
    return _decoded(lambda fl: cv2.imread(str(path), fl), head, complete, path, flags, what, max_pixels)


def decode(data, path, flags: int = cv2.IMREAD_UNCHANGED, what: str = "image", max_pixels: int | None = None) -> np.ndarray:
    """``read`` for bytes already in memory (``path`` names them in errors)."""
    data = np.frombuffer(data, np.uint8) if isinstance(data, (bytes, bytearray, memoryview)) else data
    if data.size == 0:
        raise FabError(path, f"is empty (0 bytes), not {'an' if what[0] in 'aeiou' else 'a'} {what}")
    head = bytes(data[:65536])
    return _decoded(lambda fl: cv2.imdecode(data, fl), head, _jpeg_complete(data), path, flags, what, max_pixels)


def _decoded(decode_with, head: bytes, complete: bool, path, flags: int, what: str, max_pixels) -> np.ndarray:
    article = "an" if what[0] in "aeiou" else "a"
    size = pixel_size(head)
    if size and size[0] * size[1] > MAX_DECODED_PIXELS:
        raise FabError(path, f"is {size[0]}×{size[1]} px ({size[0] * size[1] / 1e6:.0f} MP): fab reads images of "
                             f"at most {MAX_DECODED_PIXELS / 1e6:.0f} MP")
    if max_pixels and size and size[0] * size[1] > max_pixels:
        # the coarsest reduction that still leaves at least max_pixels, the rest by resizing
        factor = max(f for f in (1, 2, 4, 8) if f == 1 or size[0] * size[1] / f ** 2 >= max_pixels)
        colour = flags == cv2.IMREAD_COLOR
        if factor > 1:
            flags = _REDUCED[factor][colour] | (0 if colour else cv2.IMREAD_ANYDEPTH)
        elif not colour:
            flags = cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH
    with _codec_messages() as said:
        try:
            image = decode_with(flags)
        except cv2.error:
            image = None
    damage = next((line for line in said() if any(word in line.lower() for word in DAMAGE)), None)
    if damage is None and image is not None and not complete:
        damage = "Premature end of JPEG file"  # OpenCV may fill the rest in grey without a word
    if image is None or image.size == 0 or damage:
        why = f" ({damage.strip().rstrip('.')})" if damage else ""
        raise FabError(path, f"cannot be read as {article} {what}: truncated or damaged, or not a format OpenCV reads{why}")
    if max_pixels and image.shape[0] * image.shape[1] > max_pixels:
        scale = (max_pixels / (image.shape[0] * image.shape[1])) ** 0.5
        new = (max(1, int(image.shape[1] * scale)), max(1, int(image.shape[0] * scale)))
        image = cv2.resize(image, new, interpolation=cv2.INTER_AREA)
    return image


def file_pixel_size(path) -> tuple[int, int] | None:
    """(width, height) of a PNG or JPEG file from its header; None for other files."""
    try:
        with open(path, "rb") as f:
            return pixel_size(f.read(65536))
    except OSError:
        return None


def pixel_size(head: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG's or JPEG's header bytes without decoding; None for others."""
    if head[:8] == b"\x89PNG\r\n\x1a\n" and len(head) >= 24 and head[12:16] == b"IHDR":
        return struct.unpack(">II", head[16:24])
    if head[:2] != b"\xff\xd8":
        return None
    for marker, i in _segments(head):
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC) and i + 9 <= len(head):  # start of frame
            height, width = struct.unpack(">HH", head[i + 5:i + 9])
            return width, height
    return None


def _segments(data):
    """(marker, offset) of a JPEG's header segments up to and including its first scan."""
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return
        marker = data[i + 1]
        if marker == 0xFF:
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        yield marker, i
        if marker == 0xDA:
            return
        i += 2 + (int(data[i + 2]) << 8 | int(data[i + 3]))


def _jpeg_complete(data) -> bool:
    """False for a JPEG whose end-of-image marker never comes after its first scan (cut short).

    In the scan's data every 0xFF byte is followed by 0x00 or a restart marker, so 0xFF 0xD9 there
    is the real end; a thumbnail's end inside the EXIF header comes before the scan and is skipped.
    """
    if len(data) < 4 or data[0] != 0xFF or data[1] != 0xD8:
        return True  # not a JPEG
    scan = next((i for marker, i in _segments(data) if marker == 0xDA), None)
    if scan is None:
        return False
    haystack = data if isinstance(data, mmap.mmap) else bytes(data)
    return haystack.find(b"\xff\xd9", scan) >= 0


@contextlib.contextmanager
def _codec_messages():
    """Everything written to file descriptor 2 inside the block, kept from the terminal.

    libjpeg and libpng write straight to the C stderr; only a redirect of the descriptor holds them.
    """
    fd = 2
    with tempfile.TemporaryFile(mode="w+b") as sink:
        with contextlib.suppress(AttributeError, OSError, ValueError):
            sys.stderr.flush()
        saved = os.dup(fd)
        os.dup2(sink.fileno(), fd)
        lines: list[str] = []
        try:
            yield lambda: lines
        finally:
            os.dup2(saved, fd)
            os.close(saved)
            sink.seek(0)
            lines.extend(sink.read().decode("utf-8", "replace").splitlines())
