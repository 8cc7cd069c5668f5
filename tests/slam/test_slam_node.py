"""The SLAM node over the in-process bus: frames in, poses and trajectories out."""

import threading
import time

import numpy as np

from common.bus import MemoryBus
from common.keys import Keys
from common.messages import Frame, Intrinsics, Pose, Trajectory
from common.runtime import Service
from services.slam.backend import SlamBackend, KeyframePose, PoseEstimate, TrackingState, TrajectoryUpdate
from services.slam.config import SlamConfig
from services.slam.node import SlamNode

from slam_fixtures import pyramid_depth

K = Intrinsics(fx=200.0, fy=200.0, cx=63.5, cy=47.5, width=128, height=96)


def _frame(seq, stamp_ns, depth=None):
    return Frame(seq=seq, stamp_ns=stamp_ns, intrinsics=K, depth_scale=10000.0,
                 depth=pyramid_depth() if depth is None else depth)


def _sent(bus, keys, topic, cls):
    return [cls.decode(p) for k, p in bus.sent if k == keys.topic(topic)]


def test_publishes_a_pose_per_frame_and_drops_bad_frames():
    bus, keys = MemoryBus(), Keys("r1")
    with Service("slam", bus, keys) as svc:
        node = SlamNode(svc, SlamConfig())
        for i in range(3):
            node.handle(_frame(i, 1_000_000 + i * 33_000_000))
        node.handle(_frame(9, 10))  # older than the previous frame: dropped, not fatal
        # blank for longer than the constant-velocity prediction may carry (tracking.coast_max_s)
        node.handle(_frame(3, 1_000_000 + 2 * 33_000_000 + 600_000_000, depth=np.zeros((96, 128), np.uint16)))
    poses = _sent(bus, keys, "slam/pose", Pose)
    assert [p.seq for p in poses] == [0, 1, 2, 3]
    assert [p.state for p in poses] == ["ok", "ok", "ok", "lost"]
    assert poses[1].inliers > 100 and poses[1].latency_ms > 0
    assert np.allclose(poses[2].T_world_camera, np.eye(4), atol=1e-3)
    assert node.stats.bad_frames == 1 and node.stats.lost == 1


class _LoopingBackend(SlamBackend):
    """A backend double that reports a loop closure on its third frame."""

    name = "double"

    def __init__(self):
        self.n = 0
        self._update = None

    def process(self, frame):
        self.n += 1
        if self.n == 3:
            self._update = TrajectoryUpdate(frame.stamp_ns, [KeyframePose(0, 0, 0, np.eye(4)),
                                                            KeyframePose(1, 2, frame.stamp_ns, np.eye(4))])
        return PoseEstimate(frame.seq, frame.stamp_ns, np.eye(4), TrackingState.OK, 10, 0.001,
                            loop_closed=self.n == 3)

    def trajectory_updates(self):
        u, self._update = self._update, None
        return u

    def keyframes(self):
        return []

    def trajectory(self):
        return []

    def reset(self):
        pass


def test_trajectory_after_loop_closure_starts_a_new_epoch():
    bus, keys = MemoryBus(), Keys()
    with Service("slam", bus, keys) as svc:
        node = SlamNode(svc, SlamConfig(), backend=_LoopingBackend())
        for i in range(5):
            node.handle(_frame(i, 1 + i))
    trajs = _sent(bus, keys, "slam/trajectory", Trajectory)
    poses = _sent(bus, keys, "slam/pose", Pose)
    assert len(trajs) == 1 and trajs[0].epoch == 1 and list(trajs[0].seqs) == [0, 2]
    assert [p.epoch for p in poses] == [0, 0, 1, 1, 1]


def test_worker_takes_the_newest_frame_only():
    bus, keys = MemoryBus(), Keys()
    with Service("slam", bus, keys) as svc:
        node = SlamNode(svc, SlamConfig())
        svc.start()
        worker = threading.Thread(target=node.run, daemon=True)
        worker.start()
        # A burst much faster than processing: the slot of one keeps only the newest.
        for i in range(30):
            bus.put(keys.topic("camera/rgbd"), _frame(i, 1_000 + i * 1_000_000).encode())
        bus.put(keys.topic("camera/rgbd"), b"garbage")  # logged, counted, dropped
        bus.put(keys.topic("camera/rgbd"), _frame(99, 10_000_000_000).encode())
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            seqs = [p.seq for p in _sent(bus, keys, "slam/pose", Pose)]
            if 99 in seqs:
                break
            time.sleep(0.05)
        svc.stop()
        worker.join(5)
    seqs = [p.seq for p in _sent(bus, keys, "slam/pose", Pose)]
    assert seqs[-1] == 99
    assert len(seqs) < 31  # frames that arrived while one was processed were dropped
    assert seqs == sorted(seqs)


