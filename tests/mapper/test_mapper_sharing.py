"""Deltas, snapshots and replicas: a second copy rebuilds the exact map from a snapshot plus the
deltas after it, also after it missed a delta (gap -> resync from a snapshot); messages survive
their wire encoding."""

import numpy as np
from conftest import intrinsics, pose, render, rot_y

from common.messages import Frame, Intrinsics, Labels, MapDelta, MapSnapshot, Pose, SEGMENTER_CLASSES
from services.semantics.mapper.config import MapperConfig, OctreeConfig
from services.semantics.mapper.mapper import Mapper
from common.map_replica import APPLIED, DUPLICATE, GAP, STALE, MapReplica

W, H = 96, 64
SCALE = 10000.0


def messages(seq: int, T: np.ndarray, classes=SEGMENTER_CLASSES):
    """Frame, Pose and Labels of one analytic view (stem -> 'trunk', leaf -> 'leaves')."""
    depth, lab = render(W, H, T, wall_z=0.3)
    fx, fy, cx, cy = intrinsics(W, H)
    frame = Frame(seq=seq, stamp_ns=seq * 1000, intrinsics=Intrinsics(fx, fy, cx, cy, W, H), depth_scale=SCALE,
                  depth=np.round(depth * SCALE).astype(np.uint16))
    index = np.full((H, W), 255, np.uint8)
    index[lab == 0] = classes.index("trunk")
    index[lab == 1] = classes.index("leaves")
    index[lab == -1] = classes.index("wall")
    labels = Labels(seq=seq, stamp_ns=seq * 1000, classes=list(classes), index=index,
                    confidence=np.full((H, W), 0.95, np.float32))
    return frame, Pose(seq=seq, stamp_ns=seq * 1000, T_world_camera=T), labels


def views(n: int):
    return [pose(rot_y(0.04 * i), (0.004 * i, 0.002 * i, 0.0)) for i in range(n)]


def make_mapper(**kw) -> Mapper:
    return Mapper(MapperConfig(octree=OctreeConfig(resolution=0.005), **kw), epoch=7)


def wire(msg):
    return type(msg).decode(msg.encode())


def same_map(replica: MapReplica, mapper: Mapper) -> bool:
    ki, kv = mapper.tree.voxels()
    ri, rv = replica.voxels()
    return np.array_equal(ki, ri) and np.array_equal(kv, rv)


def test_replica_rebuilds_the_exact_map_from_snapshot_and_deltas():
    m = make_mapper()
    deltas = [wire(m.open_epoch())]
    vs = views(5)
    for i, T in enumerate(vs[:2]):
        f, p, lab = messages(i, T)
        assert m.on_frame(f) == [] and m.on_labels(lab) == []
        deltas += [wire(d) for d in m.on_pose(p)]  # the third piece completes the frame
    snap = wire(m.snapshot())
    assert isinstance(snap, MapSnapshot) and snap.seq == 2
    for i, T in enumerate(vs[2:], start=2):
        for msg in messages(i, T):
            deltas += [wire(d) for d in getattr(m, {"Frame": "on_frame", "Pose": "on_pose",
                                                    "Labels": "on_labels"}[type(msg).__name__])(msg)]
    assert [d.seq for d in deltas] == [0, 1, 2, 3, 4, 5] and deltas[0].full
    # a late joiner: snapshot at seq 2, then the deltas (including ones it already has)
    late = MapReplica()
    assert late.apply_snapshot(snap) == APPLIED
    results = [late.apply_delta(d) for d in deltas[1:]]
    assert results == [DUPLICATE, DUPLICATE, APPLIED, APPLIED, APPLIED]
    assert same_map(late, m)
    # from the beginning: the full delta, then every delta; applying one twice changes nothing
    early = MapReplica()
    for d in deltas:
        assert early.apply_delta(d) == APPLIED
    assert early.apply_delta(deltas[3]) == DUPLICATE
    assert same_map(early, m) and not early.needs_resync
    pts, cls = early.occupied()
    assert (cls == 1).any() and (cls == 2).any()
    assert len(early.centroids("traversable")) == (cls == 1).sum()


