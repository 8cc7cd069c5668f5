"""Same scans, binary configuration: our free/occupied decisions against OctoMap 1.10's
``insertPointCloud`` on the voxels both maps know (the design brief's target is >= 99 %)."""

import numpy as np
import pytest
from conftest import intrinsics, pose, render, rot_y

from services.semantics.mapper import octree_keys as K
from services.semantics.mapper.config import OctreeConfig
from services.semantics.mapper.octree import SemanticOctree
from services.semantics.mapper.rays import Scan

octomap = pytest.importorskip("octomap")
from bench.octree import octomap_leaves  # noqa: E402  (the bench's expansion of pruned leaves, checked here too)

W, H = 160, 120
MAX_RANGE = 0.6


def cloud(depth: np.ndarray, T: np.ndarray) -> np.ndarray:
    fx, fy, cx, cy = intrinsics(W, H)
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    pts = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], 1)
    return pts @ T[:3, :3].T + T[:3, 3]


@pytest.mark.parametrize("res, n", [(0.004, 3), (0.003, 5)])
def test_free_and_occupied_decisions_agree_with_octomap(res, n):
    ours = SemanticOctree(OctreeConfig.binary(resolution=res, max_range=MAX_RANGE, min_range=0.0))
    ref = octomap.OcTree(res)  # OctoMap's defaults: hit 0.7, miss 0.4, clamping 0.1192 / 0.971
    fx, fy, cx, cy = intrinsics(W, H)
    for i in range(n):
        T = pose(rot_y(0.05 * i), (0.01 * i, 0.004 * i, -0.003 * i))
        depth, _ = render(W, H, T, wall_z=0.3)
        ref.insertPointCloud(cloud(depth, T), T[:3, 3].copy(), MAX_RANGE)
        ours.insert_scan(Scan(depth, fx, fy, cx, cy, T), changes=False)
    oi, ov = octomap_leaves(ref, res)
    mi, mv = ours.voxels()
    both, io, im = np.intersect1d(K.pack_voxels(oi), K.pack_voxels(mi), return_indices=True)
    assert len(both) > 0.8 * min(len(oi), len(mi))  # they know mostly the same voxels
    occ_ref = ov[io] >= 0  # OctoMap's isNodeOccupied: log-odds >= threshold 0
    occ_ours = mv[im, 0] >= 0
    agree = (occ_ref == occ_ours).mean()
    assert agree >= 0.99, f"agreement {agree:.4f} on {len(both)} voxels"
    # and on the surfaces, not only in the bulk of free space
    assert occ_ref.sum() > 1000
    assert (occ_ours[occ_ref]).mean() >= 0.95
