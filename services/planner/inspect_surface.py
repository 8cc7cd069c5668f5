"""The surface an inspection must see, as surfels on the planner's map, and the map as occupancy.

Pests sit on the undersides of leaves and on stems (issue 25), so the target surface is:

* **stem**: every traversable voxel, with the manifold's outward normal (a stem voxel is seen
  from its own side of the stem only);
* **leaf underside**: every obstacle voxel whose leaf plane (PCA of its ``normal_knn`` nearest
  obstacle centroids) is tilted less than ``90 - underside_min_tilt_deg`` from the horizontal,
  with the plane's downward normal: the side of the leaf a pest shelters under. A near-vertical
  leaf has no underside and is not a target (nor a post or stake, whose surface is vertical).

A surfel is one voxel's centroid and normal; it is named by its voxel key code, so what was
seen survives a new map version (the key is the map's, not an index into one version).
``Occupancy`` answers "is this point inside a mapped voxel" for ray casting: a dense boolean grid
over the map's bounding box (a few array reads per ray step), or the sorted voxel index when the
box is too large. No I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from services.planner.errors import PlannerInputError
from services.planner.inspect_config import InspectConfig
from services.planner.visibility import VoxelIndex, _codes

STEM, UNDERSIDE = 0, 1
KIND_NAMES = {STEM: "stem", UNDERSIDE: "leaf_underside"}


@dataclass(frozen=True)
class Region:
    """An axis-aligned box (world frame, metres): ``lo`` <= ``hi`` on every axis, finite."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self) -> None:
        lo = np.asarray(self.lo, float).reshape(-1)
        hi = np.asarray(self.hi, float).reshape(-1)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise PlannerInputError(f"inspection region needs 3 finite numbers per corner, got {self.lo!r}, {self.hi!r}")
        if not (lo < hi).all():
            raise PlannerInputError(f"inspection region must have min < max on every axis, got min {lo.tolist()} "
                                    f"max {hi.tolist()}")
        object.__setattr__(self, "lo", tuple(float(v) for v in lo))
        object.__setattr__(self, "hi", tuple(float(v) for v in hi))

    @classmethod
    def from_box(cls, box) -> "Region":
        """From six numbers xmin, ymin, zmin, xmax, ymax, zmax."""
        b = np.asarray(box, float).reshape(-1)
        if b.shape != (6,):
            raise PlannerInputError(f"inspection region must be 6 numbers xmin,ymin,zmin,xmax,ymax,zmax, got {box!r}")
        return cls(tuple(b[:3]), tuple(b[3:]))

    def contains(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, float).reshape(-1, 3)
        return np.all((p >= np.asarray(self.lo)) & (p <= np.asarray(self.hi)), axis=1)


@dataclass
class Surfels:
    """The target surface: centroids (S, 3), unit normals (S, 3), kind (S,) and voxel codes (S,)."""

    points: np.ndarray
    normals: np.ndarray
    kind: np.ndarray
    codes: np.ndarray

    def __len__(self) -> int:
        return len(self.points)

    def subset(self, mask: np.ndarray) -> "Surfels":
        return Surfels(self.points[mask], self.normals[mask], self.kind[mask], self.codes[mask])


def leaf_normals(obstacles: np.ndarray, k: int) -> np.ndarray:
    """Upward unit normal (z >= 0) of the local plane at each obstacle centroid (PCA of its k nearest)."""
    obs = np.asarray(obstacles, float).reshape(-1, 3)
    if len(obs) < 3:
        return np.tile([0.0, 0.0, 1.0], (len(obs), 1))
    k = min(k, len(obs))
    _, idx = cKDTree(obs).query(obs, k=k)
    nb = obs[idx]  # (M, k, 3)
    d = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", d, d)
    _, vec = np.linalg.eigh(cov)
    n = vec[:, :, 0]  # smallest eigenvalue's vector
    return np.where(n[:, 2:3] < 0, -n, n)


def target_surfels(stem_points: np.ndarray, stem_normals: np.ndarray, obstacles: np.ndarray, resolution: float,
                   cfg: InspectConfig, region: Region | None = None) -> Surfels:
    """Stem surfels and leaf-underside surfels of one map version, inside ``region`` when given."""
    sp = np.asarray(stem_points, float).reshape(-1, 3)
    sn = np.asarray(stem_normals, float).reshape(-1, 3)
    obs = np.asarray(obstacles, float).reshape(-1, 3)
    up = leaf_normals(obs, cfg.normal_knn)
    under = up[:, 2] >= math.sin(math.radians(cfg.underside_min_tilt_deg))
    points = np.concatenate([sp, obs[under]])
    normals = np.concatenate([sn, -up[under]])
    kind = np.concatenate([np.full(len(sp), STEM), np.full(int(under.sum()), UNDERSIDE)]).astype(np.int8)
    codes = _codes(np.floor(points / resolution)) if len(points) else np.zeros(0, np.int64)
    out = Surfels(points, normals, kind, codes)
    return out if region is None else out.subset(region.contains(points))


class Occupancy:
    """Is a point inside a mapped (traversable or obstacle) voxel?"""

    def __init__(self, occupied_points: np.ndarray, resolution: float, max_cells: int) -> None:
        self.resolution = float(resolution)
        pts = np.asarray(occupied_points, float).reshape(-1, 3)
        self._grid: np.ndarray | None = None
        self._index: VoxelIndex | None = None
        if not len(pts):
            self._lo = np.zeros(3, np.int64)
            self._grid = np.zeros((1, 1, 1), bool)
            return
        keys = np.floor(pts / self.resolution).astype(np.int64)
        self._lo = keys.min(axis=0) - 1
        shape = keys.max(axis=0) + 2 - self._lo
        if int(np.prod(shape)) <= max_cells:
            self._grid = np.zeros(tuple(int(s) for s in shape), bool)
            k = keys - self._lo
            self._grid[k[:, 0], k[:, 1], k[:, 2]] = True
        else:
            self._index = VoxelIndex(pts, np.zeros((0, 3)), self.resolution)

    def occupied(self, points: np.ndarray) -> np.ndarray:
        """Per point (any leading shape, last axis 3): inside a mapped voxel."""
        if self._index is not None:
            label, _ = self._index.lookup(points)
            return label != 0
        assert self._grid is not None
        k = np.floor(points / self.resolution).astype(np.int64) - self._lo
        shape = np.asarray(self._grid.shape)
        inside = np.all((k >= 0) & (k < shape), axis=-1)
        out = np.zeros(points.shape[:-1], bool)
        kk = k[inside]
        out[inside] = self._grid[kk[:, 0], kk[:, 1], kk[:, 2]]
        return out
