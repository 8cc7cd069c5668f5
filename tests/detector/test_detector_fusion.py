"""Fusion of detections into 3D pests: two views of one colony count once, distinct pests stay
apart, and a loop closure that moves the poses re-fuses every observation."""

from __future__ import annotations

import numpy as np

from common.messages import Detection, Intrinsics
from services.semantics.detector.config import FusionConfig
from services.semantics.detector.fusion import PestFusion
from sim.camera import D405Camera
from sim.pests import pest_views, views_of_pests

K = Intrinsics(215.0, 215.0, 212.0, 120.0, 424, 240)


def _look_at(eye, target) -> np.ndarray:
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = eye
    return T


def _detection_of(point, T, label="aphid", half_px=4.0, conf=0.8) -> Detection:
    """The box a perfect detector gives for a pest at ``point`` seen from ``T``."""
    p = np.linalg.inv(T) @ np.append(point, 1.0)
    u, v = K.fx * p[0] / p[2] + K.cx + 0.5, K.fy * p[1] / p[2] + K.cy + 0.5
    return Detection(label, np.array([u - half_px, v - half_px, u + half_px, v + half_px]), conf, float(p[2]), 0.004)


PEST = np.array([0.05, 0.02, 0.40])
VIEWS = [_look_at(np.array([0.05, -0.12, 0.42]), PEST), _look_at(np.array([0.14, -0.06, 0.36]), PEST),
         _look_at(np.array([-0.04, -0.09, 0.45]), PEST)]


def test_two_views_of_one_pest_count_once_and_gain_confidence():
    f = PestFusion()
    f.add([_detection_of(PEST, VIEWS[0])], K, VIEWS[0], seq=1)
    f.add([_detection_of(PEST, VIEWS[1])], K, VIEWS[1], seq=2)
    est = f.estimates(0.0)
    assert len(est) == 1
    e = est[0]
    assert e.views == 2 and (e.first_seq, e.last_seq) == (1, 2)
    assert np.linalg.norm(e.position - PEST) < 0.003
    assert e.confidence > 0.8  # two independent views of 0.8: 0.96
    msg = f.message(stamp_ns=7)
    assert len(msg.pests) == 1 and msg.frame_seq == 2


def test_a_model_backends_own_class_names_reach_the_pests_message():
    f = PestFusion()
    for seq in (1, 2):
        f.add([_detection_of(PEST, VIEWS[seq - 1], "spider_mite")], K, VIEWS[seq - 1], seq=seq)
    msg = f.message(stamp_ns=1)
    assert "spider_mite" in msg.classes and msg.pests[0].label == "spider_mite"
    msg.encode()


def test_distinct_pests_and_kinds_stay_apart():
    other = PEST + np.array([0.04, 0.0, 0.0])
    f = PestFusion()
    for s, T in enumerate(VIEWS):
        f.add([_detection_of(PEST, T), _detection_of(other, T), _detection_of(PEST, T, "whitefly")], K, T, seq=s)
    est = f.estimates(0.0)
    assert sorted(e.label for e in est) == ["aphid", "aphid", "whitefly"]
    aph = sorted((e for e in est if e.label == "aphid"), key=lambda e: e.position[0])
    assert np.linalg.norm(aph[0].position - PEST) < 0.004 and np.linalg.norm(aph[1].position - other) < 0.004
    assert all(e.views == 3 for e in est)


def test_a_detection_without_depth_is_not_fused_and_weak_evidence_is_not_reported():
    f = PestFusion(FusionConfig(min_confidence=0.5))
    d = _detection_of(PEST, VIEWS[0])
    f.add([Detection("aphid", d.box, 0.9, 0.0)], K, VIEWS[0], seq=1)
    assert f.estimates(0.0) == []
    f.add([_detection_of(PEST, VIEWS[0], conf=0.3)], K, VIEWS[0], seq=2)
    assert f.estimates() == [] and len(f.estimates(0.0)) == 1
    f.add([_detection_of(PEST, VIEWS[1], conf=0.3)], K, VIEWS[1], seq=3)
    assert len(f.estimates()) == 1  # 1 - 0.7^2 = 0.51: two weak views make a report


def test_a_loop_closure_re_fuses_with_the_corrected_poses():
    shift = np.eye(4)
    shift[:3, 3] = [0.0, 0.0, 0.05]  # the drifted second pose was 5 cm off
    f = PestFusion()
    f.add([_detection_of(PEST, VIEWS[0])], K, VIEWS[0], seq=1)
    f.add([_detection_of(PEST, VIEWS[1])], K, shift @ VIEWS[1], seq=2)
    assert len(f.estimates(0.0)) == 2  # the drift split one pest in two
    f.refuse({1: VIEWS[0], 2: VIEWS[1]}.get)
    assert len(f.estimates(0.0)) == 1
    f.refuse({1: VIEWS[0]}.get)  # a frame whose pose is gone drops out
    assert f.estimates(0.0)[0].views == 1


def test_views_of_one_simulated_colony_fuse_to_one_pest(pest_plant, pest_scene):
    """The truth boxes of rendered frames (a perfect detector) through fusion: each pest seen in
    several frames is one estimate, on it."""
    cam = D405Camera(424, 240, noise=False)
    k = cam.intrinsics
    f = PestFusion()
    seen: dict[int, int] = {}
    for seq, T in enumerate(views_of_pests(pest_plant.pests, 12, seed=4)):
        views = [v for v in pest_views(pest_scene, pest_plant.pests, k, T) if v.pixels >= 6]
        for v in views:
            seen[v.pest_id] = seen.get(v.pest_id, 0) + 1
        size = [pest_plant.pests.pests[v.pest_id].extent_m * 2 for v in views]
        f.add([Detection(v.kind, np.array(v.box, float), 0.9, v.depth_m, s) for v, s in zip(views, size)], k, T, seq)
    multi = [i for i, n in seen.items() if n >= 2]
    assert len(multi) >= 2
    est = f.estimates(0.0)
    for i in multi:
        p = pest_plant.pests.pests[i]
        near = [e for e in est if e.label == p.kind and np.linalg.norm(e.position - p.position) <= p.extent_m + 0.01]
        assert len(near) == 1, (p.kind, p.extent_m, [np.linalg.norm(e.position - p.position) for e in est
                                                     if e.label == p.kind])


def test_a_weak_single_view_waits_for_a_second_view_and_a_strong_one_does_not():
    f = PestFusion(FusionConfig(min_confidence=0.5, single_view_confidence=0.9))
    f.add([_detection_of(PEST, VIEWS[0], conf=0.8)], K, VIEWS[0], seq=1)
    assert f.estimates() == [] and f.best_views() == {}  # one frame of 0.8: not yet a report
    assert len(f.estimates(0.5)) == 1  # an explicit floor lists it
    f.add([_detection_of(PEST, VIEWS[1], conf=0.8)], K, VIEWS[1], seq=2)
    assert [e.views for e in f.estimates()] == [2]  # seen again from another pose: reported
    g = PestFusion(FusionConfig(min_confidence=0.5, single_view_confidence=0.9))
    g.add([_detection_of(PEST, VIEWS[0], conf=0.95)], K, VIEWS[0], seq=1)
    assert [e.views for e in g.estimates()] == [1]
    h = PestFusion(FusionConfig(single_view_confidence=0.9))  # two boxes of one frame are one view
    h.add([_detection_of(PEST, VIEWS[0], conf=0.8), _detection_of(PEST, VIEWS[0], conf=0.8)], K, VIEWS[0], seq=1)
    assert h.estimates() == []
