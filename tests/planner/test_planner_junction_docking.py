"""The docking test on the robot's own pose: a robot yawed off the branch faces it before the junction.

The simulator's robot (``sim/robot.py``) pivots onto a branch only when its own normal passes the
paper's docking test as its upper wheels meet the branch; from 30 degrees round the stem it stalls
there. The planner's start node faces within 45 degrees of the robot, so a plan of UPs from that node
is no proof the robot can follow it: the horizon yaws first (``horizon.docking_guard``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner.config import PlannerConfig
from services.planner.horizon import RecedingHorizon
from planner_fixtures import gt_map
from services.planner.planner import Planner, StateGoal
from sim.missions import traversal_mission
from sim.robot import RobotConfig, RobotState, SimRobot

S = 1_000_000_000
YAW_SPEED = 0.010  # the simulator's surface speed round the stem at full command (RobotConfig.yaw_speed)


def _steady(plant, angle: float, s: float) -> SimRobot:
    """The simulator's robot without slip, creep or pitch disturbance: only the geometry decides."""
    cfg = RobotConfig(slip_sigma=0.0, slip_rate=0.0, angle_creep=0.0, pitch_drift=0.0, pitch_instability=0.0,
                      pitch_noise=0.0, initial_pitch=0.2)
    return SimRobot(plant, RobotState(0, s, angle), cfg)


def _execute(robot: SimRobot, primitive: str, magnitude: float, radius: float) -> bool:
    """Drive ``robot`` through one action, open loop on its own odometry and angle; False on a stall."""
    dt = 0.005
    if primitive in ("UP", "DOWN"):
        sign, start = (1.0 if primitive == "UP" else -1.0), robot.odometry
        for _ in range(4000):
            robot.step(dt, sign, 0.0, 0.0)
            if robot.stalled:
                return False
            if abs(robot.odometry - start) >= magnitude - 1e-5:
                break
    else:
        sign = 1.0 if primitive == "LEFT" else -1.0  # LEFT moves the contact along b x n
        r = radius if radius > 0 else 0.008
        for _ in range(int(math.ceil(magnitude * r / (YAW_SPEED * dt)))):
            robot.step(dt, 0.0, sign, 0.0)
            if robot.stalled:
                return False
    for _ in range(20):  # let the motors' lag run out before the next action
        robot.step(dt, 0.0, 0.0, 0.0)
    return not robot.stalled


def _closed_loop(planner: Planner, cfg: PlannerConfig, robot: SimRobot, goal: StateGoal, max_steps: int = 400):
    """The horizon driving the simulator's robot from its true camera pose; (reached, stalled, actions)."""
    h = RecedingHorizon(planner, cfg)
    t = 0
    h.on_map(t)
    h.on_pose(t, robot.camera_pose(), "ok", t)
    out = h.set_goal("g", goal, t)
    actions = []
    while out.actions and len(actions) < max_steps:
        action = out.actions[0]
        actions.append((action.primitive, action.magnitude))
        if not _execute(robot, action.primitive, action.magnitude, action.radius_m):
            return False, True, actions
        t += S // 2
        h.on_action_status(action.id, "done", "", t, t)
        t += S // 10
        h.on_map(t)
        out = h.on_pose(t, robot.camera_pose(), "ok", t)
    return h.state == "reached", False, actions


def _config(steps: float) -> PlannerConfig:
    cfg = PlannerConfig()
    cfg.search.delta_l_voxels = cfg.search.delta_a_voxels = steps
    return cfg


@pytest.fixture(scope="module", params=[(0.002, 1.5), (0.003, 2.5)], ids=["2mm", "mission-3mm"])
def scene(request):
    """The junction bench's ground-truth map: the planner's default, and the mission's map and
    step (3 mm, 2.5 voxels: there a planned yaw in reach of the switch and the yaw back to face the
    branch made a limit cycle before a planned yaw that turns away from the branch became an UP)."""
    res, steps = request.param
    plant, trav, obs = gt_map("bench_junction90", res)
    cfg = _config(steps)
    planner = Planner(cfg)
    planner.set_map(trav, obs, res)
    return plant, planner, cfg, traversal_mission(plant, "junction")


