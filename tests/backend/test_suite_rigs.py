"""The validation suite's camera rigs (benchmarks.evaluation.suite_rigs): the paths users
shoot, checked without Blender."""
import numpy as np

from benchmarks.evaluation import suite_rigs as RIGS


def _azimuth_span(d):
    az = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return np.degrees(az.max() - az.min())


def test_handheld_path_walks_round_with_uneven_steps_height_and_distance():
    rng = np.random.default_rng(0)
    d = RIGS.handheld_directions(40, rng)
    assert d.shape == (40, 3)
    r = np.linalg.norm(d, axis=1)
    assert 0.87 <= r.min() and r.max() <= 1.13 and r.std() > 0.02          # not a perfect circle
    el = np.degrees(np.arcsin(d[:, 2] / r))
    assert 3 < el.min() and el.max() < 57 and el.std() > 3                  # the height wanders
    assert 210 <= _azimuth_span(d) <= 335                                  # a walk round, not a full ring
    steps = np.diff(np.unwrap(np.arctan2(d[:, 1], d[:, 0])))
    assert (steps > 0).all() and steps.max() > 2 * steps.min()              # onwards, unevenly


def test_rings_arcs_and_hemisphere_are_unit_and_where_asked():
    rng = np.random.default_rng(1)
    ring = RIGS.ring_directions(30, [10.0, 40.0], rng)
    assert np.allclose(np.linalg.norm(ring, axis=1), 1)
    assert sorted(set(np.round(np.degrees(np.arcsin(ring[:, 2])), 6))) == [10.0, 40.0]
    arc = RIGS.arc_directions(20, [5.0, 30.0], 90.0, -90.0)
    assert (arc[:, 1] < 0).all() and _azimuth_span(arc) <= 90.0 + 1e-9       # the front only
    hemi = RIGS.hemisphere_directions(25, rng)
    el = np.degrees(np.arcsin(hemi[:, 2]))
    assert 10 <= el.min() and el.max() <= 75


def test_views_from_inside_a_room_stand_in_it_and_look_at_its_corner():
    rng = np.random.default_rng(2)
    pos, targets = RIGS.corner_arc_positions(33, rng)
    assert pos.shape == targets.shape == (33, 3)
    assert (pos[:, :2] > 0.3).all() and (pos[:, 2] > 0.9).all() and (pos[:, 2] < 2.0).all()  # in the room, eye height
    assert 2.2 < np.median(np.linalg.norm(pos[:, :2], axis=1)) < 3.5
    assert (np.einsum("ij,ij->i", targets - pos, -pos) > 0).all()          # every view faces the corner
    assert len({tuple(t) for t in np.round(targets, 6)}) == 33             # each aimed elsewhere
