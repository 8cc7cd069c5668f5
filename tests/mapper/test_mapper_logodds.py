"""The Bayesian log-odds vector update against values worked out by hand."""

import math

import numpy as np
import pytest

from services.semantics.mapper.config import OctreeConfig
from services.semantics.mapper.logodds import FREE, NONE, decide, probabilities, update_vectors
from services.semantics.mapper.octree import SemanticOctree
from services.semantics.mapper.rays import FrameUpdate

PSI, PHI, LO, HI = 0.85, -0.4, -2.0, 3.5


def test_hit_adds_psi_to_its_class_and_phi_to_the_others():
    h = np.zeros((1, 2), np.float32)
    out = update_vectors(h, np.array([1]), PSI, PHI, LO, HI)
    np.testing.assert_allclose(out, [[-0.4, 0.85]], atol=1e-6)
    out = update_vectors(out, np.array([0]), PSI, PHI, LO, HI)
    np.testing.assert_allclose(out, [[0.45, 0.45]], atol=1e-6)


def test_pass_through_adds_phi_to_every_class_and_none_leaves_the_row():
    h = np.array([[1.0, -0.5], [3.0, 2.0]], np.float32)
    out = update_vectors(h, np.array([FREE, NONE]), PSI, PHI, LO, HI)
    np.testing.assert_allclose(out, [[0.6, -0.9], [3.0, 2.0]], atol=1e-6)


def test_clamping_at_both_ends():
    h = np.array([[3.3, -1.9]], np.float32)
    out = update_vectors(h, np.array([0]), PSI, PHI, LO, HI)  # 3.3+0.85 -> 3.5, -1.9-0.4 -> -2
    np.testing.assert_allclose(out, [[3.5, -2.0]], atol=1e-6)
    for _ in range(20):
        out = update_vectors(out, np.array([FREE]), PSI, PHI, LO, HI)
    np.testing.assert_allclose(out, [[-2.0, -2.0]], atol=1e-6)


def test_softmax_with_free_as_the_reference_class():
    h = np.array([[0.0, 0.0], [math.log(2.0), math.log(3.0)], [-2.0, -2.0]])
    p = probabilities(h)
    np.testing.assert_allclose(p[0], [1 / 3, 1 / 3, 1 / 3])
    np.testing.assert_allclose(p[1], [1 / 6, 2 / 6, 3 / 6])  # exp(h_k) / (1 + sum exp(h))
    e = math.exp(-2.0)
    np.testing.assert_allclose(p[2], [1 / (1 + 2 * e), e / (1 + 2 * e), e / (1 + 2 * e)])
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    assert decide(h).tolist() == [1, 2, 0]  # a tie with free is occupied, as OctoMap's >= threshold


@pytest.mark.parametrize("storage, atol", [("float32", 1e-5), ("int16", 5 * 0.5 / 4000)])
def test_tree_applies_the_same_rule_as_the_formula(storage, atol):
    """Five observations of one voxel through the tree, against the sums done by hand (no
    occupancy prior: the prior and weighted hits are in test_mapper_noise_model.py); int16
    storage rounds each increment to its ~2^-12 step (five of them: at most 2.5 steps off)."""
    cfg = OctreeConfig(resolution=0.01, psi=PSI, phi=PHI, clamp_min=LO, clamp_max=HI, prior=0.0,
                       storage_dtype=storage)
    tree = SemanticOctree(cfg)
    from services.semantics.mapper import octree_keys as K

    block, local = K.split(np.array([[3, -4, 5]]))
    expected = [[-0.4, 0.85], [0.45, 0.45], [0.05, 0.05], [0.9, -0.35], [0.5, -0.75]]
    for code, want in zip([1, 0, FREE, 0, FREE], expected):
        obs = np.full((1, 512), NONE, np.int8)
        obs[0, local[0]] = code
        ch = tree.integrate(FrameUpdate(block, obs))
        val, known = tree.lookup(np.array([[3, -4, 5]]))
        assert known[0]
        np.testing.assert_allclose(val[0], want, atol=atol)
        assert len(ch) == 1 and ch.index.tolist() == [[3, -4, 5]]
        np.testing.assert_allclose(ch.logodds[0], want, atol=atol)
    # the neighbours were never observed
    val, known = tree.lookup(np.array([[3, -4, 4], [2, -4, 5]]))
    assert not known.any()


def test_bad_sensor_model_is_refused():
    from common.errors import ConfigError

    with pytest.raises(ConfigError):
        SemanticOctree(OctreeConfig(psi=-0.1))
    with pytest.raises(ConfigError):
        SemanticOctree(OctreeConfig(clamp_min=0.5))
