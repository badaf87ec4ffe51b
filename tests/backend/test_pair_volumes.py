"""The visibility pass's store of first-run pair outputs (pair_volumes.py)."""
import numpy as np
import torch

from surfacenet_addon.pair_volumes import PairVolumes


def volumes_of(values, s=4):
    return torch.stack([torch.full((s, s, s), v) for v in values])


def test_kept_pairs_answer_only_after_freeze_and_only_for_the_same_cube_and_pair():
    vols = PairVolumes()
    origin = np.array([0, 32, 64])
    vols.offer(origin, np.array([[0, 1], [2, 3]]), volumes_of([0.25, 0.5]))
    assert len(vols) == 2 and vols.nbytes == 2 * 4**3 * 2
    assert vols.known(origin, np.array([[0, 1]])) == {}  # still recording
    vols.freeze()
    got = vols.known(origin, np.array([[5, 6], [2, 3], [1, 0], [0, 1]]))
    assert sorted(got) == [1, 3]  # (1, 0) is another pair: the network's inputs are ordered
    assert got[1].dtype == torch.float16 and float(got[1][0, 0, 0]) == 0.5 and float(got[3].max()) == 0.25
    assert vols.known(np.array([0, 32, 40]), np.array([[0, 1]])) == {}  # another cube
    assert vols.hits == 2
    vols.offer(origin, np.array([[7, 8]]), volumes_of([0.9]))  # frozen: nothing more is kept
    assert len(vols) == 2
    vols.release()
    assert len(vols) == 0 and vols.nbytes == 0


def test_empty_slots_are_not_kept_and_the_limit_stops_recording():
    vols = PairVolumes(limit=3 * 4**3 * 2)
    vols.offer(np.zeros(3), np.array([[0, 1], [-1, -1], [1, 2]]), volumes_of([0.1, 0.0, 0.2]))
    assert len(vols) == 2 and not vols.full
    vols.offer(np.ones(3), np.array([[0, 1], [1, 2]]), volumes_of([0.3, 0.4]))
    assert len(vols) == 3 and vols.full and vols.nbytes <= vols.limit
