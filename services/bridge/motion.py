"""From a planner ``Action`` to the timed motion the Nano runs. Pure: no I/O.

The 700:1 gearmotors have no encoders, so a motion is open loop: a magnitude (metres for UP/DOWN,
radians for LEFT/RIGHT) over a duration becomes an effort (fraction of full command) from the
speed at full command. A magnitude that needs more than full effort stretches the duration; one
that needs less than ``min_effort`` (the gearmotors stall below it) shortens it. An action with
no magnitude runs ``default_effort`` for its duration.

A turn's speed at full command depends on the stem: the yaw wheels roll on the bark at
``yaw_surface_speed_m_s``, so the angular rate is that over the stem radius. An action that gives
``radius_m`` (the planner does, from its map) is timed with it; one without it at the nominal
``yaw_rate_rad_s``. On the dracaena's 11-13.5 mm trunk the nominal rate made every turn 60-70 %
of what the planner asked for, and SLAM's command odometry believed the full turn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.motor_mix import unmix  # noqa: F401  (the core and tests read the motors back with it)
from services.bridge.config import ActionConfig
from services.bridge.protocol import Primitive

PRIMITIVES = {"UP": Primitive.UP, "DOWN": Primitive.DOWN, "LEFT": Primitive.LEFT,
              "RIGHT": Primitive.RIGHT, "STOP": Primitive.STOP}


class MotionRejected(ValueError):
    """The action cannot be turned into a motion; the text is the rejection reason."""


@dataclass(frozen=True)
class Motion:
    primitive: Primitive
    effort_permille: int
    duration_ms: int
    yaw_rate_rad_s: float = 0.0  # turn rate at full command this motion was timed with (0: not a turn)


def yaw_rate(radius_m: float, cfg: ActionConfig) -> float:
    """Turn rate round the stem at full command [rad/s] on a stem of ``radius_m`` (0: nominal)."""
    if radius_m > 0:
        return cfg.yaw_surface_speed_m_s / radius_m
    return cfg.yaw_rate_rad_s


def plan_motion(primitive: str, magnitude: float, duration_s: float, cfg: ActionConfig,
                radius_m: float = 0.0) -> Motion:
    if primitive not in PRIMITIVES:
        raise MotionRejected(f"unknown primitive {primitive!r}")
    prim = PRIMITIVES[primitive]
    if prim == Primitive.STOP:
        return Motion(prim, 0, 0)
    if not (math.isfinite(magnitude) and magnitude >= 0):
        raise MotionRejected(f"magnitude {magnitude!r} must be finite and >= 0")
    if not (math.isfinite(duration_s) and duration_s >= 0):
        raise MotionRejected(f"duration {duration_s!r} must be finite and >= 0")
    if not (math.isfinite(radius_m) and radius_m >= 0):
        raise MotionRejected(f"radius_m {radius_m!r} must be finite and >= 0")
    duration = duration_s if duration_s > 0 else cfg.motion_s
    turn = prim in (Primitive.LEFT, Primitive.RIGHT)
    rate = yaw_rate(radius_m, cfg) if turn else 0.0
    if magnitude > 0:
        speed = rate if turn else cfg.vertical_speed_m_s
        effort = magnitude / (duration * speed)
        if effort > 1.0:
            effort, duration = 1.0, magnitude / speed
        elif effort < cfg.min_effort:
            effort, duration = cfg.min_effort, magnitude / (speed * cfg.min_effort)
    else:
        effort = cfg.default_effort
    if duration > cfg.max_motion_s + 1e-9:
        raise MotionRejected(f"needs {duration:.2f} s of motion, more than max_motion_s={cfg.max_motion_s:g}")
    duration_ms = max(1, int(round(duration * 1000)))
    return Motion(prim, int(round(effort * 1000)), duration_ms, rate)
