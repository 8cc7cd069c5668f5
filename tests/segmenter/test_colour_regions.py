"""Colour indices and the image-space region tools."""

import numpy as np

from services.semantics.segmenter import colour as col
from services.semantics.segmenter import regions


def _px(rgb):
    return np.array([[rgb]], np.uint8)


def test_foliage_bark_and_grey_are_told_apart():
    leaf, bark, wall, lamp = _px((60, 130, 45)), _px((125, 108, 92)), _px((180, 180, 176)), _px((255, 254, 250))
    for img, veg, brk in ((leaf, True, False), (bark, False, True), (wall, False, False)):
        ci = col.colour_indices(img)
        assert (col.vegetation_score(ci) > 0.5) == veg
        assert (col.bark_score(ci) > 0.5) == brk
    assert col.light_mask(col.colour_indices(lamp)).all()
    assert not col.light_mask(col.colour_indices(wall)).any()


def test_indices_follow_their_definitions():
    ci = col.colour_indices(_px((50, 100, 50)))
    r, g, b = 0.25, 0.5, 0.25
    assert np.isclose(ci.exg, 2 * g - r - b, atol=1e-5)
    assert np.isclose(ci.exr, 1.4 * r - g, atol=1e-5)
    assert np.isclose(ci.exgr, ci.exg - ci.exr)
    assert np.isclose(ci.ndi, (100 - 50) / 150, atol=1e-5)


def test_local_thickness_of_a_bar_and_a_block():
    m = np.zeros((80, 120), bool)
    m[10:70, 10:60] = True       # block, half-width 25
    m[36:44, 60:115] = True      # bar, half-width 4, attached to it
    t = regions.local_thickness(m, np.arange(1, 40, dtype=float))
    assert 22 <= t[40, 35] <= 26
    assert 3 <= t[40, 90] <= 5
    assert (t[~m] == 0).all()


def test_thickness_segments_split_organs_of_different_width():
    m = np.zeros((80, 120), bool)
    m[10:70, 10:60] = True
    m[36:44, 60:115] = True
    t = regions.local_thickness(m, np.arange(1, 40, dtype=float))
    labels, n = regions.thickness_segments(m, np.zeros(m.shape, int), t)
    assert labels[40, 35] != labels[40, 90] and labels[40, 35] > 0 and labels[40, 90] > 0
    assert (labels[~m] == 0).all() and n >= 3


def test_group_median_and_mean():
    labels = np.array([[1, 1, 1, 2], [2, 2, 0, 0]])
    values = np.array([[1.0, 5.0, 3.0, 10.0], [20.0, 30.0, 99.0, 99.0]])
    assert np.allclose(regions.group_median(labels, values, 3), [0, 3, 20])
    assert np.allclose(regions.group_mean(labels, values, 3), [0, 3, 20])


def test_depth_edges_mark_jumps_and_holes():
    z = np.full((20, 20), 0.2, np.float32)
    z[:, 10:] = 0.3
    z[5, 5] = 0.0
    valid = z > 0
    e = regions.depth_edges(z, valid, 0.03)
    assert e[10, 9] and e[10, 10] and not e[10, 2]
    assert e[4, 5] and e[5, 4] and not e[5, 5]   # neighbours of the hole, not the hole itself


def test_fill_takes_the_most_confident_neighbour_and_respects_sources():
    index = np.full((5, 5), 255, np.uint8)
    conf = np.zeros((5, 5), np.float32)
    index[2, 1], conf[2, 1] = 1, 0.6
    index[2, 3], conf[2, 3] = 4, 0.9
    holes = np.zeros((5, 5), bool)
    holes[2, 2] = True
    i2, c2 = regions.fill_from_neighbours(index, conf, holes, 255, iterations=1)
    assert i2[2, 2] == 4 and np.isclose(c2[2, 2], 0.9, atol=1e-3)
    i3, _ = regions.fill_from_neighbours(index, conf, holes, 255, iterations=1, sources=index == 1)
    assert i3[2, 2] == 1
    assert (i2[~holes] == index[~holes]).all()


def test_drop_small_regions_by_area():
    m = np.zeros((30, 30), bool)
    m[2:4, 2:4] = True
    m[10:25, 10:25] = True
    area = np.full(m.shape, 1.0)
    kept = regions.drop_small_regions(m, area, 10.0)
    assert not kept[2, 2] and kept[15, 15]
