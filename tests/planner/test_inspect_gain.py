"""Inspection's sensor model on small synthetic maps: what a view gains, what it books as seen."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.planner.config import PlannerConfig
from services.planner.errors import PlannerInputError
from services.planner.inspect_config import InspectConfig
from services.planner.inspect_coverage import CoverageBook
from services.planner.inspect_surface import STEM, UNDERSIDE, Occupancy, Region, target_surfels
from services.planner.inspect_view import detect_probability, view_gains

RES = 0.002
CAMERA = PlannerConfig().camera


def _patch(z: float, half: float = 0.02, tilt_x: float = 0.0) -> np.ndarray:
    """Centroids of a flat leaf patch around (0, 0, z), one voxel thick, optionally tilted about x."""
    k = np.arange(-half, half, RES / 2)
    x, y = np.meshgrid(k, k)
    pts = np.column_stack([x.ravel(), np.cos(tilt_x) * y.ravel(), z + np.sin(tilt_x) * y.ravel()])
    return np.unique((np.floor(pts / RES) + 0.5) * RES, axis=0)


def _looking(at, frm) -> np.ndarray:
    """T_world_camera at ``frm`` with the optical axis (camera z) towards ``at``."""
    z = np.asarray(at, float) - np.asarray(frm, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, frm
    return T


def _leaf(obstacles: np.ndarray, cfg: InspectConfig, region: Region | None = None):
    return target_surfels(np.zeros((0, 3)), np.zeros((0, 3)), obstacles, RES, cfg, region)


def _gain(T, surfels, occupied, cfg) -> float:
    occ = Occupancy(occupied, RES, cfg.max_grid_cells)
    return float(view_gains(T, surfels.points, surfels.normals, occ, CAMERA, cfg)[0])


def test_an_unseen_leaf_underside_gains_from_below_and_not_from_above():
    cfg = InspectConfig()
    leaf = _patch(0.10)
    surf = _leaf(leaf, cfg)
    assert len(surf) == len(leaf) and np.all(surf.kind == UNDERSIDE)
    assert np.allclose(surf.normals, [0.0, 0.0, -1.0], atol=1e-6)  # the underside faces down
    below = _looking([0, 0, 0.10], [0, 0, 0.05])
    above = _looking([0, 0, 0.10], [0, 0, 0.15])
    assert _gain(below, surf, leaf, cfg) > 0.5 * len(leaf)
    assert _gain(above, surf, leaf, cfg) == 0  # the top side is no target: a pest shelters underneath


def test_a_seen_underside_gains_nothing_and_counts_as_covered():
    cfg = InspectConfig()
    leaf = _patch(0.10)
    surf = _leaf(leaf, cfg)
    occ = Occupancy(leaf, RES, cfg.max_grid_cells)
    below = _looking([0, 0, 0.10], [0, 0, 0.05])
    book = CoverageBook()
    new = book.observe(below, surf, occ, CAMERA, cfg)
    assert new > 0.5 * len(leaf)
    cov = book.coverage(surf)
    assert cov.seen == new and cov.total == len(surf) and cov.by_kind["leaf_underside"] == (new, len(surf))
    unseen = surf.subset(~book.seen_mask(surf))
    assert _gain(below, unseen, leaf, cfg) == 0
    assert book.observe(below, surf, occ, CAMERA, cfg) == 0  # booked once


def test_an_occluded_underside_gives_no_gain():
    cfg = InspectConfig()
    upper, lower = _patch(0.10), _patch(0.08, half=0.03)
    below = _looking([0, 0, 0.10], [0, 0, 0.05])
    target = _leaf(np.concatenate([upper, lower]), cfg, Region((-1, -1, 0.09), (1, 1, 0.11)))  # the upper leaf only
    assert len(target) == len(upper)
    assert _gain(below, target, upper, cfg) > 0.5 * len(upper)  # the same view without the lower leaf
    assert _gain(below, target, np.concatenate([upper, lower]), cfg) == 0


def test_the_pest_range_follows_the_pixels_a_1mm_pest_spans():
    """From 12 cm a 1 mm pest spans 215 * 0.001 / 0.12 = 1.8 px at 424x240 (not seen) and 5.4 px
    at 1280x720 (fx 650: seen)."""
    cfg = InspectConfig()
    leaf = _patch(0.10)
    surf = _leaf(leaf, cfg)
    far = _looking([0, 0, 0.10], [0, 0, -0.02])
    assert cfg.max_range_m == pytest.approx(0.0718, abs=1e-4)
    assert _gain(far, surf, leaf, cfg) == 0
    hd = dataclasses.replace(cfg, fx_px=650.0)
    assert _gain(far, surf, leaf, hd) > 0.5 * len(leaf)


def test_grazing_views_and_vertical_leaves():
    cfg = InspectConfig()
    leaf = _patch(0.10)
    surf = _leaf(leaf, cfg)
    # 5 cm beside the leaf's edge and 1 cm below: every ray meets the underside at > 70 degrees
    grazing = _looking([0, 0, 0.10], [0.06, 0, 0.09])
    assert _gain(grazing, surf, leaf, cfg) == 0
    vertical = _patch(0.10)[:, [0, 2, 1]] + [0.0, 0.0, 0.10]  # the patch turned upright (the x-z plane)
    assert len(_leaf(vertical, cfg)) == 0  # a vertical leaf (or a stake's flank) has no underside
    tilted = _patch(0.10, half=0.02, tilt_x=np.radians(30))
    assert len(_leaf(tilted, cfg)) > 0.9 * len(tilted)  # a leaf tilted 30 degrees still has one


def test_stem_surfels_keep_the_manifold_normal():
    cfg = InspectConfig()
    stem = np.array([[0.01, 0.0, 0.1], [0.0, 0.01, 0.1]])
    normals = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    surf = target_surfels(stem, normals, np.zeros((0, 3)), RES, cfg)
    assert np.all(surf.kind == STEM) and np.allclose(surf.normals, normals)


def test_bad_regions_are_one_clear_error():
    with pytest.raises(PlannerInputError, match="min < max"):
        Region.from_box([0, 0, 0, 1, -1, 1])
    with pytest.raises(PlannerInputError, match="6 numbers"):
        Region.from_box([0, 0, 0, 1])
    with pytest.raises(PlannerInputError, match="finite"):
        Region((0, 0, np.nan), (1, 1, 1))


def test_a_far_view_leaves_the_underside_uncertain_and_a_close_one_settles_it():
    """From 6 cm a 1 mm pest spans 3.6 px (found with p ~ 0.6); from 3 cm 7 px (found for sure)."""
    cfg = InspectConfig()
    leaf = _patch(0.10, half=0.01)
    surf = _leaf(leaf, cfg)
    occ = Occupancy(leaf, RES, cfg.max_grid_cells)
    far, close = _looking([0, 0, 0.10], [0, 0, 0.04]), _looking([0, 0, 0.10], [0, 0, 0.07])
    p_far = float(detect_probability(np.array([0.06]), cfg)[0])
    assert cfg.p_min_detect < p_far < 0.8 and detect_probability(np.array([0.03]), cfg)[0] == 1.0
    book = CoverageBook()
    assert book.observe(far, surf, occ, CAMERA, cfg) > 0.5 * len(surf)
    residual = book.uncertainty(surf)
    seen = book.seen_mask(surf)
    assert np.all(residual[seen] < 1.0) and np.all(residual[seen] >= 1.0 - p_far - 1e-9)
    # seen, so coverage counts it; still uncertain, so the close view has gain on it
    close_gain = view_gains(close, surf.points, surf.normals, occ, CAMERA, cfg, uncertainty=residual)[0]
    assert close_gain > 0.2 * seen.sum()
    assert book.observe(close, surf, occ, CAMERA, cfg) == 0  # nothing new for coverage ...
    after = book.uncertainty(surf)
    assert after[seen].max() < cfg.min_uncertainty  # ... but the doubt is gone where the close view looks
    assert view_gains(close, surf.points, surf.normals, occ, CAMERA, cfg, uncertainty=after)[0] == 0
