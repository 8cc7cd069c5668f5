"""Command odometry: the motion the bridge commanded, as a prior for the registration.

The robot's gearmotors have no encoders, but ``robot/state`` says what the motors were told to do:
``vertical`` and ``yaw`` in [-1, 1] of full speed (the Nano's motor outputs, unmixed). Integrated
over the time between two frames with the speeds the bridge plans with (``ActionConfig``:
15 mm/s climbing, 1.25 rad/s yaw round a 16 mm stem), they give the body's motion: a slide along
the stem (body z) and a turn about the stem axis (parallel to body z, ``stem_radius_m`` behind the
contact point along -n = body -x). Expressed in the camera frame with the frame's
``T_body_camera`` it replaces the constant-velocity prediction.

Why: a bare stem seen from 3 cm is a cylinder, and a cylinder constrains neither the slide along
its axis nor the turn about it. With only the constant-velocity model the registration's
degenerate directions are a guess, so tracking reports ``lost`` there (``tracking``). With this
prior the degenerate directions follow the commanded motion (dead reckoning, with the slip the
motors really have) while every observed direction still comes from the geometry. No ground
truth is involved: only the bridge's own motor commands.

Pure code, no bus: ``CommandOdometry.add`` takes samples, ``motion`` answers for an interval;
``CommandMotion`` hands a backend one frame's view of it, ``SlideAxis`` corrects it for the
body's lean.
"""

from __future__ import annotations

import bisect
import math
import threading
from dataclasses import dataclass

import numpy as np

from common.config import ConfigSection
from common.errors import ConfigError

from common.se3 import inv, rotation_angle, so3_exp
from services.slam.surface_follow import SurfaceFollowConfig


