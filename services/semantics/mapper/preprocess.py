"""Each depth image as the map may use it: artifacts removed, noise averaged in the image and
over the previous posed views (``temporal.py``), hits limited to depths whose noise fits a voxel
(``FusionConfig``; the reasons are in ``common.depth_artifacts``, ``noise.py`` and ``temporal.py``).

A removed pixel's ray (masked, or contradicted by the previous view) is dropped whole: it neither hits nor clears (its depth says nothing
reliable about where the ray ended; the rays around it still clear the space in front). A pixel
beyond the hit limit keeps its ray for free space but adds no class hit. The result is stored in
the observation, so re-integration after a loop closure fuses the same depth again.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.depth_artifacts import artifact_mask, depth_for_sigma, smooth_depth
from services.semantics.mapper.config import FusionConfig
from services.semantics.mapper.noise import DisparityNoise
from services.semantics.mapper.temporal import TemporalDepthFilter


@dataclasses.dataclass
class PreprocessStats:
    frames: int = 0
    valid_px: int = 0
    removed_px: int = 0  # valid depth masked as an artifact
    no_hit_px: int = 0  # labelled pixels beyond the hit limit (they only clear)
    contradicted_px: int = 0  # pixels the previous view contradicted (left out of their frame)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class DepthPreprocessor:
    """Frame by frame, in seq order (the noise estimate compares consecutive posed frames)."""

    def __init__(self, cfg: FusionConfig, resolution: float) -> None:
        self.cfg = cfg
        self.resolution = float(resolution)
        self.noise = DisparityNoise(cfg.artifacts.subpixel_sigma_px, cfg.artifacts.baseline_m, cfg.noise)
        self.temporal = TemporalDepthFilter(cfg.temporal)
        self.stats = PreprocessStats()
        self.views: np.ndarray | None = None
        """uint8 (H, W) of the last frame with ``temporal.weight_hits``: independent measurements its
        depth averages per pixel (0 where removed), the hits' noise is ``sigma_z / sqrt(views)``;
        None otherwise (one measurement each)."""

    @property
    def sigma_px(self) -> float:
        return self.noise.sigma_px

    def sigma_per_m2(self, fx: float, fy: float) -> float:
        """``sigma_z / z^2 = sigma_d / (f B)`` [1/m] with the current ``sigma_d``: the noise model
        that weights the hits of the frame just preprocessed."""
        return float(self.noise.sigma_px / (math.sqrt(fx * fy) * self.cfg.artifacts.baseline_m))

    def __call__(self, depth: np.ndarray, depth_scale: float, intrinsics: tuple[float, float, float, float],
                 T_world_camera: np.ndarray, classes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(depth in the frame's units, map classes): new arrays, the inputs are not touched."""
        fx, fy, cx, cy = intrinsics
        raw = np.asarray(depth)
        z = raw.astype(np.float32) / np.float32(depth_scale)
        art = dataclasses.replace(self.cfg.artifacts, subpixel_sigma_px=self.noise.sigma_px)
        mask = artifact_mask(z, fx, fy, cx, cy, art)
        valid = raw > 0
        self.stats.frames += 1
        self.stats.valid_px += int(valid.sum())
        self.stats.removed_px += int((mask & valid).sum())
        if art.enabled:
            self.noise.update(np.where(mask, np.float32(0), z), intrinsics, T_world_camera)
        out = smooth_depth(z, mask, fx, fy, cx, cy, art) if (self.cfg.smooth and art.enabled) \
            else np.where(mask & art.enabled, np.float32(0), z)
        if art.enabled:  # averaged over time only where artifacts are out (else the gate sees them)
            out = self.temporal(out, intrinsics, T_world_camera, self.sigma_per_m2(fx, fy))
            self.stats.contradicted_px = self.temporal.contradicted_px
        self.views = None  # (one measurement each: nothing to store per observation)
        if art.enabled and self.cfg.temporal.weight_hits and self.temporal.views is not None:
            self.views = np.clip(self.temporal.views, 0, 255).astype(np.uint8)
        classes = np.array(classes, copy=True)
        if self.cfg.max_hit_sigma_voxels > 0:
            z_max = depth_for_sigma(self.cfg.max_hit_sigma_voxels * self.resolution, math.sqrt(fx * fy), art)
            if self.temporal.views is not None:  # a depth of n views has sigma_z / sqrt(n): z_max n^(1/4)
                z_max = z_max * np.sqrt(np.sqrt(np.maximum(self.temporal.views, 1.0)))
            far = (out > z_max) & (classes >= 0)
            self.stats.no_hit_px += int(far.sum())
            classes[far] = -1
        if np.issubdtype(raw.dtype, np.integer):
            scaled = np.rint(out * np.float32(depth_scale))
            out_raw = np.clip(scaled, 0, np.iinfo(raw.dtype).max).astype(raw.dtype)
        else:
            out_raw = (out * np.float32(depth_scale)).astype(raw.dtype)
        return out_raw, classes