def test_a_missed_delta_is_a_gap_and_a_snapshot_heals_it():
    m = make_mapper()
    replica = MapReplica()
    replica.apply_delta(wire(m.open_epoch()))
    deltas = []
    for i, T in enumerate(views(6)):
        f, p, lab = messages(i, T)
        m.on_frame(f), m.on_labels(lab)
        deltas += [wire(d) for d in m.on_pose(p)]
    assert replica.apply_delta(deltas[0]) == APPLIED
    # deltas[1] is lost on the way
    assert replica.apply_delta(deltas[2]) == GAP and replica.needs_resync
    assert replica.apply_delta(deltas[3]) == GAP
    assert not same_map(replica, m)
    # the consumer asks for a snapshot, answered at seq 3 (a mapper that has fused the same three
    # frames); deltas[3..] arrive after it, one of them while the replica still waits
    m2 = make_mapper()
    for i, T in enumerate(views(3)):
        f, p, lab = messages(i, T)
        m2.on_frame(f), m2.on_labels(lab), m2.on_pose(p)
    snap_at_3 = wire(m2.snapshot())
    assert (snap_at_3.epoch, snap_at_3.seq) == (m.epoch, deltas[2].seq)
    assert replica.apply_snapshot(snap_at_3) == APPLIED
    assert not replica.needs_resync and replica.seq == deltas[3].seq  # the kept delta was replayed
    for d in deltas[4:]:
        assert replica.apply_delta(d) == APPLIED
    assert same_map(replica, m)


def test_epochs_full_deltas_and_stale_messages():
    m = make_mapper()
    r = MapReplica()
    assert r.apply_delta(wire(m.open_epoch())) == APPLIED
    f, p, lab = messages(0, views(1)[0])
    m.on_frame(f), m.on_labels(lab)
    (d1,) = [wire(d) for d in m.on_pose(p)]
    old_epoch = m.epoch
    full = wire(m.open_epoch(m.epoch + 1))
    assert full.full and full.seq == 0 and full.epoch == old_epoch + 1
    assert r.apply_delta(full) == APPLIED and r.epoch == old_epoch + 1
    assert r.apply_delta(d1) == STALE  # a delta of the previous epoch, late
    assert same_map(r, m)
    # a delta of a newer epoch whose full opening was missed: gap
    r2 = MapReplica()
    r2.apply_delta(wire(m.open_epoch(m.epoch)))
    nxt = MapDelta(epoch=m.epoch + 5, seq=3, stamp_ns=0, resolution=m.tree.resolution, classes=m.classes,
                   keys=np.zeros((0, 3), np.int32), logodds=np.zeros((0, 2), np.float32))
    assert r2.apply_delta(nxt) == GAP and r2.needs_resync


def test_periodic_full_deltas_heal_without_a_query():
    m = make_mapper(snapshot_every=2)
    r = MapReplica()
    out = []
    for i, T in enumerate(views(4)):
        f, p, lab = messages(i, T)
        m.on_frame(f), m.on_labels(lab)
        out += [wire(d) for d in m.on_pose(p)]
    assert [d.full for d in out] == [False, True, False, True]
    assert r.apply_delta(out[2]) == GAP  # joined late, missed the start
    assert r.apply_delta(out[3]) == APPLIED and same_map(r, m)


def test_float16_deltas_are_close_but_smaller():
    m = Mapper(MapperConfig(octree=OctreeConfig(resolution=0.005), delta_dtype="float16"), epoch=1)
    f, p, lab = messages(0, views(1)[0])
    m.on_frame(f), m.on_labels(lab)
    (d,) = m.on_pose(p)
    assert d.logodds.dtype == np.float16
    r = MapReplica()
    r.apply_delta(wire(m.open_epoch()))
    _, kv = m.tree.voxels()
    np.testing.assert_allclose(r.logodds, kv, atol=2e-3)


def test_snapshot_occupied_only():
    m = make_mapper()
    f, p, lab = messages(0, views(1)[0])
    m.on_frame(f), m.on_labels(lab), m.on_pose(p)
    full, occ = m.snapshot(), m.snapshot(occupied_only=True)
    assert 0 < len(occ.keys) < len(full.keys)
    assert (np.asarray(occ.logodds).max(axis=1) >= 0).all()
