"""The SLAM service on the bus: ``camera/rgbd`` in, ``slam/pose`` and ``slam/trajectory`` out.

The only module of the package that touches the bus. One worker loop takes the newest frame
(``LatestInput``: a slot of one, so frames that arrive while a frame is being processed are
dropped, never queued), runs the configured backend, and publishes:

- ``slam/pose`` (stream) for every processed frame: pose, tracking state, inliers, residual,
  processing latency and the trajectory epoch;
- ``slam/trajectory`` (state: reliable) after every loop closure: all corrected keyframe poses
  with their frame seqs, under a new epoch. Poses published after it carry that epoch, so a
  consumer (the mapper) knows which trajectory a pose belongs to.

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
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from common.errors import EncodeError
from common.messages import Frame, Pose, RobotState, Trajectory
from common.runtime import Interface, Service
from services.slam.backend import FrameError, PoseEstimate, SlamBackend, TrajectoryUpdate, make_backend
from services.slam.config import SlamConfig
from services.slam.geometry import pose_distance
from services.slam.odometry import CommandMotion, CommandOdometry
from services.slam.resume import load_resume_map, load_resume_pose, save_resume_map, save_resume_pose

INTERFACE = Interface(inputs=("camera/rgbd", "robot/state", "sim/truth"),  # sim/truth: anchor = "sim_truth"
                      outputs=("slam/pose", "slam/trajectory"))


@dataclass
class NodeStats:
    processed: int = 0
    bad_frames: int = 0
    errors: int = 0
    lost: int = 0
    relocalised: int = 0
    loop_closures: int = 0
    loops_unpublished: int = 0          # closed, but every correction below loop.publish_min_correction_*
    resume_write_errors: int = 0        # resume files that could not be written (disk full, ...)
    process_ms: list[float] = field(default_factory=list)

    def as_dict(self) -> dict:
        recent = self.process_ms[-100:]
        return {"processed": self.processed, "bad_frames": self.bad_frames, "errors": self.errors,
                "lost": self.lost,
                "relocalised": self.relocalised, "loop_closures": self.loop_closures,
                "loops_unpublished": self.loops_unpublished, "resume_write_errors": self.resume_write_errors,
                "process_ms_mean": round(float(np.mean(recent)), 2) if recent else 0.0}


class SlamNode:
    """Glue between the bus and a ``SlamBackend``; ``handle`` is the whole per-frame job."""

    def __init__(self, service: Service, config: SlamConfig,
                 backend: SlamBackend | None = None) -> None:
        self.service = service
        service.declare(INTERFACE)
        self.config = config
        self.backend = backend or make_backend(config)
        self.frames = service.latest("camera/rgbd", Frame)
        # anchor = "sim_truth": the world frame is the simulator's, fixed at the first frame
        self._truth: dict[int, np.ndarray] = {}
        self._anchored = config.anchor != "sim_truth"
        if not self._anchored:
            truth = self._truth
            service.ordered("sim/truth", Pose, lambda m: truth.__setitem__(int(m.seq), np.array(m.T_world_camera))
                            if len(truth) < 1000 else None)
        self.odometry: CommandOdometry | None = None
        if config.odometry.enabled and self.backend.uses_odometry:
            self.odometry = CommandOdometry(config.odometry)
            odo = self.odometry
            service.ordered("robot/state", RobotState, lambda m: odo.add(m.stamp_ns, m.vertical, m.yaw,
                                                                             m.yaw_rate_rad_s, m.pitch))
        self.pose_out = service.output("slam/pose", "stream")
        self.trajectory_out = service.output("slam/trajectory", "state")
        self.epoch = 0
        self.stats = NodeStats()
        self._saved_t = 0.0
        self._map_saved = False
        self._last_state = "ok"
        self._blind, self._blind_reason = False, ""  # in a dead-reckoning stretch; its last reason
        self._axis_logged = 0.0  # the learnt slide axis's angle from body z when last logged
        self._told: dict[int, np.ndarray] = {}  # keyframe seq -> the pose consumers last got for it
        service.extra_stats = lambda: {"slam": {**self.stats.as_dict(), "backend": self.backend.name,
                                                "keyframes": len(self.backend.keyframes()),
                                                "epoch": self.epoch}}

    def handle(self, frame: Frame) -> PoseEstimate | None:
        """Process one frame and publish its pose (and a trajectory after a loop closure)."""
        t0 = time.perf_counter()
        if not self._anchored:
            seq = int(getattr(frame, "seq", -1))
            for _ in range(20):  # the bridge sends a frame's truth right after the frame
                T = self._truth.get(seq)
                if T is not None or self.service.stopping:
                    break
                time.sleep(0.01)
            if T is None:
                return None  # its sim/truth has not arrived: the next frame will be the first
            self.backend.reanchor(T)
            self._anchored = True
            self._truth.clear()
            self.service.log.info("world frame anchored at the simulator's pose of frame %s", frame.seq)
        try:
            T_bc = getattr(frame, "T_body_camera", None)
            if self.odometry is not None and T_bc is not None:
                odo = self.odometry
                odo.wait_cover(int(frame.stamp_ns))  # the motor state up to this frame, or a short wait
                est = self.backend.process(frame, odometry=CommandMotion(odo, T_bc))
            else:
                est = self.backend.process(frame)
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
        if est.keyframe:  # this frame's pose goes out below: consumers will know it
            self._told[est.seq] = np.array(est.T_world_camera, float)
        update = self.backend.trajectory_updates()
        if update is not None:
            self.stats.loop_closures += 1
            moved_m, moved_rad = self._correction(update)
            loop = self.config.loop
            if moved_m >= loop.publish_min_correction_m or moved_rad >= loop.publish_min_correction_rad:
                self.epoch += 1
                self.trajectory_out.put(self._trajectory(update))
                self._told.update((k.seq, k.T_world_camera.copy()) for k in update.keyframes)
                self.service.log.info("loop closed at frame %s: %d keyframes corrected (up to %.1f mm, %.2f deg), "
                                      "epoch %d", est.seq, len(update.keyframes), moved_m * 1e3,
                                      np.degrees(moved_rad), self.epoch)
            else:
                self.stats.loops_unpublished += 1
        self.stats.processed += 1
        self.stats.process_ms.append(latency_ms)
        del self.stats.process_ms[:-1000]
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
        if self.config.resume_file and est.state.value != "lost":
            self._save_resume(est)
        return est

    def _save_resume(self, est: PoseEstimate) -> None:
        """Write the resume files; a failed write is logged and counted, never fatal: the poses
        matter more than the files, and the next save tries again."""
        path = self.config.resume_file
        try:
            if time.monotonic() - self._saved_t > 0.1:
                self._saved_t = time.monotonic()
                save_resume_pose(path, est.T_world_camera, est.stamp_ns)
            if est.keyframe or est.loop_closed or not self._map_saved:
                local = self.backend.local_map_points()
                if local is not None:
                    self._map_saved = False  # until this write is through
                    save_resume_map(path, local)
                    self._map_saved = True
        except (OSError, ValueError) as exc:
            self.stats.resume_write_errors += 1
            self.service._warn.warning("slam:resume-write", "could not write the resume files; going on without",
                                       path=path, error=f"{type(exc).__name__}: {exc}")

    def _correction(self, update: TrajectoryUpdate) -> tuple[float, float]:
        """Largest move of a keyframe from the pose consumers last got for it (its ``slam/pose``
        or the last published trajectory); a keyframe they never got counts as moved."""
        worst_m = worst_rad = 0.0
        for k in update.keyframes:
            if k.seq < 0:  # the resumed map's anchor: no frame of it was ever published
                continue
            told = self._told.get(k.seq)
            if told is None:
                return float("inf"), float("inf")
            dt, dr = pose_distance(told, k.T_world_camera)
            worst_m, worst_rad = max(worst_m, dt), max(worst_rad, dr)
        return worst_m, worst_rad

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
    config = replace(config, initial_pose=resumed, anchor="initial_pose")  # the old run's frame
    node = SlamNode(service, config)
    points = load_resume_map(config.resume_file)
    if points is not None and node.backend.resume(np.array(resumed).reshape(4, 4), points):
        service.log.info("resuming from the pose in %s; relocalising against %d saved map points",
                         config.resume_file, len(points))
    else:
        service.log.info("resuming from the pose in %s (no saved map: a new one starts there)", config.resume_file)
    return node.run
