"""From the mapper's voxels to the planner's two clouds (the only place that knows the map format).

A voxel is (integer key (3,), log-odds over ``classes``) with free as the reference class at 0
(``common.messages.MAP_CLASSES``). Its class is the argmax of the softmax over
{traversable, obstacle, free}, i.e. the argmax of (l_trav, l_obs, 0): ties go to free, so an
unobserved or contradictory voxel never becomes a stem to stand on or a wall to avoid.
Centroids are voxel centres, (key + 0.5) * resolution.
"""

from __future__ import annotations

import numpy as np

from services.planner.errors import PlannerInputError


def split_voxels(keys: np.ndarray, logodds: np.ndarray, classes: list[str],
                 resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """(traversable centroids (N, 3), obstacle centroids (M, 3)) from map voxels."""
    keys = np.asarray(keys)
    logodds = np.asarray(logodds, dtype=np.float64)
    if keys.ndim != 2 or keys.shape[1] != 3:
        raise PlannerInputError(f"voxel keys must be (N, 3), got {keys.shape}")
    if logodds.shape != (len(keys), len(classes)):
        raise PlannerInputError(f"log-odds {logodds.shape} do not match {len(keys)} keys x {len(classes)} classes")
    if not (resolution > 0):
        raise PlannerInputError(f"resolution must be > 0, got {resolution}")
    try:
        it, io = classes.index("traversable"), classes.index("obstacle")
    except ValueError:
        raise PlannerInputError(f"map classes {classes} lack 'traversable' or 'obstacle'") from None
    lt, lo = logodds[:, it], logodds[:, io]
    trav = (lt > lo) & (lt > 0)
    obs = (lo > lt) & (lo > 0)
    centres = (keys.astype(np.float64) + 0.5) * resolution
    return centres[trav], centres[obs]
