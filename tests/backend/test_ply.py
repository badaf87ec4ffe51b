"""PLY: binary round trip, hand-written ASCII files, and clear errors."""
import os

import numpy as np
import pytest

from surfacenet_addon.errors import InputError
from surfacenet_addon.io.ply import read_ply, write_ply


def _cloud(n=257, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)) * 100
    cols = rng.integers(0, 256, (n, 3)).astype(np.uint8)
    nrm = rng.normal(size=(n, 3))
    return pts, cols, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def test_binary_round_trip_with_and_without_normals(tmp_path):
    pts, cols, nrm = _cloud()
    for normals in (None, nrm):
        path = str(tmp_path / "p.ply")
        write_ply(path, pts, cols, normals)
        assert os.listdir(tmp_path) == ["p.ply"]
        p2, c2, n2 = read_ply(path)
        np.testing.assert_allclose(p2, pts.astype(np.float32))  # stored as float32
        np.testing.assert_array_equal(c2, cols)
        assert c2.dtype == np.uint8 and p2.dtype == np.float64
        if normals is None:
            assert n2 is None
        else:
            np.testing.assert_allclose(n2, nrm.astype(np.float32))


def test_layout_is_binary_little_endian_float_and_uchar(tmp_path):
    path = str(tmp_path / "p.ply")
    write_ply(path, [[1.0, 2.0, 3.0]], [[10, 20, 30]])
    raw = open(path, "rb").read()
    header, body = raw.split(b"end_header\n")
    assert b"format binary_little_endian 1.0" in header
    assert b"element vertex 1" in header
    props = [ln for ln in header.decode().splitlines() if ln.startswith("property")]
    assert props == [
        "property float x", "property float y", "property float z",
        "property uchar red", "property uchar green", "property uchar blue",
    ]
    assert body == np.array([1, 2, 3], "<f4").tobytes() + bytes([10, 20, 30])


def test_no_colours_and_empty_cloud(tmp_path):
    path = str(tmp_path / "p.ply")
    write_ply(path, np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    p, c, n = read_ply(path)
    assert p.shape == (0, 3) and c.shape == (0, 3) and n is None
    write_ply(path, [[0.5, 0.25, -1]], None)
    p, c, n = read_ply(path)
    np.testing.assert_array_equal(p, [[0.5, 0.25, -1]])
    assert c is None and n is None


def test_hand_written_ascii(tmp_path):
    text = """ply
format ascii 1.0
comment made by hand
element vertex 3
property double x
property double y
property double z
property float nx
property float ny
property float nz
property uchar red
property uchar green
property uchar blue
property float quality
element face 1
property list uchar int vertex_indices
end_header
0 0 0 0 0 1 255 0 0 0.5
1.5 -2 3.25 0 1 0 0 255 0 0.1
1e3 2e-3 -7 1 0 0 0 0 255 1
3 0 1 2
"""
    path = tmp_path / "a.ply"
    path.write_text(text)
    p, c, n = read_ply(str(path))
    np.testing.assert_allclose(p, [[0, 0, 0], [1.5, -2, 3.25], [1000, 0.002, -7]])
    np.testing.assert_array_equal(c, [[255, 0, 0], [0, 255, 0], [0, 0, 255]])
    np.testing.assert_allclose(n, [[0, 0, 1], [0, 1, 0], [1, 0, 0]])


def test_ascii_with_element_before_vertices_and_float_colours(tmp_path):
    text = (
        "ply\r\nformat ascii 1.0\r\nelement camera 1\r\nproperty float f\r\n"
        "element vertex 2\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n"
        "property float r\r\nproperty float g\r\nproperty float b\r\nend_header\r\n"
        "42\r\n1 2 3 1.0 0.5 0\r\n4 5 6 0 0 0.2\r\n"
    )
    path = tmp_path / "b.ply"
    path.write_bytes(text.encode())
    p, c, n = read_ply(str(path))
    np.testing.assert_allclose(p, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(c, [[255, 128, 0], [0, 0, 51]])
    assert n is None


def test_big_endian_and_double_binary(tmp_path):
    pts = np.array([[1.0, 2.0, 3.0], [-4.0, 5.5, 6.25]])
    header = (
        "ply\nformat binary_big_endian 1.0\nelement vertex 2\n"
        "property double x\nproperty double y\nproperty double z\nproperty uchar red\n"
        "property uchar green\nproperty uchar blue\nend_header\n"
    ).encode()
    rec = np.zeros(2, dtype=[("x", ">f8"), ("y", ">f8"), ("z", ">f8"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    rec["x"], rec["y"], rec["z"] = pts.T
    rec["r"], rec["g"], rec["b"] = [1, 2], [3, 4], [5, 6]
    path = tmp_path / "be.ply"
    path.write_bytes(header + rec.tobytes())
    p, c, _ = read_ply(str(path))
    np.testing.assert_array_equal(p, pts)
    np.testing.assert_array_equal(c, [[1, 3, 5], [2, 4, 6]])


@pytest.mark.parametrize(
    "content,match",
    [
        (b"not a ply file", "not a PLY"),
        (b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n", "not a PLY"),
        (b"ply\nformat weird 1.0\nelement vertex 1\nproperty float x\nend_header\n", "unsupported PLY format"),
        (b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int v\nend_header\n3 0 1 2\n", "no vertex"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n", "'z'"),
        (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
         b"end_header\n1 2 3\n", "truncated"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
         b"end_header\n1 two 3\n", "numbers"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty flot x\nend_header\n", "bad PLY property"),
    ],
)
def test_bad_files(tmp_path, content, match):
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(InputError, match=match):
        read_ply(str(path))


def test_truncated_binary_and_missing_file(tmp_path):
    pts, cols, _ = _cloud(10)
    path = str(tmp_path / "p.ply")
    write_ply(path, pts, cols)
    data = open(path, "rb").read()
    cut = tmp_path / "cut.ply"
    cut.write_bytes(data[:-5])
    with pytest.raises(InputError, match="truncated"):
        read_ply(str(cut))
    with pytest.raises(InputError, match="not found"):
        read_ply(str(tmp_path / "missing.ply"))


def test_write_rejects_mismatched_lengths(tmp_path):
    with pytest.raises(ValueError):
        write_ply(str(tmp_path / "x.ply"), np.zeros((3, 3)), np.zeros((2, 3), np.uint8))
    assert not os.listdir(tmp_path)