class _BrokenBackend(_LoopingBackend):
    def process(self, frame):
        if frame.seq == 1:
            raise np.linalg.LinAlgError("singular")
        return super().process(frame)


def test_a_backend_exception_does_not_stop_the_node():
    bus, keys = MemoryBus(), Keys()
    with Service("slam", bus, keys) as svc:
        node = SlamNode(svc, SlamConfig(), backend=_BrokenBackend())
        for i in range(3):
            node.handle(_frame(i, 1 + i))
    assert [p.seq for p in _sent(bus, keys, "slam/pose", Pose)] == [0, 2]
    assert node.stats.errors == 1 and svc.errors == 1


def test_resume_file_round_trip_and_bad_files_are_ignored(tmp_path):
    import numpy as np

    from services.slam.resume import load_resume_pose, save_resume_pose

    path = str(tmp_path / "resume.json")
    assert load_resume_pose(path) is None
    T = np.eye(4)
    T[:3, 3] = [0.01, 0.02, 0.3]
    save_resume_pose(path, T, 123)
    assert np.allclose(np.array(load_resume_pose(path)).reshape(4, 4), T)
    (tmp_path / "resume.json").write_text("{not json")
    assert load_resume_pose(path) is None


class _BlindBackend(_LoopingBackend):
    """Frames 2-4 carried by the commanded motion alone (a view blocked by a branch), then
    registered again; then blind once more and lost."""

    def process(self, frame):
        state, reason, blind = TrackingState.OK, "", False
        if 2 <= frame.seq <= 4 or frame.seq >= 6:
            blind = True
            reason = f"dead reckoning (too few inliers (0 < 40); {10 * frame.seq} mm since the last registered frame)"
        if frame.seq == 8:
            state, reason, blind = TrackingState.LOST, "too few inliers (0 < 40)", False
        return PoseEstimate(frame.seq, frame.stamp_ns, np.eye(4), state, 0, 0.001, reason=reason,
                            dead_reckoning=blind)


def _logged(caplog, backend, frames: int) -> list[str]:
    """The slam service's log messages while a node hands ``frames`` frames to ``backend``."""
    import logging
    bus, keys = MemoryBus(), Keys()
    with caplog.at_level(logging.INFO, logger="slam"):
        with Service("slam", bus, keys) as svc:
            node = SlamNode(svc, SlamConfig(), backend=backend)
            for i in range(frames):
                node.handle(_frame(i, 1 + i))
    return caplog.messages


def test_a_dead_reckoning_stretch_is_logged_where_it_starts_and_ends(caplog):
    lines = [m for m in _logged(caplog, _BlindBackend(), 9) if "dead reckoning from" in m or "registered again" in m or "lost" in m]
    assert lines[0].startswith("dead reckoning from frame 2")
    assert lines[1].startswith("registered again at frame 5 after dead reckoning") and "40 mm" in lines[1]
    assert lines[2].startswith("dead reckoning from frame 6")
    assert lines[3].startswith("tracking lost at frame 8")  # lost ends the stretch: no "registered again"
    assert len(lines) == 4, lines


class _LeaningBackend(_LoopingBackend):
    """A backend whose learnt slide axis settles at 0.28 rad from body z over frames 3-6."""

    class _Axis:
        angle_rad = 0.0

    def __init__(self):
        super().__init__()
        self.slide_axis = self._Axis()

    def process(self, frame):
        self.slide_axis.angle_rad = [0.0, 0.0, 0.0, 0.2, 0.27, 0.28, 0.29, 0.29][frame.seq]
        return PoseEstimate(frame.seq, frame.stamp_ns, np.eye(4), TrackingState.OK, 200, 0.001)


def test_the_learnt_slide_axis_is_logged_when_it_changes(caplog):
    lines = [m for m in _logged(caplog, _LeaningBackend(), 8) if "slide axis" in m]
    assert lines == ["slide axis learnt: 0.200 rad from body z (the body's lean)",
                     "slide axis learnt: 0.270 rad from body z (the body's lean)"], lines