@dataclass(frozen=True)
class OdometryConfig(ConfigSection):
    """Command odometry (``SlamConfig.odometry``)."""

    enabled: bool = True
    """Use ``robot/state`` as the motion prior when it arrives (nothing changes without it)."""
    vertical_speed_m_s: float = 0.015
    """Climbing speed at full command (the bridge's ``actions.vertical_speed_m_s``)."""
    yaw_rate_rad_s: float = 1.25
    """Turn rate round the stem at full command when ``robot/state`` gives none (the bridge's
    nominal ``actions.yaw_rate_rad_s``). The bridge times each turn for the stem radius the
    planner measured and reports that rate (``RobotState.yaw_rate_rad_s``): used when present."""
    stem_radius_m: float = 0.008
    """Distance from the contact point to the stem axis: only the centre of the turn. The turn
    angle is what the geometry cannot see; a wrong centre is a sideways shift it does see."""
    prior_sigma_translation_m: float = 0.0005
    """Prior sigma of the commanded motion per frame (replaces the registration's 1 cm). A bare
    stem is only nearly degenerate: depth noise leaves thousands of points' worth of weak, biased
    information along the axis, which a centimetre prior cannot outweigh, so the slide would
    follow the noise. Half a millimetre is the slip of ~1 mm of motion per frame; every
    well-observed direction still carries ~100x more information than this."""
    prior_sigma_rotation_rad: float = 0.005
    """Same for the rotation (the turn about the stem at 1.25 rad/s is ~0.08 rad per frame)."""
    prior_slip: float = 0.25
    """Plus this fraction of the commanded motion of the interval: wheels slip by a fraction of
    what they are told (the simulator: 5 % sigma, and slip events at a fifth of the grip), and
    a slow camera (frames far apart) must not pin a long interval to the command."""
    discount_degenerate: bool = True
    """With the commanded motion as the prior, each direction's registration data is discounted
    by what noisy normals alone give it (``tracking.degeneracy_min_eigenvalue`` per point;
    ``registration.discount_degenerate``): along and about a bare stem the commands, the only
    observation of the slide, decide instead of the noise (the ficus's trunk slid short by
    ~4 % of the climb). False: the data's information as it is."""
    min_inliers: int = 40
    """Inliers a degenerate view needs while the commanded motion is the prior (the tracker's
    own floor is 150, kept for views with structure): a 16 mm bare stem at 7-50 cm leaves
    100-200 registration points, and with the prior holding the unobserved directions the few
    it has still fix the observed ones."""
    blind_max_m: float = 0.08
    """A view with too few inliers to register (everything nearer than ``preprocess.min_range_m``,
    7 cm, or only geometry the local map does not hold yet) is carried by the commanded motion
    alone for up to this much camera travel since the last registered frame, reported ``ok`` with the reason
    "dead reckoning"; beyond it the frame is ``lost``. A view with at least ``min_inliers``
    points the map does not hold becomes a keyframe at the dead-reckoned pose (the far side of
    a stem after a turn), so the next frames register against it. 8 cm: climbing to a goal
    6 cm below a branch, the branch comes nearer than 7 cm to the lens ~5 cm before the goal
    and fills the view (nothing left to register), and a turn there adds ~38 mm per radian
    until the stem's far side is in view (the junction bench: 61 mm in all). With the learnt
    slide axis the simulator's dead reckoning errs by ~2 mm over those 5 cm (3 cm, the old
    value, ended such climbs ``lost`` under the branch)."""
    sync_wait_s: float = 0.3
    """A frame waits this long at most for the ``robot/state`` samples that cover its stamp. The
    frame and the motor state travel on separate keys; under load the frame can be processed
    before the state that says the motors started, and the prior would then pin the turn the
    geometry cannot see to zero (the robot yaws, SLAM says it did not, the planner yaws again)."""
    max_gap_s: float = 0.5
    """No ``robot/state`` sample within this long of an interval's start: no prior (the link or
    the bridge is down), fall back to the constant-velocity model."""
    learn_slide_axis: bool = True
    """Learn the direction the camera really slides in from well-conditioned registered frames
    (``SlideAxis``) and turn the commanded motion onto it. The body leans on the stem (the pitch
    loop holds the ToF distance: about 0.2-0.3 rad in the simulator), so the stem axis is not
    body z, and a slide along body z errs sideways by sin(lean) of the travel: ~28 % where a
    view is degenerate or blind (measured on the junction bench's branch, seen end-on from
    below). False: body z, as commanded."""
    slide_axis_min_m: float = 0.01
    """Registered slide (well-conditioned frames, no turn) before the learnt axis is used."""
    slide_axis_max_rad: float = 0.6
    """A learnt axis further than this from the commanded one is not used (a registration that
    went wrong, not a lean): the commanded motion stays as it is."""
    pitch_rate_rad_s: float = 0.8
    """Pitch rate at full pitch command (``RobotState.pitch``): the pitch loop's output, about the
    drive wheels. Only used in blind stretches along the mapped surface, as its departure from
    the mean command of the registered second before (the part that holds the body against
    gravity): the loop leans the body in by ~0.35 rad round a junction's inner corner."""
    pitch_min_rad: float = -0.05
    """The body cannot lean in further than this (the upper wheels press on the stem): the
    integrated pitch stops there. Measured from the learnt slide axis (the lean)."""
    surface: SurfaceFollowConfig = SurfaceFollowConfig()
    """Blind slides follow the mapped surface with both wheel pairs on it (``surface_follow``):
    the body turns through a bend or round a junction's inner corner as the robot's does."""

    def check(self) -> None:
        if self.blind_max_m < 0 or self.slide_axis_min_m < 0 or not 0 < self.slide_axis_max_rad <= math.pi / 2:
            raise ConfigError("odometry.blind_max_m and odometry.slide_axis_min_m must be >= 0, "
                              f"odometry.slide_axis_max_rad in (0, pi/2], got {self.blind_max_m}, "
                              f"{self.slide_axis_min_m}, {self.slide_axis_max_rad}")


