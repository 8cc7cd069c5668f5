"""Every traversal bench geometry of the paper is traversed end to end on its ground-truth map."""

from __future__ import annotations

import numpy as np
import pytest

from planner_fixtures import gt_map
from services.planner.planner import Planner, StateGoal
from sim.docking import docking_ok
from planner_fixtures import axis_truth

RES = 0.002


def _ends(name: str, plant, trav):
    """A start near the base and a goal at the far end of the stem (the bench's whole length)."""
    sk = plant.skeleton
    far_seg = sk[len(sk) - 1]
    start = sk[0].points[0] + np.array([0.0, -sk[0].radii[0], 0.04])
    tip = far_seg.points[-1] - 0.03 * (far_seg.points[-1] - far_seg.points[-2]) / np.linalg.norm(
        far_seg.points[-1] - far_seg.points[-2])
    goal = trav[np.argmin(np.linalg.norm(trav - tip, axis=1))]
    return start, goal


@pytest.mark.parametrize("name", ["bench_7mm", "bench_16mm", "bench_20mm", "bench_33mm",
                                  "bench_junction90", "bench_curve50"])
def test_bench_traversed_end_to_end(name):
    plant, trav, obs = gt_map(name, RES)
    planner = Planner()
    planner.set_map(trav, obs, RES)
    start, goal = _ends(name, plant, trav)
    result = planner.plan(planner.locate(start), StateGoal(goal))
    assert result.status == "found", result.reason
    p, n, b = result.points, result.normals, result.headings
    assert np.linalg.norm(p[-1] - goal) <= planner.config.search.d_goal
    # the path covers the bench: from its base to its far end along the skeleton
    sk = plant.skeleton
    seg_end = [sk.closest(q)[0] for q in (p[0], p[-1])]
    assert seg_end[0] == 0 and seg_end[1] == len(sk) - 1
    # every step is one primitive's projection: >= 1 voxel, <= a few voxels
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert steps.min() >= RES * 0.99 and steps.max() <= 4 * RES
    # the robot stays outside the stem with its heading along the stem
    out, tan, _ = axis_truth(plant, p)
    assert np.mean(np.sum(n * out, axis=1) > 0.5) > 0.95
    assert np.mean(np.abs(np.sum(b * tan, axis=1)) > np.cos(np.radians(25))) > 0.9
    # every branch switch on the path satisfies the docking geometry (the simulator's own test)
    for k in range(len(p) - 1):
        if np.dot(b[k], b[k + 1]) < planner.config.search.gamma:
            assert docking_ok(b[k], n[k], b[k + 1], planner.config.search.epsilon)
    assert set(result.primitives) <= {"UP", "DOWN", "LEFT", "RIGHT"}
    assert len(result.magnitudes) == len(result.primitives) and min(result.magnitudes) >= 0


def test_junction_crossing_pitches_over_onto_the_branch(junction):
    """Climbing the side the branch leaves from, the robot pitches onto the branch's underside:
    n turns from +x to -z and b from +z to +x, all by UP actions (the paper's Fig. branch-transition B)."""
    plant, trav, obs = junction
    planner = Planner()
    planner.set_map(trav, obs, RES)
    result = planner.plan(planner.locate([0.008, 0.0, 0.05]), StateGoal([0.24, 0.0, 0.292]))
    assert result.status == "found", result.reason
    n, b = result.normals, result.headings
    on_branch = result.points[:, 0] > 0.05
    assert np.all(n[on_branch][:, 2] < -0.8) and np.all(b[on_branch][:, 0] > 0.9)
    assert set(result.primitives) == {"UP"}
