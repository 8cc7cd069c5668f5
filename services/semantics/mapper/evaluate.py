"""Mapping accuracy: the one-way Chamfer distance from the map to the ground truth (paper Fig. 9).

For every occupied voxel of the map (its most likely class is not free), the distance from its
centre to the nearest ground-truth surface point: for "all" voxels the nearest plant point
(ground-truth labels 1 traversable and 2 obstacle; every labelled point, 1-3, when the cloud has
none of those, e.g. a room; every point of an unlabelled cloud), for traversable voxels the nearest stem
point (label 1), for obstacle voxels the nearest leaf point (label 2). One-way: it measures how
far the map's voxels are from the real surface (a precision), not how much of the plant was
mapped; the 95th percentile shows the tail of voxels far from any surface that a mean hides and a
median ignores; ``coverage`` (the share of ground-truth points within a distance of a voxel) is reported
beside it for that. Pure computation: the CLI reads the files.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

from services.semantics.mapper import octree_keys as K
from services.semantics.mapper.logodds import decide

GT_LABEL = {"traversable": 1, "obstacle": 2}  # map class -> ground-truth label id
PLANT_LABELS = (1, 2)


@dataclass
class ChamferRow:
    category: str
    voxels: int
    mean_mm: float
    std_mm: float
    median_mm: float
    p95_mm: float  # 95th percentile: the tail that a mean hides (voxels far from any surface)
    coverage: float  # share of this category's ground-truth points within coverage_mm of a voxel

    def as_dict(self) -> dict:
        return asdict(self)


def occupied_voxels(keys: np.ndarray, logodds: np.ndarray, resolution: float, classes: list[str]):
    """Centres (N, 3) and class names (N,) of the voxels whose most likely class is not free."""
    cls = decide(np.asarray(logodds, np.float32)) if len(logodds) else np.zeros(0, np.int8)
    m = cls > 0
    names = np.array(list(classes), dtype=object)[cls[m] - 1] if m.any() else np.array([], dtype=object)
    return K.centres(np.asarray(keys)[m], resolution), names


def one_way_chamfer(points: np.ndarray, names: np.ndarray, gt_points: np.ndarray,
                    gt_labels: np.ndarray | None, coverage_mm: float = 5.0) -> list[ChamferRow]:
    """Rows for "all" and for each map class with a ground-truth label (traversable, obstacle)."""
    gt_points = np.asarray(gt_points, np.float64).reshape(-1, 3)
    if len(gt_points) == 0:
        raise ValueError("the ground truth has no points")
    rows = []
    cats = [("all", None)] + [(c, GT_LABEL[c]) for c in GT_LABEL if gt_labels is not None]
    for cat, lab in cats:
        sel = np.ones(len(points), bool) if cat == "all" else (names == cat)
        if gt_labels is None:
            gsel = np.ones(len(gt_points), bool)
        elif lab is None:
            gsel = np.isin(gt_labels, PLANT_LABELS)
            if not gsel.any():  # a labelled cloud with no stem or leaf points: every surface counts
                gsel = np.asarray(gt_labels) > 0
        else:
            gsel = np.asarray(gt_labels) == lab
        g = gt_points[gsel]
        p = np.asarray(points)[sel]
        if len(g) == 0 or len(p) == 0:
            rows.append(ChamferRow(cat, int(len(p)), float("nan"), float("nan"), float("nan"), float("nan"), 0.0))
            continue
        d, _ = cKDTree(g).query(p, k=1)
        d_mm = d * 1e3
        back, _ = cKDTree(p).query(g, k=1, distance_upper_bound=coverage_mm * 1e-3)
        rows.append(ChamferRow(cat, int(len(p)), float(d_mm.mean()), float(d_mm.std()), float(np.median(d_mm)),
                               float(np.percentile(d_mm, 95)), float(np.isfinite(back).mean())))
    return rows


def format_rows(rows: list[ChamferRow]) -> str:
    lines = [f"{'category':<12} {'voxels':>8} {'mean mm':>8} {'median mm':>9} {'p95 mm':>8} {'std mm':>8} "
             f"{'coverage':>8}"]
    for r in rows:
        lines.append(f"{r.category:<12} {r.voxels:>8d} {r.mean_mm:>8.2f} {r.median_mm:>9.2f} {r.p95_mm:>8.2f} "
                     f"{r.std_mm:>8.2f} {r.coverage:>8.1%}")
    return "\n".join(lines)
