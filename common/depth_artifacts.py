"""Stereo depth artifacts that must not reach a map or a registration: flying pixels at depth
jumps, the pixels just behind an occluding edge, and isolated returns.

Why geometry and not a fixed threshold: between two neighbouring pixels ``p`` and ``q`` the 3D
segment ``X_q - X_p`` is what a surface through both would look like. A real surface seen at an
incidence angle ``theta`` (between its normal and the ray) separates neighbours *along the ray*
by at most ``tan(theta)`` times their separation *across the ray*; stereo noise adds at most
``k * sigma_pair`` along the ray, with ``sigma_z = z^2 sigma_d / (f B)`` per pixel (disparity
error ``sigma_d`` px, focal ``f`` px, baseline ``B`` m). A pair whose along-ray separation
exceeds ``tan(max_incidence) * across + k * sigma_pair`` is a *jump*: no surface that the
sensor can match (the D405 cannot match a patch foreshortened beyond ~80 degrees) passes through
both, so one of them is not where a surface is. The mask flags:

- the **far side of every jump**: a mixed ("flying") pixel sits behind the foreground pixel next
  to it, and a background pixel right beside an occluder is half covered by it; the near side
  (a silhouette) is kept, so thin structures keep their whole width;
- pixels with fewer than ``min_support`` valid neighbours *not* across a jump from them: a return
  that no neighbouring surface confirms (a flying pixel whose neighbours were all dropped, or a
  speckle) cannot be told from an artifact;
- invalid pixels (0, negative or non-finite depth).

Everything follows from the sensor's baseline, disparity noise and the incidence limit, so the
same defaults hold at any resolution (``f`` enters through the intrinsics) and at any range.
Pure numpy, vectorised: ~5 ms at 424x240 on one core (12 neighbour offsets).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from common.d405 import BASELINE_M

# neighbour offsets (dv, du) whose mirror images complete the 8-neighbourhood (support and
# jumps) and the ring at distance 2 (jumps only: a flying pixel beside another flying pixel
# still sees the clean foreground two pixels away)
_NEAR = ((0, 1), (1, 0), (1, 1), (1, -1))
_RING2 = ((0, 2), (2, 0), (2, 2), (2, -2), (1, 2), (2, 1), (2, -1), (1, -2))


class DepthArtifactError(ValueError):
    """The depth image or the intrinsics cannot be filtered (shape, values)."""


@dataclass(frozen=True)
class DepthArtifactConfig:
    """Sensor model of the artifact mask; the defaults are the Intel RealSense D405's."""

    enabled: bool = True
    """Off: only invalid depth is masked (to compare maps with and without the filter)."""
    baseline_m: float = BASELINE_M
    """Stereo baseline B [m] (``common.d405``); with ``f`` it turns disparity noise into depth noise."""
    subpixel_sigma_px: float = 0.1
    """Disparity noise sigma_d [px]. Intel quotes 0.08 for textured targets; 0.1 leaves room for
    plant surfaces with less texture, so real noise is never read as a jump. The mapper uses it
    as a prior only and replaces it with the noise it measures frame to frame."""
    noise_k: float = 3.0
    """A jump must exceed ``noise_k`` standard deviations of the pair's depth difference: at 3
    sigma about 0.3 % of the neighbour pairs on a clean surface are over the noise bound alone."""
    max_incidence_deg: float = 80.0
    """Surfaces seen more obliquely than this (normal to ray) are not matched reliably by a
    stereo camera (a patch foreshortened by 1/cos > 5.8) and look like a depth jump; a step
    steeper than this between neighbours is a jump."""
    ring2: bool = True
    """Also test the pixels two away for jumps: stereo mixes over a window, so flying pixels come
    in bands, and one whose 8 neighbours are all flying or dropped is still behind the clean
    foreground two pixels away."""
    min_support: int = 2
    """Valid neighbours (of 8) on the same surface that a pixel needs to be kept: one is a line
    (a thin stem seen 1 px wide still has two along its length), none is an unconfirmed return."""

    def __post_init__(self) -> None:
        if not (self.baseline_m > 0 and self.subpixel_sigma_px >= 0 and self.noise_k >= 0):
            raise DepthArtifactError("baseline_m must be > 0, subpixel_sigma_px and noise_k >= 0")
        if not (0.0 < self.max_incidence_deg < 90.0):
            raise DepthArtifactError(f"max_incidence_deg {self.max_incidence_deg} must be within (0, 90)")
        if not (0 <= self.min_support <= 8):
            raise DepthArtifactError(f"min_support {self.min_support} must be within 0..8")


