"""The detector on the bus: ``camera/rgbd`` + ``slam/pose`` in, ``semantics/detections`` and
``semantics/pests`` out.

The only module of the package that touches the bus; it translates, the core decides. One
worker takes the newest frame (frames that arrive meanwhile are dropped, never queued), runs the
backend and publishes a ``Detections`` message with the frame's seq and stamp, at most
``max_rate_hz`` times a second. The frame's detections wait (``pose_wait_s``) for the SLAM pose
of the same seq, then go to ``PestFusion``; the fused map goes out on ``semantics/pests`` when
it changes and every second. A loop closure (``slam/trajectory``) re-fuses every observation
with the corrected poses. A frame the backend refuses is logged and dropped.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from common.errors import ConfigError
from common.messages import Detections, Frame, Pose, Trajectory, now_ns
from common.runtime import Interface, Service
from services.semantics.frame_stats import FrameStats, serve_newest
from services.semantics.detector.base import Detector, DetectorError
from services.semantics.detector.config import DetectorConfig
from services.semantics.detector.fusion import PestFusion
from services.semantics.detector.registry import make_detector

INTERFACE = Interface(inputs=("camera/rgbd", "slam/pose", "slam/trajectory"),
                      outputs=("semantics/detections", "semantics/pests"))
MAX_POSES = 20000  # poses kept for re-fusion after a loop closure (~11 min at 30 Hz)


@dataclass
class NodeStats(FrameStats):
    detections: int = 0
    fused_frames: int = 0
    unposed_frames: int = 0

    def as_dict(self) -> dict:
        return {**super().as_dict(), "detections": self.detections, "fused_frames": self.fused_frames,
                "unposed_frames": self.unposed_frames}


class DetectorNode:
    """Glue between the bus, a ``Detector`` and a ``PestFusion``."""

    def __init__(self, service: Service, config: DetectorConfig, detector: Detector | None = None) -> None:
        self.service = service
        self.config = config
        self.detector = detector or make_detector(config.detector)
        self.fusion = PestFusion(config.fusion)
        self.lock = threading.Lock()
        self.poses: dict[int, np.ndarray] = {}
        self.pending: dict[int, tuple[Detections, float]] = {}
        self.epoch = 0
        service.declare(INTERFACE)
        self.frames = service.latest("camera/rgbd", Frame)
        self.det_out = service.output("semantics/detections")
        self.pests_out = service.output("semantics/pests")
        service.ordered("slam/pose", Pose, self.on_pose)
        service.ordered("slam/trajectory", Trajectory, self.on_trajectory)
        self.stats = NodeStats()
        service.extra_stats = lambda: {"detector": {**self.stats.as_dict(), "backend": self.detector.name,
                                                    "pests": len(self.fusion.estimates())}}

    def detect(self, frame: Frame) -> Optional[Detections]:
        """The detections of one frame (None, logged, when the backend refuses the frame)."""
        found = self.stats.run(self.service, "detector", frame.seq,
                               lambda: self.detector.detect(frame.rgb, frame.depth_m(), frame.intrinsics),
                               DetectorError)
        if found is None:
            return None
        self.stats.detections += len(found)
        return Detections(seq=frame.seq, stamp_ns=frame.stamp_ns, intrinsics=frame.intrinsics,
                          classes=list(self.detector.classes), detections=[d.message() for d in found],
                          backend=self.detector.name)

    def handle(self, frame: Frame) -> Optional[Detections]:
        """Detect, publish, and fuse once the frame's pose is known."""
        dets = self.detect(frame)
        if dets is None:
            return None
        self.det_out.put(dets)
        with self.lock:
            self.pending[dets.seq] = (dets, time.monotonic())
            changed = self._fuse_ready()
        if changed:
            self.publish()
        return dets

    def on_pose(self, pose: Pose) -> None:
        if pose.state == "lost":
            return
        with self.lock:
            self.poses[pose.seq] = np.array(pose.T_world_camera, float)
            if len(self.poses) > MAX_POSES:
                for s in sorted(self.poses)[: len(self.poses) - MAX_POSES]:
                    del self.poses[s]
            changed = self._fuse_ready()
        if changed:
            self.publish()

    def on_trajectory(self, traj: Trajectory) -> None:
        with self.lock:
            for s, T in zip(traj.seqs.tolist(), traj.poses):
                if s in self.poses:
                    self.poses[s] = np.array(T, float)
            self.epoch = max(self.epoch, int(traj.epoch))
            self.fusion.refuse(self.poses.get)
        self.publish()

    def _fuse_ready(self) -> bool:
        """Fuse every pending frame whose pose has come; forget those that waited too long."""
        now, changed = time.monotonic(), False
        for seq in sorted(self.pending):
            dets, t = self.pending[seq]
            T = self.poses.get(seq)
            if T is not None:
                self.fusion.add(dets.detections, dets.intrinsics, T, seq)
                self.stats.fused_frames += 1
                changed |= bool(dets.detections)
                del self.pending[seq]
            elif now - t > self.config.pose_wait_s:
                self.stats.unposed_frames += 1
                del self.pending[seq]
        return changed

    def publish(self) -> None:
        with self.lock:
            msg = self.fusion.message(now_ns(), self.epoch)
        self.pests_out.put(msg)

    def run(self) -> None:
        """The worker loop: newest frame, detect, publish, rest until the next slot, until stop."""
        self.service.every(1.0, self.publish, name="pests")
        serve_newest(self.service, self.frames, self.config.max_rate_hz, self.handle)


def build(service: Service, config: DetectorConfig, detector: Detector | None = None) -> Callable[[], None]:
    """``run_service`` hook: a backend that cannot start (the model backend without its file) is a
    configuration error, so the service exits 2 with the reason."""
    try:
        node = DetectorNode(service, config, detector)
    except DetectorError as exc:
        raise ConfigError(str(exc)) from None
    return node.run
