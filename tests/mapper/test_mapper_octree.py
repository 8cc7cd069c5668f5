"""The tree on analytic scenes: hits, pass-throughs, one observation per voxel per scan, pruning,
coarser levels, the memory bound, and the hierarchical pass-through test against brute force."""

import numpy as np
import pytest
from conftest import frustum_frame, intrinsics, pose, render, rot_y

from services.semantics.mapper import octree_keys as K
from services.semantics.mapper import rays
from services.semantics.mapper.config import OctreeConfig
from services.semantics.mapper.logodds import FREE, NONE, decide
from services.semantics.mapper.octree import SemanticOctree
from services.semantics.mapper.rays import Scan, ScanError, compute_update

W, H = 96, 64


def _scan(T, **kw):
    depth, lab = render(W, H, T, **kw)
    fx, fy, cx, cy = intrinsics(W, H)
    return Scan(depth, fx, fy, cx, cy, T, lab)


def test_wall_is_hit_and_the_space_before_it_is_free():
    cfg = OctreeConfig(resolution=0.005)
    tree = SemanticOctree(cfg)
    T = pose()
    tree.insert_scan(_scan(T, stem=False, leaf=False, wall_z=0.3))
    # along the optical axis: free up to the wall, then nothing behind it
    z = np.arange(0.05, 0.29, 0.005)
    val, known = tree.query(np.stack([np.full_like(z, 0.0025), np.full_like(z, 0.0025), z], 1))
    assert known.all() and (decide(val) == 0).all()
    val, known = tree.query(np.array([[0.0025, 0.0025, 0.35]]))
    assert not known.any()
    # the wall's voxels were never observed with a class (unlabelled pixels, -1): not occupied,
    # and not freed by the same scan either (their endpoints)
    val, known = tree.query(np.array([[0.0025, 0.0025, 0.3025]]))
    assert not known.any()


def test_labelled_endpoints_become_their_class():
    tree = SemanticOctree(OctreeConfig(resolution=0.004))
    tree.insert_scan(_scan(pose()))
    pts, cls = tree.occupied()
    assert len(pts) > 50
    stem = cls == 1
    # stem voxels lie on the cylinder (radius 8 mm about x=0.01, z=0.12), within a voxel
    r = np.hypot(pts[stem, 0] - 0.01, pts[stem, 2] - 0.12)
    assert np.abs(r - 0.008).max() < 0.004 * 0.9
    assert (cls == 2).sum() > 20  # the leaf plate


def test_occupied_voxels_are_not_freed_by_their_own_scan():
    """A surface seen at a grazing angle: rays next to an endpoint pass through its voxel, but
    within one scan the hit wins (OctoMap's insertPointCloud does the same)."""
    cfg = OctreeConfig(resolution=0.004)
    depth, _ = render(W, H, pose(rot_y(1.2)), stem=False, leaf=False, wall_z=0.2)
    fx, fy, cx, cy = intrinsics(W, H)
    up = compute_update(Scan(depth, fx, fy, cx, cy, pose(rot_y(1.2))), cfg)  # every endpoint a hit
    hits = up.obs >= 0
    assert hits.any()
    tree = SemanticOctree(cfg)
    tree.integrate(up)
    b, l = np.nonzero(hits)
    val, known = tree.lookup(K.join(up.blocks[b], l))
    assert known.all() and (decide(val) > 0).all()


def test_max_range_clears_but_does_not_hit():
    cfg = OctreeConfig(resolution=0.005, max_range=0.2)
    tree = SemanticOctree(cfg)
    depth, _ = render(W, H, pose(), stem=False, leaf=False, wall_z=0.3)
    fx, fy, cx, cy = intrinsics(W, H)
    tree.insert_scan(Scan(depth, fx, fy, cx, cy, pose(), np.zeros_like(depth, np.int8)))
    assert len(tree.occupied()[0]) == 0
    val, known = tree.query(np.array([[0.0025, 0.0025, 0.15], [0.0025, 0.0025, 0.25]]))
    assert known.tolist() == [True, False] and decide(val[:1])[0] == 0


@pytest.mark.parametrize("res, angle", [(0.005, 0.3), (0.006, -0.8), (0.008, 2.0)])
def test_hierarchy_equals_the_per_voxel_test(res, angle):
    """Out/full culling of blocks and octants never changes the per-voxel answer."""
    fr, keys, state, base = frustum_frame(res, angle, W, H)
    brute = np.full((len(keys), 512), NONE, np.int8)
    rays._refine(fr, brute, np.arange(len(keys)), base, leaf_edge=8)  # every voxel tested
    fast = np.full_like(brute, NONE)
    rows = np.arange(len(keys))
    fast[rows[state == rays._FULL]] = FREE
    m = state == rays._MIXED
    rays._refine(fr, fast, rows[m], base[m], leaf_edge=2)
    assert (brute == FREE).sum() > 1000
    assert np.array_equal(brute, fast)


