"""Visibility goals: a target hidden behind a leaf is reached and seen (checked in the simulator)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from services.planner.config import CameraViewConfig, PlannerConfig
from services.planner.frames import T_STATE_BODY, camera_poses, in_frustum, state_camera, state_transform
from services.planner.planner import Planner, VisibilityGoal
from services.planner.visibility import FREE, OBSTACLE, TRAVERSABLE, VoxelIndex, fibonacci_sphere
from sim.camera import d405_intrinsics
from sim.groundtruth import plant_map
from sim.planner_scenes import leafy_stem
from sim.robot import default_T_body_camera
from sim.scene import make_scene

RES = 0.002


@functools.lru_cache(maxsize=None)
def _leafy():
    plant, target, start = leafy_stem()
    trav, obs = plant_map(plant, RES).clouds()
    return plant, target, start, trav, obs, make_scene(plant, background=None)


def _sim_sees(scene, T_world_camera: np.ndarray, target: np.ndarray) -> bool:
    """The simulator's answer: the target projects into the D405 image and the first surface
    along the ray from the camera lies beyond it."""
    k = d405_intrinsics(424, 240)
    q = T_world_camera[:3, :3].T @ (target - T_world_camera[:3, 3])
    if q[2] <= 0:
        return False
    u, v = k.fx * q[0] / q[2] + k.cx, k.fy * q[1] / q[2] + k.cy
    if not (0 <= u < k.width and 0 <= v < k.height):
        return False
    d = target - T_world_camera[:3, 3]
    dist, _ = scene.first_hit(T_world_camera[:3, 3], d, float(np.linalg.norm(d)) - 1e-3)
    return dist is None


def _camera_of(p, n, b) -> np.ndarray:
    """The robot's camera for state (p, n, b), through the simulator's own body-to-camera mount."""
    return state_transform(p, n, b) @ T_STATE_BODY @ default_T_body_camera()


def test_planner_camera_mount_is_the_robots():
    assert np.allclose(state_camera(CameraViewConfig()), T_STATE_BODY @ default_T_body_camera(), atol=1e-6)


@pytest.mark.parametrize("camera_candidates", [False, True])
def test_hidden_target_is_reached_and_seen(camera_candidates):
    """With the paper's rays alone (False) and with the stem points in the camera's reach too:
    every goal state is a real viewpoint, and the plan's end sees the target in the simulator."""
    plant, target, start, trav, obs, scene = _leafy()
    cfg = PlannerConfig()
    cfg.visibility.camera_candidates = camera_candidates
    planner = Planner(cfg)
    planner.set_map(trav, obs, RES)
    s0 = planner.locate(start)
    p0, n0, b0 = planner.state(s0)
    assert not _sim_sees(scene, _camera_of(p0, n0, b0), target)  # hidden from the start
    result = planner.plan(s0, VisibilityGoal(target), near_to=start)
    assert result.status == "found", result.reason
    assert result.goal_count > 0 and len(result.primitives) > (10 if not camera_candidates else 2)
    p, n, b = result.points[-1], result.normals[-1], result.headings[-1]
    assert _sim_sees(scene, _camera_of(p, n, b), target)
    # every goal state the planner generated is a real viewpoint in the simulator
    g = result.goals
    seen = [_sim_sees(scene, _camera_of(g.points[k], g.normals[k], g.headings[k]), target) for k in range(len(g))]
    assert np.mean(seen) > 0.9


def test_target_inside_a_closed_box_has_no_goal_states():
    plant, target, start, trav, obs, _ = _leafy()
    # wrap the target in a shell of obstacle voxels: every ray meets a leaf first, and so does
    # every segment from a camera to it (three layers, 1 mm apart: one layer of 2 mm voxels has
    # corner gaps that a segment can slip through)
    d = np.concatenate([fibonacci_sphere(4000) * r for r in (0.009, 0.010, 0.011)])
    planner = Planner()
    planner.set_map(trav, np.concatenate([obs, target + d]), RES)
    result = planner.plan(planner.locate(start), VisibilityGoal(target))
    assert result.status == "unreachable" and "no stem point sees the target" in result.reason


