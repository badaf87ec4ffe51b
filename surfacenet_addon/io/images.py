"""Reference images: decoding to RGB uint8, and cheap size reads from file headers.

`load_image` and `load_image_with_alpha` decode with OpenCV (imported on first use), so the
dataset readers, which only need `image_size`, also work where cv2 is not installed: PNG and
JPEG sizes come from their headers, other formats fall back to a full decode.

Arrays are (H, W, 3) uint8 in RGB order; alpha is (H, W) uint8 (255 = opaque).
Sizes are (width, height), the order Camera uses.
"""
from __future__ import annotations

import contextlib

import numpy as np

from ..errors import InputError
from .image_headers import read_header


def load_image(path: str, expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """Read an image as (H, W, 3) uint8 RGB.

    expected_size: (W, H) the camera was calibrated for; a different size raises InputError.
    Grayscale becomes three equal channels, 16-bit and float images become 8-bit, alpha is
    dropped (see load_image_with_alpha).
    """
    return load_image_with_alpha(path, expected_size)[0]


def load_image_with_alpha(
    path: str, expected_size: tuple[int, int] | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Read an image as ((H, W, 3) uint8 RGB, (H, W) uint8 alpha or None when it has none)."""
    img = _decode(path)
    img = _to_uint8(img, path)
    if img.ndim == 2:
        rgb, alpha = np.repeat(img[:, :, None], 3, axis=2), None
    elif img.shape[2] == 1:
        rgb, alpha = np.repeat(img, 3, axis=2), None
    elif img.shape[2] == 2:  # gray + alpha
        rgb, alpha = np.repeat(img[:, :, :1], 3, axis=2), img[:, :, 1]
    elif img.shape[2] == 3:
        rgb, alpha = img[:, :, ::-1], None
    elif img.shape[2] == 4:
        rgb, alpha = img[:, :, 2::-1], img[:, :, 3]
    else:
        raise InputError(f"image {path} has {img.shape[2]} channels; expected 1 to 4")
    if expected_size is not None:
        check_size(path, (rgb.shape[1], rgb.shape[0]), expected_size)
    rgb = np.ascontiguousarray(rgb)
    return rgb, None if alpha is None else np.ascontiguousarray(alpha)


def check_size(path: str, size: tuple[int, int], expected_size: tuple[int, int]) -> None:
    """Raise InputError when an image's (W, H) differs from the camera's (W, H)."""
    w, h = (int(v) for v in size)
    ew, eh = (int(v) for v in expected_size)
    if (w, h) != (ew, eh):
        raise InputError(f"image {path} is {w}×{h} pixels but its camera expects {ew}×{eh}")


def image_size(path: str) -> tuple[int, int]:
    """(W, H) of an image file, from its header for PNG and JPEG (no decode)."""
    header = _read_header(path)
    if header is not None:
        return header[0], header[1]
    img = _decode(path)
    return img.shape[1], img.shape[0]


def image_has_alpha(path: str) -> bool:
    """Whether an image file carries an alpha channel (header only for PNG and JPEG)."""
    header = _read_header(path)
    if header is not None:
        return header[2] in (2, 4)
    img = _decode(path)
    return img.ndim == 3 and img.shape[2] in (2, 4)


def _decode(path: str) -> np.ndarray:
    """Decode with cv2.IMREAD_UNCHANGED (BGR order); bytes go through imdecode so that
    non-ASCII paths work on Windows too."""
    import cv2

    data = _read_bytes(path)
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if img is None:
        raise InputError(f"cannot read image {path}: not an image file, or it is damaged")
    return img


@contextlib.contextmanager
def _reading(path: str):
    """Turn the OSErrors of reading an image file into InputErrors that name it."""
    try:
        yield
    except FileNotFoundError:
        raise InputError(f"image not found: {path}") from None
    except IsADirectoryError:
        raise InputError(f"image path is a folder, not a file: {path}") from None
    except OSError as e:
        raise InputError(f"cannot read image {path}: {e.strerror or e}") from None


def _read_bytes(path: str) -> bytes:
    with _reading(path), open(path, "rb") as f:
        return f.read()


def _to_uint8(img: np.ndarray, path: str) -> np.ndarray:
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.uint16:
        return ((img.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)
    if img.dtype in (np.float32, np.float64):
        return (np.clip(np.nan_to_num(img), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    raise InputError(f"image {path} has unsupported pixel type {img.dtype}")


def _read_header(path: str) -> tuple[int, int, int] | None:
    """(W, H, channels) from a PNG or JPEG header; None for other or unparsable files."""
    with _reading(path):
        found = read_header(path)
    if found is None or found[0] not in ("png", "jpeg"):
        return None
    return found[1], found[2], found[3]
