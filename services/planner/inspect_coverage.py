"""Coverage bookkeeping: which target surfels the camera has seen close enough, and what share.

Coverage (docs/planner.md section 9) is the number of target surfels (stem voxels and
leaf-underside voxels of the map, inside the region) seen close enough from at least one camera
pose, over the number of target surfels. Each seen surfel also keeps its uncertainty (a pest
on it still unfound), which the view selection weighs. The book keeps the seen ones by voxel key code, so it
carries over from one map version to the next; computed on the planner's map it drives the stop
rule, computed on the simulator's true map (``coverage_along``) it evaluates a run.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from services.planner.inspect_config import InspectConfig
from services.planner.inspect_surface import KIND_NAMES, Occupancy, Surfels
from services.planner.inspect_view import CameraView, seen_views


@dataclass(frozen=True)
class Coverage:
    """Seen over total target surfels, overall and per kind (``KIND_NAMES``)."""

    seen: int
    total: int
    by_kind: dict[str, tuple[int, int]] = field(default_factory=dict)

    @property
    def fraction(self) -> float:
        """Share seen; 0 on an empty target (nothing mapped is not "all seen")."""
        return self.seen / self.total if self.total else 0.0


class CoverageBook:
    """The codes of the surfels seen so far, each with its uncertainty: the probability that a
    pest on it is still unfound after its views (``inspect_view.detect_probability``)."""

    def __init__(self) -> None:
        self._seen = np.zeros(0, np.int64)  # sorted codes
        self._miss = np.zeros(0)  # per code: product of (1 - p) over its views
        self.views = 0

    def seen_mask(self, surfels: Surfels) -> np.ndarray:
        return np.isin(surfels.codes, self._seen)

    def uncertainty(self, surfels: Surfels) -> np.ndarray:
        """Per surfel: 1 while unseen, else the product of 1 - p over the views that saw it."""
        out = np.ones(len(surfels))
        if len(self._seen) and len(surfels):
            i = np.minimum(np.searchsorted(self._seen, surfels.codes), len(self._seen) - 1)
            hit = self._seen[i] == surfels.codes
            out[hit] = self._miss[i[hit]]
        return out

    def observe(self, T_world_camera: np.ndarray, surfels: Surfels, occupancy: Occupancy, camera: CameraView,
                cfg: InspectConfig, tree: cKDTree | None = None) -> int:
        """Book what the camera at ``T_world_camera`` (one or more poses) sees; returns how many
        surfels it saw that were not seen before."""
        if not len(surfels):
            return 0
        _, idx, p = seen_views(T_world_camera, surfels.points, surfels.normals, occupancy, camera, cfg, tree)
        self.views += len(np.asarray(T_world_camera).reshape(-1, 4, 4))
        if not len(idx):
            return 0
        factor = np.ones(len(surfels))
        np.multiply.at(factor, idx, 1.0 - p)
        hit = np.unique(idx)
        miss = self.uncertainty(surfels)[hit] * factor[hit]
        codes = surfels.codes[hit]
        new = int((~np.isin(codes, self._seen)).sum())
        self._merge(codes, miss)
        return new

    def mark_seen(self, codes: np.ndarray, uncertainty: float = 0.0) -> None:
        """Book surfels as seen by code, with this residual uncertainty (a book carried over, tests)."""
        codes = np.unique(np.asarray(codes, np.int64))
        self._merge(codes, np.full(len(codes), float(uncertainty)))

    def _merge(self, codes: np.ndarray, miss: np.ndarray) -> None:
        """Set these codes' uncertainty (unique codes), keeping the book sorted."""
        keep = ~np.isin(self._seen, codes)
        all_codes = np.concatenate([self._seen[keep], codes])
        all_miss = np.concatenate([self._miss[keep], miss])
        order = np.argsort(all_codes, kind="stable")
        self._seen, self._miss = all_codes[order], all_miss[order]

    def coverage(self, surfels: Surfels) -> Coverage:
        seen = self.seen_mask(surfels)
        by_kind = {name: (int(seen[surfels.kind == k].sum()), int((surfels.kind == k).sum()))
                   for k, name in KIND_NAMES.items()}
        return Coverage(int(seen.sum()), len(surfels), by_kind)


def coverage_along(poses: list[np.ndarray] | np.ndarray, surfels: Surfels, occupancy: Occupancy,
                   camera: CameraView, cfg: InspectConfig) -> list[Coverage]:
    """Coverage after each camera pose of a run (cumulative), e.g. on the simulator's true map."""
    book, tree = CoverageBook(), cKDTree(surfels.points) if len(surfels) else None
    out = []
    for T in poses:
        book.observe(T, surfels, occupancy, camera, cfg, tree)
        out.append(book.coverage(surfels))
    return out
