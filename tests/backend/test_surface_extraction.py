"""Surface extraction: a hand-built cache with known points, and the Extractor's reuse."""
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from synthetic_cache import synthetic_cache  # noqa: E402

from surfacenet_addon.errors import InputError  # noqa: E402
from surfacenet_addon.extraction.fusion import fuse  # noqa: E402
from surfacenet_addon.job import Params  # noqa: E402
from surfacenet_addon.io.result_cache import ResultCache  # noqa: E402
from surfacenet_addon.extraction.surface_extraction import Extractor, extract_surface  # noqa: E402
from surfacenet_addon.extraction.ray_pooling import threshold_and_pool  # noqa: E402


def hand_cache():
    """One cube (s = 4, m = 1: core is local 1..2), one real pair (views 0, 1), a padded slot.

    row coords   core  p     view-0 px  view-1 px   votes
    0   (1,1,1)  yes   0.9   10         20          view 0 (beats row 1); loses px 20 to row 3
    1   (1,1,2)  yes   0.8   10         21          view 1 only
    2   (2,2,2)  yes   0.75  12         22          both (beats row 4 on px 12)
    3   (0,1,1)  no    0.95  13         20          both, but not a core voxel
    4   (2,1,1)  yes   0.6   12         23          view 1 only
    5   (2,2,1)  yes   0.3   14         24          both, but p is low
    """
    p = np.array([0.9, 0.8, 0.75, 0.95, 0.6, 0.3])
    probs = np.stack([p, np.full(6, 0.01)], 1)  # slot 1 is padding: its value must not count
    rays = np.array([[10, 20], [10, 21], [12, 22], [13, 20], [12, 23], [14, 24]])
    rays = np.concatenate([rays, np.full((6, 2), -1)], 1)
    return ResultCache(
        voxel_size=0.5,
        floor=0.3,
        origin=np.array([10.0, 20.0, 30.0]),
        grid_shape=np.array([4, 4, 4]),
        cube_size=4,
        cube_margin=1,
        cube_origins=np.zeros((1, 3)),
        cube_pairs=np.array([[[0, 1], [-1, -1]]]),
        cube_pair_weights=np.array([[0.7, 0.0]]),
        voxel_coords=np.array([[1, 1, 1], [1, 1, 2], [2, 2, 2], [0, 1, 1], [2, 1, 1], [2, 2, 1]]),
        voxel_cube=np.zeros(6),
        voxel_core=np.array([1, 1, 1, 0, 1, 1], bool),
        voxel_pair_probs=probs,
        voxel_rays=rays,
        voxel_colors=np.arange(18).reshape(6, 3),
        camera_names=np.array(["a", "b"]),
    )


@pytest.mark.parametrize(
    "tau,gamma,rows",
    [
        (0.5, 0.0, [0, 1, 2, 4]),
        (0.5, 0.5, [0, 1, 2, 4]),
        (0.5, 1.0, [2]),
        (0.7, 0.5, [0, 1, 2]),
        (0.85, 0.5, [0]),
        (0.85, 1.0, []),
        (0.2, 1.0, [2, 5]),
    ],
)
def test_hand_built_cache(tau, gamma, rows):
    cache = hand_cache()
    for nv in (1, 2):
        s = extract_surface(cache, Params(tau=tau, gamma=gamma, nv=nv, subvoxel=False))
        assert s.rows.tolist() == rows
        want = np.array([10.0, 20.0, 30.0]) + 0.5 * cache.voxel_coords[rows]
        np.testing.assert_allclose(s.points.reshape(-1, 3), want.reshape(-1, 3))
        assert s.points.dtype == np.float64 and s.colors.dtype == np.uint8
        np.testing.assert_array_equal(s.colors, cache.voxel_colors[rows])
        np.testing.assert_allclose(s.probs, cache.voxel_pair_probs[rows, 0].astype(np.float32))
        assert s.thresholds is None and s.energies is None


def test_adaptive_on_one_cube_keeps_start_threshold():
    s = extract_surface(hand_cache(), Params(gamma=0.5, beta=6.0, nv=1))
    assert s.thresholds.tolist() == [0.5]
    assert s.rows.tolist() == [0, 1, 2, 4]
    assert s.energies.shape == (9,)


def test_parameter_errors():
    cache = hand_cache()
    with pytest.raises(InputError, match="N_v = 3"):
        extract_surface(cache, Params(nv=3))
    with pytest.raises(InputError):
        extract_surface(cache, Params(tau=1.5))
    with pytest.raises(InputError):
        extract_surface(cache, Params(gamma=-0.1))


