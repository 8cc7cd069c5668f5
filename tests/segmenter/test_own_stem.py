"""Green stems and stakes seen from the robot's own camera, and the valid-depth IoU.

The scenes are analytic (``segmenter_scenes``): a cylinder along the stem the robot stands on, as
the camera mount (``common.robot_geometry``) places it, with leaves and a stake around it.
"""

import numpy as np
import pytest

from common.messages import Frame, Intrinsics
from common.robot_geometry import default_T_body_camera
from services.semantics.segmenter.backends.geometric import GeometricSegmenter
from services.semantics.segmenter.config import GeometricConfig
from services.semantics.segmenter.metrics import IoUAccumulator, valid_depth
from services.semantics.segmenter.own_stem import OwnStemConfig, find_own_stem, restrict_dropouts, row_jumps
from services.semantics.segmenter.vocabulary import VOCABULARY

from segmenter_scenes import LEAF, WALL, Cylinder, Rect, Scene

BAMBOO = (158, 133, 77)          # a bamboo stake: a warm, saturated tan, bark-like to colour indices
GREEN_STEM = (70, 125, 50)       # a herbaceous stem as green as its leaves
T = default_T_body_camera()
R_T, t = T[:3, :3].T, T[:3, 3]


def body_to_camera(p) -> tuple[float, float, float]:
    return tuple(R_T @ (np.asarray(p, float) - t))


def body_dir(d) -> tuple[float, float, float]:
    return tuple(R_T @ np.asarray(d, float))


def own_stem_scene(radius=0.005, colour=GREEN_STEM, stake=False, leaves=True) -> Scene:
    """The robot on a straight stem of ``radius``: the stem's axis 1 radius behind the contact
    line (body x = -r), along body z; green blades behind and beside it; optionally a stake
    3 cm to the side, parallel to the stem."""
    shapes = [Cylinder(body_to_camera((-radius, 0.0, 0.2)), body_dir((0, 0, 1)), radius, colour=colour, label=1)]
    if stake:
        shapes.append(Cylinder(body_to_camera((-0.02, 0.03, 0.2)), body_dir((0, 0, 1)), 0.004,
                               colour=BAMBOO, label=3))
    if leaves:
        # a blade behind the stem and one beside it, both as green as the stem
        shapes.append(Rect(body_to_camera((-0.07, 0.0, 0.22)), body_dir((0, 0.04, 0)), body_dir((0, 0, 0.05)),
                           colour=LEAF, label=2))
        shapes.append(Rect(body_to_camera((-0.01, -0.05, 0.16)), body_dir((0, 0.025, 0.0)),
                           body_dir((0.01, 0, 0.04)), colour=LEAF, label=2))
    shapes.append(Rect(body_to_camera((-0.25, 0.0, 0.3)), body_dir((0, 0.6, 0)), body_dir((0, 0, 0.6)),
                       colour=WALL, label=3))
    return Scene(shapes)


def _share(res, labels, gt_label, name):
    m = labels == gt_label
    assert m.any()
    return float(np.mean(res.index[m] == VOCABULARY.index(name)))


@pytest.mark.parametrize("radius", [0.003, 0.005, 0.008])
def test_green_stem_of_climbable_radius_before_green_leaves_is_traversable(radius):
    rgb, depth, labels = own_stem_scene(radius).render(noise_m=0.0003)
    res = GeometricSegmenter().segment(rgb, depth, own_stem_scene(radius).intrinsics)
    assert _share(res, labels, 1, "trunk") > 0.8
    assert _share(res, labels, 2, "leaves") > 0.9


def test_the_own_stem_cue_is_what_finds_a_thin_green_stem():
    # without it, colour and the petiole rule (green and thinner than 6 mm) make it a leaf
    sc = own_stem_scene(0.004)
    rgb, depth, labels = sc.render(noise_m=0.0003)
    off = GeometricSegmenter(GeometricConfig(own_stem=OwnStemConfig(enabled=False))).segment(rgb, depth, sc.intrinsics)
    on = GeometricSegmenter().segment(rgb, depth, sc.intrinsics)
    assert _share(on, labels, 1, "trunk") > _share(off, labels, 1, "trunk") + 0.3


def test_stake_beside_the_stem_is_not_traversable():
    sc = own_stem_scene(0.005, stake=True)
    rgb, depth, labels = sc.render(noise_m=0.0003)
    stake = (labels == 3) & np.all(rgb == BAMBOO, axis=-1)
    assert stake.sum() > 500
    res = GeometricSegmenter().segment(rgb, depth, sc.intrinsics)
    assert float(np.mean(res.index[stake] == VOCABULARY.index("trunk"))) < 0.05
    assert _share(res, labels, 1, "trunk") > 0.8


def test_bark_stem_with_a_stake_keeps_the_stem_and_drops_the_stake():
    sc = own_stem_scene(0.007, colour=(125, 108, 92), stake=True)
    rgb, depth, labels = sc.render(noise_m=0.0003)
    stake = (labels == 3) & np.all(rgb == BAMBOO, axis=-1)
    res = GeometricSegmenter().segment(rgb, depth, sc.intrinsics)
    assert float(np.mean(res.index[stake] == VOCABULARY.index("trunk"))) < 0.05
    assert _share(res, labels, 1, "trunk") > 0.8