def test_fibonacci_sphere_is_uniform():
    d = fibonacci_sphere(2000)
    assert np.allclose(np.linalg.norm(d, axis=1), 1)
    assert np.all(np.abs(d.mean(axis=0)) < 0.01)
    # every direction has a ray within ~ the mean spacing
    probe = fibonacci_sphere(97)
    assert np.arccos(np.clip((probe @ d.T).max(axis=1), -1, 1)).max() < np.radians(4)


def test_voxel_index_and_segment_casting():
    trav = np.array([[0.001, 0.001, 0.001]])
    obs = np.array([[0.011, 0.001, 0.001]])
    vox = VoxelIndex(trav, obs, 0.002)
    label, index = vox.lookup(np.array([[0.0015, 0.0005, 0.0019], [0.0105, 0.0, 0.0], [0.5, 0.5, 0.5]]))
    assert label.tolist() == [TRAVERSABLE, OBSTACLE, FREE] and index.tolist() == [0, -1, -1]
    starts = np.array([[-0.01, 0.001, 0.001], [-0.01, 0.01, 0.001]])
    blocked = vox.segment_blocked(starts, np.array([0.02, 0.001, 0.001]), 0.0005, 0.0)
    assert blocked.tolist() == [True, False]


def test_frustum_follows_the_d405_field_of_view():
    cam = CameraViewConfig(pitch_deg=0.0, offset_n=0.0, offset_b=0.0)
    T = camera_poses(np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), cam)
    ahead = np.array([0.0, 0.0, 0.2])
    assert in_frustum(T, ahead, cam)[0]
    assert not in_frustum(T, -ahead, cam)[0]  # behind
    assert not in_frustum(T, np.array([0.0, 0.0, 0.03]), cam)[0]  # nearer than 7 cm
    side = np.tan(np.radians(cam.hfov_deg / 2)) * 0.2
    assert in_frustum(T, np.array([0.0, side * 0.95, 0.2]), cam)[0]
    assert not in_frustum(T, np.array([0.0, side * 1.05, 0.2]), cam)[0]


@pytest.mark.parametrize("bad", [(0, 0), (np.nan, 0, 0)])
def test_bad_target_raises(bad):
    from services.planner.errors import PlannerInputError
    with pytest.raises(PlannerInputError):
        VisibilityGoal(bad)


def test_a_robot_whose_own_camera_sees_the_target_has_reached_it():
    """The goal test on the measured state, as for point goals: a robot standing a millimetre off
    a goal node (its pose never locates on that very node) is at a view of the target, and one
    whose camera is hidden is not."""
    from services.planner.horizon import RecedingHorizon

    plant, target, start, trav, obs, scene = _leafy()
    planner = Planner()
    planner.set_map(trav, obs, RES)
    goals = planner.goal_set(VisibilityGoal(target))[0]
    assert len(goals)
    p, n, b = goals.points[0] + 0.001 * goals.headings[0], goals.normals[0], goals.headings[0]
    assert _sim_sees(scene, _camera_of(p, n, b), target)
    h = RecedingHorizon(planner)
    h.on_map(0)
    h.on_pose(0, state_transform(p, n, b) @ state_camera(planner.config.camera), "ok", 0)
    out = h.set_goal("see", VisibilityGoal(target), 0)
    assert h.state == "reached" and out.status.cause == "goal_reached" and not out.actions, h.reason
    p0, n0, b0 = planner.state(planner.locate(start))
    h = RecedingHorizon(planner)
    h.on_map(0)
    h.on_pose(0, state_transform(p0, n0, b0) @ state_camera(planner.config.camera), "ok", 0)
    h.set_goal("see", VisibilityGoal(target), 0)
    assert h.state == "executing", h.reason
