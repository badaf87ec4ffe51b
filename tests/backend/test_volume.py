import numpy as np
import pytest

from surfacenet_addon.errors import InputError
from surfacenet_addon.geometry.volume import core_mask, cube_margin, make_grid, scaled_box, tile_cubes


def test_grid_convention():
    g = make_grid([0, 0, 0, 1.0, 0.5, 0.25], 0.1)
    assert g.shape.tolist() == [10, 5, 3]  # 0.25 / 0.1 rounds up
    np.testing.assert_allclose(g.origin, [0.05, 0.05, 0.05])
    np.testing.assert_allclose(g.centers([[9, 4, 2]]), [[0.95, 0.45, 0.25]])


@pytest.mark.parametrize("s,m", [(32, 3), (64, 6), (16, 2)])
def test_cores_tile_the_grid_exactly_once(s, m):
    assert cube_margin(s) == m
    g = make_grid([0, 0, 0, 7.3, 2.1, 3.0], 0.1)
    origins = tile_cubes(g, s)
    count = np.zeros(g.shape, np.int32)
    for o in origins:
        mask = core_mask(o, s, g.shape)
        idx = np.argwhere(mask) + o
        count[tuple(idx.T)] += 1
    assert np.all(count == 1)


@pytest.mark.parametrize("bbox,msg", [
    ([0, 0, 0, 1, 0, 1], "empty or inverted along y"),
    ([0, 0, 1, 1, 1, 0], "empty or inverted along z"),
    ([0, 0, 0, np.nan, 1, 1], "non-finite"),
])
def test_bad_boxes(bbox, msg):
    with pytest.raises(InputError, match=msg):
        make_grid(bbox, 0.1)


def test_bad_voxel_size_and_huge_grid():
    with pytest.raises(InputError, match="voxel size"):
        make_grid([0, 0, 0, 1, 1, 1], 0)
    with pytest.raises(InputError, match="larger voxel size"):
        make_grid([0, 0, 0, 10, 10, 10], 1e-3)


def test_scaled_box_keeps_the_centre_and_scales_the_sides():
    b = scaled_box([0.0, -1.0, 2.0, 1.0, 1.0, 3.0], 3)
    np.testing.assert_allclose(b, [-1.0, -3.0, 1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(scaled_box(b, 1 / 3), [0.0, -1.0, 2.0, 1.0, 1.0, 3.0])
