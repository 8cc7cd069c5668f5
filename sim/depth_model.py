"""D405-like stereo depth degradation applied to ideal ray-cast depth.

A stereo camera measures disparity ``d = f B / z``; a sub-pixel disparity error ``sigma_d`` gives
``sigma_z = z^2 sigma_d / (f B)``, so the error grows with the square of range and shrinks with
resolution (through ``f``). The minimum range is set by the disparity search window: ``z_min =
f B / d_max``, so lower resolutions see closer (Intel's "min-Z" per resolution). At depth edges
the stereo matcher mixes foreground and background: some edge pixels are dropped, some get a
depth between both ("flying pixels"). A mixed depth needs both disparities matched, so where the
far side of the step is beyond the range (or is nothing) the edge pixel keeps its own depth
instead: a mixed point there would sit in free air that no later valid ray crosses (the rays
behind it end out of range, without depth) and stay in the map as a stray voxel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from common import d405

from . import shading


@dataclass
class DepthNoiseConfig:
    baseline_m: float = d405.BASELINE_M  # D405 stereo baseline
    subpixel_sigma: float = d405.SUBPIXEL_SIGMA_PX  # disparity RMS (px) of the profile
    max_disparity_px: float = 167.0  # chosen so that z_min = 7 cm at 1280x720 (D405 datasheet)
    max_range_m: float = d405.FAR_M  # the D405's ideal range ends at 50 cm
    correlated_fraction: float = 0.4  # share of the noise that is smooth over ~8 px patches
    dropout_prob: float = 0.004  # isolated invalid pixels anywhere
    edge_rel: float = 0.03  # a 3x3 depth step above this fraction of range marks an edge
    edge_dropout_prob: float = 0.45  # edge pixels left without depth
    flying_prob: float = 0.25  # edge pixels given a depth between foreground and background
    grazing_cos: float = 0.06  # surfaces seen more obliquely than this (cos) have no depth
    # Harsher artifacts (off in "d405", the profile every figure before issue 20 used):
    min_range_m: float = 0.0  # no depth nearer than this, whatever the resolution's min-Z
    edge_px: int = 1  # half-width of the window that finds depth steps (1: 3x3)
    fly_beyond_range: bool = False  # mix with a far side beyond max_range too (the matcher sees it)
    stereo_shadow: bool = False  # no depth where the right imager cannot see the surface
    cluster_dropout: float = 0.0  # share of the image lost in blobs (specular, texture-less patches)
    cluster_px: int = 12  # blob size scale (px)


NOISE_PROFILES: dict[str, DepthNoiseConfig] = {
    # The model every figure before issue 20 was measured with (unchanged).
    "d405": DepthNoiseConfig(),
    # A well-textured, well-lit target: half the disparity noise, few edge artifacts.
    "d405_clean": DepthNoiseConfig(subpixel_sigma=0.04, dropout_prob=0.001, edge_dropout_prob=0.3,
                                   flying_prob=0.05),
    # Tuning-side harsh model: every artifact of "d405_harsh", milder, with other parameters, so
    # filters can be tuned against the kinds of artifact without seeing the held-out values.
    "d405_rough": DepthNoiseConfig(subpixel_sigma=0.12, correlated_fraction=0.5, dropout_prob=0.006,
                                   edge_dropout_prob=0.3, flying_prob=0.4, min_range_m=d405.NEAR_M, edge_px=2,
                                   fly_beyond_range=True, stereo_shadow=True, cluster_dropout=0.02,
                                   cluster_px=10),
    # Held-out model (issue 20): z^2 noise, mostly correlated; many flying pixels at every depth
    # jump (background in or beyond range); stereo shadow; blob dropouts; 7 cm .. 0.5 m only.
    "d405_harsh": DepthNoiseConfig(subpixel_sigma=0.15, correlated_fraction=0.6, dropout_prob=0.008,
                                   edge_dropout_prob=0.2, flying_prob=0.55, min_range_m=d405.NEAR_M, edge_px=2,
                                   fly_beyond_range=True, stereo_shadow=True, cluster_dropout=0.03,
                                   cluster_px=14),
}


def noise_profile(name: str) -> DepthNoiseConfig:
    """The named profile (a copy), or one ``CameraError`` listing the known names."""
    from dataclasses import replace

    from .errors import CameraError

    if name not in NOISE_PROFILES:
        raise CameraError(f"unknown noise profile {name!r}; known: {', '.join(NOISE_PROFILES)}")
    return replace(NOISE_PROFILES[name])


def min_z(fx: float, cfg: DepthNoiseConfig) -> float:
    """Nearest valid depth: the disparity search window's limit, or the profile's floor."""
    return max(fx * cfg.baseline_m / cfg.max_disparity_px, cfg.min_range_m)


def stereo_shadow(z: np.ndarray, fB: float) -> np.ndarray:
    """Pixels of the left (reference) imager that the right imager, ``B`` to the camera's +x,
    cannot see: a surface at column u appears at u - fB/z in the right image and is hidden when
    some surface to its right lands at or left of it there. That is the band of width
    ``fB (1/z_fg - 1/z_bg)`` px on the left of each foreground object, plus the left image edge
    where u - fB/z < 0. ``z``: ideal depth, inf or 0 where nothing is hit (never hides)."""
    hit = np.isfinite(z) & (z > 0)
    H, W = z.shape
    d = np.where(hit, fB / np.where(hit, z, 1.0), 0.0).astype(np.float32)
    u = np.arange(W, dtype=np.float32)[None, :]
    xr = np.where(hit, u - d, np.inf).astype(np.float32)
    # Smallest right-image column of any surface strictly to the right of each pixel.
    suffix = np.minimum.accumulate(xr[:, ::-1], axis=1)[:, ::-1]
    right_min = np.concatenate([suffix[:, 1:], np.full((H, 1), np.inf, np.float32)], axis=1)
    return hit & ((right_min < xr) | (xr < 0))


def _cluster_mask(shape, cfg: DepthNoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """Blobs covering about ``cluster_dropout`` of the image: a smooth random field above its
    quantile (specular glints, texture-less patches where the matcher finds nothing)."""
    H, W = shape
    c = max(2, int(cfg.cluster_px))
    low = rng.standard_normal((H // c + 2, W // c + 2), dtype=np.float32)
    field = cv2.resize(low, (W, H), interpolation=cv2.INTER_CUBIC)
    return field > np.quantile(field, 1.0 - cfg.cluster_dropout)


def degrade(z: np.ndarray, cos_incidence: np.ndarray, fx: float, cfg: DepthNoiseConfig,
            rng: np.random.Generator, fast: bool | None = None) -> np.ndarray:
    """Noisy depth in metres (0 = invalid) from ideal z (0 or inf = no hit).

    ``fast`` picks the numba pass (default: when numba is installed); both paths draw the same
    random numbers and apply the same model."""
    H, W = z.shape
    hit = np.isfinite(z) & (z > 0)
    zf = np.where(hit, z, 10.0).astype(np.float32)
    k = np.ones((2 * cfg.edge_px + 1, 2 * cfg.edge_px + 1), np.uint8)
    zmax = cv2.dilate(zf, k)
    zmin = cv2.erode(zf, k)
    white = rng.standard_normal((H, W), dtype=np.float32)
    low = rng.standard_normal((H // 8 + 2, W // 8 + 2), dtype=np.float32)
    low = cv2.resize(low, (W, H), interpolation=cv2.INTER_LINEAR)
    u = rng.random((H, W), dtype=np.float32)
    mix = rng.random((H, W), dtype=np.float32)
    drop_u = rng.random((H, W), dtype=np.float32)
    a = cfg.correlated_fraction
    k_sigma = cfg.subpixel_sigma / (fx * cfg.baseline_m)
    a_white, a_low = np.sqrt(1 - a), np.sqrt(a) * 1.6  # the bilinear upsampling loses ~1/1.6 of sigma
    zlo, zhi = min_z(fx, cfg), cfg.max_range_m
    # The far side of a step must be matched for a mixed depth: within range, or (a matcher that
    # searches the whole disparity window) any surface at all; 9 m marks "nothing was hit".
    zfly = 9.0 if cfg.fly_beyond_range else zhi
    if shading.HAVE_NUMBA if fast is None else fast:
        out = np.empty((H, W), np.float32)
        shading.degrade_pixels(zf, zmax, zmin, cos_incidence.astype(np.float32), white, low, u, mix, drop_u,
                               k_sigma, a_white, a_low, cfg.edge_rel, cfg.flying_prob, cfg.edge_dropout_prob,
                               cfg.dropout_prob, cfg.grazing_cos, zlo, zhi, zfly, out)
        return _stereo_artifacts(out, z, fx, cfg, rng)
    # A step, not a slope: on a surface seen at a grazing angle (a stem looked at along its
    # length) depth changes fast but linearly, so max + min - 2 z stays small there.
    edge = (np.abs(zmax + zmin - 2 * zf) > cfg.edge_rel * zmin) | ((zmax - zmin) > 4 * cfg.edge_rel * zmin)
    out = zf + (zf * zf) * k_sigma * (a_white * white + a_low * low)
    # A mixed pixel needs both disparities matched: where the far side of the step is beyond
    # the range (or nothing at all), only the pixel's own surface matches and it keeps its depth.
    fly = edge & (u < cfg.flying_prob) & (zmax <= zfly)
    out = np.where(fly, zmin + mix * (zmax - zmin), out)
    drop = edge & (u >= cfg.flying_prob) & (u < cfg.flying_prob + cfg.edge_dropout_prob)
    drop |= drop_u < cfg.dropout_prob
    drop |= np.abs(cos_incidence) < cfg.grazing_cos
    valid = hit & ~drop & (out >= zlo) & (out <= zhi)
    return _stereo_artifacts(np.where(valid, out, 0.0).astype(np.float32), z, fx, cfg, rng)


def _stereo_artifacts(out: np.ndarray, z: np.ndarray, fx: float, cfg: DepthNoiseConfig,
                      rng: np.random.Generator) -> np.ndarray:
    """The whole-image artifacts (one numpy pass after either per-pixel path): stereo shadow
    from the ideal depth, blob dropouts. Draws no random numbers when both are off, so the
    "d405" profile renders what it always did."""
    if cfg.stereo_shadow:
        out[stereo_shadow(z, fx * cfg.baseline_m)] = 0.0
    if cfg.cluster_dropout > 0:
        out[_cluster_mask(out.shape, cfg, rng)] = 0.0
    return out


def ideal(z: np.ndarray, fx: float, cfg: DepthNoiseConfig) -> np.ndarray:
    """Noise-free depth with only the range limits applied (metres, 0 = invalid)."""
    valid = np.isfinite(z) & (z >= min_z(fx, cfg)) & (z <= cfg.max_range_m)
    return np.where(valid, z, 0.0).astype(np.float32)
