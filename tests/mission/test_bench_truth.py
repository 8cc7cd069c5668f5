"""The bench's truth check of a visibility goal (app/paper_truth.py): the simulator, not the
planner's live map, says whether the final camera sees the target."""

from __future__ import annotations

import numpy as np

from app.paper_truth import camera_sees, final_view_seen
from services.planner.frames import state_camera, state_transform
from services.planner.planner import Planner, VisibilityGoal
from sim.groundtruth import plant_map
from sim.planner_scenes import leafy_stem
from sim.scene import make_scene

RES = 0.002


def test_the_truth_check_confirms_a_real_view_and_refuses_a_hidden_one():
    plant, target, start = leafy_stem()
    planner = Planner()
    planner.set_map(*plant_map(plant, RES).clouds(), RES)
    cam = planner.config.camera
    goals = planner.goal_set(VisibilityGoal(target))[0]
    seen = state_transform(goals.points[0], goals.normals[0], goals.headings[0]) @ state_camera(cam)
    p0, n0, b0 = planner.state(planner.locate(start))
    hidden = state_transform(p0, n0, b0) @ state_camera(cam)  # below the leaf that hides the target
    scene = make_scene(plant, background=None)
    assert camera_sees(scene, seen, target)
    assert not camera_sees(scene, hidden, target)
    turned = seen.copy()
    turned[:3, :3] = seen[:3, :3] @ np.diag([-1.0, 1.0, -1.0])  # the same place, looking away
    assert not camera_sees(scene, turned, target)
    # the mission's last true pose decides; no truth, no verdict
    assert final_view_seen(plant, target, {1: (0, hidden), 2: (1, seen)}) is True
    assert final_view_seen(plant, target, {1: (0, seen), 2: (1, hidden)}) is False
    assert final_view_seen(plant, target, {}) is None


def test_a_state_goal_counts_only_where_the_true_body_ends():
    from app.paper_truth import STATE_GOAL_TOLERANCE_M, final_body_error
    from sim.robot import default_T_body_camera

    goal = np.array([0.01, 0.0, 0.30])
    body = np.eye(4)
    body[:3, 3] = goal + [0.0, 0.0, 0.01]            # 1 cm above the goal: there
    far = body.copy()
    far[2, 3] -= 0.06                                 # 5 cm short of it: not there
    cam = default_T_body_camera()
    # the last true pose decides, as for a view
    assert final_body_error(goal, {1: (0, far @ cam), 2: (1, body @ cam)}) <= STATE_GOAL_TOLERANCE_M
    assert final_body_error(goal, {1: (0, body @ cam), 2: (1, far @ cam)}) > STATE_GOAL_TOLERANCE_M
    assert final_body_error(goal, {}) is None
