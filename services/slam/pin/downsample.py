"""Voxel downsampling that keeps real measured points (not voxel means).

A voxel mean lies off the surface wherever a voxel straddles a depth edge (a leaf over the wall
behind it) or a tight curve, and such points give large SDF residuals that are not the pose's
fault. Keeping one measured point per voxel (the one closest to the voxel centre, as PIN-SLAM
does) leaves every registration and mapping point on a surface.
"""

from __future__ import annotations

import numpy as np


def voxel_pick(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One measured point per occupied voxel of side ``voxel_m``: the one nearest its centre."""
    if len(points) == 0:
        return np.zeros((0, 3))
    scaled = points / voxel_m
    cells = np.floor(scaled)
    off = ((scaled - cells - 0.5) ** 2).sum(1)
    keys = cells.astype(np.int64)
    keys -= keys.min(0)
    span = keys.max(0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    order = np.lexsort((off, flat))  # by voxel, nearest-to-centre first
    first = np.ones(len(order), bool)
    first[1:] = flat[order][1:] != flat[order][:-1]
    return points[np.sort(order[first])]
