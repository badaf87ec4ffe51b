"""The result cache: every candidate voxel with its per-pair probabilities (`result.npz`).

The network runs once; τ, γ, β and N_v ≤ P then change from this file alone
(`surface_extraction.py`). The keys, shapes and dtypes are fixed by docs/ARCHITECTURE.md,
section "Result cache". The file is a plain `np.savez` archive read with
`allow_pickle=False`, so loading one never runs code.

numpy only: Blender's Python imports this module too.
"""
from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass, fields

import numpy as np

from ..errors import InputError

#: Format version written by save_cache. Version 2 added the verification stage's per-row
#: arrays (absent when a run did not verify); version 1 files still load, unverified.
CACHE_VERSION = 2
READABLE_VERSIONS = (1, 2)

# key -> dtype it is stored and held as
_DTYPES = {
    "version": np.int64,
    "voxel_size": np.float64,
    "floor": np.float64,
    "origin": np.float64,
    "grid_shape": np.int64,
    "cube_size": np.int64,
    "cube_margin": np.int64,
    "cube_origins": np.int32,
    "cube_pairs": np.int16,
    "cube_pair_weights": np.float32,
    "voxel_coords": np.int32,
    "voxel_cube": np.int32,
    "voxel_core": np.bool_,
    "voxel_pair_probs": np.float16,
    "voxel_rays": np.int32,
    "voxel_colors": np.uint8,
    "camera_names": np.str_,
    "cube_done": np.bool_,
}
# The verification stage's arrays (verification/stage.py): all present or all absent.
_VERIFY_DTYPES = {
    "voxel_verified": np.bool_,
    "voxel_views": np.uint8,
    "voxel_frames": np.uint8,
    "voxel_ncc": np.float16,
    "voxel_textured": np.bool_,
    "voxel_moved": np.bool_,
    "voxel_refined": np.float16,
}
_SCALARS = {"version": int, "voxel_size": float, "floor": float, "cube_size": int, "cube_margin": int}


