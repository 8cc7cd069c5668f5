"""Scenes for the planner's tests and ``stembot plan``, assembled from the simulator's building blocks."""

from __future__ import annotations

import numpy as np

from sim.meshing import leaf, tube
from common.labels import LABEL_OBSTACLE, LABEL_TRAVERSABLE
from sim.plant import Plant
from sim.skeleton import Segment, Skeleton

STEM_R = 0.008


def leafy_stem() -> tuple[Plant, np.ndarray, np.ndarray]:
    """A 16 mm vertical stem, 0.5 m, with a broad horizontal leaf at z = 0.22 m towards +y and a
    target (a pest) 0.10 m out in +y at z = 0.40 m. From the stem's +y side near the base the
    leaf hides the target. Returns (plant, target, start point on the stem surface)."""
    n = 51
    pts = np.stack([np.zeros(n), np.zeros(n), np.linspace(0, 0.5, n)], 1)
    seg = Segment(0, -1, pts, np.full(n, STEM_R))
    parts = [tube(seg, "pla", LABEL_TRAVERSABLE, ds=0.005)]
    parts.append(leaf([0.0, STEM_R, 0.22], [0, 1, 0], [0, 0, 1], 0.15, 0.10, "fiddle", "leaf_ficus",
                      LABEL_OBSTACLE, droop=0.0, fold=0.0))
    plant = Plant("leafy_stem", 0, Skeleton([seg]), parts)
    return plant, np.array([0.0, 0.10, 0.40]), np.array([0.0, STEM_R, 0.05])
