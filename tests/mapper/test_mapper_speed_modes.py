"""The compiled pass-through test, the coarse free-space mode and float16 storage: what each one
keeps of the exact numpy tree (bit-identical free space; the occupied voxels; the decisions)."""

import numpy as np
import pytest
from conftest import frustum_frame, intrinsics, pose, render, rot_y

from services.semantics.mapper import octree_keys as K
from services.semantics.mapper import rays, compiled
from services.semantics.mapper.config import OctreeConfig
from services.semantics.mapper.logodds import FREE, NONE, decide
from services.semantics.mapper.octree import SemanticOctree
from services.semantics.mapper.rays import Scan

W, H = 96, 64


def _free(fr, keys, state, base, fn) -> np.ndarray:
    rows = np.arange(len(keys))
    obs = np.full((len(keys), 512), NONE, np.int8)
    obs[rows[state == rays._FULL]] = FREE
    m = state == rays._MIXED
    fn(obs, rows[m], base[m])
    return obs


@pytest.mark.parametrize("res, angle, w, h", [(0.005, 0.3, W, H), (0.006, -0.8, W, H), (0.003, 1.0, W, H),
                                              (0.003, 0.4, 424, 240)])
def test_every_voxel_of_the_mixed_blocks_gives_the_hierarchy_s_answer(res, angle, w, h):
    """One test per voxel of each mixed block (compiled, or numpy) frees exactly the voxels the
    octant hierarchy frees: the same floats, the same comparisons."""
    fr, keys, state, base = frustum_frame(res, angle, w, h)
    want = _free(fr, keys, state, base, lambda o, r, b: rays._refine(fr, o, r, b, rays.LEAF_EDGE))
    assert (want == FREE).sum() > 1000
    numpy_ = _free(fr, keys, state, base, lambda o, r, b: rays._mixed_nodes(fr, o, r, b, 1, compiled=False))
    assert np.array_equal(numpy_, want)
    if compiled.available():
        fast = _free(fr, keys, state, base, lambda o, r, b: rays._mixed_nodes(fr, o, r, b, 1, compiled=True))
        assert np.array_equal(fast, want)


@pytest.mark.parametrize("node", [2, 4])
def test_coarse_nodes_compiled_and_numpy_agree(node):
    fr, keys, state, base = frustum_frame(0.004, 0.5, 160, 120)
    a = _free(fr, keys, state, base, lambda o, r, b: rays._mixed_nodes(fr, o, r, b, node, compiled=False))
    if not compiled.available():
        pytest.skip("numba is not installed")
    b_ = _free(fr, keys, state, base, lambda o, r, b: rays._mixed_nodes(fr, o, r, b, node, compiled=True))
    assert np.array_equal(a, b_)


def test_quarter_pixel_levels_are_the_float_bit_levels():
    """The compiled kernels read the window level off ``int(4 r)``; ``rays._level_of`` off the
    float's bits: the same level for every radius, at the bins' edges too."""
    r = np.concatenate([np.random.default_rng(0).uniform(0.01, 300, 200000),
                        np.array([0.25, 0.5, 0.75, 1, 1.5, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256])])
    r = np.concatenate([r, np.nextafter(r.astype(np.float32), np.float32(0))]).astype(np.float32)
    q = np.minimum((r * np.float32(4)).astype(np.int64), 1023)
    assert np.array_equal(rays.quarter_levels()[q], rays._level_of(r))


def _climb(cfg: OctreeConfig, n: int = 6, w: int = 320, h: int = 240) -> SemanticOctree:
    tree = SemanticOctree(cfg)
    fx, fy, cx, cy = intrinsics(w, h)
    for i in range(n):
        T = pose(rot_y(0.04 * i), (0.004 * i, 0.003 * i, -0.002 * i))
        depth, lab = render(w, h, T, wall_z=0.3)
        tree.insert_scan(Scan(depth, fx, fy, cx, cy, T, lab), changes=False)
    return tree


def _occupied(tree: SemanticOctree) -> np.ndarray:
    idx, val = tree.voxels()
    return K.pack_voxels(idx[decide(val) > 0])


def test_coarse_free_space_keeps_the_exact_mode_s_occupied_voxels():
    """Free space at 2^3-voxel nodes: a node is freed only where the ray at its centre ends beyond
    all of its leaf centres, so the exact mode's surfaces (hits) stay occupied."""
    exact = _climb(OctreeConfig(resolution=0.003, storage_dtype="float32"))
    coarse = _climb(OctreeConfig(resolution=0.003, storage_dtype="float32", free_level=1))
    occ = _occupied(exact)
    assert len(occ) > 500
    assert np.isin(occ, _occupied(coarse)).mean() >= 0.98
    # it still clears the space in front of the surfaces
    assert coarse.stats().known_voxels > 0.5 * exact.stats().known_voxels