def sigma_z(z: np.ndarray | float, f: float, cfg: DepthArtifactConfig = DepthArtifactConfig()) -> np.ndarray:
    """Stereo depth noise [m] at depth ``z``: ``z^2 sigma_d / (f B)``."""
    return np.asarray(z, np.float32) ** 2 * np.float32(cfg.subpixel_sigma_px / (f * cfg.baseline_m))


def depth_for_sigma(sigma_m: float, f: float, cfg: DepthArtifactConfig = DepthArtifactConfig()) -> float:
    """The depth [m] at which the stereo noise ``sigma_z`` reaches ``sigma_m`` (inf without noise)."""
    if cfg.subpixel_sigma_px <= 0:
        return math.inf
    return math.sqrt(sigma_m * f * cfg.baseline_m / cfg.subpixel_sigma_px)


def _shift_pairs(a: np.ndarray, dv: int, du: int) -> tuple[tuple[slice, slice], tuple[slice, slice]]:
    """Index windows (p, q) such that ``a[q]`` is the neighbour at (+dv, +du) of ``a[p]``."""
    H, W = a.shape
    pv, qv = slice(0, H - dv), slice(dv, H)
    if du >= 0:
        pu, qu = slice(0, W - du), slice(du, W)
    else:
        pu, qu = slice(-du, W), slice(0, W + du)
    return (pv, pu), (qv, qu)


@dataclass(frozen=True)
class _Geometry:
    """Per camera: each ray's length per unit depth, and per neighbour offset ``tan(max_incidence)``
    times the angle between neighbouring rays (the across-ray separation per unit range)."""

    norm: np.ndarray
    offsets: tuple[tuple[int, int], ...]
    tan_theta: tuple[np.ndarray, ...]


@functools.lru_cache(maxsize=8)
def _geometry(H: int, W: int, fx: float, fy: float, cx: float, cy: float, max_incidence_deg: float,
              ring2: bool) -> _Geometry:
    x = (np.arange(W, dtype=np.float64) - cx) / fx
    y = (np.arange(H, dtype=np.float64) - cy) / fy
    r = np.stack(np.broadcast_arrays(x[None, :], y[:, None], np.ones((1, 1))), -1)
    norm = np.linalg.norm(r, axis=-1)
    unit = r / norm[..., None]
    tan_max = math.tan(math.radians(max_incidence_deg))
    offsets = _NEAR + (_RING2 if ring2 else ())
    tans = []
    for dv, du in offsets:
        p, q = _shift_pairs(norm, dv, du)
        cos = np.clip((unit[p] * unit[q]).sum(-1), -1.0, 1.0)
        tans.append((tan_max * np.arccos(cos)).astype(np.float32))
    return _Geometry(norm.astype(np.float32), offsets, tuple(tans))


def artifact_mask(depth_m: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                  cfg: DepthArtifactConfig = DepthArtifactConfig()) -> np.ndarray:
    """(H, W) bool, True where a depth pixel must not be used (invalid, flying, behind a jump,
    unsupported). ``depth_m`` in metres, 0 or non-finite = invalid."""
    return _analyse(depth_m, fx, fy, cx, cy, cfg)[0]


def jump_mask(depth_m: np.ndarray, fx: float, fy: float, cx: float, cy: float,
              cfg: DepthArtifactConfig = DepthArtifactConfig()) -> tuple[np.ndarray, np.ndarray]:
    """(far, near): pixels on the far / near side of at least one jump (for diagnostics and
    for callers that also distrust silhouettes)."""
    _, far, near = _analyse(depth_m, fx, fy, cx, cy, cfg)
    return far, near


