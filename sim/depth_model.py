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

from . import shading


@dataclass
class DepthNoiseConfig:
    baseline_m: float = 0.018  # D405 stereo baseline
    subpixel_sigma: float = 0.08  # disparity RMS (px): Intel's typical figure for textured targets
    max_disparity_px: float = 167.0  # chosen so that z_min = 7 cm at 1280x720 (D405 datasheet)
    max_range_m: float = 0.50  # the D405's ideal range ends at 50 cm
    correlated_fraction: float = 0.4  # share of the noise that is smooth over ~8 px patches
    dropout_prob: float = 0.004  # isolated invalid pixels anywhere
    edge_rel: float = 0.03  # a 3x3 depth step above this fraction of range marks an edge
    edge_dropout_prob: float = 0.45  # edge pixels left without depth
    flying_prob: float = 0.25  # edge pixels given a depth between foreground and background
    grazing_cos: float = 0.06  # surfaces seen more obliquely than this (cos) have no depth


def min_z(fx: float, cfg: DepthNoiseConfig) -> float:
    return fx * cfg.baseline_m / cfg.max_disparity_px


def degrade(z: np.ndarray, cos_incidence: np.ndarray, fx: float, cfg: DepthNoiseConfig,
            rng: np.random.Generator, fast: bool | None = None) -> np.ndarray:
    """Noisy depth in metres (0 = invalid) from ideal z (0 or inf = no hit).

    ``fast`` picks the numba pass (default: when numba is installed); both paths draw the same
    random numbers and apply the same model."""
    H, W = z.shape
    hit = np.isfinite(z) & (z > 0)
    zf = np.where(hit, z, 10.0).astype(np.float32)
    k = np.ones((3, 3), np.uint8)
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
    if shading.HAVE_NUMBA if fast is None else fast:
        out = np.empty((H, W), np.float32)
        shading.degrade_pixels(zf, zmax, zmin, cos_incidence.astype(np.float32), white, low, u, mix, drop_u,
                               k_sigma, a_white, a_low, cfg.edge_rel, cfg.flying_prob, cfg.edge_dropout_prob,
                               cfg.dropout_prob, cfg.grazing_cos, zlo, zhi, out)
        return out
    # A step, not a slope: on a surface seen at a grazing angle (a stem looked at along its
    # length) depth changes fast but linearly, so max + min - 2 z stays small there.
    edge = (np.abs(zmax + zmin - 2 * zf) > cfg.edge_rel * zmin) | ((zmax - zmin) > 4 * cfg.edge_rel * zmin)
    out = zf + (zf * zf) * k_sigma * (a_white * white + a_low * low)
    # A mixed pixel needs both disparities matched: where the far side of the step is beyond
    # the range (or nothing at all), only the pixel's own surface matches and it keeps its depth.
    fly = edge & (u < cfg.flying_prob) & (zmax <= zhi)
    out = np.where(fly, zmin + mix * (zmax - zmin), out)
    drop = edge & (u >= cfg.flying_prob) & (u < cfg.flying_prob + cfg.edge_dropout_prob)
    drop |= drop_u < cfg.dropout_prob
    drop |= np.abs(cos_incidence) < cfg.grazing_cos
    valid = hit & ~drop & (out >= zlo) & (out <= zhi)
    return np.where(valid, out, 0.0).astype(np.float32)


def ideal(z: np.ndarray, fx: float, cfg: DepthNoiseConfig) -> np.ndarray:
    """Noise-free depth with only the range limits applied (metres, 0 = invalid)."""
    valid = np.isfinite(z) & (z >= min_z(fx, cfg)) & (z <= cfg.max_range_m)
    return np.where(valid, z, 0.0).astype(np.float32)