@pytest.mark.parametrize("off_deg", [30.0, -30.0])
def test_a_robot_yawed_off_the_branch_faces_it_and_crosses_the_junction(scene, off_deg):
    plant, planner, cfg, mission = scene
    robot = _steady(plant, mission.start_angle + math.radians(off_deg), 0.20)
    reached, stalled, actions = _closed_loop(planner, cfg, robot, StateGoal(mission.goal))
    assert not stalled, (robot.stall_reason, actions[-5:])
    assert reached and robot.segment == 1, actions[-5:]
    # the yaw towards the branch came before the junction: the turn that takes 30 degrees back off
    turn = "RIGHT" if off_deg > 0 else "LEFT"
    assert any(p == turn and m > math.radians(15) for p, m in actions), actions


def test_without_the_guard_the_same_robot_stalls_against_the_branch(scene):
    plant, planner, cfg, mission = scene
    cfg = _config(cfg.search.delta_l_voxels)
    cfg.horizon.docking_guard = 0.0
    robot = _steady(plant, mission.start_angle + math.radians(30.0), 0.20)
    _, stalled, _ = _closed_loop(planner, cfg, robot, StateGoal(mission.goal))
    assert stalled and robot.stall_reason.startswith("docking"), robot.stall_reason


def test_a_robot_facing_the_branch_or_far_below_it_just_climbs(scene):
    _, planner, cfg, mission = scene
    for off_deg, s in ((0.0, 0.22), (30.0, 0.08)):
        robot = _steady(scene[0], mission.start_angle + math.radians(off_deg), s)
        T = robot.camera_pose()
        h = RecedingHorizon(planner, cfg)
        h.on_map(0)
        h.on_pose(0, T, "ok", 0)
        out = h.set_goal("g", StateGoal(mission.goal), 0)
        assert out.actions and out.actions[0].primitive == "UP", (off_deg, s, out.status)


def test_a_bend_is_no_branch_switch():
    """The 50 mm curve turns the path's heading by 180 degrees; its map's headings jump by 40 degrees
    a step at the crest, like a crease's. But the stem does not go on along the old axis (a bend,
    not a junction), and the body follows a bend on its chord: the guard adds no yaw, from any face."""
    from services.planner.junction import branch_heading, parent_continues

    plant, trav, obs = gt_map("bench_curve50", 0.003)
    cfg = _config(2.5)
    planner = Planner(cfg)
    planner.set_map(trav, obs, 0.003)
    mission = traversal_mission(plant, "curve")
    turns = 0
    for off_deg in (0.0, 40.0, -40.0):
        for s in np.arange(0.06, mission.extra["goal_s"] - 0.03, 0.02):
            robot = _steady(plant, mission.start_angle + math.radians(off_deg), float(s))
            h = RecedingHorizon(planner, cfg)
            h.on_map(0)
            h.on_pose(0, robot.camera_pose(), "ok", 0)
            out = h.set_goal("g", StateGoal(mission.goal), 0)
            assert "branch switch" not in out.status.reason, (off_deg, s, out.status.reason)
            plan = h.last_plan
            if plan is not None and len(plan.points) > 1:
                switch = branch_heading(plan.points, plan.headings, plan.headings[0], cfg.horizon.docking_lookahead_m)
                if switch is not None:  # the headings turn sharply here: the stem's continuation decides
                    turns += 1
                    m, (p, n) = planner.manifold, (plan.points[0], plan.normals[0])
                    assert not parent_continues(m.points, m.tree, p - 0.010 * n, switch[0], switch[2], 0.010)
    assert turns > 0  # the crest's headings do turn like a crease's: the continuation test is what holds