def _jumps(rho: np.ndarray, ks: np.ndarray, valid: np.ndarray, geo: _Geometry, far: np.ndarray,
                 near: np.ndarray, support: np.ndarray) -> None:
    """The pair test, one vectorised pass per neighbour offset."""
    s2 = ks * ks
    for (dv, du), tan_theta in zip(geo.offsets, geo.tan_theta):
        p, q = _shift_pairs(rho, dv, du)
        both = valid[p] & valid[q]
        # along the ray: the difference in range; across: the near range times the angle
        # between the two rays (neighbouring rays are parallel to within a degree)
        d = rho[q] - rho[p]
        p_far = d < 0
        jump = both & (np.abs(d) > np.minimum(rho[p], rho[q]) * tan_theta + np.sqrt(s2[p] + s2[q]))
        jf = jump & p_far
        jn = jump & ~p_far
        far[p] |= jf
        far[q] |= jn
        near[p] |= jn
        near[q] |= jf
        if max(abs(dv), abs(du)) == 1:
            same = (both & ~jump).view(np.int8)
            support[p] += same
            support[q] += same


def _analyse(depth_m: np.ndarray, fx: float, fy: float, cx: float, cy: float,
             cfg: DepthArtifactConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    z = np.asarray(depth_m)
    if z.ndim != 2 or z.size == 0:
        raise DepthArtifactError(f"depth must be a non-empty HxW image, got shape {z.shape}")
    if not (fx > 0 and fy > 0 and math.isfinite(fx) and math.isfinite(fy)
            and math.isfinite(cx) and math.isfinite(cy)):
        raise DepthArtifactError(f"intrinsics must be finite with fx, fy > 0, got {fx}, {fy}, {cx}, {cy}")
    z = z.astype(np.float32, copy=False)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z > 0)
    H, W = z.shape
    far = np.zeros((H, W), bool)
    near = np.zeros((H, W), bool)
    if not cfg.enabled:
        return ~valid, far, near
    zc = np.where(valid, z, np.float32(0))
    geo = _geometry(H, W, float(fx), float(fy), float(cx), float(cy), cfg.max_incidence_deg, cfg.ring2)
    rho = zc * geo.norm  # range along each pixel's ray
    f = math.sqrt(fx * fy)
    # k sigma per pixel: stereo error is along z, so along the ray it is sigma_z |r|
    ks = sigma_z(zc, f, cfg) * geo.norm * np.float32(cfg.noise_k)
    support = np.zeros((H, W), np.int8)
    _jumps(rho, ks, valid, geo, far, near, support)
    mask = ~valid | far | (support < cfg.min_support)
    return mask, far & valid, near & valid


def smooth_depth(depth_m: np.ndarray, mask: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                 cfg: DepthArtifactConfig = DepthArtifactConfig()) -> np.ndarray:
    """Each kept pixel's depth averaged with its kept 8-neighbours on the same surface (no jump
    between them); masked pixels are 0.

    Why: the uncorrelated part of stereo noise is independent from pixel to pixel, so the mean
    of n neighbours on one surface has 1/n of its variance, while a plane's depth is nearly
    linear over 3 px, so a symmetric mean leaves it in place; pairs across a jump never mix."""
    z = np.asarray(depth_m, np.float32)
    keep = ~np.asarray(mask, bool)
    keep &= np.isfinite(z) & (z > 0)
    H, W = z.shape
    zc = np.where(keep, z, np.float32(0))
    geo = _geometry(H, W, float(fx), float(fy), float(cx), float(cy), cfg.max_incidence_deg, cfg.ring2)
    rho = zc * geo.norm
    ks = sigma_z(zc, math.sqrt(fx * fy), cfg) * geo.norm * np.float32(cfg.noise_k)
    s2 = ks * ks
    total = zc.copy()
    count = keep.astype(np.float32)
    for (dv, du), tan_theta in zip(geo.offsets[: len(_NEAR)], geo.tan_theta[: len(_NEAR)]):
        p, q = _shift_pairs(z, dv, du)
        d = rho[q] - rho[p]
        same = (keep[p] & keep[q]
                & (np.abs(d) <= np.minimum(rho[p], rho[q]) * tan_theta + np.sqrt(s2[p] + s2[q])))
        sf = same.astype(np.float32)
        total[p] += sf * zc[q]
        count[p] += sf
        total[q] += sf * zc[p]
        count[q] += sf
    return np.where(keep, total / np.maximum(count, 1), np.float32(0)).astype(np.float32)


def clean_depth(depth_m: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                cfg: DepthArtifactConfig = DepthArtifactConfig()) -> np.ndarray:
    """A copy of ``depth_m`` (float32) with every masked pixel set to 0 (invalid)."""
    out = np.array(depth_m, np.float32, copy=True)
    out[artifact_mask(out, fx, fy, cx, cy, cfg)] = 0
    return out
