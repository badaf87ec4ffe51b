"""Point clouds (and meshes) as PLY files.

Writes binary little-endian vertex-only PLY: x y z float32, optional nx ny nz float32,
optional red green blue uchar; write_mesh_ply adds a face element of triangles. Reads the
vertex element of binary (little or big endian) and ASCII PLY files with scalar properties of any PLY type; other elements before the
vertices may hold lists only in ASCII files. Colours come back as uint8 (float colours in
[0, 1] are scaled by 255).

numpy only: Blender's Python imports this module too.
"""
from __future__ import annotations

import os

import numpy as np

from ..errors import InputError

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_MAX_HEADER = 1 << 16


def write_ply(path: str, points: np.ndarray, colors: np.ndarray | None = None, normals: np.ndarray | None = None) -> None:
    """Write points (N, 3), colors (N, 3) uint8 or None and normals (N, 3) or None to a
    binary little-endian PLY, atomically (temporary file, then rename)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = pts.shape[0]
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if normals is not None:
        normals = np.asarray(normals).reshape(-1, 3)
        if normals.shape[0] != n:
            raise ValueError(f"{normals.shape[0]} normals for {n} points")
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if colors is not None:
        colors = np.asarray(colors).reshape(-1, 3)
        if colors.shape[0] != n:
            raise ValueError(f"{colors.shape[0]} colours for {n} points")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    data = np.empty(n, dtype=fields)
    data["x"], data["y"], data["z"] = pts.T
    if normals is not None:
        data["nx"], data["ny"], data["nz"] = normals.T
    if colors is not None:
        data["red"], data["green"], data["blue"] = np.clip(colors, 0, 255).astype(np.uint8).T
    names = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", "comment SurfaceNet for Blender", f"element vertex {n}"]
    header += [f"property {names[t]} {name}" for name, t in fields]
    header.append("end_header")
    tmp = path + ".tmp"
    try:
        with open(tmp, "wb") as f:
            f.write(("\n".join(header) + "\n").encode("ascii"))
            f.write(data.tobytes())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_mesh_ply(path: str, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Write a triangle mesh, vertices (V, 3), faces (F, 3) int and per-vertex colors (V, 3)
    uint8 or None, to a binary little-endian PLY (a vertex element as write_ply's, then a face
    element of `uchar int` vertex_indices lists), atomically."""
    verts = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    tris = np.asarray(faces).reshape(-1, 3)
    n = verts.shape[0]
    if tris.size and (tris.min() < 0 or tris.max() >= n):
        raise ValueError(f"faces refer to vertices outside 0..{n - 1}")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        colors = np.asarray(colors).reshape(-1, 3)
        if colors.shape[0] != n:
            raise ValueError(f"{colors.shape[0]} colours for {n} vertices")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vdata = np.empty(n, dtype=fields)
    vdata["x"], vdata["y"], vdata["z"] = verts.T
    if colors is not None:
        vdata["red"], vdata["green"], vdata["blue"] = np.clip(colors, 0, 255).astype(np.uint8).T
    fdata = np.empty(tris.shape[0], dtype=[("n", "u1"), ("v", "<i4", (3,))])
    fdata["n"] = 3
    fdata["v"] = tris
    names = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", "comment SurfaceNet for Blender", f"element vertex {n}"]
    header += [f"property {names[t]} {name}" for name, t in fields]
    header += [f"element face {tris.shape[0]}", "property list uchar int vertex_indices", "end_header"]
    tmp = path + ".tmp"
    try:
        with open(tmp, "wb") as f:
            f.write(("\n".join(header) + "\n").encode("ascii"))
            f.write(vdata.tobytes())
            f.write(fdata.tobytes())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _parse_header(raw: bytes, path: str):
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise InputError(f"{path} is not a PLY file (no 'ply' magic or no end_header)")
    nl = raw.find(b"\n", end)
    if nl < 0:
        raise InputError(f"{path}: PLY header ends without a newline")
    body_start = nl + 1
    lines = raw[:end].decode("ascii", errors="replace").replace("\r", "").split("\n")
    fmt = None
    elements = []  # [name, count, [(prop name, dtype or ('list', count dtype, item dtype))]]
    for line in lines[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) < 2 or tok[1] not in _FORMATS:
                raise InputError(f"{path}: unsupported PLY format {' '.join(tok[1:])!r}")
            fmt = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3 or not tok[2].isdigit():
                raise InputError(f"{path}: bad PLY element line {line!r}")
            elements.append([tok[1], int(tok[2]), []])
        elif tok[0] == "property":
            if not elements:
                raise InputError(f"{path}: PLY property before any element")
            if len(tok) == 5 and tok[1] == "list":
                if tok[2] not in _TYPES or tok[3] not in _TYPES:
                    raise InputError(f"{path}: unknown PLY type in {line!r}")
                elements[-1][2].append((tok[4], ("list", _TYPES[tok[2]], _TYPES[tok[3]])))
            elif len(tok) == 3 and tok[1] in _TYPES:
                elements[-1][2].append((tok[2], _TYPES[tok[1]]))
            else:
                raise InputError(f"{path}: bad PLY property line {line!r}")
        else:
            raise InputError(f"{path}: unexpected PLY header line {line!r}")
    if fmt is None:
        raise InputError(f"{path}: PLY header has no format line")
    return fmt, elements, body_start