@dataclass
class ResultCache:
    """Candidate voxels of one reconstruction, as stored in `result.npz`.

    Sizes: C cubes, P pair slots per cube, M candidate voxels, V views.
    """

    voxel_size: float
    """Grid spacing, world units."""
    floor: float
    """Candidate floor probability: a voxel is stored if its fused p ≥ floor for some N_v ≤ P."""
    origin: np.ndarray
    """(3,) float64 world position of the centre of voxel (0, 0, 0)."""
    grid_shape: np.ndarray
    """(3,) int voxels along x, y, z."""
    cube_size: int
    """Cube edge s in voxels."""
    cube_margin: int
    """Cube margin m: neighbouring cubes overlap by 2m voxels, each keeps its core of s − 2m."""
    cube_origins: np.ndarray
    """(C, 3) int32 global voxel index of each cube's first voxel."""
    cube_pairs: np.ndarray
    """(C, P, 2) int16 view indices of each cube's pairs, best first; −1 padding."""
    cube_pair_weights: np.ndarray
    """(C, P) float32 fusion weight of each pair slot (0 for padding)."""
    voxel_coords: np.ndarray
    """(M, 3) int32 global voxel index of each candidate."""
    voxel_cube: np.ndarray
    """(M,) int32 the cube whose prediction the row is."""
    voxel_core: np.ndarray
    """(M,) bool the voxel lies in that cube's core (only core rows become points)."""
    voxel_pair_probs: np.ndarray
    """(M, P) float16 SurfaceNet probability per pair slot."""
    voxel_rays: np.ndarray
    """(M, 2P) int32 pixel index v·W + u in view cube_pairs[c, k, a] at column 2k + a; −1 outside."""
    voxel_colors: np.ndarray
    """(M, 3) uint8 mean colour over the cube's views that see the voxel."""
    camera_names: np.ndarray
    """(V,) str view names, indexed by cube_pairs."""
    version: int = CACHE_VERSION
    """Cache format version."""
    cube_done: np.ndarray | None = None
    """(C,) bool the network ran on the cube (False: another shard's, or rejected early);
    None when built means all."""
    # The verification stage's result per row (None: the run did not verify).
    voxel_verified: np.ndarray | None = None
    """(M,) bool the row was checked in the photos (verification/stage.candidate_rows)."""
    voxel_views: np.ndarray | None = None
    """(M,) uint8 views that see the row's point: in frame, unoccluded, facing (at most 255)."""
    voxel_frames: np.ndarray | None = None
    """(M,) uint8 views that hold the row's point in their frame, seen or not (at most 255)."""
    voxel_ncc: np.ndarray | None = None
    """(M,) float16 aggregated zero-mean NCC at the point's final position; −1: not scorable."""
    voxel_textured: np.ndarray | None = None
    """(M,) bool the reference patch is textured enough for NCC to mean something."""
    voxel_moved: np.ndarray | None = None
    """(M,) bool the point moved to its photo-consistent depth."""
    voxel_refined: np.ndarray | None = None
    """(M, 3) float16 the moved point's position in voxels relative to the voxel's centre
    (0 where it did not move)."""

    def __post_init__(self):
        if self.cube_done is None:
            self.cube_done = np.ones(np.asarray(self.cube_origins).shape[:1], bool)
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _SCALARS:
                setattr(self, f.name, _SCALARS[f.name](np.asarray(value).item()))
            elif f.name in _VERIFY_DTYPES:
                if value is not None:
                    setattr(self, f.name, np.asarray(value, dtype=_VERIFY_DTYPES[f.name]))
            else:
                setattr(self, f.name, np.asarray(value, dtype=_DTYPES[f.name]))

    @property
    def verified(self) -> bool:
        """The run verified its candidates (the voxel_verified … voxel_refined arrays exist)."""
        return self.voxel_verified is not None

    def set_verification(self, **arrays) -> None:
        """Set the seven verification arrays at once (the keys of _VERIFY_DTYPES)."""
        if set(arrays) != set(_VERIFY_DTYPES):
            raise ValueError(f"verification needs exactly {', '.join(_VERIFY_DTYPES)}")
        for k, v in arrays.items():
            setattr(self, k, np.asarray(v, dtype=_VERIFY_DTYPES[k]))

    @property
    def n_cubes(self) -> int:
        """C."""
        return int(self.cube_origins.shape[0])

    @property
    def n_pairs(self) -> int:
        """P, the pair slots stored per cube (the largest N_v the cache can serve)."""
        return int(self.cube_pairs.shape[1])

    @property
    def n_voxels(self) -> int:
        """M."""
        return int(self.voxel_coords.shape[0])

    @property
    def cube_stride(self) -> int:
        """Distance between the origins of neighbouring cubes, s − 2m."""
        return self.cube_size - 2 * self.cube_margin

    def validate(self) -> None:
        """Raise InputError unless all arrays have the shapes ARCHITECTURE.md fixes."""
        problems = _shape_problems(self)
        if problems:
            raise InputError("result cache is inconsistent: " + "; ".join(problems))