def test_extractor_reuse_gives_fresh_results():
    cache = synthetic_cache(7, cubes=(3, 2, 2), s=8, m=1, P=4, V=6, keep=0.8, ties=16)
    ex = Extractor(cache)
    sequence = [
        Params(tau=0.6, gamma=0.8, nv=4),
        Params(tau=0.7, gamma=0.8, nv=4),
        Params(tau=0.7, gamma=0.5, nv=4),
        Params(tau=0.7, gamma=0.5, nv=2),
        Params(tau=0.7, gamma=0.0, nv=3),
        Params(tau=0.7, gamma=0.5, nv=4, beta=6.0),
        Params(tau=0.7, gamma=0.5, nv=4, beta=0.0),
        Params(tau=0.7, gamma=0.8, nv=4, beta=0.0),
        Params(tau=0.7, gamma=0.8, nv=2, beta=6.0, adaptive_iterations=3),
        Params(tau=0.6, gamma=0.8, nv=4),
        Params(tau=0.7, gamma=0.5, nv=4, beta=6.0),
    ]
    for prm in sequence:
        a, b = ex.extract(prm), extract_surface(cache, prm)
        np.testing.assert_array_equal(a.rows, b.rows)
        np.testing.assert_array_equal(a.points, b.points)
        if prm.beta is None:
            assert a.thresholds is None
        else:
            np.testing.assert_array_equal(a.thresholds, b.thresholds)
            np.testing.assert_array_equal(a.energies, b.energies)
    assert len(ex._states) <= Extractor.KEEP_NV


@pytest.mark.parametrize("seed", [0, 1])
def test_extraction_matches_the_stages(seed):
    cache = synthetic_cache(seed, cubes=(3, 2, 1), s=8, m=1, P=3, V=5, keep=0.9)
    pairs = cache.cube_pairs.copy()
    pairs[~(cache.cube_pair_weights > 0)] = -1
    for nv, gamma in ((3, 0.5), (2, 0.8), (1, 0.0)):
        p = fuse(cache.voxel_pair_probs, cache.cube_pair_weights, nv, voxel_cube=cache.voxel_cube)
        s = extract_surface(cache, Params(tau=0.6, gamma=gamma, nv=nv))
        want = threshold_and_pool(p, cache.voxel_cube, cache.voxel_rays, pairs, nv, 0.6, gamma) & cache.voxel_core
        np.testing.assert_array_equal(s.rows, np.flatnonzero(want))
        sa = extract_surface(cache, Params(gamma=gamma, nv=nv, beta=6.0))
        want = threshold_and_pool(p, cache.voxel_cube, cache.voxel_rays, pairs, nv, sa.thresholds, gamma) & cache.voxel_core
        np.testing.assert_array_equal(sa.rows, np.flatnonzero(want))
        # every grid voxel at most once, only core rows
        assert len(np.unique(s.points, axis=0)) == len(s)
        assert cache.voxel_core[sa.rows].all()


def test_adaptive_beta_trades_points_and_energy_falls():
    cache = synthetic_cache(3, cubes=(3, 3, 2), s=8, m=1, P=3, V=5, keep=0.9, noise=0.25)
    ex = Extractor(cache)
    counts = {}
    for beta in (0.0, 6.0, 40.0):
        s = ex.extract(Params(gamma=0.5, nv=3, beta=beta))
        counts[beta] = len(s)
        assert (np.diff(s.energies) <= 1e-9).all()
        assert np.isin(np.round(s.thresholds, 9), [0.5, 0.6, 0.7, 0.8, 0.9]).all()
    assert counts[40.0] > counts[0.0]
    assert counts[6.0] >= counts[0.0]


def test_empty_cache():
    c = hand_cache()
    empty = ResultCache(
        voxel_size=c.voxel_size, floor=c.floor, origin=c.origin, grid_shape=c.grid_shape, cube_size=4,
        cube_margin=1, cube_origins=c.cube_origins, cube_pairs=c.cube_pairs, cube_pair_weights=c.cube_pair_weights,
        voxel_coords=np.zeros((0, 3)), voxel_cube=np.zeros(0), voxel_core=np.zeros(0, bool),
        voxel_pair_probs=np.zeros((0, 2)), voxel_rays=np.zeros((0, 4)), voxel_colors=np.zeros((0, 3)),
        camera_names=c.camera_names,
    )
    for prm in (Params(nv=1), Params(nv=2, beta=6.0)):
        s = extract_surface(empty, prm)
        assert s.points.shape == (0, 3) and s.colors.shape == (0, 3)



def test_post_processing_imports_only_numpy():
    # Blender's Python imports these for live slider updates: no scipy, torch, cv2 or bpy.
    import subprocess

    code = (
        "import sys\n"
        "import surfacenet_addon.extraction.surface_extraction, surfacenet_addon.io.ply, surfacenet_addon.io.result_cache\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('scipy', 'torch', 'cv2', 'bpy')))\n"
    )
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, check=True)
    assert out.stdout.strip() == "[]"