class CommandOdometry:
    """Holds recent ``(stamp_ns, vertical, turn rate)`` samples; integrates them sample-and-hold."""

    def __init__(self, config: OdometryConfig | None = None, keep: int = 2000) -> None:
        self.config = config or OdometryConfig()
        self._t: list[int] = []
        self._v: list[tuple[float, float]] = []
        self._p: list[float] = []  # pitch command
        self._keep = keep
        self._lock = threading.Condition()  # samples arrive in the bus's thread, frames in the worker

    def add(self, stamp_ns: int, vertical: float, yaw: float, yaw_rate_rad_s: float = 0.0,
            pitch: float = 0.0) -> None:
        """One ``robot/state`` sample. ``yaw_rate_rad_s``: the turn rate at full command the bridge
        timed the latest turn with (the stem's radius, ``RobotState.yaw_rate_rad_s``); 0 or not
        finite: ``config.yaw_rate_rad_s``."""
        rate = float(yaw_rate_rad_s) if np.isfinite(yaw_rate_rad_s) and yaw_rate_rad_s > 0 else self.config.yaw_rate_rad_s
        with self._lock:
            if self._t and stamp_ns <= self._t[-1]:
                return  # out of order or repeated: the ordered input should not do this
            self._t.append(int(stamp_ns))
            self._v.append((float(np.clip(vertical, -1, 1)), float(np.clip(yaw, -1, 1)) * rate))
            self._p.append(float(np.clip(pitch, -1, 1)) if np.isfinite(pitch) else 0.0)
            if len(self._t) > self._keep:
                del self._t[: -self._keep]
                del self._v[: -self._keep]
                del self._p[: -self._keep]
            self._lock.notify_all()

    def wait_cover(self, stamp_ns: int, timeout_s: float | None = None) -> bool:
        """Wait until a sample at or after ``stamp_ns`` has arrived (True), at most ``timeout_s``
        (``sync_wait_s``). Returns at once when no sample ever came (no bridge state to wait for)
        or the newest one is older than ``max_gap_s`` (the stream has stopped)."""
        timeout_s = self.config.sync_wait_s if timeout_s is None else timeout_s
        with self._lock:
            if not self._t or (stamp_ns - self._t[-1]) * 1e-9 > self.config.max_gap_s:
                return False
            return self._lock.wait_for(lambda: self._t[-1] >= stamp_ns, timeout=timeout_s)

    def integrate(self, t0_ns: int, t1_ns: int) -> tuple[float, float] | None:
        """(slide in m along the stem, turn in rad about it) commanded in [t0, t1], or None when
        there are no samples covering t0."""
        with self._lock:
            return self._integrate(t0_ns, t1_ns)

    def _integrate(self, t0_ns: int, t1_ns: int) -> tuple[float, float] | None:
        if t1_ns <= t0_ns:
            return 0.0, 0.0
        i = bisect.bisect_right(self._t, t0_ns) - 1
        if i < 0 and self._t and (self._t[0] - t0_ns) * 1e-9 <= self.config.max_gap_s:
            # t0 a little before the first sample (the first frames after SLAM subscribed): the
            # first command is taken as held from t0, as the newest is held to t1 below; without
            # it a view too bare to register (a straight stem) had no motion prior and was lost.
            i = 0
        elif i < 0 or (t0_ns - self._t[i]) * 1e-9 > self.config.max_gap_s:
            return None
        s = a = 0.0
        t = t0_ns
        while t < t1_ns:
            nxt = self._t[i + 1] if i + 1 < len(self._t) else t1_ns
            end = min(nxt, t1_ns)
            dt = (end - t) * 1e-9
            v, y = self._v[i]
            s += v * self.config.vertical_speed_m_s * dt
            a += y * dt
            t = end
            i += 1
            if i >= len(self._t):
                i = len(self._t) - 1
                if t < t1_ns:  # hold the newest sample to the end of the interval
                    v, y = self._v[i]
                    dt = (t1_ns - t) * 1e-9
                    s += v * self.config.vertical_speed_m_s * dt
                    a += y * dt
                break
        return s, a

    def pitch_integral(self, t0_ns: int, t1_ns: int) -> float | None:
        """Integral of the pitch command over [t0, t1] (command x s, sample-and-hold), or None
        when no sample covers t0."""
        with self._lock:
            if t1_ns <= t0_ns:
                return 0.0
            i = bisect.bisect_right(self._t, t0_ns) - 1
            if i < 0 or (t0_ns - self._t[i]) * 1e-9 > self.config.max_gap_s:
                return None
            total, t = 0.0, t0_ns
            while t < t1_ns:
                end = min(self._t[i + 1], t1_ns) if i + 1 < len(self._t) else t1_ns
                total += self._p[i] * (end - t) * 1e-9
                t = end
                i = min(i + 1, len(self._t) - 1)
            return total

    def motion(self, t0_ns: int, t1_ns: int, T_body_camera: np.ndarray) -> np.ndarray | None:
        """The commanded camera motion T_cam(t0)_cam(t1), or None without samples."""
        got = self.integrate(t0_ns, t1_ns)
        if got is None:
            return None
        return body_motion_in_camera(got[0], got[1], self.config.stem_radius_m, T_body_camera)


