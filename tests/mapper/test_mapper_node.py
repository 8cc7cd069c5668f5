"""The mapper service: through the in-process bus (a fake of Zenoh), and as its own process over
real Zenoh on loopback."""

import contextlib
import time

import numpy as np
from conftest import pose, rot_y
from test_mapper_sharing import messages

from common.bus import MemoryBus
from common.keys import Keys
from common.messages import MapDelta, MapSnapshot, Trajectory
from common.runtime import Service
from services.semantics.mapper.config import MapperConfig, OctreeConfig
from services.semantics.mapper.node import MapperNode, fetch_snapshot
from common.map_replica import MapReplica


def test_node_on_the_memory_bus_publishes_deltas_a_replica_can_follow():
    bus, keys = MemoryBus(), Keys("m1")
    cfg = MapperConfig(octree=OctreeConfig(resolution=0.005))
    got: list[MapDelta] = []
    bus.subscribe(keys.topic("map/delta"), lambda k, p: got.append(MapDelta.decode(p)))
    with Service("mapper", bus, keys, settings=cfg) as svc:
        node = MapperNode(svc, cfg)
        svc.start()
        node.delta_out.put(node.mapper.open_epoch())
        views = [pose(rot_y(0.05 * i), (0.01 * i, 0, 0)) for i in range(3)]  # each moves enough to be stored
        for i, T in enumerate(views):
            f, p, lab = messages(i, T)
            bus.put(keys.topic("semantics/labels"), lab.encode())
            bus.put(keys.topic("camera/rgbd"), f.encode())
            bus.put(keys.topic("slam/pose"), p.encode())
        bus.put(keys.topic("camera/rgbd"), b"\x93garbage")  # dropped and counted, never fatal
        deadline = time.monotonic() + 20
        while node.mapper.stats.fused < 3 and time.monotonic() < deadline:
            node.step(0.2)
        assert node.mapper.stats.fused == 3
        assert [d.seq for d in got] == [0, 1, 2, 3] and got[0].full
        replica = MapReplica()
        for d in got:
            replica.apply_delta(d)
        snap = fetch_snapshot(bus, keys)
        assert isinstance(snap, MapSnapshot) and (snap.epoch, snap.seq) == (replica.epoch, replica.seq)
        assert np.array_equal(snap.keys, replica.keys) and np.array_equal(snap.logodds, replica.logodds)
        occ = fetch_snapshot(bus, keys, occupied_only=True)
        assert 0 < len(occ.keys) < len(snap.keys)
        # a loop closure: re-integration, a new epoch opened by a full delta
        traj = Trajectory(stamp_ns=0, epoch=1, seqs=np.arange(3, dtype=np.int64), poses=np.stack(views))
        bus.put(keys.topic("slam/trajectory"), traj.encode())
        deadline = time.monotonic() + 20
        while node.mapper.stats.reintegrations == 0 and time.monotonic() < deadline:
            node.step(0.2)
        assert got[-1].full and got[-1].epoch == got[0].epoch + 1
        replica.apply_delta(got[-1])
        assert len(replica) == len(snap.keys)
        info = svc.info()
        assert info.stats["mapper"]["fused"] == 3
        assert info.stats["inputs"]["camera/rgbd"]["bad"] == 1


def test_service_process_over_zenoh_answers_snapshots_and_streams_deltas(procs, zh):
    deltas = zh.Received(MapDelta)
    with zh.listening_bus("maptest") as (bus, keys, port):
        sub = bus.subscribe(keys.topic("map/delta"), deltas)
        pubs = {t: bus.publisher(keys.topic(t), "state") for t in ("camera/rgbd", "slam/pose", "semantics/labels")}
        proc = procs.service("services.semantics.mapper", port, "maptest", "--set", "octree.resolution=0.006")
        try:
            deadline = time.monotonic() + 60
            seq = 0
            while time.monotonic() < deadline and sum(not d.full for d in deltas.items()) < 2:
                f, p, lab = messages(seq, pose(rot_y(0.02 * (seq % 5))))
                pubs["semantics/labels"].put(lab.encode())
                pubs["camera/rgbd"].put(f.encode())
                pubs["slam/pose"].put(p.encode())
                seq += 1
                time.sleep(0.1)
            snap = fetch_snapshot(bus, keys, timeout=10)
        finally:
            rc, text = procs.finish(proc)
            sub.undeclare()
    assert sum(not d.full for d in deltas.items()) >= 2, text
    assert snap.resolution == 0.006 and len(snap.keys) > 0, text
    assert rc == 0, text


def _fuse(bus, keys, node, n):
    """Put ``n`` labelled frames with their poses on the bus (the robot turning and moving along
    x) and step the node until it has fused them (20 s at most)."""
    for i in range(n):
        f, p, lab = messages(i, pose(rot_y(0.05 * i), (0.01 * i, 0, 0)))
        for key, msg in (("semantics/labels", lab), ("camera/rgbd", f), ("slam/pose", p)):
            bus.put(keys.topic(key), msg.encode())
    deadline = time.monotonic() + 20
    while node.mapper.stats.fused < n and time.monotonic() < deadline:
        node.step(0.2)
        time.sleep(0.02)


def _resume_cfg(path, every_s: float) -> MapperConfig:
    return MapperConfig(octree=OctreeConfig(resolution=0.005), resume_file=str(path), resume_every_s=every_s)


@contextlib.contextmanager
def _fused_node(keys: Keys, cfg: MapperConfig, n: int):
    """A started mapper node on a memory bus that has fused ``n`` frames."""
    bus = MemoryBus()
    with Service("mapper", bus, keys, settings=cfg) as svc:
        node = MapperNode(svc, cfg)
        svc.start()
        _fuse(bus, keys, node, n)
        yield node


def test_a_restarted_mapper_starts_from_its_resume_map(tmp_path):
    """Killed mid-mission and restarted, the mapper holds what it had mapped (not only what the
    camera sees from where the robot stands), and a damaged file is ignored, not fatal."""
    keys, path = Keys("m2"), tmp_path / "map.bin"
    cfg = _resume_cfg(path, 0.01)
    with _fused_node(keys, cfg, 2) as node:
        node._save(force=True)
        before = node.mapper.snapshot()
    assert path.is_file() and len(before.keys) > 0
    bus2 = MemoryBus()
    with Service("mapper", bus2, keys, settings=cfg) as svc2:
        again = MapperNode(svc2, cfg)
        after = again.mapper.snapshot()
        assert np.array_equal(after.keys, before.keys) and np.array_equal(after.logodds, before.logodds)
        assert again.mapper.stats.fused == 0  # loaded, not re-fused
    path.write_bytes(b"\x93 not a map")
    with Service("mapper", MemoryBus(), keys, settings=cfg) as svc3:
        assert len(MapperNode(svc3, cfg).mapper.snapshot().keys) == 0


def test_the_first_fusion_writes_the_resume_map_at_once(tmp_path):
    """A mapper killed soon after it first fused must still leave its map: the first save is not
    held back by ``resume_every_s`` (the later ones are)."""
    path = tmp_path / "map.bin"
    with _fused_node(Keys("m3"), _resume_cfg(path, 600.0), 1) as node:
        assert node.mapper.stats.fused >= 1
        assert path.is_file()
        first = path.stat().st_mtime_ns
        node._save()  # within resume_every_s of the first save: not written again
        assert path.stat().st_mtime_ns == first
