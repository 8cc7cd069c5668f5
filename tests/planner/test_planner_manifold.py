"""Manifold estimation: n and b against the simulator's stem axes; fallback; incremental update."""

from __future__ import annotations

import numpy as np
import pytest

from planner_fixtures import gt_map
from services.planner.config import ManifoldConfig
from services.planner.errors import PlannerInputError
from services.planner.manifold import Manifold
from planner_fixtures import axis_truth


@pytest.mark.parametrize("name", ["bench_7mm", "bench_16mm", "bench_33mm", "bench_curve50"])
def test_normals_outward_and_heading_along_axis(name):
    plant, trav, _ = gt_map(name)
    m = Manifold(trav)
    out, tan, _ = axis_truth(plant, trav)
    cos_n = np.sum(m.normals * out, axis=1)
    cos_b = np.abs(np.sum(m.headings * tan, axis=1))
    assert np.mean(cos_n > 0) > 0.99  # canonical n points outwards
    assert np.median(cos_n) > 0.95
    assert np.mean(cos_b > np.cos(np.radians(20))) > 0.95
    assert np.allclose(np.sum(m.normals * m.headings, axis=1), 0, atol=1e-9)  # b is tangent
    assert not m.normal_fallback.any()  # 2 mm maps have enough neighbours within 5 mm


def test_coarse_map_falls_back_to_k_nearest_and_keeps_the_axis():
    plant, trav, _ = gt_map("bench_16mm", 0.005)
    m = Manifold(trav)
    assert m.normal_fallback.mean() > 0.9  # 5 mm voxels: at most 6 face neighbours inside 5 mm
    assert np.all(m.normal_radius[m.normal_fallback] > 0.005)
    _, tan, _ = axis_truth(plant, trav)
    assert np.mean(np.abs(np.sum(m.headings * tan, axis=1)) > np.cos(np.radians(20))) > 0.9


def test_heading_switches_to_the_branch_past_a_junction(junction):
    plant, trav, _ = junction
    m = Manifold(trav)
    _, tan, seg = axis_truth(plant, trav)
    child = seg == 1
    far = child & (trav[:, 0] > 0.05)  # 40 mm past the trunk surface
    assert np.mean(np.abs(m.headings[far, 0]) > 0.9) > 0.95
    trunk_low = (seg == 0) & (trav[:, 2] < 0.25)
    assert np.mean(np.abs(m.headings[trunk_low, 2]) > 0.9) > 0.95


def test_incremental_update_recomputes_only_near_changes_and_matches_full():
    _, trav, _ = gt_map("bench_junction90")
    cfg = ManifoldConfig()
    m0 = Manifold(trav, cfg)
    rng = np.random.default_rng(1)
    # change the map near the top of the trunk: drop 30 voxels, add 10 new ones
    top = np.flatnonzero(trav[:, 2] > 0.42)
    drop = rng.choice(top, 30, replace=False)
    keep = np.setdiff1d(np.arange(len(trav)), drop)
    added = trav[top[:10]] + np.array([0.0005, 0.0, 0.0])  # 10 new centroids beside the old
    new_pts = np.concatenate([trav[keep], added])
    m1, stats = m0.updated(new_pts)
    full = Manifold(new_pts, cfg)
    assert stats.added == 10 and stats.removed == 30
    assert stats.normals_recomputed < 0.05 * len(new_pts)
    assert stats.branches_recomputed < 0.5 * len(new_pts)
    assert np.allclose(m1.normals, full.normals, atol=1e-6)
    assert np.allclose(m1.headings, full.headings, atol=1e-6)
    m2, stats2 = m1.updated(new_pts)  # no change: nothing recomputed
    assert stats2.normals_recomputed == 0 and stats2.branches_recomputed == 0


def test_bad_input_raises_one_clear_error():
    with pytest.raises(PlannerInputError):
        Manifold(np.zeros((5, 2)))
    with pytest.raises(PlannerInputError):
        Manifold(np.array([[0.0, np.nan, 0.0]]))


def test_a_manifold_grows_from_an_empty_map_and_shrinks_back():
    # The live planner starts from an empty map and receives its first traversable voxels later.
    empty = Manifold(np.zeros((0, 3)))
    pts = np.random.default_rng(0).uniform(0, 0.01, (50, 3))
    grown, stats = empty.updated(pts)
    assert len(grown) == 50 and stats.added == 50 and stats.removed == 0
    assert len(grown.updated(np.zeros((0, 3)))[0]) == 0