# -- resume files: nothing lost on a crash or a full disk (issue 22, point 5) ------------------------
def _resume_files(tmp_path):
    """A resume pose and map as a run of the node leaves them."""
    path = str(tmp_path / "resume.json")
    bus, keys = MemoryBus(), Keys()
    with Service("slam", bus, keys) as svc:
        node = SlamNode(svc, SlamConfig(resume_file=path))
        for i in range(3):
            node.handle(_frame(i, 1_000_000 + i * 33_000_000))
    return path


def test_torn_or_empty_resume_files_give_one_warning_and_a_fresh_start(tmp_path, caplog):
    import logging

    from services.slam.node import build, load_resume_map, load_resume_pose

    path = _resume_files(tmp_path)
    whole_map = (tmp_path / "resume.json.map.npz").read_bytes()
    whole_pose = (tmp_path / "resume.json").read_bytes()
    assert load_resume_map(path) is not None and load_resume_pose(path) is not None
    for map_bytes, pose_bytes in ((b"", whole_pose), (whole_map[: len(whole_map) // 2], whole_pose),
                                  (whole_map[:-7], b""), (b"PK\x03\x04", whole_pose[:40])):
        (tmp_path / "resume.json.map.npz").write_bytes(map_bytes)
        (tmp_path / "resume.json").write_bytes(pose_bytes)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="slam"):
            with Service("slam", MemoryBus(), Keys()) as svc:
                assert callable(build(svc, SlamConfig(resume_file=path)))  # no crash at start
        warnings = [r for r in caplog.records if r.levelno == logging.WARNING and "ignoring resume" in r.getMessage()]
        assert len(warnings) == 1, [r.getMessage() for r in warnings]
        assert load_resume_map(path) is None


def test_a_resume_pose_that_is_not_rigid_is_ignored(tmp_path):
    from services.slam.resume import load_resume_pose, save_resume_pose

    path = str(tmp_path / "resume.json")
    save_resume_pose(path, np.diag([2.0, 2.0, 2.0, 1.0]), 1)
    assert load_resume_pose(path) is None  # else every pose the service publishes would be refused


def test_a_resume_write_error_is_logged_and_the_poses_go_on(tmp_path, caplog, monkeypatch):
    import errno
    import logging
    import os

    from services.slam import resume as slam_resume

    for path in (str(tmp_path / "gone" / "resume.json"), _resume_files(tmp_path)):
        before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
        real_fsync = os.fsync

        def full_disk(fd, _real=real_fsync):
            if path.endswith("resume.json") and "gone" not in path:
                raise OSError(errno.ENOSPC, "No space left on device")
            return _real(fd)

        monkeypatch.setattr(slam_resume.os, "fsync", full_disk)
        bus, keys = MemoryBus(), Keys()
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="slam"):
            with Service("slam", bus, keys) as svc:
                node = SlamNode(svc, SlamConfig(resume_file=path))
                for i in range(4):
                    node.handle(_frame(i, 1_000_000 + i * 33_000_000))
        monkeypatch.setattr(slam_resume.os, "fsync", real_fsync)
        assert [p.seq for p in _sent(bus, keys, "slam/pose", Pose)] == [0, 1, 2, 3]
        assert node.stats.resume_write_errors >= 1
        assert any("could not write the resume files" in m for m in caplog.messages), caplog.messages
        after = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
        assert after == before  # the old files are intact, and no temporary file is left behind


def test_resume_files_are_fsynced_and_renamed_into_place(tmp_path, monkeypatch):
    import os

    from services.slam import resume as slam_resume

    synced, renamed = [], []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(slam_resume.os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd))[1])
    monkeypatch.setattr(slam_resume.os, "replace", lambda a, b: (renamed.append((a, b)), real_replace(a, b))[1])
    path = str(tmp_path / "resume.json")
    slam_resume.save_resume_pose(path, np.eye(4), 5)
    slam_resume.save_resume_map(path, np.zeros((10, 3)))
    assert len(synced) == 4  # each file, then the folder that holds the rename
    assert renamed == [(f"{path}.tmp", path), (f"{path}.map.npz.tmp", f"{path}.map.npz")]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["resume.json", "resume.json.map.npz"]
