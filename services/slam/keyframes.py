"""Keyframes, the sliding-window local map made of them, and keyframe-frame submaps.

A keyframe keeps its cloud in its own camera frame (at the map voxel size) and its world pose,
so a loop closure moves it by changing one matrix. The local map (the registration model of the
tracker) is the union of the newest keyframes of the current window, merged in the world frame
and voxel-filtered once, rebuilt only when the window changes. Submaps for loop verification and
relocalisation are expressed in one keyframe's frame, so their caches survive pose corrections
of the whole graph except when the optimiser moves keyframes relative to each other (the cache
is cleared then).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from common.se3 import inv, transform_points
from services.slam.preprocess import voxel_downsample
from services.slam.registration import Model


@dataclass
class Keyframe:
    id: int
    seq: int
    stamp_ns: int
    T_world: np.ndarray  # T_world_camera, corrected by loop closures
    points: np.ndarray  # camera frame, map voxel
    source: np.ndarray  # camera frame, registration voxel (loop verification source)


class KeyframeStore:
    """All keyframes, the tracking window, and cached models built from them."""

    def __init__(self, window: int, map_voxel_m: float, normal_neighbours: int = 10,
                 num_threads: int = 2, covariances: bool = False) -> None:
        self.frames: list[Keyframe] = []
        self.window: deque[int] = deque(maxlen=window)
        self.map_voxel_m = map_voxel_m
        self.normal_neighbours = normal_neighbours
        self.num_threads = num_threads
        self.covariances = covariances
        self._local: Model | None = None
        self._submaps: dict[tuple[int, int], Model] = {}

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, kf_id: int) -> Keyframe:
        return self.frames[kf_id]

    def add(self, seq: int, stamp_ns: int, T_world: np.ndarray, points: np.ndarray,
            source: np.ndarray) -> Keyframe:
        kf = Keyframe(len(self.frames), seq, stamp_ns, T_world.copy(),
                      voxel_downsample(points, self.map_voxel_m, self.num_threads), source)
        self.frames.append(kf)
        self.window.append(kf.id)
        self._local = None
        return kf

    def set_window(self, ids: list[int]) -> None:
        self.window.clear()
        self.window.extend(ids)
        self._local = None

    def moved(self) -> None:
        """Keyframe poses changed (loop closure): drop every model built from them."""
        self._local = None
        self._submaps.clear()

    def _model(self, clouds: list[np.ndarray]) -> Model:
        merged = voxel_downsample(np.vstack(clouds), self.map_voxel_m, self.num_threads)
        return Model(merged, self.normal_neighbours, self.num_threads, self.covariances)

    def local_model(self) -> Model:
        """World-frame model of the window's keyframes."""
        if self._local is None:
            self._local = self._model([transform_points(self.frames[i].T_world, self.frames[i].points)
                                       for i in self.window])
        return self._local

    def submap(self, centre: int, half_width: int) -> Model:
        """Model of keyframes ``centre +- half_width`` (by id) in keyframe ``centre``'s frame."""
        key = (centre, half_width)
        if key not in self._submaps:
            T_c_world = inv(self.frames[centre].T_world)
            ids = range(max(0, centre - half_width), min(len(self.frames), centre + half_width + 1))
            self._submaps[key] = self._model(
                [transform_points(T_c_world @ self.frames[i].T_world, self.frames[i].points) for i in ids])
            if len(self._submaps) > 64:  # bounded cache: drop the oldest entry
                self._submaps.pop(next(iter(self._submaps)))
        return self._submaps[key]

    def nearest(self, T_world: np.ndarray, count: int, exclude: set[int] | None = None,
                radius: float = np.inf, max_angle: float = np.pi) -> list[int]:
        """Ids of up to ``count`` keyframes nearest to ``T_world`` within ``radius`` whose optical
        axes differ by less than ``max_angle``, nearest first."""
        if not self.frames:
            return []
        exclude = exclude or set()
        centres = np.array([kf.T_world[:3, 3] for kf in self.frames])
        axes = np.array([kf.T_world[:3, 2] for kf in self.frames])
        d = np.linalg.norm(centres - T_world[:3, 3], axis=1)
        cos = axes @ T_world[:3, 2]
        order = np.argsort(d)
        out = []
        for i in order:
            if d[i] > radius:
                break
            if int(i) in exclude or cos[i] < np.cos(max_angle):
                continue
            out.append(int(i))
            if len(out) == count:
                break
        return out
