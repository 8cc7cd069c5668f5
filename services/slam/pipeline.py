"""What the SLAM node runs per frame, without the bus: the measured start, the commanded motion
up to the frame, the backend, and whether a loop closure moved poses enough to publish.

The node (``node.py``) only turns messages into calls of ``SlamPipeline`` and its answers into
messages; the offline tools and the tests drive the same object with plain values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.slam.backend import PoseEstimate, SlamBackend, TrajectoryUpdate, make_backend
from services.slam.config import LoopConfig, SlamConfig
from common.se3 import pose_distance
from services.slam.odometry import CommandMotion, CommandOdometry
from services.slam.start_pose import StartEstimate, StartPose


class LoopPublishGate:
    """Decides which loop closures go out as a new trajectory: only one that moved some keyframe
    at least ``loop.publish_min_correction_*`` from the pose its consumers last got (its
    ``slam/pose`` or the last published trajectory), since each one makes the mapper
    re-integrate its observations."""

    def __init__(self, config: LoopConfig) -> None:
        self.config = config
        self._told: dict[int, np.ndarray] = {}  # keyframe seq -> the pose consumers last got

    def told_pose(self, est: PoseEstimate) -> None:
        """A frame's pose goes out; a keyframe's is remembered as what consumers know of it."""
        if est.keyframe:
            self._told[est.seq] = np.array(est.T_world_camera, float)

    def correction(self, update: TrajectoryUpdate) -> tuple[float, float]:
        """Largest move (m, rad) of a keyframe from its told pose; a keyframe consumers never
        got counts as moved without bound."""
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

    def worth_publishing(self, update: TrajectoryUpdate) -> tuple[bool, float, float]:
        """(publish it, moved m, moved rad); a published update becomes what consumers know."""
        moved_m, moved_rad = self.correction(update)
        c = self.config
        publish = moved_m >= c.publish_min_correction_m or moved_rad >= c.publish_min_correction_rad
        if publish:
            self._told.update((k.seq, k.T_world_camera.copy()) for k in update.keyframes)
        return publish, moved_m, moved_rad


@dataclass(frozen=True)
class Step:
    """One frame's outcome: its estimate, the start it fixed (first frame only) and the loop
    closure it brought (``publish``: worth a new trajectory)."""

    estimate: PoseEstimate
    start: StartEstimate | None = None
    update: TrajectoryUpdate | None = None
    publish: bool = False
    moved_m: float = 0.0
    moved_rad: float = 0.0


class SlamPipeline:
    """A backend with the robot's own inputs: ToF readings until the first frame (its measured
    pitch sets the start pose) and the motor state (the commanded motion between frames)."""

    def __init__(self, config: SlamConfig, backend: SlamBackend | None = None, *,
                 measure_start: bool = True) -> None:
        self.config = config
        self.backend = backend or make_backend(config)
        self.odometry: CommandOdometry | None = None
        if config.odometry.enabled and self.backend.uses_odometry:
            self.odometry = CommandOdometry(config.odometry)
        use_start = measure_start and bool(config.initial_pose) and config.start.nominal_pitch_rad is not None
        self.start: StartPose | None = StartPose(config.start) if use_start else None
        self.loops = LoopPublishGate(config.loop)
        self._first = True

    @property
    def wants_tof(self) -> bool:
        """ToF readings still matter (the start is not fixed yet)."""
        return self.start is not None and not self.start.done

    def add_tof(self, stamp_ns: int, distance_m: float, valid: bool) -> None:
        if self.start is not None:
            self.start.add(stamp_ns, distance_m, valid)

    def add_state(self, stamp_ns: int, vertical: float, yaw: float, yaw_rate_rad_s: float, pitch: float) -> None:
        if self.odometry is not None:
            self.odometry.add(stamp_ns, vertical, yaw, yaw_rate_rad_s, pitch)

    def step(self, frame, stopping=lambda: False) -> Step:
        """Process one frame (``FrameError`` and backend errors propagate to the caller)."""
        stamp = int(frame.stamp_ns)
        T_bc = getattr(frame, "T_body_camera", None)  # a Frame message has it, an offline frame may not
        start = None
        if self._first and self.start is not None:
            self.start.wait(stamp, stopping)
            T0 = np.array(self.config.initial_pose, float).reshape(4, 4)
            start = self.start.first_pose(T0, np.eye(4) if T_bc is None else T_bc, stamp)
            self.backend.reanchor(start.T_world_camera)
        self._first = False
        if self.odometry is not None and T_bc is not None:
            self.odometry.wait_cover(stamp)  # the motor state up to this frame, or a short wait
            est = self.backend.process(frame, odometry=CommandMotion(self.odometry, T_bc))
        else:
            est = self.backend.process(frame)
        self.loops.told_pose(est)
        update = self.backend.trajectory_updates()
        if update is None:
            return Step(est, start)
        publish, moved_m, moved_rad = self.loops.worth_publishing(update)
        return Step(est, start, update, publish, moved_m, moved_rad)
