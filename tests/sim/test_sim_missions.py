"""The traversal bench's missions (``sim.missions.mission_for`` on the bench presets): each goal
lies on the feature its mission exercises, and the kinematic robot, driven straight up from the
mission's start, passes through it (the goal is on the path the robot can take, on the face it
rides)."""

from __future__ import annotations

import numpy as np
import pytest

from sim.missions import (BRANCH_GOAL_M, TRAVERSAL_CLIMB_M, TRAVERSAL_FEATURES, MissionError, mission_for,
                          traversal_mission, turning)
from sim.plants import make_plant
from sim.robot import RobotConfig, RobotState, SimRobot

STEADY = RobotConfig(slip_sigma=0.0, slip_rate=0.0, angle_creep=0.0, pitch_drift=0.0, pitch_instability=0.0,
                     pitch_noise=0.0)
"""A robot without slip, creep or pitch drift: it goes exactly where the stem takes it."""


def _closest_pass(plant, mission) -> tuple[float, int]:
    """(closest distance of the robot's contact point to the goal, the segment it was on then),
    driving full speed up from the mission's start until it stalls (a tip)."""
    robot = SimRobot(plant, start=RobotState(mission.start_segment, mission.start_s, mission.start_angle), config=STEADY)
    best = (np.inf, -1)
    for _ in range(2000):
        robot.step(0.05, 1.0, 0.0, 0.0)
        d = float(np.linalg.norm(robot.surface_point() - mission.goal))
        if d < best[0]:
            best = (d, robot.segment)
        if robot.stalled:
            break
    return best


def test_every_traversal_preset_has_its_mission():
    assert set(TRAVERSAL_FEATURES) == {"bench_7mm", "bench_16mm", "bench_20mm", "bench_33mm", "bench_junction90",
                                       "bench_curve50"}


@pytest.mark.parametrize("name", ["bench_7mm", "bench_16mm", "bench_20mm", "bench_33mm"])
def test_a_straight_stem_is_climbed_30_cm_on_the_robots_face(name):
    plant = make_plant(name)
    m = mission_for(plant)
    r = plant.meta["diameter_m"] / 2
    assert m.goal_kind == "state" and m.extra["feature"] == "straight"
    assert m.goal[2] == pytest.approx(m.start_s + TRAVERSAL_CLIMB_M, abs=1e-6)  # the stem is vertical from z=0
    assert np.hypot(m.goal[0], m.goal[1]) == pytest.approx(r, abs=1e-4)  # on the surface
    d, seg = _closest_pass(plant, m)
    assert d < 0.001 and seg == 0


def test_the_junction_goal_is_on_the_branch_past_the_joint_where_the_robot_lands():
    plant = make_plant("bench_junction90")
    m = mission_for(plant)
    seg, s, dist = plant.skeleton.closest(m.goal)
    assert m.extra["feature"] == "junction" and seg == 1 == m.extra["goal_segment"]
    assert s == pytest.approx(BRANCH_GOAL_M, abs=1e-3)  # 10 cm along the branch: the body is past the joint
    assert m.goal[0] > 0.06 and dist == pytest.approx(0.008, abs=1e-3)
    assert m.goal[2] < plant.meta["junction_z"]  # the branch's underside, turned to the stem's base
    d, seg_then = _closest_pass(plant, m)
    assert d < 0.001 and seg_then == 1  # the robot crosses onto the branch and passes through the goal


def test_the_curve_goal_is_where_the_bend_ends():
    plant = make_plant("bench_curve50")
    m = mission_for(plant)
    seg = plant.skeleton[0]
    assert m.extra["feature"] == "curve" and m.extra["turn_deg"] == pytest.approx(180, abs=1)
    s_goal = m.extra["goal_s"]
    _, t, _, _, _ = seg.frame_at(s_goal)
    assert np.dot(t, [0, 0, -1]) > 0.99  # the stem points down again: the whole 180-degree bend is behind
    th = turning(seg)
    assert np.interp(s_goal - 0.02, seg.s, th) < np.radians(178)  # ... and it ends there, not later
    assert seg.closest(m.goal)[1] == pytest.approx(0.010, abs=1e-3)  # on the 20 mm stem's surface
    assert m.goal[0] < 0.1  # the face inside the bend (the axis ends at x = 0.1)
    d, _ = _closest_pass(plant, m)
    assert d < 0.001


def test_a_feature_the_plant_lacks_is_refused():
    with pytest.raises(MissionError, match="no branch"):
        traversal_mission(make_plant("bench_16mm"), "junction")
    with pytest.raises(MissionError, match="no curve"):
        traversal_mission(make_plant("bench_16mm"), "curve")
    with pytest.raises(MissionError, match="unknown traversal feature"):
        traversal_mission(make_plant("bench_16mm"), "spiral")


def test_a_short_climb_still_overrides_the_traversal_mission():
    m = mission_for(make_plant("bench_junction90"), climb_m=0.15)
    assert m.climb_m == pytest.approx(0.15) and "feature" not in m.extra


@pytest.mark.parametrize("name,overrides", [("tomato", {}), ("cucumber", {}), ("cucumber", {"support": "post"})])
def test_a_supported_crop_starts_facing_away_from_its_support_and_its_goal_is_clear_of_it(name, overrides):
    from sim.missions import SUPPORT_CLEARANCE_M

    for seed in (0, 1):
        plant = make_plant(name, seed, **overrides)
        mission = mission_for(plant)
        xy, r_support = np.array(plant.meta["support_xy"]), plant.meta["support_radius"]
        start = SimRobot(plant, start=RobotState(0, mission.start_s, mission.start_angle), config=STEADY).surface_point()
        axis = plant.skeleton[0].frame_at(mission.start_s)[0]
        # the start contact lies on the far side of the stem from the support
        assert np.linalg.norm(start[:2] - xy) > np.linalg.norm(axis[:2] - xy)
        goal_gap = np.linalg.norm(mission.goal[:2] - xy) - r_support
        if mission.extra["goal_side"] == "quarter_turn":
            assert goal_gap >= SUPPORT_CLEARANCE_M
        else:  # against the post, the goal is on the face turned away from it
            goal_axis = plant.skeleton[0].frame_at(plant.skeleton[0].closest(mission.goal)[0])[0]
            assert np.linalg.norm(mission.goal[:2] - xy) > np.linalg.norm(goal_axis[:2] - xy)
        assert abs(mission.climb_m - 0.30) < 1e-9
