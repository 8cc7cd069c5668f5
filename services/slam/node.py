"""The SLAM service on the bus: ``camera/rgbd``, ``robot/state`` and ``robot/tof`` in,
``slam/pose`` and ``slam/trajectory`` out.

The only module of the package that touches the bus, and it only translates: messages become
calls of ``SlamPipeline`` (``pipeline.py``: the measured start pose, the commanded motion, the
backend, which loop closures to publish) and its answers become messages. One worker loop takes
the newest frame (``LatestInput``: a slot of one, so frames that arrive while a frame is being
processed are dropped, never queued) and publishes:

- ``slam/pose`` (stream) for every processed frame: pose, tracking state, inliers, residual,
  processing latency and the trajectory epoch;
- ``slam/trajectory`` (state: reliable) after a loop closure worth publishing: all corrected
  keyframe poses with their frame seqs, under a new epoch. Poses published after it carry that
  epoch, so a consumer (the mapper) knows which trajectory a pose belongs to.

A malformed frame is logged (rate-limited) and dropped; an exception inside the backend is logged
with its traceback and counted; the service never dies of either.

Resume files (``resume_file``: the last pose, and ``<resume_file>.map.npz``: the tracking window's
points; ``resume.py`` reads and writes them) are written atomically (a temporary file, fsynced, renamed over the old one, the folder
fsynced), so a crash or power cut leaves the previous file or the new one, never a torn one. A
write that fails (a full disk, a read-only or vanished folder) is logged, rate-limited, and the
service goes on publishing; a file that is torn, empty or not rigid anyway (written by something
else, or a disk that lied about fsync) is one warning at start and a fresh start, never a crash
that compose would restart into again.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Callable

import numpy as np

from common.counters import Counters
from common.errors import EncodeError
from common.messages import Frame, Pose, RobotState, TofReading, Trajectory
from common.runtime import Interface, Service
from services.slam.backend import FrameError, PoseEstimate, SlamBackend, TrajectoryUpdate
from services.slam.config import SlamConfig
from services.slam.pipeline import SlamPipeline
from services.slam.resume import ResumeWriter, load_resume_map, load_resume_pose

INTERFACE = Interface(inputs=("camera/rgbd", "robot/state", "robot/tof"),  # robot/tof: the start's pitch
                      outputs=("slam/pose", "slam/trajectory"))


class NodeStats(Counters):
    """The node's counts (``loops_unpublished``: closed, but every correction below
    loop.publish_min_correction_*; ``resume_write_errors``: resume files not written, a full disk)
    and its recent processing times."""

    NAMES = ("processed", "bad_frames", "errors", "lost", "relocalised", "loop_closures",
             "loops_unpublished", "resume_write_errors")

    def __init__(self) -> None:
        super().__init__()
        self.process_ms: list[float] = []

    def as_dict(self) -> dict:
        recent = self.process_ms[-100:]
        return {**super().as_dict(), "process_ms_mean": round(float(np.mean(recent)), 2) if recent else 0.0}


class SlamNode:
    """Glue between the bus and a ``SlamPipeline``: messages in, calls; answers, messages out."""

    def __init__(self, service: Service, config: SlamConfig,
                 backend: SlamBackend | None = None, *, measure_start: bool = True) -> None:
        self.service = service
        service.declare(INTERFACE)
        self.config = config
        self.pipeline = SlamPipeline(config, backend, measure_start=measure_start)
        self.backend = self.pipeline.backend
        self.frames = service.latest("camera/rgbd", Frame)
        pipe = self.pipeline
        if pipe.start is not None:
            service.ordered("robot/tof", TofReading, lambda m: pipe.add_tof(m.stamp_ns, m.distance_m, m.valid)
                            if pipe.wants_tof else None)
        if pipe.odometry is not None:
            service.ordered("robot/state", RobotState, lambda m: pipe.add_state(m.stamp_ns, m.vertical, m.yaw,
                                                                                m.yaw_rate_rad_s, m.pitch))
        self.pose_out = service.output("slam/pose")
        self.trajectory_out = service.output("slam/trajectory")
        self.resume = ResumeWriter(config.resume_file) if config.resume_file else None
        self.epoch = 0
        self.stats = NodeStats()
        self._last_state = "ok"
        self._blind, self._blind_reason = False, ""  # in a dead-reckoning stretch; its last reason
        self._axis_logged = 0.0  # the learnt slide axis's angle from body z when last logged
        service.extra_stats = lambda: {"slam": {**self.stats.as_dict(), "backend": self.backend.name,
                                                "keyframes": len(self.backend.keyframes()),
                                                "epoch": self.epoch}}

    def handle(self, frame: Frame) -> PoseEstimate | None:
        """Process one frame and publish its pose (and a trajectory after a loop closure)."""
        t0 = time.perf_counter()
        try:
            step = self.pipeline.step(frame, stopping=lambda: self.service.stopping)
        except FrameError as exc:
            self.stats.bad_frames += 1
            self.service._warn.warning("slam:bad-frame", "dropped a frame", seq=getattr(frame, "seq", None),
                                       error=str(exc))
            return None
        except Exception:  # a backend bug must not take the service down: log, count, go on
            self.stats.errors += 1
            self.service.errors += 1
            self.service.log.exception("backend %s failed on frame %s", self.backend.name,
                                       getattr(frame, "seq", None))
            return None
        latency_ms = (time.perf_counter() - t0) * 1e3
        est = step.estimate
        if step.start is not None:
            self.service.log.info("start pose of frame %s: %s", est.seq, step.start.note)
        if step.update is not None:
            self.stats.loop_closures += 1
            if step.publish:
                self.epoch += 1
                self.trajectory_out.put(self._trajectory(step.update))
                self.service.log.info("loop closed at frame %s: %d keyframes corrected (up to %.1f mm, %.2f deg), "
                                      "epoch %d", est.seq, len(step.update.keyframes), step.moved_m * 1e3,
                                      np.degrees(step.moved_rad), self.epoch)
            else:
                self.stats.loops_unpublished += 1
        self.stats.processed += 1
        self.stats.process_ms.append(latency_ms)
        del self.stats.process_ms[:-1000]
        self._log_state(est)
        self.stats.lost += est.state.value == "lost"
        self.stats.relocalised += est.state.value == "relocalised"
        try:
            self.pose_out.put(Pose(seq=est.seq, stamp_ns=est.stamp_ns, T_world_camera=est.T_world_camera,
                                   state=est.state.value, inliers=est.inliers, residual=est.residual,
                                   latency_ms=latency_ms, epoch=self.epoch))
        except EncodeError as exc:  # a backend bug (a non-rigid pose): no receiver would take it
            self.stats.errors += 1
            self.service._warn.warning("slam:bad-pose", "did not publish a pose", seq=est.seq, error=str(exc))
            return est
        if self.resume is not None and est.state.value != "lost":
            self._save_resume(est)
        return est

    def _log_state(self, est: PoseEstimate) -> None:
        """A line where tracking changes state, starts or ends dead reckoning, or learns a new lean."""
        if est.state.value != self._last_state:
            self.service.log.info("tracking %s at frame %s%s", est.state.value, est.seq,
                                  f": {est.reason}" if est.reason else "")
            self._last_state = est.state.value
        blind = est.state.value == "ok" and est.dead_reckoning
        if blind != self._blind:  # an "ok" stretch carried by the commanded motion alone: worth a line
            if blind:
                self.service.log.info("dead reckoning from frame %s: %s", est.seq, est.reason)
            elif est.state.value != "lost":
                self.service.log.info("registered again at frame %s after %s", est.seq, self._blind_reason)
            self._blind = blind
        if blind:
            self._blind_reason = est.reason
        axis = self.backend.slide_axis
        if axis is not None and abs(axis.angle_rad - self._axis_logged) > 0.05:
            self._axis_logged = axis.angle_rad
            self.service.log.info("slide axis learnt: %.3f rad from body z (the body's lean)", axis.angle_rad)

    def _save_resume(self, est: PoseEstimate) -> None:
        """Write the resume files; a failed write is logged and counted, never fatal: the poses
        matter more than the files, and the next save tries again."""
        try:
            self.resume.save(est.T_world_camera, est.stamp_ns, new_map=est.keyframe or est.loop_closed,
                             local_map=self.backend.local_map_points)
        except (OSError, ValueError) as exc:
            self.stats.resume_write_errors += 1
            self.service._warn.warning("slam:resume-write", "could not write the resume files; going on without",
                                       path=self.config.resume_file, error=f"{type(exc).__name__}: {exc}")

    def _trajectory(self, update: TrajectoryUpdate) -> Trajectory:
        kfs = update.keyframes
        return Trajectory(stamp_ns=update.stamp_ns, epoch=self.epoch,
                          seqs=np.array([k.seq for k in kfs], dtype=np.int64),
                          poses=np.array([k.T_world_camera for k in kfs], dtype=np.float64).reshape(-1, 4, 4),
                          reason="loop_closure")

    def run(self) -> None:
        """The worker loop: newest frame, process, publish, until the service stops."""
        while not self.service.stopping:
            frame = self.frames.get(timeout=0.5)
            if frame is not None:
                self.handle(frame)


def build(service: Service, config: SlamConfig) -> Callable[[], None]:
    """``run_service`` hook: declare inputs and outputs, return the worker loop."""
    resumed = load_resume_pose(config.resume_file)
    if resumed is None:
        return SlamNode(service, config).run
    # the old run's frame: the saved pose is already the measured one
    node = SlamNode(service, replace(config, initial_pose=resumed), measure_start=False)
    points = load_resume_map(config.resume_file)
    if points is not None and node.backend.resume(np.array(resumed).reshape(4, 4), points):
        service.log.info("resuming from the pose in %s; relocalising against %d saved map points",
                         config.resume_file, len(points))
    else:
        service.log.info("resuming from the pose in %s (no saved map: a new one starts there)", config.resume_file)
    return node.run
