"""`stembot view` of an inspection: the detector's boxes over the image, the fused pests in the
world, and the planner's inspection coverage (pure message-to-entity mapping, no Rerun needed)."""

from __future__ import annotations

import numpy as np

from cli.viewer import scene as S
from cli.viewer.draw import class_colour
from common.keys import Keys
from common.messages import (PEST_CLASSES, Detection, Detections, Intrinsics, PestEstimate, Pests, ServiceInfo)

K = Keys("stembot")
T0 = 1_700_000_000_000_000_000


def _intr() -> Intrinsics:
    return Intrinsics(fx=215.3, fy=215.3, cx=212.0, cy=120.0, width=424, height=240)


def test_detections_become_boxes_on_the_camera_image_in_their_class_colour():
    sc = S.Scene()
    dets = Detections(seq=7, stamp_ns=T0, intrinsics=_intr(), classes=list(PEST_CLASSES), backend="blob",
                      detections=[Detection(label="aphid", box=np.array([10.0, 20.0, 30.0, 26.0]), confidence=0.9,
                                            depth_m=0.1),
                                  Detection(label="beetle", box=np.array([100.0, 50.0, 108.0, 60.0]), confidence=0.75)])
    out = sc.handle(K.topic("semantics/detections"), dets.encode(), T0)
    (box,) = [e for e in out if e.path == S.DETECTIONS]
    assert box.kind == "Boxes2D"
    np.testing.assert_allclose(box.fields["mins"], [[10, 20], [100, 50]])
    np.testing.assert_allclose(box.fields["sizes"], [[20, 6], [8, 10]])
    assert box.fields["colors"] == [class_colour("aphid"), class_colour("beetle")]
    assert box.fields["labels"] == ["aphid 0.90", "beetle 0.75"]
    # a frame without detections clears the boxes
    empty = Detections(seq=8, stamp_ns=T0, intrinsics=_intr(), classes=list(PEST_CLASSES))
    (box,) = [e for e in sc.handle(K.topic("semantics/detections"), empty.encode(), T0 + 1) if e.path == S.DETECTIONS]
    assert len(box.fields["mins"]) == 0
    assert sc.stats["semantics/detections"].shown == 2 and sc.errors() == 0


def test_fused_pests_are_points_in_the_world_with_their_count():
    sc = S.Scene()
    pests = Pests(stamp_ns=T0, frame_seq=9, pests=[
        PestEstimate(id=0, label="whitefly", position=np.array([0.01, 0.02, 0.3]), confidence=0.8, sigma_m=0.01, views=3),
        PestEstimate(id=1, label="caterpillar", position=np.array([0.0, -0.01, 0.2]), confidence=0.95, sigma_m=0.001)])
    out = sc.handle(K.topic("semantics/pests"), pests.encode(), T0)
    (pts,) = [e for e in out if e.path == S.PESTS]
    np.testing.assert_allclose(pts.fields["positions"], [[0.01, 0.02, 0.3], [0.0, -0.01, 0.2]])
    assert pts.fields["labels"][0] == "0 whitefly 0.80 (3 views)"
    floor = 4 * sc.config.line_radius_m
    assert pts.fields["radii"] == [0.01, floor]  # its sigma, never too small to see
    (count,) = [e for e in out if e.path == "detector/pests"]
    assert count.kind == "Scalars"


def test_the_planners_inspection_coverage_is_plotted_and_logged_when_it_changes():
    sc = S.Scene()
    key = "stembot/stembot/info/planner"

    def info(cov, name="planner"):
        return ServiceInfo(name=name, stamp_ns=T0, stats={"coverage": cov}).encode()

    out = sc.handle(key, info(0.25), T0)
    paths = [e.path for e in out]
    assert "planner/coverage" in paths and S.LOG_PLANNER in paths
    out = sc.handle(key, info(0.252), T0 + 1)  # less than a point more: plotted, not logged again
    assert [e.path for e in out] == ["planner/coverage"]
    assert sc.handle(key, info(None), T0 + 2) == []          # no inspection: nothing to draw
    assert sc.handle("stembot/stembot/info/slam", info(0.5, "slam"), T0 + 3) == []  # another service's stats
    assert sc.errors() == 0