def read_ply(path: str) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Read the vertices of a PLY file.

    Returns points (N, 3) float64, colors (N, 3) uint8 or None, normals (N, 3) float64 or
    None. Raises InputError for a missing, malformed, truncated or unsupported file.
    """
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise InputError(f"PLY file not found: {path}") from None
    except OSError as e:
        raise InputError(f"cannot read {path}: {e}") from None
    fmt, elements, pos = _parse_header(raw[:_MAX_HEADER] if len(raw) > _MAX_HEADER else raw, path)
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise InputError(f"{path}: PLY file has no vertex element")
    vi = names.index("vertex")
    _, n, props = elements[vi]
    if any(isinstance(t, tuple) for _, t in props):
        raise InputError(f"{path}: PLY vertex element has list properties")
    pnames = [p for p, _ in props]
    for need in ("x", "y", "z"):
        if need not in pnames:
            raise InputError(f"{path}: PLY vertices have no {need!r} property")

    if fmt == "ascii":
        text = raw[pos:].decode("ascii", errors="replace").replace("\r", "").split("\n")
        skip = sum(e[1] for e in elements[:vi])
        rows = [ln for ln in text if ln.strip()]
        if len(rows) < skip + n:
            raise InputError(f"{path}: PLY file is truncated ({len(rows) - skip} of {n} vertex lines)")
        try:
            values = np.array(" ".join(rows[skip : skip + n]).split(), dtype=np.float64)
        except ValueError:
            raise InputError(f"{path}: PLY vertex lines hold something other than numbers") from None
        if values.size != n * len(props):
            raise InputError(f"{path}: PLY vertex lines do not have {len(props)} values each")
        values = values.reshape(n, len(props))
        col = {p: values[:, i] for i, p in enumerate(pnames)}
        kinds = {p: np.dtype(t) for p, t in props}
    else:
        order = _FORMATS[fmt]
        for name, count, eprops in elements[:vi]:
            if any(isinstance(t, tuple) for _, t in eprops):
                raise InputError(f"{path}: binary PLY with list properties before the vertices is not supported")
            pos += count * sum(np.dtype(t).itemsize for _, t in eprops)
        dtype = np.dtype([(p, order + t) for p, t in props])
        if len(raw) < pos + n * dtype.itemsize:
            raise InputError(f"{path}: PLY file is truncated (needs {pos + n * dtype.itemsize} bytes, has {len(raw)})")
        data = np.frombuffer(raw, dtype=dtype, count=n, offset=pos)
        col = {p: data[p] for p in pnames}
        kinds = {p: dtype[p] for p in pnames}

    points = np.stack([col["x"], col["y"], col["z"]], axis=1).astype(np.float64)
    normals = None
    if all(k in col for k in ("nx", "ny", "nz")):
        normals = np.stack([col["nx"], col["ny"], col["nz"]], axis=1).astype(np.float64)
    colors = None
    for keys in (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue")):
        if all(k in col for k in keys):
            c = np.stack([col[k] for k in keys], axis=1).astype(np.float64)
            if kinds[keys[0]].kind == "f":
                c = c * 255.0
            elif kinds[keys[0]].itemsize == 2:
                c = c / 257.0
            colors = np.clip(np.rint(c), 0, 255).astype(np.uint8)
            break
    return points, colors, normals
