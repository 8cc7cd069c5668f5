"""Climbing sequences: the robot climbs a plant and the D405 renders each frame with its
ground-truth pose. Used by the SLAM, mapper and segmenter tests and by ``stembot sim export``.

The robot runs at the firmware's 90 Hz; a simple PD on the ToF distance (not the firmware's PID,
which the firmware emulator owns) holds the pitch. When it stalls (a knot, a sideways branch) it
yaws for a moment and tries again; at a stem tip it climbs back down.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from common import d405

from .camera import D405SensorConfig, D405Camera, Intrinsics
from .depth_model import noise_profile as noise_profile_config
from .plant import Plant
from .plants import make_plant
from .robot import RobotConfig, RobotState, SimRobot
from .scene import Background, Scene, make_scene
from .scene import background as named_background

T0_NS = 1_700_000_000 * 10 ** 9  # sequences start at a realistic epoch (2023-11-14)


@dataclass
class SimFrame:
    seq: int
    stamp_ns: int
    rgb: np.ndarray  # uint8 HxWx3
    depth: np.ndarray  # uint16 HxW in depth_scale units per metre
    labels: np.ndarray  # uint8 HxW, 0 none 1 traversable 2 obstacle 3 other
    T_world_camera: np.ndarray  # ground truth, 4x4
    intrinsics: Intrinsics
    depth_scale: float
    depth_m: np.ndarray = field(repr=False, default=None)
    T_world_body: np.ndarray = field(repr=False, default=None)
    T_body_camera: np.ndarray = field(repr=False, default=None)
    tof_m: float | None = None
    robot_state: dict = field(default_factory=dict)
    depth_gt_m: np.ndarray = field(repr=False, default=None)  # exact z of the first surface (0: none)


def hold_pitch(robot: SimRobot, setpoint_m: float = 0.020, kp: float = 60.0) -> float:
    """The simplest ToF pitch hold (proportional; the firmware's PID lives in the firmware
    emulator): the pitch command that brings the ToF reading back to ``setpoint_m``."""
    d = robot.tof_distance_m()
    if d is None:
        return -0.4  # lost the stem: lean in
    return float(np.clip(-(d - setpoint_m) * kp, -1.0, 1.0))


@dataclass
class ClimbController:
    """The sequence's own motion script (PD on the ToF, stall recovery)."""

    setpoint_m: float = 0.020
    kp: float = 60.0  # per metre of ToF error
    kd: float = 0.5
    speed: float = 1.0  # vertical command
    yaw_wave: float = 0.25  # gentle yaw oscillation amplitude (command) for viewpoint variety
    yaw_period_s: float = 6.0
    recover_s: float = 0.8  # yaw this long after a stall
    _last: float | None = None
    _recover_until: float = -1.0
    _direction: float = 1.0

    def command(self, robot: SimRobot, dt: float) -> tuple[float, float, float]:
        d = robot.tof_distance_m()
        if not robot.contact:
            u = -1.0  # tipped back (a leaf fooled the ToF): lean in until the wheels grip again
        elif d is None:
            u = -0.4  # lost the stem: lean in
        else:
            e = d - self.setpoint_m
            de = 0.0 if self._last is None else (e - self._last) / dt
            self._last = e
            u = float(np.clip(-(self.kp * e + self.kd * de), -1, 1))
        t = robot.time
        if robot.stalled:
            if "tip" in robot.stall_reason or "base" in robot.stall_reason:
                self._direction = -self._direction
            else:
                self._recover_until = t + self.recover_s
        yaw = self.yaw_wave * np.sin(2 * np.pi * t / self.yaw_period_s)
        if t < self._recover_until:
            return 0.0, 1.0, u
        return self._direction * self.speed, float(yaw), u


@dataclass
class TurningClimb(ClimbController):
    """Climb while turning round the stem by ``turn_rad`` either way (a sine of ``turn_period_s``),
    about the side facing away from the plant's support (stake, string, post: ``meta
    ["support_xy"]``) so the camera never enters it. Tracks the angle itself, so the turn is the
    same on a 5 mm vine and a 16 mm stem."""

    turn_rad: float = 0.9
    turn_period_s: float = 4.0
    gain: float = 3.0  # yaw command per radian of angle error

    def command(self, robot: SimRobot, dt: float) -> tuple[float, float, float]:
        v, _, u = super().command(robot, dt)
        target = _away_angle(robot) + self.turn_rad * np.sin(2 * np.pi * robot.time / self.turn_period_s)
        err = float(np.angle(np.exp(1j * (target - robot.angle))))
        return v, float(np.clip(self.gain * err, -1.0, 1.0)), u


def _away_angle(robot: SimRobot) -> float:
    """The robot's angle (in its segment's frame) that faces away from the support; 0 without one."""
    xy = robot.plant.meta.get("support_xy")
    if xy is None:
        return 0.0
    p, t, n, b, _ = robot.skel[robot.segment].frame_at(robot.s)
    e = np.array([p[0] - xy[0], p[1] - xy[1], 0.0])
    e -= np.dot(e, t) * t
    return float(np.arctan2(np.dot(e, b), np.dot(e, n)))


def climb_sequence(plant: str | Plant, n_frames: int = 100, width: int = d405.DEFAULT_MODE[0],
                   height: int = d405.DEFAULT_MODE[1], seed: int = 0, fps: float = 30.0, noise: bool = True,
                   background: Background | str | None = Background(), start: RobotState | None = None,
                   robot_config: RobotConfig | None = None, controller: ClimbController | None = None,
                   rate_hz: float = 90.0, t0_ns: int = T0_NS, noise_profile: str = "d405",
                   vary_lighting: bool = False, scene: Scene | None = None) -> Iterator[SimFrame]:
    """Yield ``n_frames`` frames of the robot climbing ``plant`` (a preset name or a Plant).

    ``background``: a ``Background``, a ``sim.scene.BACKGROUNDS`` name or None; ``noise_profile``
    a ``sim.depth_model.NOISE_PROFILES`` name; ``scene`` a prebuilt scene (then ``background``
    and ``vary_lighting`` are not used)."""
    p = make_plant(plant, seed) if isinstance(plant, str) else plant
    bg = named_background(background) if isinstance(background, str) else background
    scene = scene if scene is not None else make_scene(p, bg, seed, vary_lighting=vary_lighting)
    robot = SimRobot(p, start=start or RobotState(0, 0.04, 0.0, None), config=robot_config,
                     seed=seed, scene=scene)
    cam = D405Camera(width, height, noise=noise, seed=seed,
                     config=D405SensorConfig(depth=noise_profile_config(noise_profile)))
    ctl = controller or ClimbController(setpoint_m=float(p.meta.get("d_tof_m", 0.020)))
    substeps = max(1, int(round(rate_hz / fps)))
    dt = 1.0 / (fps * substeps)
    Tbc = robot.config.T_body_camera
    for i in range(int(n_frames)):
        if i > 0:
            for _ in range(substeps):
                robot.step(dt, *ctl.command(robot, dt))
        Tbody = robot.body_pose()
        Twc = Tbody @ Tbc
        r = cam.render(scene, Twc)
        yield SimFrame(i, int(t0_ns + round(robot.time * 1e9)), r.rgb, r.depth, r.labels, Twc,
                       cam.intrinsics, cam.depth_scale, r.depth_m, Tbody, Tbc.copy(),
                       robot.tof_distance_m(), robot.state, r.depth_gt_m)
