"""Image loading: channel layouts, bit depths, header sizes and the errors a user sees."""
import cv2
import numpy as np
import pytest

from surfacenet_addon.errors import InputError
from surfacenet_addon.io.image_headers import header_size, image_format, read_header
from surfacenet_addon.io.images import image_has_alpha, image_size, load_image, load_image_with_alpha


def write(path, img, *params):
    assert cv2.imwrite(str(path), img, list(params))
    return str(path)


def test_bgr_file_loads_as_rgb(tmp_path):
    bgr = np.zeros((4, 6, 3), np.uint8)
    bgr[..., 2] = 200  # red in OpenCV's BGR order
    bgr[0, 0] = (10, 20, 30)
    img = load_image(write(tmp_path / "red.png", bgr))
    assert img.shape == (4, 6, 3) and img.dtype == np.uint8
    assert tuple(img[1, 1]) == (200, 0, 0)
    assert tuple(img[0, 0]) == (30, 20, 10)
    assert img.flags["C_CONTIGUOUS"]


def test_grayscale_becomes_three_channels(tmp_path):
    gray = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    img, alpha = load_image_with_alpha(write(tmp_path / "gray.png", gray))
    assert img.shape == (3, 4, 3) and alpha is None
    for c in range(3):
        np.testing.assert_array_equal(img[..., c], gray)


def test_rgba_splits_into_rgb_and_alpha(tmp_path):
    bgra = np.zeros((5, 3, 4), np.uint8)
    bgra[..., 0] = 255  # blue
    bgra[..., 3] = 0
    bgra[2, 1, 3] = 255
    path = write(tmp_path / "rgba.png", bgra)
    img, alpha = load_image_with_alpha(path)
    assert img.shape == (5, 3, 3) and alpha.shape == (5, 3)
    assert tuple(img[0, 0]) == (0, 0, 255)
    assert alpha[2, 1] == 255 and alpha.sum() == 255
    assert load_image(path).shape == (5, 3, 3)
    assert image_has_alpha(path)


def test_rgb_has_no_alpha(tmp_path):
    path = write(tmp_path / "rgb.png", np.zeros((2, 2, 3), np.uint8))
    assert load_image_with_alpha(path)[1] is None
    assert not image_has_alpha(path)
    assert not image_has_alpha(write(tmp_path / "rgb.jpg", np.zeros((8, 8, 3), np.uint8)))


def test_16_bit_becomes_8_bit(tmp_path):
    gray16 = np.array([[0, 257, 65535], [32896, 128, 65000]], np.uint16)
    img = load_image(write(tmp_path / "deep.png", gray16))
    assert img.dtype == np.uint8
    np.testing.assert_array_equal(img[..., 0], [[0, 1, 255], [128, 0, 253]])


def test_missing_image(tmp_path):
    path = str(tmp_path / "nope.png")
    with pytest.raises(InputError, match="not found.*nope.png"):
        load_image(path)
    with pytest.raises(InputError, match="nope.png"):
        image_size(path)


def test_garbage_bytes(tmp_path):
    path = tmp_path / "broken.png"
    path.write_bytes(b"this is not an image at all" * 10)
    with pytest.raises(InputError, match="cannot read image .*broken.png"):
        load_image(str(path))
    with pytest.raises(InputError, match="broken.png"):
        image_size(str(path))
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty.jpg"):
        load_image(str(empty))


def test_truncated_png_header_falls_back_to_decoder(tmp_path):
    path = tmp_path / "cut.png"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    with pytest.raises(InputError, match="cut.png"):
        image_size(str(path))


def test_size_mismatch_names_both_sizes(tmp_path):
    path = write(tmp_path / "small.png", np.zeros((30, 40, 3), np.uint8))
    assert load_image(path, expected_size=(40, 30)).shape == (30, 40, 3)
    with pytest.raises(InputError, match=r"small.png is 40×30 .* expects 64×48"):
        load_image(path, expected_size=(64, 48))


@pytest.mark.parametrize(
    "name, params",
    [
        ("a.png", ()),
        ("b.jpg", ()),
        ("c.jpg", (cv2.IMWRITE_JPEG_PROGRESSIVE, 1)),
        ("d.bmp", ()),  # no header parser: decoded
    ],
)
def test_image_size(tmp_path, name, params):
    path = write(tmp_path / name, np.full((37, 53, 3), 128, np.uint8), *params)
    assert image_size(path) == (53, 37)


@pytest.mark.parametrize("name, fmt", [("a.png", "png"), ("b.jpg", "jpeg"), ("c.bmp", "bmp"), ("d.webp", "webp"),
                                       ("e.tif", "tiff")])
def test_header_parser_blender_reads(tmp_path, name, fmt):
    """The one header parser (Blender's scene reader uses it too): every format the backend
    reads, sizes from the header alone, channels where the header says them."""
    path = write(tmp_path / name, np.full((37, 53, 3), 128, np.uint8))
    assert image_format(path) == fmt
    assert header_size(path) == (53, 37)
    assert read_header(path)[3] == (3 if fmt in ("png", "jpeg") else None)
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(8))
    assert header_size(str(junk)) is None


def test_jpeg_size_skips_large_segments(tmp_path):
    # An APP segment (like EXIF) before the frame header must be skipped, not parsed.
    path = write(tmp_path / "x.jpg", np.zeros((9, 11, 3), np.uint8))
    with open(path, "rb") as f:
        data = f.read()
    app = b"\xff\xe1" + (2 + 3000).to_bytes(2, "big") + b"\xc0" * 3000
    (tmp_path / "exif.jpg").write_bytes(data[:2] + app + data[2:])
    assert image_size(str(tmp_path / "exif.jpg")) == (11, 9)
    assert load_image(str(tmp_path / "exif.jpg")).shape == (9, 11, 3)
