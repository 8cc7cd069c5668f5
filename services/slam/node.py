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
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from common.messages import Frame, Pose, Trajectory
from common.runtime import Service
from services.slam.backend import FrameError, PoseEstimate, SlamBackend, TrajectoryUpdate, make_backend
from services.slam.config import SlamConfig

INPUTS = {"camera/rgbd": "Frame: depth (uint16) + intrinsics + depth scale; newest only"}
OUTPUTS = {
    "slam/pose": "Pose of every processed frame (state ok | lost | relocalised, inliers, residual, latency)",
    "slam/trajectory": "Trajectory: corrected keyframe poses after each loop closure (new epoch)",
}


@dataclass
class NodeStats:
    processed: int = 0
    bad_frames: int = 0
    errors: int = 0
    lost: int = 0
    relocalised: int = 0
    loop_closures: int = 0
    process_ms: list[float] = field(default_factory=list)

    def as_dict(self) -> dict:
        recent = self.process_ms[-100:]
        return {"processed": self.processed, "bad_frames": self.bad_frames, "errors": self.errors,
                "lost": self.lost,
                "relocalised": self.relocalised, "loop_closures": self.loop_closures,
                "process_ms_mean": round(float(np.mean(recent)), 2) if recent else 0.0}


class SlamNode:
    """Glue between the bus and a ``SlamBackend``; ``handle`` is the whole per-frame job."""

    def __init__(self, service: Service, config: SlamConfig,
                 backend: SlamBackend | None = None) -> None:
        self.service = service
        self.config = config
        self.backend = backend or make_backend(config)
        self.frames = service.latest("camera/rgbd", Frame)
        self.pose_out = service.output("slam/pose", "stream")
        self.trajectory_out = service.output("slam/trajectory", "state")
        self.epoch = 0
        self.stats = NodeStats()
        self._saved_t = 0.0
        service.extra_stats = lambda: {"slam": {**self.stats.as_dict(), "backend": self.backend.name,
                                                "keyframes": len(self.backend.keyframes()),
                                                "epoch": self.epoch}}

    def handle(self, frame: Frame) -> PoseEstimate | None:
        """Process one frame and publish its pose (and a trajectory after a loop closure)."""
        t0 = time.perf_counter()
        try:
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
        update = self.backend.trajectory_updates()
        if update is not None:
            self.epoch += 1
            self.stats.loop_closures += 1
            self.trajectory_out.put(self._trajectory(update))
        self.stats.processed += 1
        self.stats.process_ms.append(latency_ms)
        del self.stats.process_ms[:-1000]
        self.stats.lost += est.state.value == "lost"
        self.stats.relocalised += est.state.value == "relocalised"
        self.pose_out.put(Pose(seq=est.seq, stamp_ns=est.stamp_ns, T_world_camera=est.T_world_camera,
                               state=est.state.value, inliers=est.inliers, residual=est.residual,
                               latency_ms=latency_ms, epoch=self.epoch))
        if self.config.resume_file and est.state.value != "lost" and time.monotonic() - self._saved_t > 0.5:
            self._saved_t = time.monotonic()
            save_resume_pose(self.config.resume_file, est.T_world_camera, est.stamp_ns)
        return est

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


def save_resume_pose(path: str, T: np.ndarray, stamp_ns: int) -> None:
    tmp = f"{path}.tmp"
    with open(tmp, "w") as fh:
        json.dump({"stamp_ns": int(stamp_ns), "T_world_camera": np.asarray(T, float).ravel().tolist()}, fh)
    os.replace(tmp, path)  # atomic: a crash mid-write leaves the previous pose


def load_resume_pose(path: str) -> tuple[float, ...] | None:
    """The pose saved by a previous run of the service, or None (absent or unreadable: logged)."""
    if not path or not os.path.isfile(path):
        return None
    try:
        with open(path) as fh:
            T = [float(v) for v in json.load(fh)["T_world_camera"]]
        if len(T) != 16 or not np.isfinite(T).all():
            raise ValueError("not 16 finite numbers")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        import logging

        logging.getLogger("slam").warning("ignoring resume file %s: %s", path, exc)
        return None
    return tuple(T)


def build(service: Service, config: SlamConfig) -> Callable[[], None]:
    """``run_service`` hook: declare inputs and outputs, return the worker loop."""
    resumed = load_resume_pose(config.resume_file)
    if resumed is not None:
        service.log.info("resuming from the pose in %s", config.resume_file)
        config = replace(config, initial_pose=resumed)
    return SlamNode(service, config).run
