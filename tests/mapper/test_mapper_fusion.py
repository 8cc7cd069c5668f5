"""Fusion of frames, poses and labels by seq, the class mapping, the observation store, and
re-integration after a loop-closure correction."""

import numpy as np
import pytest
from conftest import pose, rot_y
from test_mapper_sharing import messages, views, wire

from common.messages import Trajectory
from services.semantics.mapper.config import FusionConfig, MapperConfig, OctreeConfig
from services.semantics.mapper.fusion import (FusionBuffer, Observation, ObservationStore, PoseHistory,
                                              class_lut, corrected_pose)
from services.semantics.mapper.logodds import decide
from services.semantics.mapper.mapper import Mapper
from common.map_replica import MapReplica
from services.semantics.mapper.temporal import TemporalConfig

NO_TEMPORAL = TemporalConfig(max_frames=0)

CLASSES = ("traversable", "obstacle")


def mapper(**fusion) -> Mapper:
    return Mapper(MapperConfig(octree=OctreeConfig(resolution=0.005), fusion=FusionConfig(**fusion)), epoch=3)


def test_a_frame_fuses_once_when_its_pose_and_labels_are_both_there_in_any_order():
    buf = FusionBuffer(FusionConfig(), CLASSES)
    f, p, lab = messages(5, pose())
    f2, p2, lab2 = messages(6, pose())
    assert buf.add_labels(lab) == [] and buf.add_pose(p2) == [] and buf.add_pose(p) == []
    (obs,) = buf.add_frame(f)
    assert obs.seq == 5 and obs.depth.shape == f.depth.shape
    assert buf.add_frame(f) == []  # its pose and labels were used up
    assert buf.add_frame(f2) == []
    (obs2,) = buf.add_labels(lab2)
    assert obs2.seq == 6


def test_lost_poses_are_never_fused():
    m = mapper()
    f, p, lab = messages(1, pose())
    p.state = "lost"
    assert m.on_frame(f) == [] and m.on_labels(lab) == [] and m.on_pose(p) == []
    assert m.stats.fused == 0 and m.buffer.lost_poses == 1


