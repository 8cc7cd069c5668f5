"""Tracking-loss detection: is a registration result trustworthy?

A frame is ``lost`` when any of these holds (each is a config field of ``TrackingConfig``):

- too few inliers, absolutely or as a fraction of the source points (the view left the model, or
  the prediction was too far off for the correspondence gate);
- the robust residual exceeds an absolute ceiling, or jumps above a multiple of its running
  average (a wrong basin: the cloud slid onto a neighbouring leaf or stem);
- the geometry is degenerate: the smallest eigenvalue of the normalised point-to-plane Hessian is
  below a floor (a bare cylinder seen too close, a flat leaf filling the view), so some direction
  of motion is not observed and the pose there is only the motion prior's guess;
- the registration moved the pose farther from the prediction than the robot's top speed
  allows in the time since the last tracked frame (``correction_bound_m``).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from services.slam.config import TrackingConfig
from common.se3 import pose_distance
from services.slam.registration import RegistrationResult


class LossCause(StrEnum):
    """Why a registration is not trusted (``Verdict.cause``)."""

    NONE = "none"
    FEW_INLIERS = "few_inliers"
    INLIER_RATIO = "inlier_ratio"
    RESIDUAL = "residual"
    RESIDUAL_JUMP = "residual_jump"
    DEGENERATE = "degenerate"
    JUMP = "jump"


@dataclass(frozen=True)
class Verdict:
    ok: bool
    reason: str = ""
    cause: LossCause = LossCause.NONE


class TrackingMonitor:
    """Judges registrations; keeps the running residual average of the accepted ones."""

    def __init__(self, config: TrackingConfig) -> None:
        self.config = config
        self.residual_avg: float | None = None

    def reset(self) -> None:
        self.residual_avg = None

    def check(self, result: RegistrationResult, T_pred: np.ndarray | None = None,
              residual_floor: float = 0.0, allow_degenerate: bool = False,
              min_inliers: int | None = None, dt_s: float | None = None) -> Verdict:
        """``allow_degenerate``: the prediction is the commanded motion (``odometry``), so the
        unobserved directions have a real prior and a degenerate view is not a loss;
        ``min_inliers`` then overrides the config's (a thin bare stem gives few points).
        ``dt_s``: time since the frame the prediction started from; the correction bound then
        grows with it (``correction_bound_m``)."""
        c = self.config
        need = c.min_inliers if min_inliers is None else min_inliers
        if result.inliers < need:
            return Verdict(False, f"too few inliers ({result.inliers} < {need})", LossCause.FEW_INLIERS)
        if result.inlier_ratio < c.min_inlier_ratio:
            return Verdict(False, f"inlier ratio {result.inlier_ratio:.2f} < {c.min_inlier_ratio}",
                           LossCause.INLIER_RATIO)
        if not np.isfinite(result.residual) or result.residual > c.residual_max_m:
            return Verdict(False, f"residual {result.residual * 1e3:.2f} mm above "
                                  f"{c.residual_max_m * 1e3:.2f} mm", LossCause.RESIDUAL)
        if (self.residual_avg is not None and result.residual > residual_floor
                and result.residual > c.residual_jump * self.residual_avg):
            return Verdict(False, f"residual jumped to {result.residual * 1e3:.2f} mm "
                                  f"(average {self.residual_avg * 1e3:.2f} mm)", LossCause.RESIDUAL_JUMP)
        if result.min_eigenvalue < c.degeneracy_min_eigenvalue and not allow_degenerate:
            return Verdict(False, f"degenerate geometry (min eigenvalue {result.min_eigenvalue:.4f} "
                                  f"< {c.degeneracy_min_eigenvalue})", LossCause.DEGENERATE)
        if T_pred is not None:
            dt, dr = pose_distance(T_pred, result.T)
            if dt > self.correction_bound_m(dt_s) or dr > c.max_correction_rad:
                return Verdict(False, f"pose jumped {dt * 1e3:.1f} mm / {np.degrees(dr):.1f} deg "
                                      "from the prediction", LossCause.JUMP)
        return Verdict(True)

    def correction_bound_m(self, dt_s: float | None) -> float:
        """How far a registration may move the pose from the prediction made ``dt_s`` seconds
        ahead: the velocity can have changed by at most twice the top speed in that time."""
        c = self.config
        if dt_s is None:
            return c.max_correction_m
        return min(c.max_correction_m, c.correction_floor_m + 2.0 * c.max_speed_m_s * max(dt_s, 0.0))

    def accept(self, result: RegistrationResult) -> None:
        """Fold an accepted registration's residual into the running average."""
        r = float(result.residual)
        self.residual_avg = r if self.residual_avg is None else 0.9 * self.residual_avg + 0.1 * r
