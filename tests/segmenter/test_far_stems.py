"""Plant-coloured pixels without depth on the robot's own climb: what may be a stem beyond the
range, and what is a wall's dropout, a curtain's stripe or speckle."""

import numpy as np

from services.semantics.segmenter.backends.geometric import GeometricSegmenter
from services.semantics.segmenter.config import GeometricConfig
from services.semantics.segmenter.vocabulary import VOCABULARY

from segmenter_scenes import BARK, WALL
from test_own_stem import own_stem_scene

TRUNK = VOCABULARY.index("trunk")


def _climb_with(paint):
    """The own-stem scene with ``paint(rgb, depth)`` applied: what lies beyond the range."""
    sc = own_stem_scene(0.005)
    rgb, depth, labels = sc.render(noise_m=0.0003)
    paint(rgb, depth)
    return sc, rgb, depth, labels


def _stripe(rgb, depth):
    # a band beyond the range (no depth) in the image's left part, a bark-coloured stripe in it
    depth[:, 10:60] = 0.0
    rgb[:, 10:60] = WALL
    rgb[:, 30:33] = BARK


def test_a_stripe_beyond_the_range_not_joined_to_a_stem_is_not_a_stem_on_the_own_climb():
    sc, rgb, depth, labels = _climb_with(_stripe)
    stripe = np.zeros(labels.shape, bool)
    stripe[:, 30:33] = True
    loose = GeometricSegmenter(GeometricConfig(far_stem_needs_stem=False)).segment(rgb, depth, sc.intrinsics)
    assert np.mean(loose.index[stripe] == TRUNK) > 0.5        # colour alone: a far stem
    res = GeometricSegmenter(GeometricConfig(far_stem_needs_stem=True)).segment(rgb, depth, sc.intrinsics)
    assert np.mean(res.index[stripe] == TRUNK) < 0.05
    own = labels == 1
    assert np.mean(res.index[own] == TRUNK) > 0.8              # the own stem stays


def test_a_stem_beyond_the_range_that_continues_the_own_stem_stays():
    sc = own_stem_scene(0.005, leaves=False)
    rgb, depth, labels = sc.render(noise_m=0.0003)
    top = (labels == 1) & (np.arange(labels.shape[0])[:, None] < 110)
    assert top.sum() > 30
    depth[:110] = 0.0                                           # its upper part beyond the range
    res = GeometricSegmenter(GeometricConfig(far_stem_needs_stem=True)).segment(rgb, depth, sc.intrinsics)
    assert np.mean(res.index[top] == TRUNK) > 0.6


def test_speckle_smaller_than_any_stem_piece_is_not_trunk():
    def speckle(rgb, depth):
        depth[:, 10:60] = 0.0
        rgb[:, 10:60] = WALL
        for v in range(20, 200, 30):
            rgb[v, 30:32] = BARK                                  # 1x2 px: under 3x5 mm even at 0.5 m
    sc, rgb, depth, labels = _climb_with(speckle)
    dots = np.zeros(labels.shape, bool)
    for v in range(20, 200, 30):
        dots[v, 30:32] = True
    base = GeometricConfig(far_stem_needs_stem=False, far_stem_min_fill=0.0, min_trunk_area_m2=0.0)
    kept = GeometricSegmenter(base).segment(rgb, depth, sc.intrinsics)
    assert np.mean(kept.index[dots] == TRUNK) > 0.5
    base.min_trunk_area_m2 = 1.5e-5
    res = GeometricSegmenter(base).segment(rgb, depth, sc.intrinsics)
    assert np.mean(res.index[dots] == TRUNK) < 0.05