def test_class_mapping_and_confidence():
    seg = ["leaves", "trunk", "sky", "light", "wall", "curtain", "grate"]
    lut = class_lut(seg, CLASSES, {"trunk": "traversable", "leaves": "obstacle"})
    assert lut[:7].tolist() == [1, 0, -1, -1, -1, -1, -1] and lut[255] == -1
    buf = FusionBuffer(FusionConfig(min_confidence=0.9), CLASSES)
    f, p, lab = messages(1, pose())
    lab.confidence[:, : lab.index.shape[1] // 2] = 0.5  # the left half is not confident
    buf.add_frame(f), buf.add_pose(p)
    (obs,) = buf.add_labels(lab)
    half = lab.index.shape[1] // 2
    assert (obs.classes[:, :half] == -1).all()
    right = obs.classes[:, half:]
    assert set(np.unique(right)) <= {-1, 0, 1}
    assert ((lab.index[:, half:] == seg.index("wall")) == (right == -1)).all()


def test_only_confident_labels_hit_but_all_depth_clears():
    m = mapper(min_confidence=0.99)  # the test labels are 0.95: no hits at all
    f, p, lab = messages(1, pose())
    m.on_frame(f), m.on_labels(lab)
    (d,) = m.on_pose(p)
    assert len(d.keys) > 1000
    assert (decide(d.logodds) == 0).all()


def test_the_class_map_is_configuration():
    m = mapper(class_map={"trunk": "obstacle"})
    f, p, lab = messages(1, pose())
    m.on_frame(f), m.on_labels(lab), m.on_pose(p)
    _, cls = m.tree.occupied()
    assert len(cls) and (cls == 2).all()  # stems are obstacles now, leaves are ignored


def test_buffers_are_bounded():
    buf = FusionBuffer(FusionConfig(buffer_frames=3, buffer_meta=2), CLASSES)
    for i in range(10):
        f, p, lab = messages(i, pose())
        buf.add_frame(f)
        buf.add_pose(p)
    assert len(buf.frames) == 3 and len(buf.poses) == 2
    _, _, lab = messages(9, pose())
    assert len(buf.add_labels(lab)) == 1  # the newest survived
    _, _, lab = messages(1, pose())
    assert buf.add_labels(lab) == []  # the oldest was forgotten


def _obs(seq: int, x: float) -> Observation:
    T = pose(None, (x, 0, 0))
    return Observation(seq, seq, np.zeros((2, 2), np.uint16), 1000.0, 1, 1, 0, 0, np.zeros((2, 2), np.int8), T)


def test_store_keeps_moving_views_and_thins_old_ones():
    st = ObservationStore(max_items=6, min_motion=0.01)
    assert st.add(_obs(0, 0.0)) and not st.add(_obs(1, 0.001))  # did not move
    for i in range(2, 30):
        st.add(_obs(i, 0.02 * i))
    seqs = [o.seq for o in st.items]
    assert len(seqs) <= 6 and seqs[0] == 0 and seqs[-1] == 29  # spans the whole mission
    assert seqs == sorted(seqs)


def test_corrected_pose_follows_the_nearest_keyframe():
    hist = PoseHistory()
    old_kf = pose(rot_y(0.1), (0.1, 0, 0))
    hist.add(10, old_kf)
    new_kf = pose(rot_y(0.12), (0.1, 0.02, 0))
    frame_old = old_kf @ pose(None, (0, 0, 0.05))  # 5 cm ahead of the keyframe
    got = corrected_pose(12, frame_old, np.array([10, 40]), np.stack([new_kf, pose()]), hist)
    np.testing.assert_allclose(got, new_kf @ pose(None, (0, 0, 0.05)), atol=1e-12)
    np.testing.assert_allclose(corrected_pose(40, frame_old, np.array([10, 40]), np.stack([new_kf, pose()]), hist),
                               pose())
    unknown = PoseHistory()
    np.testing.assert_allclose(corrected_pose(12, frame_old, np.array([10]), new_kf[None], unknown), frame_old)


def _drift(i: int) -> np.ndarray:
    return pose(None, (0.003 * i, -0.002 * i, 0.0))  # odometry drifts 3.6 mm per frame


def test_reintegration_after_a_loop_closure_rebuilds_under_the_corrected_poses():
    gt = views(5)
    drifted = [_drift(i) @ T for i, T in enumerate(gt)]
    # certain hits: with noise-weighted ones the drifted frames' inconsistent hits mostly do not
    # add up, so the smear is smaller (that model: test_mapper_noise_model.py); no temporal depth
    # filter: it averages each frame with the previous one under the poses of the moment, so the
    # stored depth itself would differ between drifted and true poses (test_mapper_temporal.py)
    m = mapper(store_min_motion=0.0, noise_weighted_hits=False, temporal=NO_TEMPORAL)
    replica = MapReplica()
    replica.apply_delta(wire(m.open_epoch()))
    for i, (T_gt, T_est) in enumerate(zip(gt, drifted)):
        f, _, lab = messages(i, T_gt)  # the images are what the camera really saw
        _, p, _ = messages(i, T_est)  # the pose is the drifted estimate
        m.on_frame(f), m.on_labels(lab)
        for d in m.on_pose(p):
            replica.apply_delta(wire(d))
    epoch = m.epoch
    smeared = m.tree.voxels()
    # every frame was a keyframe: the correction gives the true poses back
    traj = Trajectory(stamp_ns=0, epoch=1, seqs=np.arange(5, dtype=np.int64), poses=np.stack(gt))
    (full,) = m.on_trajectory(wire(traj))
    assert full.full and full.epoch == epoch + 1 and full.seq == 0
    # the same as a map built with the true poses from the start
    ref = mapper(noise_weighted_hits=False, temporal=NO_TEMPORAL)
    for i, T in enumerate(gt):
        f, p, lab = messages(i, T)
        ref.on_frame(f), ref.on_labels(lab), ref.on_pose(p)
    for a, b in zip(m.tree.voxels(), ref.tree.voxels()):
        assert np.array_equal(a, b)
    # the drift had moved the surfaces: the map before the correction was another one
    assert not all(np.array_equal(x, y) for x, y in zip(smeared, ref.tree.voxels()))
    # a replica follows through the full delta, and later deltas continue the new epoch
    replica.apply_delta(wire(full))
    f, p, lab = messages(5, views(6)[5])
    m.on_frame(f), m.on_labels(lab)
    (d,) = m.on_pose(p)
    assert (d.epoch, d.seq) == (epoch + 1, 1)
    replica.apply_delta(wire(d))
    ri, rv = replica.voxels()
    ki, kv = m.tree.voxels()
    assert np.array_equal(ri, ki) and np.array_equal(rv, kv)


def test_reintegration_moves_non_keyframes_with_their_keyframe():
    gt = views(6)
    drifted = [_drift(i) @ T for i, T in enumerate(gt)]
    m = mapper(store_min_motion=0.0)
    for i, (T_gt, T_est) in enumerate(zip(gt, drifted)):
        f, _, lab = messages(i, T_gt)
        _, p, _ = messages(i, T_est)
        m.on_frame(f), m.on_labels(lab), m.on_pose(p)

    def stem_error(tree):
        pts, cls = tree.occupied()
        s = pts[cls == 1]
        return float(np.abs(np.hypot(s[:, 0] - 0.01, s[:, 2] - 0.12) - 0.008).mean())

    before = stem_error(m.tree)
    kf = [0, 2, 4]  # SLAM keyframes: every other frame
    m.on_trajectory(Trajectory(stamp_ns=0, epoch=1, seqs=np.array(kf, np.int64), poses=np.stack([gt[k] for k in kf])))
    after = stem_error(m.tree)
    assert after < 0.6 * before
    # a pose tracked before the closure that arrives after it is corrected too
    f, _, lab = messages(6, views(7)[6])
    _, p, _ = messages(6, _drift(6) @ views(7)[6])
    p.epoch = 0
    m.on_frame(f), m.on_labels(lab), m.on_pose(p)
    np.testing.assert_allclose(m.store.items[-1].T_world_camera[:3, 3], (gt[4] @ np.linalg.inv(drifted[4]) @ p.T_world_camera)[:3, 3])


@pytest.mark.parametrize("key, value", [("octree.free_level", "3"), ("fusion.min_confidence", "2"),
                                        ("fusion.temporal.gate_k", "0"), ("fusion.noise.window", "0"),
                                        ("snapshot_every", "-1")])
def test_every_section_of_the_config_checks_itself(key, value):
    """``MapperConfig`` and its nested sections are ``ConfigSection``s: a bad value at any depth is
    one ``ConfigError`` when the config is resolved, as for every service."""
    from common.config import load_config
    from common.errors import ConfigError

    assert load_config(MapperConfig).octree.hit_chord  # the defaults resolve
    with pytest.raises(ConfigError):
        load_config(MapperConfig, overrides={key: value})