class CommandMotion:
    """What a backend gets as ``odometry``: ``motion(t0_ns, t1_ns)``, the commanded camera motion
    over an interval (or None), and ``pivot``, the body origin in the camera frame (the point the
    body leans about, ``SlideAxis.correct``)."""

    def __init__(self, odometry: CommandOdometry, T_body_camera: np.ndarray) -> None:
        self.odometry = odometry
        self.T_body_camera = np.asarray(T_body_camera, float)
        self.pivot = inv(self.T_body_camera)[:3, 3]

    def __call__(self, t0_ns: int, t1_ns: int) -> np.ndarray | None:
        return self.odometry.motion(t0_ns, t1_ns, self.T_body_camera)

    def pitch_motion(self, pitch_rad: float) -> np.ndarray:
        """The camera motion of a body pitch of ``pitch_rad`` about the drive wheels (body y)."""
        c, s = np.cos(pitch_rad), np.sin(pitch_rad)
        P = np.eye(4)
        P[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
        return inv(self.T_body_camera) @ P @ self.T_body_camera

    def commanded(self, t0_ns: int, t1_ns: int) -> tuple[float, float] | None:
        """(slide m, turn rad) commanded over the interval, or None (``CommandOdometry.integrate``)."""
        return self.odometry.integrate(t0_ns, t1_ns)


class SlideAxis:
    """The camera-frame direction of a slide along the stem, learnt from registration.

    Each frame registered with a well-conditioned view (every direction seen: the geometry, not
    the prior, fixed it) whose commanded motion is a pure slide adds its commanded and its
    registered translation to two sums, signed so that up and down slides agree. Once
    ``slide_axis_min_m`` of slide has been seen, ``correct`` turns every commanded motion by the
    rotation that takes the commanded direction onto the registered one (a conjugation: a turn
    about the stem becomes a turn about the leaning axis). Old frames fade (``decay`` per frame)
    so a lean that changes (another stem, another ToF setpoint) is followed.
    """

    def __init__(self, config: OdometryConfig | None = None, decay: float = 0.99) -> None:
        self.config = config or OdometryConfig()
        self.decay = decay
        self._ref: np.ndarray | None = None  # the first slide direction: the sign convention
        self._cmd = np.zeros(3)
        self._obs = np.zeros(3)  # _cmd's length is the (faded) slide seen: slides share one direction
        self._R = np.eye(3)

    def observe(self, commanded: np.ndarray, registered: np.ndarray) -> None:
        """``commanded``, ``registered``: the camera motion T_cam(t0)_cam(t1) the bridge
        commanded and the one a well-conditioned registration found."""
        t = np.asarray(commanded, float)[:3, 3]
        n = float(np.linalg.norm(t))
        if n < 2e-4 or rotation_angle(np.asarray(commanded)[:3, :3]) > 1e-3:
            return  # no slide, or a turn (its chord is not the axis)
        if self._ref is None:
            self._ref = t / n
        sign = 1.0 if float(t @ self._ref) >= 0 else -1.0
        self._cmd = self.decay * self._cmd + sign * t
        self._obs = self.decay * self._obs + sign * np.asarray(registered, float)[:3, 3]
        self._R = self._rotation()

    @property
    def angle_rad(self) -> float:
        """Angle between the commanded and the learnt axis (0 before enough slide was seen)."""
        return rotation_angle(self._R)

    def correct(self, motion: np.ndarray | None, pivot: np.ndarray | None = None) -> np.ndarray | None:
        """The commanded camera motion turned onto the learnt axis, about ``pivot`` (camera
        frame): the body origin, the contact point the body leans about. A turn about the stem
        then keeps its axis where the stem is (about the camera origin instead, a 0.39 rad turn
        in the simulator was 5 mm off; about the contact point 0.5 mm)."""
        if motion is None or not self.config.learn_slide_axis:
            return motion
        C = np.eye(4)
        C[:3, :3] = self._R
        if pivot is not None:
            C[:3, 3] = pivot - self._R @ pivot
        return C @ motion @ inv(C)

    def _rotation(self) -> np.ndarray:
        a, b = np.linalg.norm(self._cmd), np.linalg.norm(self._obs)
        if a < max(self.config.slide_axis_min_m, 1e-9) or b < 1e-9:
            return np.eye(3)
        u, v = self._cmd / a, self._obs / b
        axis = np.cross(u, v)
        s = float(np.linalg.norm(axis))
        angle = float(np.arctan2(s, float(u @ v)))
        if angle > self.config.slide_axis_max_rad or s < 1e-12:
            return np.eye(3)
        return so3_exp(axis / s * angle)


def body_motion_in_camera(slide: float, turn: float, radius: float, T_body_camera: np.ndarray) -> np.ndarray:
    """A turn ``turn`` about the stem axis (body z through (-radius, 0, 0)) then a slide along
    body z, as the relative motion of the camera."""
    c, s = np.cos(turn), np.sin(turn)
    D = np.eye(4)
    D[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    centre = np.array([-radius, 0.0, 0.0])
    D[:3, 3] = centre - D[:3, :3] @ centre + np.array([0.0, 0.0, slide])
    T_bc = np.asarray(T_body_camera, float)
    return np.linalg.inv(T_bc) @ D @ T_bc
