"""The stereo disparity noise the depth stream itself shows, measured frame to frame.

Why: the depth noise ``sigma_z = z^2 sigma_d / (f B)`` decides which hits a voxel can hold and
which depth steps are jumps, and ``sigma_d`` differs between units, textures and light (Intel's
0.08 px is for textured targets). A configured value is a guess; two posed views of the same
surface are a measurement. Each pixel of the previous frame (artifacts removed) is moved into
the current camera with the two poses and compared with the current depth at the pixel it lands
on. Where both see the same surface, the difference is the two frames' noise (independent in
time, spatially correlated noise included) plus a little pose error, so

    r = (z_now - z_moved) f B / sqrt(z_now^4 + z_moved^4)   has   std(r) = sigma_d.

Occlusions and disocclusions are outliers: the estimate is a MAD (1.4826 * median |r - median r|),
only on surfaces facing the camera (a sub-pixel misalignment on a steep surface is not noise),
and the median over the last few frames. Pose error can only make it larger (a stricter map).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from common.config import ConfigSection
from common.errors import ConfigError


@dataclass(frozen=True)
class NoiseEstimateConfig(ConfigSection):
    """How the disparity noise is measured; ``enabled=False`` keeps the configured value."""

    enabled: bool = True
    """Measure sigma_d from consecutive posed frames (else ``artifacts.subpixel_sigma_px`` holds)."""
    window: int = 15
    """Frames whose estimates are pooled (their median): half a second at 30 Hz, enough to ride
    over one frame with a bad pose or few overlapping pixels."""
    min_pairs: int = 400
    """Pixel pairs a frame needs to give an estimate; fewer (little overlap) gives none."""
    stride: int = 2
    """Every n-th pixel of the previous frame per axis is moved (a quarter of them: ~10^4 pairs)."""
    max_motion_m: float = 0.05
    """Frames farther apart than this give no estimate (little overlap, more pose error)."""
    min_depth_m: float = 0.12
    """Pairs nearer than this are not used: there the noise is below the depth quantisation and the
    sub-pixel misalignment, which would dominate the difference."""

    def check(self) -> None:
        if self.window < 1 or self.min_pairs < 1 or self.stride < 1:
            raise ConfigError("fusion.noise needs window, min_pairs and stride >= 1")
        if not (self.max_motion_m > 0 and self.min_depth_m >= 0):
            raise ConfigError("fusion.noise needs max_motion_m > 0 and min_depth_m >= 0")


class DisparityNoise:
    """The running estimate of ``sigma_d`` [px], ``prior`` until the first measurement."""

    def __init__(self, prior_px: float, baseline_m: float, cfg: NoiseEstimateConfig = NoiseEstimateConfig()) -> None:
        self.prior_px = float(prior_px)
        self.baseline_m = float(baseline_m)
        self.cfg = cfg
        self._recent: deque[float] = deque(maxlen=max(1, cfg.window))
        self._prev: tuple[np.ndarray, tuple[float, float, float, float], np.ndarray] | None = None

    @property
    def sigma_px(self) -> float:
        return float(np.median(self._recent)) if (self.cfg.enabled and self._recent) else self.prior_px

    @property
    def measured(self) -> bool:
        return bool(self.cfg.enabled and self._recent)

    def update(self, depth_m: np.ndarray, intrinsics: tuple[float, float, float, float],
               T_world_camera: np.ndarray) -> float | None:
        """Measure against the previous frame (if any), remember this one; the frame's estimate."""
        if not self.cfg.enabled:
            return None
        T = np.asarray(T_world_camera, np.float64)
        est = None
        if self._prev is not None and self._prev[0].shape == depth_m.shape:
            est = self._measure(self._prev, (depth_m, intrinsics, T))
            if est is not None:
                self._recent.append(est)
        self._prev = (depth_m, intrinsics, T)
        return est

    def _measure(self, prev, cur) -> float | None:
        (zp, (fx0, fy0, cx0, cy0), T0), (zc, (fx, fy, cx, cy), T1) = prev, cur
        T_rel = np.linalg.inv(T1) @ T0  # previous camera -> current camera
        if np.linalg.norm(T_rel[:3, 3]) > self.cfg.max_motion_m:
            return None
        s = max(1, self.cfg.stride)
        sub = zp[::s, ::s]
        v, u = np.nonzero(sub > self.cfg.min_depth_m)
        if len(v) < self.cfg.min_pairs:
            return None
        z = sub[v, u].astype(np.float64)
        u, v = u * s, v * s
        X = np.stack([(u - cx0) / fx0 * z, (v - cy0) / fy0 * z, z], 1) @ T_rel[:3, :3].T + T_rel[:3, 3]
        zm = X[:, 2]
        ok = zm > self.cfg.min_depth_m
        X, zm = X[ok], zm[ok]
        uc = np.rint(fx * X[:, 0] / zm + cx).astype(np.int64)
        vc = np.rint(fy * X[:, 1] / zm + cy).astype(np.int64)
        H, W = zc.shape
        inside = (uc >= 1) & (uc < W - 1) & (vc >= 1) & (vc < H - 1)
        uc, vc, zm = uc[inside], vc[inside], zm[inside]
        zn = zc[vc, uc].astype(np.float64)
        # a surface facing the camera: the neighbours across the pixel differ by less than the
        # pixel's own footprint (incidence under ~45 deg), so a half-pixel misalignment is small
        gx = np.abs(zc[vc, uc + 1].astype(np.float64) - zc[vc, uc - 1])
        gy = np.abs(zc[vc + 1, uc].astype(np.float64) - zc[vc - 1, uc])
        foot = 2.0 * zn / np.sqrt(fx * fy)
        good = (zn > self.cfg.min_depth_m) & (gx < foot) & (gy < foot) & (zc[vc, uc + 1] > 0) \
            & (zc[vc, uc - 1] > 0) & (zc[vc + 1, uc] > 0) & (zc[vc - 1, uc] > 0)
        if good.sum() < self.cfg.min_pairs:
            return None
        zn, zm = zn[good], zm[good]
        r = (zn - zm) * np.sqrt(fx * fy) * self.baseline_m / np.sqrt(zn ** 4 + zm ** 4)
        mad = 1.4826 * float(np.median(np.abs(r - np.median(r))))
        return mad if np.isfinite(mad) and mad > 0 else None
