"""The voxel hash grid: exact lookups and kNN equal to brute force within one voxel."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from services.slam.pin.voxel_index import VoxelIndex, pack, voxel_coords  # noqa: E402


def test_lookup_matches_a_python_dict_including_negative_coordinates():
    g = torch.Generator().manual_seed(1)
    pts = (torch.rand((5000, 3), generator=g) - 0.5) * 0.4
    index = VoxelIndex(pts, 0.004)
    table = {tuple(c): i for i, c in enumerate(voxel_coords(index.points, 0.004).tolist())}
    assert len(table) == len(index)  # one point per voxel
    q = (torch.rand((3000, 3), generator=g) - 0.5) * 0.4
    qc = voxel_coords(q, 0.004)
    got = index.lookup(pack(qc)).tolist()
    want = [table.get(tuple(c), -1) for c in qc.tolist()]
    assert got == want
    assert 0 < sum(w >= 0 for w in want) < len(want)  # both hits and misses were exercised


def test_priority_keeps_the_newest_point_of_a_voxel():
    pts = torch.tensor([[0.0011, 0.001, 0.001], [0.0012, 0.002, 0.003], [0.02, 0.0, 0.0]])
    index = VoxelIndex(pts, 0.004, priority=torch.tensor([1.0, 5.0, 0.0]))
    assert len(index) == 2
    slot = index.lookup(pack(voxel_coords(pts[:1], 0.004)))
    assert int(index.ids[slot]) == 1


def test_knn_equals_brute_force_within_one_voxel():
    v = 0.004
    g = torch.Generator().manual_seed(2)
    raw = torch.rand((4000, 3), generator=g) * torch.tensor([0.1, 0.1, 0.01])
    index = VoxelIndex(raw, v)
    q = index.points[torch.randint(0, len(index), (500,), generator=g)] + \
        (torch.rand((500, 3), generator=g) - 0.5) * v
    slots, dist = index.knn(q, 6)
    d_all = ((q[:, None, :] - index.points[None]) ** 2).sum(-1).sqrt()
    for i in range(len(q)):
        within = torch.nonzero(d_all[i] <= v).squeeze(1)  # all of these must be found
        found = set(slots[i][slots[i] >= 0].tolist())
        nearest = set(torch.argsort(d_all[i])[: min(6, len(within))].tolist())
        assert nearest & set(within.tolist()) <= found
    assert torch.all(dist[:, :-1] <= dist[:, 1:])  # nearest first
    ok = slots >= 0
    np.testing.assert_allclose(dist[ok].numpy(), d_all.gather(1, slots.clamp(min=0))[ok].numpy(), atol=2e-5)


def test_empty_index_finds_nothing():
    index = VoxelIndex(torch.zeros((0, 3)), 0.004)
    slots, dist = index.knn(torch.zeros((3, 3)), 6)
    assert (slots == -1).all() and torch.isinf(dist).all()
