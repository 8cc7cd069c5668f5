"""Covariance features on exact ray casts of cylinders and flat blades (known geometry)."""

import numpy as np
import pytest

from services.semantics.segmenter.features import (back_project, neighbour_pairs, neighbour_sums, scale_features,
                                                   voxel_centroids)

from segmenter_scenes import Cylinder, Rect, Scene


def _cloud(shape, noise=0.0):
    sc = Scene([shape])
    _, depth, labels = sc.render(noise_m=noise, seed=1)
    valid = depth > 0
    return back_project(depth, sc.intrinsics, valid), labels[valid], sc, depth


def test_back_projection_inverts_the_pinhole():
    pts, _, sc, depth = _cloud(Rect((0.0, 0.0, 0.2), (0.05, 0, 0), (0, 0.05, 0)))
    k = sc.intrinsics
    u = pts[:, 0] * k.fx / pts[:, 2] + k.cx
    v = pts[:, 1] * k.fy / pts[:, 2] + k.cy
    assert np.allclose(pts[:, 2], 0.2)
    vv, uu = np.nonzero(depth > 0)
    assert np.allclose(u, uu) and np.allclose(v, vv)


def test_voxel_centroids_average_their_points():
    pts = np.array([[0.0001, 0, 0], [0.0003, 0, 0], [0.0021, 0, 0]])
    c, inv, counts = voxel_centroids(pts, 0.001)
    assert sorted(counts.tolist()) == [1, 2]
    assert np.allclose(c[inv[0]], [0.0002, 0, 0]) and inv[0] == inv[1] != inv[2]


def test_neighbour_sums_match_brute_force():
    rng = np.random.default_rng(0)
    c = rng.uniform(0, 0.02, (200, 3))
    i, j = neighbour_pairs(c, 0.005)
    got = neighbour_sums(np.hstack([np.ones((200, 1)), c]), i, j)
    d = np.linalg.norm(c[:, None] - c[None], axis=2) < 0.005
    assert np.allclose(got[:, 0], d.sum(1))
    assert np.allclose(got[:, 1:], d.astype(float) @ c)


@pytest.mark.parametrize("radius_mm", [8.0, 12.0, 16.5])
def test_curvature_of_a_stem_is_one_over_its_radius(radius_mm):
    R = radius_mm / 1000
    pts, _, _, _ = _cloud(Cylinder((0, 0, 0.15), (0, 1, 0), R), noise=0.0001)
    # the middle of the visible half-cylinder (away from the silhouette, where balls are cut)
    axis_x = 0.0
    middle = np.abs(pts[:, 0] - axis_x) < 0.4 * R
    f = scale_features(pts, min(0.008, 0.8 * R))
    k = np.median(f.curvature[middle])
    assert 0.7 / R < k < 1.3 / R, (k, 1 / R)


def test_flat_blade_has_no_curvature_and_is_planar():
    pts, _, _, _ = _cloud(Rect((0.0, 0.0, 0.15), (0.03, 0, 0.01), (0, 0.04, 0)), noise=0.0001)
    for r in (0.004, 0.008, 0.016):
        f = scale_features(pts, r)
        assert abs(np.median(f.curvature)) < 5.0
        assert np.median(f.planarity) > 0.6
        assert np.median(f.scattering) < 0.01
    # normals point back at the camera (the blade faces -z)
    assert np.median(scale_features(pts, 0.008).normal[:, 2]) < -0.9


def test_thin_stem_is_linear_beyond_its_width():
    pts, _, _, _ = _cloud(Cylinder((0, 0, 0.15), (0, 1, 0), 0.0035), noise=0.0001)
    f = scale_features(pts, 0.016)
    assert np.median(f.linearity) > 0.85
    assert abs(np.median(np.abs(f.axis[:, 1]))) > 0.95   # first principal direction = stem axis (y)


def test_empty_cloud_gives_empty_features():
    f = scale_features(np.zeros((0, 3)), 0.008)
    assert f.curvature.shape == (0,) and f.normal.shape == (0, 3)