def _shape_problems(c: ResultCache) -> list[str]:
    C, P, M = c.n_cubes, c.n_pairs, c.n_voxels
    want = {
        "origin": (3,),
        "grid_shape": (3,),
        "cube_origins": (C, 3),
        "cube_pairs": (C, P, 2),
        "cube_pair_weights": (C, P),
        "voxel_coords": (M, 3),
        "voxel_cube": (M,),
        "voxel_core": (M,),
        "voxel_pair_probs": (M, P),
        "voxel_rays": (M, 2 * P),
        "voxel_colors": (M, 3),
        "cube_done": (C,),
    }
    out = []
    if c.cube_origins.ndim != 2 or c.cube_pairs.ndim != 3 or c.voxel_coords.ndim != 2:
        out.append(
            f"cube_origins, cube_pairs and voxel_coords must be 2-, 3- and 2-D, got "
            f"{c.cube_origins.shape}, {c.cube_pairs.shape}, {c.voxel_coords.shape}"
        )
        return out
    for key, shape in want.items():
        got = getattr(c, key).shape
        if got != shape:
            out.append(f"{key} has shape {got}, expected {shape}")
    present = [k for k in _VERIFY_DTYPES if getattr(c, k) is not None]
    if present and len(present) != len(_VERIFY_DTYPES):
        out.append(f"verification arrays are incomplete (only {', '.join(present)})")
    elif present:
        for key in _VERIFY_DTYPES:
            shape = (M, 3) if key == "voxel_refined" else (M,)
            got = getattr(c, key).shape
            if got != shape:
                out.append(f"{key} has shape {got}, expected {shape}")
    if c.camera_names.ndim != 1:
        out.append(f"camera_names has shape {c.camera_names.shape}, expected (V,)")
    if out:
        return out
    if not c.voxel_size > 0:
        out.append(f"voxel_size must be positive, got {c.voxel_size}")
    if c.cube_size < 1 or c.cube_margin < 0 or c.cube_stride < 1:
        out.append(f"cube_size {c.cube_size} and cube_margin {c.cube_margin} leave no core")
    if M and (c.voxel_cube.min() < 0 or c.voxel_cube.max() >= C):
        out.append(f"voxel_cube refers to cubes outside 0..{C - 1}")
    V = c.camera_names.shape[0]
    if c.cube_pairs.size and (c.cube_pairs.min() < -1 or c.cube_pairs.max() >= V):
        out.append(f"cube_pairs refers to views outside 0..{V - 1}")
    return out


def save_cache(cache: ResultCache, path: str) -> None:
    """Write `cache` to `path` (an .npz archive) atomically: a temporary file, then a rename."""
    cache.validate()
    dtypes = {**_DTYPES, **(_VERIFY_DTYPES if cache.verified else {})}
    arrays = {k: np.asarray(getattr(cache, k), dtype=t) for k, t in dtypes.items()}
    arrays["version"] = np.asarray(CACHE_VERSION, np.int64)
    tmp = path + ".tmp.npz"
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def load_cache(path: str) -> ResultCache:
    """Read a result cache written by save_cache; InputError if it is missing, corrupt,
    of another version or inconsistent."""
    if not os.path.isfile(path):
        raise InputError(f"result cache not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = set(npz.files)
            if "version" not in names:
                raise InputError(f"{path} is not a SurfaceNet result cache (no 'version' key)")
            version = int(np.asarray(npz["version"]).reshape(()))
            if version not in READABLE_VERSIONS:
                raise InputError(
                    f"result cache {path} has format version {version}; this add-on reads versions "
                    f"{', '.join(map(str, READABLE_VERSIONS))}: reconstruct again to rebuild it"
                )
            missing = [k for k in _DTYPES if k not in names]
            if missing:
                raise InputError(f"result cache {path} lacks {', '.join(missing)}")
            raw = {k: npz[k] for k in _DTYPES}
            raw.update({k: npz[k] for k in _VERIFY_DTYPES if k in names})
    except InputError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError, TypeError) as e:
        raise InputError(f"result cache {path} is unreadable or corrupt ({e}): reconstruct again") from None
    for key in _SCALARS:
        if raw[key].size != 1:
            raise InputError(f"result cache {path}: {key} should be a single value, got shape {raw[key].shape}")
    for key, dtype in {**_DTYPES, **_VERIFY_DTYPES}.items():
        if key in _SCALARS or key not in raw:
            continue
        kind_ok = np.issubdtype(raw[key].dtype, np.str_) if dtype is np.str_ else raw[key].dtype.kind in "biuf"
        if not kind_ok:
            raise InputError(f"result cache {path}: {key} has dtype {raw[key].dtype}")
    raw["version"] = CACHE_VERSION  # held as the current format (a version 1 file: unverified)
    cache = ResultCache(**raw)
    problems = _shape_problems(cache)
    if problems:
        raise InputError(f"result cache {path} is inconsistent: " + "; ".join(problems))
    return cache
