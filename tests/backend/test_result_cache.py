"""Result cache: round trip, atomic write, and clear errors for bad files."""
import dataclasses
import os
import sys
import zipfile

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from synthetic_cache import synthetic_cache  # noqa: E402

from surfacenet_addon.errors import InputError  # noqa: E402
from surfacenet_addon.io.result_cache import CACHE_VERSION, ResultCache, load_cache, save_cache  # noqa: E402

KEYS = {
    "version", "voxel_size", "floor", "origin", "grid_shape", "cube_size", "cube_margin", "cube_origins",
    "cube_pairs", "cube_pair_weights", "voxel_coords", "voxel_cube", "voxel_core", "voxel_pair_probs",
    "voxel_rays", "voxel_colors", "camera_names", "cube_done",
}
VERIFY_KEYS = {"voxel_verified", "voxel_views", "voxel_frames", "voxel_ncc", "voxel_textured", "voxel_moved", "voxel_refined"}


def test_fields_are_exactly_the_architecture_keys():
    assert {f.name for f in dataclasses.fields(ResultCache)} == KEYS | VERIFY_KEYS
    with open(os.path.join(os.path.dirname(__file__), "..", "..", "docs", "ARCHITECTURE.md")) as f:
        doc = f.read()
    assert all(f"`{k}`" in doc for k in KEYS | VERIFY_KEYS)


def test_a_version_1_file_loads_unverified_and_incomplete_verification_is_refused(tmp_path):
    cache = synthetic_cache(0, cubes=(2, 1, 1), s=6, m=1, P=3)
    path = str(tmp_path / "old.npz")
    arrays = {f.name: getattr(cache, f.name) for f in dataclasses.fields(cache) if f.name in KEYS}
    np.savez(path, **{**arrays, "version": np.int64(1)})
    back = load_cache(path)
    assert not back.verified and back.version == CACHE_VERSION and back.n_voxels == cache.n_voxels
    cache.voxel_views = np.zeros(cache.n_voxels, np.uint8)  # one of six
    with pytest.raises(InputError, match="incomplete"):
        cache.validate()


def test_round_trip(tmp_path):
    cache = synthetic_cache(0, cubes=(2, 1, 1), s=6, m=1, P=3)
    path = str(tmp_path / "result.npz")
    save_cache(cache, path)
    assert os.listdir(tmp_path) == ["result.npz"]  # no temporary file left behind
    with np.load(path, allow_pickle=False) as npz:
        assert set(npz.files) == KEYS
        assert npz["voxel_pair_probs"].dtype == np.float16
        assert npz["cube_pairs"].dtype == np.int16
        assert npz["voxel_rays"].dtype == np.int32
        assert npz["voxel_core"].dtype == bool
        assert npz["camera_names"].dtype.kind == "U"
    back = load_cache(path)
    assert back.version == CACHE_VERSION
    for f in dataclasses.fields(ResultCache):
        a, b = getattr(cache, f.name), getattr(back, f.name)
        if a is None:
            assert b is None, f.name
        elif isinstance(a, np.ndarray):
            assert a.dtype == b.dtype, f.name
            np.testing.assert_array_equal(a, b, err_msg=f.name)
        else:
            assert a == b, f.name
    assert list(back.camera_names) == [f"view{v:02d}" for v in range(6)]
    assert back.n_pairs == 3 and back.cube_stride == 4


def test_save_overwrites_atomically(tmp_path):
    path = str(tmp_path / "result.npz")
    save_cache(synthetic_cache(0, cubes=(1, 1, 1), s=6, m=1), path)
    small = synthetic_cache(1, cubes=(2, 1, 1), s=6, m=1)
    save_cache(small, path)
    assert load_cache(path).n_voxels == small.n_voxels


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_cache(str(tmp_path / "nope.npz"))


def test_corrupt_and_truncated_files(tmp_path):
    bad = tmp_path / "garbage.npz"
    bad.write_bytes(b"this is not a zip archive at all")
    with pytest.raises(InputError, match="corrupt"):
        load_cache(str(bad))
    good = str(tmp_path / "good.npz")
    save_cache(synthetic_cache(0, cubes=(1, 1, 1), s=6, m=1), good)
    data = open(good, "rb").read()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError):
        load_cache(str(cut))


def _rewrite(path, out, **changes):
    with np.load(path, allow_pickle=False) as npz:
        d = {k: npz[k] for k in npz.files}
    for k, v in changes.items():
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    np.savez(out, **d)
    return out


def test_wrong_version_missing_key_and_bad_shapes(tmp_path):
    good = str(tmp_path / "good.npz")
    save_cache(synthetic_cache(0, cubes=(2, 1, 1), s=6, m=1, P=3), good)
    with pytest.raises(InputError, match="version 3"):
        load_cache(_rewrite(good, str(tmp_path / "v3.npz"), version=np.array(3)))
    with pytest.raises(InputError, match="voxel_rays"):
        load_cache(_rewrite(good, str(tmp_path / "nokey.npz"), voxel_rays=None))
    with pytest.raises(InputError, match="not a SurfaceNet result cache"):
        load_cache(_rewrite(good, str(tmp_path / "nover.npz"), version=None))
    with np.load(good) as npz:
        probs = npz["voxel_pair_probs"]
    with pytest.raises(InputError, match="voxel_pair_probs"):
        load_cache(_rewrite(good, str(tmp_path / "shape.npz"), voxel_pair_probs=probs[:, :2]))
    with pytest.raises(InputError, match="voxel_cube"):
        load_cache(_rewrite(good, str(tmp_path / "cube.npz"), voxel_cube=np.full(len(probs), 99, np.int32)))


def test_pickled_content_is_refused(tmp_path):
    good = str(tmp_path / "good.npz")
    save_cache(synthetic_cache(0, cubes=(1, 1, 1), s=6, m=1), good)
    with np.load(good) as npz:
        d = {k: npz[k] for k in npz.files}
    d["camera_names"] = np.array([{"evil": 1}], dtype=object)
    path = str(tmp_path / "pickle.npz")
    np.savez(path, **d)
    with pytest.raises(InputError):
        load_cache(path)
    assert zipfile.is_zipfile(path)


def test_validate_catches_inconsistent_arrays(tmp_path):
    cache = synthetic_cache(0, cubes=(1, 1, 1), s=6, m=1, P=3)
    cache.voxel_rays = cache.voxel_rays[:, :4]
    with pytest.raises(InputError, match="voxel_rays"):
        save_cache(cache, str(tmp_path / "x.npz"))
    assert not os.listdir(tmp_path)
