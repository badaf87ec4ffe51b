"""Image format and size from file headers, without decoding pixels (standard library only).

One parser for both sides: the dataset readers and images.py read sizes here, and so does
Blender's Python (which has no cv2, and would be slow to load 50 full photos only to learn
their size). PNG and JPEG headers also give the channel count; BMP, WebP and TIFF the size
only. Every function returns None for a header it does not understand and raises OSError
when the file cannot be read.
"""
from __future__ import annotations

import os
import struct

#: Formats the backend's OpenCV reads directly; anything else is converted to PNG first.
BACKEND_FORMATS = {"png", "jpeg", "bmp", "webp", "tiff"}

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: PNG colour type → channels.
_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}
#: JPEG start-of-frame markers (0xC4 DHT, 0xC8 JPG and 0xCC DAC are not frames).
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def format_of_bytes(head: bytes) -> str | None:
    """The format of an image from its first 16 bytes, or None if unknown."""
    if head.startswith(PNG_SIGNATURE):
        return "png"
    if head.startswith(b"\xff\xd8"):
        return "jpeg"
    if head.startswith(b"BM"):
        return "bmp"
    if head.startswith(b"RIFF") and head[8:12] == b"WEBP":
        return "webp"
    if head[:4] in (b"II*\x00", b"MM\x00*"):
        return "tiff"
    return None


def image_format(path: str) -> str | None:
    """The format of the file at path from its magic bytes, or None if unknown."""
    with open(path, "rb") as f:
        return format_of_bytes(f.read(16))


def read_header(path: str) -> tuple[str, int, int, int | None] | None:
    """(format, W, H, channels) of the image at path; channels is None for BMP, WebP and TIFF.
    None when the header is not understood."""
    with open(path, "rb") as f:
        head = f.read(32)
        fmt = format_of_bytes(head)
        try:
            if fmt == "png":
                found = _png_header(head)
            elif fmt == "jpeg":
                f.seek(2)
                found = _jpeg_header(f)
            elif fmt == "bmp":
                w, h = struct.unpack("<ii", head[18:26])
                found = (int(w), abs(int(h)), None)
            elif fmt == "webp":
                found = _webp_size(f)
                found = found and (*found, None)
            elif fmt == "tiff":
                found = _tiff_size(f, head)
                found = found and (*found, None)
            else:
                found = None
        except (struct.error, ValueError):
            return None
    return (fmt, *found) if found else None


def header_size(path: str) -> tuple[int, int] | None:
    """(W, H) of the image at path from its header, or None when the header is not understood."""
    found = read_header(path)
    return (found[1], found[2]) if found else None


def _png_header(head: bytes) -> tuple[int, int, int] | None:
    if len(head) < 26 or head[12:16] != b"IHDR":
        return None
    w, h = struct.unpack(">II", head[16:24])
    channels = _PNG_CHANNELS.get(head[25])
    if w == 0 or h == 0 or channels is None:
        return None
    return w, h, channels


def _jpeg_header(f) -> tuple[int, int, int] | None:
    while True:
        b = f.read(1)
        if not b:
            return None
        if b != b"\xff":
            return None  # lost sync: let the decoder decide
        marker = f.read(1)
        while marker == b"\xff":  # fill bytes
            marker = f.read(1)
        if not marker:
            return None
        m = marker[0]
        if m in (0x01, 0xD8) or 0xD0 <= m <= 0xD7:
            continue  # markers without a length
        if m in (0xD9, 0xDA):
            return None  # end of image or start of scan before any frame header
        raw = f.read(2)
        if len(raw) < 2:
            return None
        length = struct.unpack(">H", raw)[0]
        if length < 2:
            return None
        if m in _JPEG_SOF:
            seg = f.read(6)
            if len(seg) < 6:
                return None
            h, w, components = struct.unpack(">HHB", seg[1:6])
            # JPEG has no alpha: CMYK (4 components) decodes to 3 channels.
            return (w, h, 1 if components == 1 else 3) if w and h else None
        f.seek(length - 2, os.SEEK_CUR)


def _webp_size(f) -> tuple[int, int] | None:
    f.seek(12)
    chunk = f.read(4)
    data = f.read(26)
    if chunk == b"VP8 ":
        w, h = struct.unpack("<HH", data[14:18])
        return w & 0x3FFF, h & 0x3FFF
    if chunk == b"VP8L":
        b = data[5:9]
        bits = int.from_bytes(b, "little")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b"VP8X":
        w = int.from_bytes(data[8:11], "little") + 1
        h = int.from_bytes(data[11:14], "little") + 1
        return w, h
    return None


def _tiff_size(f, head: bytes) -> tuple[int, int] | None:
    endian = "<" if head[:2] == b"II" else ">"
    (ifd,) = struct.unpack(endian + "I", head[4:8])
    f.seek(ifd)
    (n,) = struct.unpack(endian + "H", f.read(2))
    size = {}
    for _ in range(n):
        tag, typ, _count, value = struct.unpack(endian + "HHI4s", f.read(12))
        if tag in (256, 257):
            v = struct.unpack(endian + ("H" if typ == 3 else "I"), value[: 2 if typ == 3 else 4])[0]
            size[tag] = int(v)
    if 256 in size and 257 in size:
        return size[256], size[257]
    return None
