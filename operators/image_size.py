"""Image sizes from file headers, without decoding pixels (pure Python, no bpy).

Blender has no cv2 and loading 50 full photos only to learn their size is slow, so the
scene reader and the dataset importer read PNG, JPEG, BMP, WebP and TIFF headers here.
"""
from __future__ import annotations

import struct

#: Formats the backend's OpenCV reads directly; anything else is converted to PNG first.
BACKEND_FORMATS = {"png", "jpeg", "bmp", "webp", "tiff"}


def image_format(path: str) -> str | None:
    """The format of the file at path from its magic bytes, or None if unknown."""
    with open(path, "rb") as f:
        head = f.read(16)
    return _format(head)


def _format(head: bytes) -> str | None:
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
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


def image_size(path: str) -> tuple[int, int] | None:
    """(width, height) of the image at path, or None when the header is not understood.

    Raises OSError when the file cannot be read.
    """
    with open(path, "rb") as f:
        head = f.read(32)
        fmt = _format(head)
        try:
            if fmt == "png":
                if head[12:16] != b"IHDR":
                    return None
                w, h = struct.unpack(">II", head[16:24])
                return int(w), int(h)
            if fmt == "bmp":
                w, h = struct.unpack("<ii", head[18:26])
                return int(w), abs(int(h))
            if fmt == "jpeg":
                return _jpeg_size(f)
            if fmt == "webp":
                return _webp_size(f)
            if fmt == "tiff":
                return _tiff_size(f, head)
        except (struct.error, ValueError):
            return None
    return None


def _jpeg_size(f) -> tuple[int, int] | None:
    f.seek(2)
    while True:
        b = f.read(1)
        while b and b != b"\xff":
            b = f.read(1)
        while b == b"\xff":
            b = f.read(1)
        if not b:
            return None
        marker = b[0]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            continue  # markers without a length
        length = struct.unpack(">H", f.read(2))[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            data = f.read(5)
            h, w = struct.unpack(">HH", data[1:5])
            return int(w), int(h)
        f.seek(length - 2, 1)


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