def test_fixed_point_storage_makes_the_same_decisions_in_less_memory():
    a = _climb(OctreeConfig(resolution=0.003, storage_dtype="float32"))
    b = _climb(OctreeConfig(resolution=0.003, storage_dtype="int16"))
    ia, va = a.voxels()
    ib, vb = b.voxels()
    assert np.array_equal(ia, ib)
    assert (decide(va) == decide(vb)).mean() >= 0.999
    assert np.abs(va - vb).max() < 0.02  # rounding of each update, not drift
    assert b.stats().memory_bytes < 0.7 * a.stats().memory_bytes


def test_bad_speed_settings_are_refused():
    from common.errors import ConfigError

    with pytest.raises(ConfigError):
        OctreeConfig(free_level=3).validate()
    with pytest.raises(ConfigError):
        OctreeConfig(storage_dtype="float16").validate()


def test_the_compiled_update_is_the_numpy_update():
    """The block update (``compiled.update_blocks``) against numpy's, with changes and pruning,
    in both storages: the same trees and the same deltas."""
    if not compiled.available():
        pytest.skip("numba is not installed")
    for storage in ("int16", "float32"):
        fx, fy, cx, cy = intrinsics(160, 120)
        a = SemanticOctree(OctreeConfig(resolution=0.004, storage_dtype=storage, compiled=True))
        b = SemanticOctree(OctreeConfig(resolution=0.004, storage_dtype=storage, compiled=False))
        for i in range(8):
            T = pose(rot_y(0.03 * (i // 2)), (0.002 * (i // 2), 0, 0))  # repeated views: clamps, pruning
            depth, lab = render(160, 120, T, wall_z=0.3)
            ca = a.insert_scan(Scan(depth, fx, fy, cx, cy, T, lab))
            cb = b.insert_scan(Scan(depth, fx, fy, cx, cy, T, lab))
            oa, ob = np.lexsort(ca.index.T), np.lexsort(cb.index.T)
            assert np.array_equal(ca.index[oa], cb.index[ob]) and np.array_equal(ca.logodds[oa], cb.logodds[ob])
        for x, y in zip(a.voxels(), b.voxels()):
            assert np.array_equal(x, y)
        assert a.stats().pruned_blocks == b.stats().pruned_blocks > 0


@pytest.mark.parametrize("storage", ["int16", "float32"])
def test_two_half_weight_hits_on_the_prior_make_a_voxel_occupied_in_either_storage(storage):
    """Weight 1/2 (step 3) twice is one certain hit: on the prior -psi the voxel ties with free,
    which counts as occupied (OctoMap's >=); int16 units keep that sum exact."""
    from services.semantics.mapper.rays import FrameUpdate

    tree = SemanticOctree(OctreeConfig(resolution=0.01, storage_dtype=storage))
    block, local = K.split(np.array([[1, 2, 3]]))
    for _ in range(2):
        obs = np.full((1, 512), NONE, np.int8)
        obs[0, local[0]] = 0 + len(tree.classes) * 3  # class 0, weight 2^(-3/3)
        tree.integrate(FrameUpdate(block, obs))
    val, known = tree.lookup(np.array([[1, 2, 3]]))
    assert known[0] and val[0, 0] == 0.0 and decide(val)[0] == 1


def test_the_compiled_endpoint_vote_is_the_numpy_vote():
    """Endpoint voxels whose pixels carry mixed classes and noise-weighted hits: the compiled vote
    (``compiled.vote_endpoints``) writes the codes the numpy sort does (majority class, ties to
    the lower index, that class's best weight step)."""
    if not compiled.available():
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(5)
    fx, fy, cx, cy = intrinsics(160, 120)
    cfg_c = OctreeConfig(resolution=0.008, compiled=True)
    cfg_n = OctreeConfig(resolution=0.008, compiled=False)
    for i in range(3):
        T = pose(rot_y(0.2 * i), (0.01 * i, 0, 0))
        depth, _ = render(160, 120, T, wall_z=0.3)
        lab = rng.integers(-1, 2, depth.shape).astype(np.int8)  # neighbours of one voxel disagree
        scan = Scan(depth, fx, fy, cx, cy, T, lab, sigma_per_m2=0.05)  # weights vary with depth
        a, b = rays.compute_update(scan, cfg_c), rays.compute_update(scan, cfg_n)
        assert np.array_equal(a.blocks, b.blocks) and a.hits == b.hits > 0
        assert np.array_equal(a.obs, b.obs)
        hit = b.obs >= 0
        assert len(np.unique(b.obs[hit] % 2)) == 2 and len(np.unique(b.obs[hit] // 2)) > 1
