"""What a scene's depth looks like to the stack: valid share, flying share, stereo shadow.

``depth_stats(frames, profile)`` compares each frame's noisy depth with its exact depth
(``SimFrame.depth_gt_m``); ``stembot sim scenes --frames N`` prints it per scene, so the
harshness of a split is a measured figure rather than a claim.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from .depth_model import DepthNoiseConfig, min_z, stereo_shadow


@dataclass(frozen=True)
class DepthStats:
    frames: int
    valid: float  # share of pixels with depth
    valid_stem: float  # share of stem (label 1) pixels inside the range that have depth
    flying: float  # share of valid pixels off their true surface by more than max(2 cm, 4 sigma)
    shadow: float  # share of in-range pixels lost to stereo shadow (0 where the profile has none)
    background_valid: float  # share of valid pixels on label-3 surfaces farther than 0.2 m


def depth_stats(frames: Iterable, cfg: DepthNoiseConfig) -> DepthStats:
    """Averages over ``frames`` (``SimFrame``s with ``depth_gt_m``) rendered with ``cfg``."""
    acc = np.zeros(5)
    n = 0
    for f in frames:
        d, gt, lab = f.depth_m, f.depth_gt_m, f.labels
        fx = f.intrinsics.fx
        valid = d > 0
        in_range = (gt >= min_z(fx, cfg)) & (gt <= cfg.max_range_m)
        sigma = gt ** 2 * cfg.subpixel_sigma / (fx * cfg.baseline_m)
        off = valid & (np.abs(d - gt) > np.maximum(0.02, 4 * sigma))
        stem = in_range & (lab == 1)
        acc += [valid.mean(), (valid & stem).sum() / max(stem.sum(), 1), off.sum() / max(valid.sum(), 1),
                cfg.stereo_shadow * (stereo_shadow(np.where(gt > 0, gt, np.inf), fx * cfg.baseline_m)
                                     & in_range).sum() / max(in_range.sum(), 1),
                (valid & (lab == 3) & (gt > 0.2)).sum() / max(valid.sum(), 1)]
        n += 1
    m = acc / max(n, 1)
    return DepthStats(n, *map(float, m))
