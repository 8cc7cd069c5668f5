"""Planner maps from a simulated plant's ground truth (a simulator fixture for the planner's tests, bench and CLI).

The mapper's map holds only what the segmenter keeps: stems (traversable) and leaves
(obstacle). So does this one: the plant's surface is sampled (area-uniform, ``samples_per_voxel``
samples per voxel-sized patch so that every surface voxel is hit), samples inside a stem are
dropped (the simulator's stems are overlapping tubes, and a camera never sees the parent's
surface inside a branch's root), each voxel takes the majority label of its samples, and
"other" (pot, stake, bench base) is left out. The result is
in the map's own format: integer keys, resolution, log-odds over ``MAP_CLASSES``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.labels import LABEL_OBSTACLE as LABEL_LEAF
from common.labels import LABEL_TRAVERSABLE as LABEL_STEM
from common.messages import MAP_CLASSES
from services.planner.mapinput import split_voxels

_CONFIDENT = 4.0  # log-odds of a voxel the map is sure of (p ~ 0.98 against free)


@dataclass
class VoxelMap:
    """A map in the mapper's format, with the planner's two clouds split out."""

    keys: np.ndarray
    logodds: np.ndarray
    classes: list[str]
    resolution: float

    def clouds(self) -> tuple[np.ndarray, np.ndarray]:
        """(traversable centroids, obstacle centroids)."""
        return split_voxels(self.keys, self.logodds, self.classes, self.resolution)


def voxelize(points: np.ndarray, labels: np.ndarray, resolution: float) -> VoxelMap:
    """Majority label per voxel over stem and leaf samples; other labels are dropped."""
    keep = (labels == LABEL_STEM) | (labels == LABEL_LEAF)
    pts, lab = points[keep], labels[keep]
    keys = np.floor(pts / resolution).astype(np.int64)
    ukeys, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    stem = np.bincount(inv, weights=(lab == LABEL_STEM).astype(float), minlength=len(ukeys))
    leaf = np.bincount(inv, weights=(lab == LABEL_LEAF).astype(float), minlength=len(ukeys))
    is_stem = stem >= leaf
    logodds = np.where(is_stem[:, None], [[_CONFIDENT, -_CONFIDENT]], [[-_CONFIDENT, _CONFIDENT]]).astype(np.float32)
    return VoxelMap(ukeys.astype(np.int32), logodds, list(MAP_CLASSES), float(resolution))


def plant_map(plant, resolution: float, samples_per_voxel: float = 6.0, seed: int = 0) -> VoxelMap:
    """Voxel map of ``plant`` (a ``sim.plant.Plant``) at ``resolution`` metres."""
    area = 0.0
    for part in plant.parts:
        if part.label in (LABEL_STEM, LABEL_LEAF):
            tri = part.vertices[part.triangles]
            area += 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    n = max(1000, int(area / resolution ** 2 * samples_per_voxel))
    points, labels = plant.sample_surface(n, seed=seed, labels=(LABEL_STEM, LABEL_LEAF))
    if plant.skeleton is not None:
        outside = ~_inside_stems(plant.skeleton, points, tolerance=0.5 * resolution)
        points, labels = points[outside], labels[outside]
    return voxelize(points, labels, resolution)


def _inside_stems(skeleton, points: np.ndarray, tolerance: float, ds: float = 0.002, k: int = 8) -> np.ndarray:
    """True for points deeper than ``tolerance`` inside any stem tube (axis sampled every ``ds``)."""
    from scipy.spatial import cKDTree

    axis, radius = [], []
    for seg in skeleton.segments:
        s = np.arange(0.0, seg.length + ds, ds)
        s = np.minimum(s, seg.length)
        axis.append(np.column_stack([np.interp(s, seg.s, seg.points[:, c]) for c in range(3)]))
        radius.append(np.interp(s, seg.s, seg.radii))
    axis, radius = np.concatenate(axis), np.concatenate(radius)
    k = min(k, len(axis))
    dist, idx = cKDTree(axis).query(points, k=k)
    dist, idx = dist.reshape(len(points), k), idx.reshape(len(points), k)
    return np.any(dist < radius[idx] - tolerance, axis=1)
