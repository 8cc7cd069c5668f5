"""The first frame's world pose, measured: the nominal start turned by the body pitch the ToF sees.

The mission's ``initial_pose`` is the camera where the robot was put, at a nominal body pitch. By
the first frame the pitch loop has driven the body to the pitch that holds the ToF at its
setpoint (1.5-2.6 deg away on the paper plants), and a start pose off by that much rotates the
whole trajectory about the start (5-8 mm over a 30 cm climb). The robot measures that pitch
itself: the ToF window sits ``TOF_STANDOFF_M`` out and ``TOF_HEIGHT_M`` up from the drive-wheel
contact and its beam meets the stem after standoff + height tan(pitch)
(``common.robot_geometry.pitch_from_tof``). So the first pose is the nominal one pitched about
the drive wheels by the measured minus the nominal pitch, the pitch read off the trend of the
readings round the frame's stamp. Pure: readings in, a pose out.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from common.config import ConfigSection
from common.errors import ConfigError
from common.robot_geometry import pitch_from_tof
from common.se3 import inv, make_T, rot_y


@dataclass(frozen=True)
class StartConfig(ConfigSection):
    """How the first frame's pose is measured (``SlamConfig.start``)."""

    nominal_pitch_rad: float | None = None
    """The body pitch ``initial_pose`` was computed at (the mission's nominal start). None: no
    correction, the first frame is at ``initial_pose`` (offline data, a robot without a ToF)."""
    before_s: float = 0.5
    """ToF readings from this long before the first frame ..."""
    after_s: float = 0.5
    """... to this long after it make the estimate. The first frame comes as the pitch loop
    starts (the camera waits for the Nano's first state), while the body swings from where it
    was put towards the pitch that holds the setpoint (0.22 -> 0.30 rad within a second on
    dracaena): so the pitch is a quadratic trend in time through these readings, evaluated at
    the frame's stamp, not their mean (the mean of 1 s after the frame was 2.3 deg off)."""
    min_readings: int = 8
    """Fewer valid readings than this in the window: no correction (logged)."""
    wait_s: float = 1.0
    """How long the first frame waits at most for the readings just after it."""
    outlier_m: float = 0.003
    """Readings farther than this from the window's median are dropped before the mean: a leaf
    or stake crossing the beam, not the stem."""
    max_correction_rad: float = 0.2
    """A measured pitch farther than this from the nominal one is not the body on a straight
    stem (something else holds the beam): no correction."""

    def check(self) -> None:
        if min(self.before_s, self.after_s, self.wait_s) < 0 or self.outlier_m <= 0 or self.min_readings < 1:
            raise ConfigError("start.before_s, after_s and wait_s must be >= 0, start.outlier_m > 0, "
                              "start.min_readings >= 1")
        if self.max_correction_rad <= 0:
            raise ConfigError(f"start.max_correction_rad must be > 0, got {self.max_correction_rad}")


@dataclass(frozen=True)
class StartEstimate:
    """The first frame's pose and how it was found (for the log)."""

    T_world_camera: np.ndarray
    pitch_rad: float | None  # the measured body pitch; None: not measured, the nominal pose kept
    readings: int
    note: str


def pitched_start(T_world_camera: np.ndarray, T_body_camera: np.ndarray, delta_pitch_rad: float) -> np.ndarray:
    """``T_world_camera`` with the body pitched by ``delta_pitch_rad`` more about the drive
    wheels (body y through the body origin): T_wc T_bc^-1 R_y(delta) T_bc."""
    T_bc = np.asarray(T_body_camera, float)
    return np.asarray(T_world_camera, float) @ inv(T_bc) @ make_T(rot_y(delta_pitch_rad), (0.0, 0.0, 0.0)) @ T_bc


class StartPose:
    """Collects ToF readings until the first frame and gives that frame's measured pose."""

    def __init__(self, config: StartConfig, keep: int = 1024) -> None:
        self.config = config
        self._readings: deque[tuple[int, float]] = deque(maxlen=keep)  # (stamp_ns, distance_m), valid only
        self._cv = threading.Condition()
        self.done = False

    def add(self, stamp_ns: int, distance_m: float, valid: bool = True) -> None:
        """One ToF reading (``robot/tof``); ignored once the start is fixed or when not valid."""
        if self.done or not valid or not np.isfinite(distance_m) or distance_m <= 0:
            return
        with self._cv:
            self._readings.append((int(stamp_ns), float(distance_m)))
            self._cv.notify_all()

    def _window(self, stamp_ns: int) -> np.ndarray:
        """(seconds from ``stamp_ns``, distance) of the readings in the window."""
        lo, hi = stamp_ns - int(self.config.before_s * 1e9), stamp_ns + int(self.config.after_s * 1e9)
        with self._cv:
            return np.array([((t - stamp_ns) * 1e-9, d) for t, d in self._readings if lo <= t <= hi],
                            float).reshape(-1, 2)

    def wait(self, stamp_ns: int, stopping=lambda: False) -> None:
        """Wait (at most ``wait_s``) until a reading past the window after ``stamp_ns`` arrives:
        the window is complete then."""
        deadline = time.monotonic() + self.config.wait_s
        hi = stamp_ns + int(self.config.after_s * 1e9)
        while not stopping():
            with self._cv:
                if self._readings and self._readings[-1][0] > hi:
                    return
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self._cv.wait(min(left, 0.05))

    def measured_pitch(self, stamp_ns: int) -> tuple[float | None, int]:
        """(the body pitch at ``stamp_ns``, how many readings gave it): the readings' pitches
        (outliers dropped) fitted by a quadratic in time (a line below 3 distinct times) and
        evaluated at the stamp, kept within the range of the readings; None when fewer than
        ``min_readings`` remain."""
        w = self._window(stamp_ns)
        if len(w):
            w = w[np.abs(w[:, 1] - np.median(w[:, 1])) <= self.config.outlier_m]
        if len(w) < self.config.min_readings:
            return None, len(w)
        t, pitch = w[:, 0], np.array([pitch_from_tof(d) for d in w[:, 1]])
        degree = 2 if len(np.unique(t)) >= 3 else min(1, len(np.unique(t)) - 1)
        at = float(np.polyval(np.polyfit(t, pitch, degree), 0.0)) if degree > 0 else float(pitch.mean())
        return float(np.clip(at, pitch.min(), pitch.max())), len(w)

    def first_pose(self, T_nominal: np.ndarray, T_body_camera: np.ndarray, stamp_ns: int) -> StartEstimate:
        """The first frame's pose: ``T_nominal`` pitched to the measured pitch (or kept as it is,
        with the reason). Fixes the start: later readings are ignored."""
        self.done = True
        c = self.config
        if c.nominal_pitch_rad is None:
            return StartEstimate(np.asarray(T_nominal, float), None, 0, "no nominal pitch: the nominal start")
        pitch, n = self.measured_pitch(stamp_ns)
        if pitch is None:
            return StartEstimate(np.asarray(T_nominal, float), None, n,
                                 f"{n} ToF readings (< {c.min_readings}): the nominal start")
        delta = pitch - c.nominal_pitch_rad
        if abs(delta) > c.max_correction_rad:
            return StartEstimate(np.asarray(T_nominal, float), pitch, n,
                                 f"measured pitch {pitch:.3f} rad is {delta:+.3f} from the nominal: "
                                 "not the stem in the beam, the nominal start")
        return StartEstimate(pitched_start(T_nominal, T_body_camera, delta), pitch, n,
                             f"pitch {pitch:.4f} rad from {n} ToF readings ({np.degrees(delta):+.2f} deg "
                             "from the nominal start)")
