"""The weight-free blob detector: each kind on a synthetic leaf by colour and metric size, no
pest on a bare leaf or at a surface edge, refusals of bad input, and recall / precision on a
held-out simulated scene (docs/held-out.md; its parameters were tuned on the tuning split)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from common.messages import Intrinsics
from services.semantics.detector.base import DetectorError
from services.semantics.detector.blob import BlobDetector
from services.semantics.detector.evaluate import Score, score_frame
from sim.pests import PestConfig, pest_views, views_of_pests, with_pests
from sim.splits import find

K = Intrinsics(215.0, 215.0, 211.5, 119.5, 424, 240)
Z = 0.10  # metres: 1 mm is 2.15 px
LEAF = (32.0, -20.0, 20.0)  # CIE L*a*b* of a rendered leaf


def _rgb(lab) -> np.ndarray:
    px = np.array([[lab]], np.float32)
    return (np.clip(cv2.cvtColor(px, cv2.COLOR_Lab2RGB)[0, 0], 0, 1) * 255).round().astype(np.uint8)


def _leaf(seed=0):
    rng = np.random.default_rng(seed)
    rgb = np.empty((240, 424, 3), np.uint8)
    rgb[:] = _rgb(LEAF)
    rgb = np.clip(rgb.astype(int) + rng.integers(-2, 3, rgb.shape), 0, 255).astype(np.uint8)  # sensor noise
    depth = np.full((240, 424), Z, np.float32)
    return rgb, depth


def _disc(rgb, depth, cx, cy, r_px, lab, lift_m=0.0005):
    yy, xx = np.mgrid[0:240, 0:424]
    m = (xx - cx) ** 2 + (yy - cy) ** 2 <= r_px ** 2
    rgb[m] = _rgb(lab)
    depth[m] = Z - lift_m
    return m


def test_a_bare_leaf_has_no_pests():
    rgb, depth = _leaf()
    assert BlobDetector().detect(rgb, depth, K) == []


@pytest.mark.parametrize("lab, kind", [((85.0, 0.0, 2.0), "whitefly"), ((10.0, 0.0, 0.0), "aphid"),
                                       ((62.0, -23.0, 38.0), "aphid")])
def test_a_small_colony_is_found_and_named_by_its_colour(lab, kind):
    rgb, depth = _leaf()
    for dx, dy in ((0, 0), (6, 2), (2, 7), (-5, 4)):  # four 1.9 mm bodies within 5 mm
        _disc(rgb, depth, 200 + dx, 120 + dy, 2.0, lab)
    found = BlobDetector().detect(rgb, depth, K)
    assert len(found) == 1, found
    d = found[0]
    assert d.label == kind and d.confidence >= 0.7
    assert d.box[0] <= 198 and d.box[2] >= 203 and d.box[1] <= 118 and d.box[3] >= 127
    assert d.depth_m == pytest.approx(Z, abs=0.002)
    assert 0.002 < d.size_m < 0.012


def test_a_striped_beetle_is_found_by_its_yellow_and_its_size():
    rgb, depth = _leaf()
    yy, xx = np.mgrid[0:240, 0:424]
    body = ((xx - 250) / 6.5) ** 2 + ((yy - 100) / 3.5) ** 2 <= 1  # 6 mm x 3.3 mm at 10 cm
    stripes = body & (np.abs(yy - 100) % 3 == 0)
    rgb[body], rgb[stripes] = _rgb((72.0, 8.0, 65.0)), _rgb((12.0, 0.0, 0.0))
    depth[body] = Z - 0.001
    found = BlobDetector().detect(rgb, depth, K)
    assert [d.label for d in found] == ["beetle"]
    assert 0.004 < found[0].size_m < 0.009


def test_size_in_millimetres_not_pixels_decides():
    """A 4 px white blob is a whitefly at 10 cm (1.9 mm); a 40 px one there (19 mm across,
    solid: larger than any whitefly) is none, and so is the small one at 45 cm, beyond the
    range where the detector trusts its sizes."""
    det = BlobDetector()
    rgb, depth = _leaf()
    _disc(rgb, depth, 200, 120, 20.0, (85.0, 0.0, 2.0))
    assert det.detect(rgb, depth, K) == []
    rgb, depth = _leaf()
    _disc(rgb, depth, 200, 120, 2.0, (85.0, 0.0, 2.0))
    assert [d.label for d in det.detect(rgb, depth, K)] == ["whitefly"]
    assert det.detect(rgb, depth * 4.5, K) == []  # 45 cm: beyond the range the detector trusts


def test_a_surface_edge_is_not_a_pest():
    """A leaf's edge against the room beyond range, and a grey leaf spot the size of a colony
    but of no pest colour, give nothing."""
    rgb, depth = _leaf()
    depth[:, 300:] = 0.0  # the room behind, out of range: no depth
    rgb[:, 300:] = _rgb((90.0, 0.0, 0.0))
    rgb[:, 296:300] = _rgb((75.0, -2.0, 3.0))  # a pale rim along the edge
    _disc(rgb, depth, 150, 120, 3.0, (45.0, 25.0, 20.0))  # a brown spot: no pest is brown
    assert BlobDetector().detect(rgb, depth, K) == []


def test_bad_input_is_refused_with_one_error():
    det = BlobDetector()
    rgb, depth = _leaf()
    with pytest.raises(DetectorError, match="RGB"):
        det.detect(None, depth, K)
    with pytest.raises(DetectorError, match="uint8"):
        det.detect(rgb.astype(np.float32), depth, K)
    with pytest.raises(DetectorError, match="intrinsics"):
        det.detect(rgb[:100], depth[:100], K)
    with pytest.raises(DetectorError, match="depth"):
        det.detect(rgb, depth[:100], K)


# floors under the figures measured when this test was written (precision 1.00, recall 0.38 of 16
# visible pests in 10 aimed views): a detector that regresses fails, its noise does not
PRECISION_MIN, RECALL_MIN = 0.8, 0.25
HELD_OUT = "pepper-s100-wall25-d405_harsh"  # not a scene the detector was tuned on


def test_recall_and_precision_on_a_held_out_scene():
    spec = find(HELD_OUT)
    assert spec.split == "held_out"
    plant = with_pests(spec.make_plant(), PestConfig(density=2.0, seed=spec.seed))
    scene, cam, det = spec.make_scene(plant), spec.camera(), BlobDetector()
    score = Score()
    for T in views_of_pests(plant.pests, 10, spec.seed):
        r = cam.render(scene, T)
        score.add(score_frame(det.detect(r.rgb, r.depth_m, cam.intrinsics),
                              pest_views(scene, plant.pests, cam.intrinsics, T), min_pixels=4))
    pooled = score.pooled()
    assert pooled.truth >= 8
    assert pooled.precision >= PRECISION_MIN, score.kinds
    assert pooled.recall >= RECALL_MIN, score.kinds


def test_a_colony_cut_by_the_image_border_is_left_to_the_next_view():
    """A blob that touches the border has no measurable size: the colony whole in view is found,
    the same colony half out of the image is not."""
    rgb, depth = _leaf()
    for dx, dy in ((0, 0), (6, 2), (2, 7), (-5, 4)):
        _disc(rgb, depth, 200 + dx, 120 + dy, 2.0, (85.0, 0.0, 2.0))
    assert [d.label for d in BlobDetector().detect(rgb, depth, K)] == ["whitefly"]
    rgb, depth = _leaf()
    for dx, dy in ((0, 0), (0, 6), (1, 12)):  # every body cut by the left border
        _disc(rgb, depth, 0 + dx, 120 + dy, 2.0, (85.0, 0.0, 2.0))
    assert BlobDetector().detect(rgb, depth, K) == []


def test_a_caterpillar_is_one_detection_and_its_pale_patches_are_no_aphids():
    """A 30 mm tube of nearly the leaf's green (found by its relief) standing its own thickness
    out of the leaf, with pale-green patches of aphid size on its back: one caterpillar, no aphid."""
    rgb, depth = _leaf()
    yy, xx = np.mgrid[0:240, 0:424]
    body = (np.abs(yy - 120) <= 4) & (np.abs(xx - 212) <= 32)  # 65 x 9 px: 30 x 4.2 mm at 10 cm
    rgb[body] = _rgb((36.0, -26.0, 24.0))  # Delta E 8 from the leaf: no colour blob
    depth[body] = Z - 0.004
    for cx in (196, 214, 230):
        patch = ((xx - cx) ** 2 + (yy - 120) ** 2 <= 4) & body
        rgb[patch] = _rgb((62.0, -23.0, 38.0))
    found = BlobDetector().detect(rgb, depth, K)
    assert [d.label for d in found] == ["caterpillar"], found
    assert 0.025 < found[0].size_m < 0.036


def test_the_edge_between_a_dark_and_a_light_surface_is_no_pest():
    """Two surfaces of one depth, tan and near-black, meeting along a slightly ragged line: the
    light flecks along it are brighter than their mixed surroundings, but their ring is two
    colours, so no whitefly."""
    rgb, depth = _leaf()
    edge = 212 + (np.arange(240) % 7 == 0).astype(int)  # a fleck every 7 rows
    for y in range(240):
        rgb[y, :edge[y]] = _rgb((55.0, 6.0, 18.0))
        rgb[y, edge[y]:] = _rgb((12.0, 0.0, 0.0))
    assert BlobDetector().detect(rgb, depth, K) == []


def test_a_slender_blob_is_measured_by_its_extent_not_its_moments():
    from services.semantics.detector.blob import extent_px

    ys, xs = np.nonzero(np.ones((5, 40), bool))  # a 40 x 5 px rectangle
    length, width = extent_px(xs, ys)
    assert length == pytest.approx(40.0) and width == pytest.approx(5.0)
    assert extent_px(np.array([3]), np.array([4])) == (1.0, 1.0)
