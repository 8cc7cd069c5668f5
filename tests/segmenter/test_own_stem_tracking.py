"""Following the robot's own stem in depth: rows without depth, occluders in front of it, its
first centimetres without any depth, and edge pixels beside a depth jump.

Analytic scenes (``segmenter_scenes``) with the stem placed by the camera mount, as in
``test_own_stem.py``.
"""

import cv2
import numpy as np

from services.semantics.segmenter import regions
from services.semantics.segmenter.own_stem import OwnStemConfig, _Tube, bridge_occluders, find_own_stem

from segmenter_scenes import Scene
from test_own_stem import GREEN_STEM, own_stem_scene


def _own(sc: Scene, depth: np.ndarray, rgb: np.ndarray, cfg: OwnStemConfig):
    plant = np.all(rgb == GREEN_STEM, axis=-1)
    return find_own_stem(plant, depth, depth > 0, sc.intrinsics, cfg)


def test_the_tube_predicts_its_depth_further_up_from_the_inverse_depth_trend():
    # a straight stem is a 3-D line, and along its image the inverse depth is affine in the row:
    # looking up along it the depth grows by several per cent a row, faster than a fixed per-row
    # tolerance about the last measured depth allows after a few rows without depth
    f, cy = 215.0, 120.0
    p0, d = np.array([0.0, 0.04, 0.06]), np.array([0.0, -0.5, 1.0])     # up the image and away
    s = np.linspace(0.0, 0.25, 200)
    pts = p0 + s[:, None] * d
    v = f * pts[:, 1] / pts[:, 2] + cy
    tube = _Tube(0.0, 3.0, None, [])
    for vi, zi in zip(v[:120:4], pts[:120:4, 2]):
        tube.depth, tube.depth_row = float(zi), int(round(vi))
        tube.inverse_depths.append((int(round(vi)), 1.0 / float(zi)))
    target_v, target_z = float(v[150]), float(pts[150, 2])
    z_pred, extrapolated = tube.expected_depth(int(round(target_v)))
    assert abs(z_pred - target_z) < 0.03 * target_z
    assert abs(tube.depth - target_z) > 0.06 * target_z      # the last depth alone is far off
    assert extrapolated == 0


def test_an_occluder_in_front_of_the_stem_does_not_split_its_row():
    z = np.full((3, 30), 0.0)
    rows = np.zeros((3, 30), bool)
    for r in range(3):
        rows[r, 5:12] = rows[r, 16:22] = True
        z[r, 5:22] = 0.10
    z[0, 12:16] = 0.08                     # a string in front: bridged
    z[1, 12:16] = 0.30                     # the background between two things: not bridged
    z[2, 12:16] = 0.0                      # no depth at all (a dropout): bridged
    out = bridge_occluders(rows, z, z > 0, 0.06, 10)
    assert out[0, 5:22].all()
    assert not out[1, 12:16].any()
    assert out[2, 5:22].all()
    # nor across a wider gap, nor between runs at different depths
    assert not bridge_occluders(rows, z, z > 0, 0.06, 3)[0, 12:16].any()
    z2 = z.copy()
    z2[0, 16:22] = 0.2
    assert not bridge_occluders(rows, z2, z2 > 0, 0.06, 10)[0, 12:16].any()


def test_the_own_stem_is_found_from_the_mount_when_it_has_no_depth_at_all():
    # a dropout over the whole stem (or its view nearer than the camera measures): no row has
    # depth for its radius, so the radius comes from the contact line's depth that the mount
    # gives each row, and the stem is still the robot's own
    sc = own_stem_scene(0.005, leaves=False)
    rgb, depth, labels = sc.render(noise_m=0.0002)
    depth[labels == 1] = 0.0
    own = _own(sc, depth, rgb, OwnStemConfig())
    assert own.found and 0.002 < own.radius_m < 0.010
    assert float(np.mean(own.mask[labels == 1])) > 0.5
    assert not _own(sc, depth, rgb, OwnStemConfig(seed_depth_from_mount=False)).found


def test_an_edge_pixel_takes_the_label_of_the_surface_its_depth_lies_on():
    # a stem (very sure) and a stake behind it (less sure) meet at a depth jump; the edge pixel
    # between them has the stake's depth, so it is the stake's, not the most confident neighbour's
    index = np.array([[1, 255, 4]], np.uint8)
    conf = np.array([[0.95, 0.0, 0.6]], np.float32)
    z = np.array([[0.10, 0.15, 0.151]], np.float32)
    holes = np.array([[False, True, False]])
    i2, c2 = regions.fill_by_depth(index, conf, holes, z, index != 255, max_ratio=0.03)
    assert i2[0, 1] == 4 and np.isclose(c2[0, 1], 0.6)
    # without a neighbour at its depth it is left for the other fills
    z[0, 2] = 0.3
    i3, _ = regions.fill_by_depth(index, conf, holes, z, index != 255, max_ratio=0.03)
    assert i3[0, 1] == 255


def test_a_solid_thin_line_is_dense_and_a_colour_speckle_is_not():
    line = np.zeros((60, 60), bool)
    line[5:55, 30:32] = True
    speckle = np.zeros((60, 60), bool)
    speckle[10:40:2, 5:20:2] = True          # a sieve: every other pixel each way
    mask = line | speckle
    closed = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) > 0
    out = regions.dense(mask, closed, 0.6)
    assert out[line].all()
    assert not out[speckle & ~line].any()
