"""The weight-free backend on analytic scenes: what it calls stem, leaf and background, and its contract."""

from types import SimpleNamespace

import numpy as np
import pytest

from services.semantics.segmenter.backends.geometric import GeometricSegmenter
from common.messages import Intrinsics
from services.semantics.segmenter.base import SegmenterError
from services.semantics.segmenter.config import GeometricConfig
from services.semantics.segmenter.metrics import per_class_iou
from services.semantics.segmenter.vocabulary import NO_LABEL, VOCABULARY, to_gt_ids

from segmenter_scenes import BARK, LEAF, WALL, Cylinder, Rect, Scene

SEG = GeometricSegmenter()


def _run(scene, noise=0.0003, seed=0, **kw):
    rgb, depth, labels = scene.render(noise_m=noise, seed=seed)
    res = SEG.segment(rgb, depth, scene.intrinsics, **kw)
    return res, labels


def _share(res, labels, gt_label, name):
    m = labels == gt_label
    return float(np.mean(res.index[m] == VOCABULARY.index(name)))


@pytest.mark.parametrize("radius_mm", [5.0, 9.0, 14.0])
def test_bark_stem_in_front_of_a_leaf(radius_mm):
    sc = Scene([Cylinder((0, 0, 0.15), (0.15, 1, 0), radius_mm / 1000, colour=BARK),
                Rect((0.05, 0.0, 0.13), (0.02, 0, 0.006), (0, 0.04, 0.01))])
    res, labels = _run(sc)
    iou = per_class_iou(to_gt_ids(res.classes, res.index), labels)
    assert iou["traversable"] > 0.85 and iou["obstacle"] > 0.85, iou


def test_green_stem_is_told_from_a_flat_green_blade_by_its_shape():
    # the low-contrast case (monstera): the same green for stem and leaf
    sc = Scene([Cylinder((-0.02, 0, 0.14), (0, 1, 0), 0.011, colour=LEAF),
                Rect((0.045, 0.0, 0.14), (0.025, 0, 0.0), (0, 0.05, 0.01), colour=LEAF)])
    res, labels = _run(sc)
    assert _share(res, labels, 1, "trunk") > 0.8
    assert _share(res, labels, 2, "leaves") > 0.8


def test_thin_green_cylinder_is_a_petiole_not_a_stem():
    sc = Scene([Cylinder((0, 0, 0.12), (0.3, 1, 0), 0.0025, colour=LEAF, label=2)])
    res, labels = _run(sc)
    assert _share(res, labels, 2, "leaves") > 0.8


def test_pole_thicker_than_the_climbable_range_is_not_trunk():
    sc = Scene([Cylinder((0, 0, 0.2), (0, 1, 0), 0.025, colour=BARK, label=3)])
    res, labels = _run(sc)
    assert _share(res, labels, 3, "trunk") < 0.2


def test_flat_brown_surface_is_background_not_trunk():
    # soil, a table top: bark-coloured but flat
    sc = Scene([Rect((0.0, 0.0, 0.2), (0.08, 0, 0.02), (0, 0.06, 0.0), colour=BARK, label=3)])
    res, labels = _run(sc)
    assert _share(res, labels, 3, "trunk") < 0.1
    assert _share(res, labels, 3, "wall") > 0.8


def test_grey_wall_with_depth_is_wall_and_far_background_is_claimed_by_colour():
    sc = Scene([Cylinder((0, 0, 0.15), (0, 1, 0), 0.01, colour=BARK),
                Rect((0, 0, 0.4), (0.5, 0, 0), (0, 0.5, 0), colour=WALL, label=3)])
    rgb, depth, labels = sc.render(noise_m=0.0003)
    depth[labels == 3] = 0.0                      # beyond the camera's range: colour only
    res = SEG.segment(rgb, depth, sc.intrinsics)
    assert np.mean(res.index[labels == 3] == VOCABULARY.index("wall")) > 0.95


def test_result_contract():
    sc = Scene([Cylinder((0, 0, 0.15), (0, 1, 0), 0.01, colour=BARK)])
    res, _ = _run(sc)
    assert res.classes == VOCABULARY
    assert res.index.dtype == np.uint8 and res.index.shape == (240, 424)
    assert res.confidence.dtype == np.float32 and res.confidence.shape == (240, 424)
    none = res.index == NO_LABEL
    assert (res.confidence[none] == 0).all()
    assert (res.confidence[~none] >= SEG.config.min_confidence).all() and (res.confidence <= 1).all()
    assert set(np.unique(res.index)) <= set(range(len(VOCABULARY))) | {NO_LABEL}


def test_without_depth_colour_decides_with_lower_confidence():
    sc = Scene([Cylinder((0, 0, 0.15), (0, 1, 0), 0.01, colour=BARK),
                Rect((0.05, 0.0, 0.13), (0.02, 0, 0.0), (0, 0.04, 0))])
    rgb, depth, labels = sc.render()
    res = SEG.segment(rgb, None, sc.intrinsics)
    assert _share(res, labels, 1, "trunk") > 0.95 and _share(res, labels, 2, "leaves") > 0.95
    assert res.confidence[labels == 1].max() <= SEG.config.colour_only_confidence + 1e-6


def test_without_rgb_geometry_alone_finds_the_stem():
    sc = Scene([Cylinder((0, 0, 0.15), (0, 1, 0), 0.01, colour=BARK),
                Rect((0.05, 0.0, 0.13), (0.025, 0, 0.0), (0, 0.05, 0))])
    _, depth, labels = sc.render(noise_m=0.0003)
    res = SEG.segment(None, depth, sc.intrinsics)
    assert _share(res, labels, 1, "trunk") > 0.7
    assert _share(res, labels, 2, "trunk") < 0.1


def test_nan_depth_and_out_of_range_depth_are_ignored():
    sc = Scene([Cylinder((0, 0, 0.15), (0, 1, 0), 0.01, colour=BARK)])
    rgb, depth, labels = sc.render(noise_m=0.0003)
    depth[:, :50] = np.nan
    depth[:, 50:60] = 3.0
    res = SEG.segment(rgb, depth, sc.intrinsics)
    assert _share(res, labels, 1, "trunk") > 0.9


@pytest.mark.parametrize("rgb, depth, k, what", [
    (np.zeros((240, 424, 3), np.float32), None, None, "rgb must be uint8"),
    (np.zeros((240, 424), np.uint8), None, None, "rgb must be uint8"),
    (np.zeros((100, 424, 3), np.uint8), None, None, "intrinsics say"),
    (None, np.zeros((240, 424), np.uint16), None, "depth_m must be float"),
    (None, np.zeros((240, 400), np.float32), None, "intrinsics say"),
    (None, None, None, "needs an RGB image"),
    (np.zeros((240, 424, 3), np.uint8), None, SimpleNamespace(fx=0, fy=1, cx=0, cy=0, width=424, height=240), "positive"),
])
def test_bad_input_raises_one_typed_error(rgb, depth, k, what):
    k = k or Intrinsics(215.0, 215.0, 212.0, 120.0, 424, 240)
    with pytest.raises(SegmenterError, match=what):
        SEG.segment(rgb, depth, k)


def test_config_validation():
    from common.errors import ConfigError

    with pytest.raises(ConfigError):
        GeometricConfig(min_depth_m=0.6).validate()
    with pytest.raises(ConfigError):
        GeometricConfig(small_radius_m=0.01, middle_radius_m=0.008).validate()
    GeometricConfig().validate()
