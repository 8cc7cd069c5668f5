"""Planner test helpers: ground-truth maps of simulated plants (cached) and their stem axes."""

from __future__ import annotations

import functools

import numpy as np

from sim.groundtruth import plant_map
from sim.plants import make_plant


@functools.lru_cache(maxsize=None)
def gt_map(name: str, resolution: float = 0.002):
    """(plant, traversable centroids, obstacle centroids) of a preset at ``resolution``."""
    plant = make_plant(name)
    trav, obs = plant_map(plant, resolution).clouds()
    return plant, trav, obs


def axis_truth(plant, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per point: (outward unit normal from the nearest stem axis, unit axis tangent, segment id)."""
    best_d = np.full(len(points), np.inf)
    out = np.zeros_like(points)
    tan = np.zeros_like(points)
    seg_id = np.full(len(points), -1)
    for seg in plant.skeleton.segments:
        a, d = seg.points[:-1], seg.points[1:] - seg.points[:-1]
        L2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
        for k in range(len(a)):
            w = np.clip((points - a[k]) @ d[k] / L2[k], 0, 1)
            c = a[k] + w[:, None] * d[k]
            dist = np.linalg.norm(points - c, axis=1)
            better = dist < best_d
            best_d[better] = dist[better]
            out[better] = points[better] - c[better]
            tan[better] = d[k] / np.sqrt(L2[k])
            seg_id[better] = seg.id
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
    return out, tan, seg_id
