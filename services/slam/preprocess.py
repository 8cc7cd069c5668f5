"""Depth image -> camera-frame point cloud: range limits, pixel stride, voxel downsampling.

Shared by every backend (a PIN-style backend wants the same ray endpoints). Points are in the
OpenCV camera frame (x right, y down, z forward), metres, float64 Nx3.
"""

from __future__ import annotations

import numpy as np
import small_gicp

from common.depth_artifacts import artifact_mask
from services.slam.backend import DepthFrameLike, check_frame
from services.slam.config import PreprocessConfig


class DepthProjector:
    """Back-projects depth images; caches the per-pixel ray directions of one camera."""

    def __init__(self, config: PreprocessConfig, num_threads: int = 2) -> None:
        self.config = config
        self.num_threads = num_threads
        self._key: tuple | None = None
        self._rays: np.ndarray | None = None  # (h', w', 2) x/z and y/z of the strided pixels

    def _rays_for(self, frame: DepthFrameLike) -> np.ndarray:
        k = frame.intrinsics
        s = self.config.pixel_stride
        key = (float(k.fx), float(k.fy), float(k.cx), float(k.cy), int(k.width), int(k.height), s)
        if key != self._key:
            u = np.arange(0, int(k.width), s, dtype=np.float64)
            v = np.arange(0, int(k.height), s, dtype=np.float64)
            uu, vv = np.meshgrid(u, v)
            self._rays = np.stack([(uu - k.cx) / k.fx, (vv - k.cy) / k.fy], axis=-1)
            self._key = key
        assert self._rays is not None
        return self._rays

    def points(self, frame: DepthFrameLike) -> np.ndarray:
        """All valid strided pixels as points (no downsampling). Raises ``FrameError``."""
        check_frame(frame)
        s = self.config.pixel_stride
        rays = self._rays_for(frame)
        z = frame.depth[::s, ::s].astype(np.float64) * (1.0 / float(frame.depth_scale))
        valid = (z >= max(self.config.min_range_m, 1e-6)) & (z <= self.config.max_range_m)
        if self.config.mask_artifacts:
            k = frame.intrinsics
            full = frame.depth.astype(np.float32) * np.float32(1.0 / float(frame.depth_scale))
            valid &= ~artifact_mask(full, float(k.fx), float(k.fy), float(k.cx), float(k.cy))[::s, ::s]
        zv = z[valid]
        r = rays[valid]
        return np.column_stack([r[:, 0] * zv, r[:, 1] * zv, zv])

    def downsampled(self, frame: DepthFrameLike, voxel_m: float) -> np.ndarray:
        """Valid points reduced to one per ``voxel_m`` voxel (the voxel's mean point)."""
        return voxel_downsample(self.points(frame), voxel_m, self.num_threads)


def voxel_downsample(points: np.ndarray, voxel_m: float, num_threads: int = 2) -> np.ndarray:
    """One point per occupied voxel (the mean of its points), Nx3 float64."""
    if len(points) == 0:
        return np.zeros((0, 3))
    cloud = small_gicp.voxelgrid_sampling(np.ascontiguousarray(points), voxel_m,
                                          num_threads=num_threads)
    return np.asarray(cloud.points())[:, :3].copy()
