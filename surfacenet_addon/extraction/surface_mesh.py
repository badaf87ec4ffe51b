"""A triangle mesh from the fused probability field: the iso-surface p = τ around the points.

SurfaceNet's fused probabilities are a volume, so a mesh comes straight from it. The field
is the fused p of the cache's core rows (one per voxel, the rows the points come from) minus
the threshold (τ, or each cube's τ_C when the adaptive threshold runs), restricted to the
voxels within `MeshSettings.neighbourhood` voxels (3×3×3 at 1) of the voxels that became
points, so that blobs ray pooling voted away stay out. Voxels the cache does not hold, or
that lie outside that neighbourhood, count as p = 0.

Why surface nets (Gibson 1998, "naive" surface nets) rather than marching cubes: the field is
sparse (a band a few voxels thick in a volume of millions), and surface nets needs no case
table: one vertex per grid cell (the cube between 2×2×2 voxel centres) the surface crosses,
at the mean of the crossings on the cell's edges, and one quad per voxel edge with a sign
change, joining the four cells around that edge. Every step is a sort, a search or a
bincount over the band's voxels, so it vectorises in numpy without a dense grid. The result
is closed wherever the field's inside region is (each crossing edge's quad shares its edges
with the neighbouring crossings' quads), consistently oriented (normals point from high to
low p), with about half the vertices of marching cubes and well-shaped quads. Each quad is
split along its shorter diagonal.

Because p is a surface probability (high in a band two to three voxels thick, low on both
sides), the iso-surface is a thin closed shell around that band: two sheets a voxel or more
apart, joined at the rims. So each vertex then moves `MeshSettings.pull` (¾) of the way to
the band's centre: the mean sub-voxel centre (subvoxel.py, the points' own positions) of the
inside voxels of its crossing edges. The sheets come within a fraction of a voxel of each
other and of the surface, still apart (at 1 they would lie on and through each other); on a
held-out scene of the training renderer this
took the samples' median accuracy from 1.73 to 1.43 voxels (docs/MODEL_CARD.md, "Mesh").

Vertex colours: each vertex takes the mean colour (`voxel_colors`) of the inside voxels of its
crossing edges. Small islands: connected components with fewer than
`MeshSettings.min_island_faces` triangles are dropped. With `Params.subvoxel` off, vertices sit
at the cell centres (a blocky surface, like the points at voxel centres).

numpy only: Blender's Python imports this module too.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..job import Params
from ..io.result_cache import ResultCache


@dataclass
class MeshSettings:
    """What the mesh adds to the extraction parameters."""

    neighbourhood: int = 1
    """Voxels of the field around the points' voxels (Chebyshev radius; 0: the points' voxels only)."""
    min_island_faces: int = 100
    """Connected pieces with fewer triangles are removed (0 keeps all)."""
    pull: float = 0.75
    """How far each vertex moves towards the band's centre (the sub-voxel centres of the voxels
    beside it): 0 leaves the iso-surface at τ, 1 lays both sheets onto the centre."""

    def validate(self) -> None:
        if not 0 <= int(self.neighbourhood) <= 3:
            raise InputError(f"the mesh neighbourhood must be 0 to 3 voxels, got {self.neighbourhood}")
        if int(self.min_island_faces) < 0:
            raise InputError(f"min_island_faces must be non-negative, got {self.min_island_faces}")
        if not 0.0 <= float(self.pull) <= 1.0:
            raise InputError(f"the mesh's pull must lie in [0, 1], got {self.pull}")


@dataclass
class SurfaceMesh:
    """A triangle mesh with per-vertex colours."""

    vertices: np.ndarray
    """(V, 3) float64 world positions."""
    faces: np.ndarray
    """(F, 3) int32 vertex indices, counter-clockwise seen from the low-probability side."""
    colors: np.ndarray
    """(V, 3) uint8 vertex colours."""

    def __len__(self) -> int:
        return int(self.faces.shape[0])


def _empty() -> SurfaceMesh:
    return SurfaceMesh(np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.uint8))


class _Grid:
    """int64 keys of voxel indices, with room for two voxels past every side."""

    PAD = 2

    def __init__(self, lo: np.ndarray, hi: np.ndarray):
        self.lo = np.asarray(lo, np.int64) - self.PAD
        dims = np.asarray(hi, np.int64) + self.PAD + 1 - self.lo
        self.strides = np.array([dims[1] * dims[2], dims[2], 1], np.int64)

    def keys(self, ijk: np.ndarray) -> np.ndarray:
        return (np.asarray(ijk, np.int64) - self.lo) @ self.strides


def _find(sorted_keys: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions of queries in sorted_keys and whether each was there."""
    pos = np.searchsorted(sorted_keys, queries)
    np.minimum(pos, max(len(sorted_keys) - 1, 0), out=pos)
    found = sorted_keys[pos] == queries if len(sorted_keys) else np.zeros(len(queries), bool)
    return pos, found


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Component label (its smallest member) of each of n nodes joined by edges a–b:
    hooking of roots onto the smaller root, then pointer jumping, until no edge joins two."""
    parent = np.arange(n, dtype=np.int64)
    while True:
        ra, rb = parent[a], parent[b]
        differ = ra != rb
        if not differ.any():
            return parent
        lo, hi = np.minimum(ra[differ], rb[differ]), np.maximum(ra[differ], rb[differ])
        np.minimum.at(parent, hi, lo)
        while True:
            nxt = parent[parent]
            if np.array_equal(nxt, parent):
                break
            parent = nxt


def surface_nets(
    coords: np.ndarray,
    values: np.ndarray,
    colors: np.ndarray,
    missing: np.ndarray | float,
    subvoxel: bool = True,
    min_island_faces: int = 0,
    targets: np.ndarray | None = None,
    pull: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The surface values = 0 of a sparse scalar field on the voxel lattice.

    coords: (K, 3) int distinct voxel indices; values: (K,) float, > 0 inside;
    colors: (K, 3) uint8; missing: scalar or (K,) the value (≤ 0) a voxel not in coords takes,
    as seen from each inside voxel next to it. targets: (K, 3) or None, a position (voxel
    units) per voxel; each vertex then moves `pull` of the way to the mean target of its
    crossing edges' inside voxels.
    Returns vertices (V, 3) float64 in voxel index units, faces (F, 3) int64, colours (V, 3) uint8.
    """
    coords = np.asarray(coords, np.int64).reshape(-1, 3)
    values = np.asarray(values, np.float64).reshape(-1)
    colors = np.asarray(colors).reshape(-1, 3)
    missing = np.broadcast_to(np.asarray(missing, np.float64), values.shape)
    none = (np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3), np.uint8))
    inside = np.flatnonzero(values > 0)
    if not len(inside):
        return none
    grid = _Grid(coords.min(0), coords.max(0))
    keys = grid.keys(coords)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    k_in = keys[inside]
    f_in = values[inside]

    quads, points, cols, tgts = [], [], [], []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        sa, sb, sc = grid.strides[a], grid.strides[b], grid.strides[c]
        for sign in (1, -1):
            nb = k_in + sign * sa
            pos, found = _find(sorted_keys, nb)
            f_nb = np.where(found, values[order[pos]], missing[inside])
            cross = f_nb <= 0
            if not cross.any():
                continue
            fv, fw = f_in[cross], f_nb[cross]
            t = fv / (fv - fw)
            p = coords[inside[cross]].astype(np.float64)
            p[:, a] += sign * t
            points.append(p)
            cols.append(colors[inside[cross]])
            if targets is not None:
                tgts.append(targets[inside[cross]])
            u = k_in[cross] if sign > 0 else nb[cross]  # the edge's lower voxel
            # The four cells (keyed by their lowest voxel) around the edge, counter-clockwise
            # seen from +a; reversed when the inside voxel is the upper one.
            ring = np.array([0, -sb, -sb - sc, -sc] if sign > 0 else [0, -sc, -sb - sc, -sb], np.int64)
            quads.append(u[:, None] + ring[None, :])
    if not quads:
        return none
    quads = np.concatenate(quads)
    points = np.concatenate(points)
    cols = np.concatenate(cols).astype(np.float64)
    cells, first, inv = np.unique(quads.ravel(), return_index=True, return_inverse=True)
    quad_v = inv.reshape(-1, 4)
    nvert = len(cells)
    corner = np.repeat(np.arange(len(quads)), 4)  # the edge (quad) of each corner
    count = np.bincount(inv, minlength=nvert).astype(np.float64)
    if subvoxel:
        verts = np.stack([np.bincount(inv, weights=points[corner, i], minlength=nvert) for i in range(3)], 1)
        verts /= count[:, None]
    else:
        d2 = grid.strides[1]
        d1 = grid.strides[0] // d2
        rel = np.stack([cells // grid.strides[0], cells // d2 % d1, cells % d2], 1)
        verts = (rel + grid.lo).astype(np.float64) + 0.5
    if targets is not None and pull:
        tg = np.concatenate(tgts)
        mean_t = np.stack([np.bincount(inv, weights=tg[corner, i], minlength=nvert) for i in range(3)], 1)
        verts += pull * (mean_t / count[:, None] - verts)
    vcols = np.stack([np.bincount(inv, weights=cols[corner, i], minlength=nvert) for i in range(3)], 1)
    vcols = np.clip(np.rint(vcols / count[:, None]), 0, 255).astype(np.uint8)

    if min_island_faces > 0:
        label = _components(nvert, quad_v[:, :3].ravel(), quad_v[:, 1:].ravel())
        size = np.bincount(label[quad_v[:, 0]], minlength=nvert) * 2  # triangles per piece
        quad_v = quad_v[size[label[quad_v[:, 0]]] >= min_island_faces]

    # Split each quad along its shorter diagonal (the orientation stays).
    v0, v1, v2, v3 = (verts[quad_v[:, i]] for i in range(4))
    short02 = np.einsum("ij,ij->i", v0 - v2, v0 - v2) <= np.einsum("ij,ij->i", v1 - v3, v1 - v3)
    q = quad_v
    tri = np.where(
        short02[:, None, None],
        np.stack([q[:, [0, 1, 2]], q[:, [0, 2, 3]]], 1),
        np.stack([q[:, [0, 1, 3]], q[:, [1, 2, 3]]], 1),
    ).reshape(-1, 3)
    used = np.zeros(nvert, bool)
    used[tri.ravel()] = True
    remap = np.cumsum(used) - 1
    return verts[used], remap[tri], vcols[used]


class MeshBuilder:
    """Meshes of one cache for changing parameters, reusing an Extractor (and what it keeps)."""

    def __init__(self, extractor):
        self.extractor = extractor
        c = extractor.cache
        self.cache = c
        self._grid = _Grid(np.zeros(3, np.int64), c.grid_shape.astype(np.int64) - 1)
        core = np.flatnonzero(c.voxel_core)
        keys = self._grid.keys(c.voxel_coords[core])
        order = np.argsort(keys, kind="stable")
        self._core_keys = keys[order]
        self._core_rows = core[order]

    def _near(self, rows: np.ndarray, radius: int) -> np.ndarray:
        """Core rows within `radius` voxels (Chebyshev) of the voxels of `rows`, ascending key."""
        k = np.unique(self._grid.keys(self.cache.voxel_coords[rows]))
        for a in range(3):  # a box dilation is three one-axis dilations
            s = self._grid.strides[a]
            k = np.unique(np.concatenate([k + d * s for d in range(-radius, radius + 1)]))
        pos, found = _find(self._core_keys, k)
        return self._core_rows[pos[found]]

    def build(self, params: Params, settings: MeshSettings | None = None) -> SurfaceMesh:
        """The mesh of the cache for `params` (the points' parameters) and `settings`."""
        settings = settings or MeshSettings()
        settings.validate()
        c = self.cache
        rows, res = self.extractor.surface_rows(params)
        if not len(rows):
            return _empty()
        probs = self.extractor.fused(params.nv)
        field = self._near(rows, int(settings.neighbourhood))
        tau = np.full(len(field), float(params.tau)) if res is None else res.thresholds[c.voxel_cube[field]]
        coords = c.voxel_coords[field]
        pull = float(settings.pull) if params.subvoxel else 0.0
        targets = coords + self.extractor.subvoxel_offsets(params.nv, field) if pull else None
        verts, faces, colors = surface_nets(
            coords, probs[field].astype(np.float64) - tau, c.voxel_colors[field],
            missing=-tau, subvoxel=bool(params.subvoxel), min_island_faces=int(settings.min_island_faces),
            targets=targets, pull=pull,
        )
        world = c.origin[None, :] + verts * c.voxel_size
        return SurfaceMesh(world, faces.astype(np.int32), colors)


def surface_mesh(cache: ResultCache, params: Params, settings: MeshSettings | None = None) -> SurfaceMesh:
    """The mesh of `cache` for `params` (τ, γ, β, N_v, sub-voxel) and `settings`, in one call."""
    from .surface_extraction import Extractor

    return MeshBuilder(Extractor(cache, one_shot=True)).build(params, settings)