def test_depth_stacks_are_the_window_max_and_min():
    """Each level of the stacks is the largest / smallest depth within its window radius (clipped
    to the image), as a plain filter over the whole window gives it."""
    from scipy.ndimage import maximum_filter, minimum_filter

    rng = np.random.default_rng(3)
    d = (rng.random((70, 300)) * 0.5).astype(np.float32)
    d[rng.random(d.shape) < 0.6] = 0  # invalid pixels count as depth 0
    mx, mn = rays.depth_stacks(d)
    for i, r in enumerate(rays.RADII):
        assert np.array_equal(mx[i], maximum_filter(d, size=2 * r + 1, mode="nearest")), r
        assert np.array_equal(mn[i], minimum_filter(d, size=2 * r + 1, mode="nearest")), r


def test_pruning_keeps_the_state_and_saves_memory():
    # the robot stands still between bursts: the same view several times clamps free space
    # (pixels denser than voxels, so that whole blocks get known)
    fx, fy, cx, cy = intrinsics(2 * W, 2 * H)
    views = [pose(rot_y(0.05 * k), (0.003 * k, 0, 0)) for k in range(2)]
    frames = []
    for T in views:
        depth, lab = render(2 * W, 2 * H, T, wall_z=0.3)
        frames += [Scan(depth, fx, fy, cx, cy, T, lab)] * 6
    a = SemanticOctree(OctreeConfig(resolution=0.005, prune=True))
    b = SemanticOctree(OctreeConfig(resolution=0.005, prune=False))
    for s in frames:
        a.insert_scan(s)
        b.insert_scan(s)
    ia, va = a.voxels()
    ib, vb = b.voxels()
    assert np.array_equal(ia, ib) and np.array_equal(va, vb)
    sa, sb = a.stats(), b.stats()
    assert sa.pruned_blocks > 0 and sb.pruned_blocks == 0
    assert sa.known_voxels == sb.known_voxels
    share = sa.pruned_blocks / sa.blocks
    assert share > 0.15
    assert sa.memory_bytes < (1 - 0.8 * share) * sb.memory_bytes


def test_settled_blocks_are_skipped_without_changing_the_result():
    """Clamped-free pruned blocks are not tested again: same map as testing everything."""
    frames = [_scan(pose(rot_y(0.02 * (i // 4)))) for i in range(8)]
    a = SemanticOctree(OctreeConfig(resolution=0.006))
    b = SemanticOctree(OctreeConfig(resolution=0.006))
    for s in frames:
        a.insert_scan(s)
        b.integrate(compute_update(s, b.cfg))  # no skip hook
    assert a.settled(a._keys).any()
    for x, y in zip(a.voxels(), b.voxels()):
        assert np.array_equal(x, y)


def test_coarser_levels_are_the_max_of_their_children():
    tree = SemanticOctree(OctreeConfig(resolution=0.005))
    for i in range(2):
        tree.insert_scan(_scan(pose(rot_y(0.1 * i)), wall_z=0.3))
    idx, val = tree.voxels()
    for level in (1, 2, 3, 4):
        cidx, cval = tree.level_map(level)
        # brute force: group leaves by their ancestor key
        anc = K.pack_voxels(idx.astype(np.int64) >> level)
        order = np.argsort(anc, kind="stable")
        u, start = np.unique(anc[order], return_index=True)
        want = np.maximum.reduceat(val[order], start, axis=0)
        assert np.array_equal(K.pack_voxels(cidx), u)
        assert np.array_equal(cval, want)
    # an occupied leaf stays occupied seen from above
    occ_pts, _ = tree.occupied(0)
    v3, k3 = tree.query(occ_pts, level=3)
    assert k3.all() and (decide(v3) > 0).all()


def test_memory_bound_evicts_least_recently_changed_blocks():
    cfg = OctreeConfig(resolution=0.005, max_blocks=150)
    tree = SemanticOctree(cfg)
    removed = 0
    for i in range(4):
        ch = tree.insert_scan(_scan(pose(None, (0.05 * i, 0, 0))))
        removed += len(ch.removed)
        assert len(tree._keys) <= 150
    assert removed > 0
    # what was reported removed is gone
    val, known = tree.lookup(ch.removed) if len(ch.removed) else (None, np.zeros(0, bool))
    assert not known.any()


def test_bad_scans_raise_one_error_type():
    fx, fy, cx, cy = intrinsics(W, H)
    with pytest.raises(ScanError):
        Scan(np.zeros((H, W)), fx, fy, cx, cy, np.eye(3))
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(ScanError):
        Scan(np.zeros((H, W)), fx, fy, cx, cy, T)
    with pytest.raises(ScanError):
        Scan(np.zeros((H, W)), fx, fy, cx, cy, np.eye(4), np.zeros((H, W + 1)))
    depth, _ = render(W, H, pose())
    with pytest.raises(ScanError):
        compute_update(Scan(depth, fx, fy, cx, cy, np.eye(4), np.full((H, W), 5, np.int8)), OctreeConfig())
    # an empty depth image is no error: nothing changes
    tree = SemanticOctree()
    assert len(tree.insert_scan(Scan(np.zeros((H, W)), fx, fy, cx, cy, np.eye(4)))) == 0
