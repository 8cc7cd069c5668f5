"""The detector node over the in-process bus: detections per frame with its seq and stamp, fusion
once the frame's pose comes, a refused frame dropped, and a loop closure re-fusing."""

from __future__ import annotations

import numpy as np

from common.bus import MemoryBus
from common.keys import Keys
from common.messages import Detections, Frame, Intrinsics, Pests, Pose, Trajectory
from common.runtime import Service
from services.semantics.detector.base import Detector, DetectorError
from services.semantics.detector.config import DetectorConfig
from services.semantics.detector.node import DetectorNode

K = Intrinsics(215.0, 215.0, 211.5, 119.5, 424, 240)


def _frame(seq: int, rgb: bool = True) -> Frame:
    img = np.empty((240, 424, 3), np.uint8)
    img[:] = (52, 84, 38)  # leaf green
    yy, xx = np.mgrid[0:240, 0:424]
    for dx, dy in ((0, 0), (6, 2), (2, 7)):
        img[(xx - 200 - dx) ** 2 + (yy - 120 - dy) ** 2 <= 4] = (235, 235, 230)  # whiteflies
    return Frame(seq=seq, stamp_ns=1_000 + seq, intrinsics=K, depth_scale=10000.0,
                 depth=np.full((240, 424), 1000, np.uint16), rgb=img if rgb else None)


def _pose(seq: int, x: float = 0.0) -> Pose:
    T = np.eye(4)
    T[0, 3] = x
    return Pose(seq=seq, stamp_ns=1_000 + seq, T_world_camera=T)


def _sent(bus, keys, topic, cls):
    return [cls.decode(p) for k, p in bus.sent if k == keys.topic(topic)]


def test_frames_become_detections_and_views_fuse_into_one_pest():
    bus, keys = MemoryBus(), Keys("r1")
    with Service("detector", bus, keys) as svc:
        node = DetectorNode(svc, DetectorConfig())
        node.handle(_frame(1))
        assert _sent(bus, keys, "semantics/pests", Pests) == []  # no pose yet: not fused
        node.on_pose(_pose(1))
        node.handle(_frame(2))
        node.on_pose(_pose(2))
    dets = _sent(bus, keys, "semantics/detections", Detections)
    assert [d.seq for d in dets] == [1, 2] and dets[0].stamp_ns == 1_001 and dets[0].backend == "blob"
    assert [x.label for x in dets[0].detections] == ["whitefly"]
    pests = _sent(bus, keys, "semantics/pests", Pests)[-1]
    assert len(pests.pests) == 1 and pests.pests[0].views == 2 and pests.frame_seq == 2
    assert node.stats.fused_frames == 2


class _Refusing(Detector):
    name = "refusing"

    def detect(self, rgb, depth_m, intrinsics):
        raise DetectorError("the detector needs the RGB image; this frame has none")


def test_a_frame_the_backend_refuses_is_dropped_and_counted():
    bus, keys = MemoryBus(), Keys()
    with Service("detector", bus, keys) as svc:
        node = DetectorNode(svc, DetectorConfig(), detector=_Refusing())
        assert node.handle(_frame(1, rgb=False)) is None
    assert _sent(bus, keys, "semantics/detections", Detections) == []
    assert node.stats.bad_frames == 1


def test_a_loop_closure_re_fuses_with_the_corrected_poses():
    bus, keys = MemoryBus(), Keys()
    with Service("detector", bus, keys) as svc:
        node = DetectorNode(svc, DetectorConfig())
        node.handle(_frame(1))
        node.on_pose(_pose(1))
        node.handle(_frame(2))
        node.on_pose(_pose(2, x=0.05))  # drifted: the same colony lands 5 cm off
        assert len(node.fusion.estimates(0.0)) == 2
        node.on_trajectory(Trajectory(stamp_ns=5, seqs=np.array([2], np.int64), poses=np.eye(4)[None], epoch=1))
    pests = _sent(bus, keys, "semantics/pests", Pests)[-1]
    assert len(pests.pests) == 1 and pests.epoch == 1


def test_rendered_views_through_the_node_give_pests_where_the_truth_has_them(pest_plant, pest_scene):
    """Simulated D405 frames aimed at pests, with their true poses, through the node: the fused
    pests it publishes include true pests of their kind, each once, and most of what it
    publishes is right (7 right, 2 wrong when written, on a preset with long striped leaves
    where blobs cut by the border and parts of caterpillars once made half of them wrong)."""
    from services.semantics.detector.evaluate import score_map
    from sim.camera import D405Camera
    from sim.pests import pest_views, views_of_pests

    cam = D405Camera(424, 240, seed=3)
    bus, keys = MemoryBus(), Keys()
    seen: set[int] = set()
    with Service("detector", bus, keys) as svc:
        node = DetectorNode(svc, DetectorConfig())
        for seq, T in enumerate(views_of_pests(pest_plant.pests, 8, seed=11)):
            r = cam.render(pest_scene, T)
            node.handle(Frame(seq=seq, stamp_ns=1_000 + seq, intrinsics=cam.intrinsics, depth_scale=cam.depth_scale,
                              depth=r.depth, rgb=r.rgb))
            node.on_pose(Pose(seq=seq, stamp_ns=1_000 + seq, T_world_camera=T))
            seen.update(v.pest_id for v in pest_views(pest_scene, pest_plant.pests, cam.intrinsics, T) if v.pixels >= 4)
        node.publish()  # what the once-a-second repeat sends
    out = _sent(bus, keys, "semantics/pests", Pests)[-1]
    assert out.frame_seq == 7 and node.stats.fused_frames == 8
    score = score_map(out.pests, pest_plant.pests.pests, seen).pooled()
    assert score.tp >= 5 and score.found == score.tp, score  # no pest counted twice
    assert score.precision >= 0.7, score