def test_own_stem_is_found_where_its_near_part_has_no_depth():
    # the D405 sees nothing nearer than 7 cm at 1280x720: the stem's first centimetres have no
    # depth (no leaf touches them in the image: without depth and colour nothing could part them)
    sc = own_stem_scene(0.005, leaves=False)
    rgb, depth, labels = sc.render(noise_m=0.0003)
    depth[depth < 0.07] = 0.0
    near = (labels == 1) & (depth == 0)
    assert near.sum() > 300
    res = GeometricSegmenter().segment(rgb, depth, sc.intrinsics)
    assert float(np.mean(res.index[near] == VOCABULARY.index("trunk"))) > 0.8


def test_no_own_stem_in_a_view_without_one():
    # a camera looking at a leaf, not along a stem: nothing on the contact line
    sc = Scene([Rect((0.0, 0.0, 0.15), (0.04, 0, 0), (0, 0.03, 0), colour=LEAF)])
    rgb, depth, _ = sc.render(noise_m=0.0003)
    z = depth
    own = find_own_stem(np.all(rgb == LEAF, -1), z, z > 0, sc.intrinsics, OwnStemConfig())
    assert not own.found and not own.mask.any()


def test_row_jumps_cut_across_dropouts_but_not_inside_a_surface():
    z = np.full((1, 12), 0.10)
    z[0, 6:] = 0.30
    z[0, 5] = 0.0                                   # a dropped pixel at the silhouette
    z[0, 2] = 0.0                                   # a dropout inside the near surface
    jumps = row_jumps(z, z > 0, 0.06)[0]
    assert jumps[4] and jumps[5] and jumps[6]
    assert not jumps[1] and not jumps[2] and not jumps[3] and not jumps[8]


def test_iou_over_valid_depth_counts_only_pixels_with_depth():
    truth = np.array([[1, 1, 2, 2]], np.uint8)
    pred = np.array([[1, 2, 2, 2]], np.uint8)
    depth = np.array([[0.1, 0.0, 0.1, np.nan]])
    where = valid_depth(depth, pred.shape)
    assert where.tolist() == [[True, False, True, False]]
    acc, acc_valid = IoUAccumulator(), IoUAccumulator()
    acc.add(pred, truth)
    acc_valid.add(pred, truth, where)
    assert acc.iou()["traversable"] == pytest.approx(0.5)
    assert acc_valid.iou()["traversable"] == pytest.approx(1.0)
    assert acc_valid.iou()["obstacle"] == pytest.approx(1.0)
    assert not valid_depth(None, (2, 2)).any()


def test_segment_with_ground_truth_reports_valid_depth_iou(tmp_path):
    from common.datasets import LabelFolder, write_labels
    from services.semantics.segmenter.offline import segment_source

    sc = own_stem_scene(0.005)
    rgb, depth, labels = sc.render(noise_m=0.0003)
    depth[:, :100] = 0.0                            # some pixels without depth
    k = sc.intrinsics
    frame = Frame(seq=0, stamp_ns=1, intrinsics=Intrinsics(k.fx, k.fy, k.cx, k.cy, k.width, k.height),
                  depth_scale=10000.0, depth=np.round(depth * 1e4).astype(np.uint16), rgb=rgb)
    write_labels(tmp_path / "gt" / "labels", "000000", labels)
    run = segment_source(GeometricSegmenter(), [("000000", frame, None)], tmp_path / "out",
                         LabelFolder(tmp_path / "gt"))
    summary = run.as_dict()
    assert set(run.iou) == set(run.iou_valid) == {"traversable", "obstacle", "other"}
    assert summary["iou_valid_depth_traversable"] is not None
    assert 0.0 <= summary["iou_valid_depth_traversable"] <= 1.0
    assert (tmp_path / "out" / "segment.json").read_text().count("iou_valid_depth_") == 3


def test_a_stem_beside_the_contact_line_is_seeded_near_but_not_far():
    # a stem that leaves the contact line by a few millimetres (bent, winding) is the own stem;
    # a petiole 12 cm away crossing as many pixels beside the line is centimetres off it
    near = Scene([Cylinder(body_to_camera((-0.005, 0.003, 0.2)), body_dir((0, 0, 1)), 0.005,
                           colour=GREEN_STEM, label=1)])
    rgb, depth, labels = near.render(noise_m=0.0003)
    assert find_own_stem(labels == 1, depth, depth > 0, near.intrinsics, OwnStemConfig()).found
    far = Scene([Cylinder((0, 0, 0.12), (0.3, 1, 0), 0.004, colour=GREEN_STEM, label=1)])
    rgb, depth, labels = far.render(noise_m=0.0003)
    cfg = OwnStemConfig()
    assert not find_own_stem(labels == 1, depth, depth > 0, far.intrinsics, cfg).found
    # the pixel reach alone would take it: the metric reach is what refuses it
    wide = OwnStemConfig(seed_reach_m=1.0)
    assert find_own_stem(labels == 1, depth, depth > 0, far.intrinsics, wide).found


def test_dropouts_join_a_measured_run_only_near_its_depth_but_a_blind_run_stays_whole():
    rows = np.zeros((2, 20), bool)
    measured = np.zeros((2, 20), bool)
    rows[0, 2:18] = True                 # a stem (measured 2-5) merged with a wall without depth
    measured[0, 2:6] = True
    rows[1, 4:9] = True                  # a stem nearer than the camera measures: no depth at all
    out = restrict_dropouts(rows, measured, 3)
    assert out[0, 2:9].all() and not out[0, 9:].any()
    assert (out[1] == rows[1]).all()
