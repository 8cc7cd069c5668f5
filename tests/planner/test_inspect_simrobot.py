"""Inspection goals with the simulated robot executing the actions (``sim.robot.SimRobot``).

The planner works on the plant's ground-truth map; each action goes through the bridge's own
motion timing (``services.bridge.motion.plan_motion``) into the kinematic robot, whose pitch is
held on the ToF, with slip and creep. What the planner books as seen comes from the robot's real
camera pose, so a view chosen on a wrong camera model shows as coverage that does not grow.
"""

from __future__ import annotations

import numpy as np
import pytest

from common.messages import PlannerCause
from services.bridge.config import ActionConfig
from services.bridge.motion import plan_motion
from services.planner.config import PlannerConfig
from services.planner.horizon import RecedingHorizon
from services.planner.inspect import InspectGoal
from services.planner.inspect_coverage import coverage_along
from services.planner.inspect_surface import Region
from services.planner.planner import Planner
from sim.groundtruth import plant_map
from sim.planner_scenes import leafy_stem
from sim.robot import RobotState, SimRobot
from sim.sequence import hold_pitch

RES = 0.004
S = 1_000_000_000
DT = 1 / 90  # the Nano's control rate
REGION = Region((-0.1, -0.1, 0.05), (0.1, 0.2, 0.3))  # the stem up to the leaf at z = 0.22, and the leaf


@pytest.fixture(scope="module")
def scene():
    plant, _, _ = leafy_stem()
    trav, obs = plant_map(plant, RES).clouds()
    cfg = PlannerConfig()
    cfg.horizon.ahead_s = 0.0
    planner = Planner(cfg)
    planner.set_map(trav, obs, RES)
    return plant, planner, cfg


def _execute(robot: SimRobot, primitive: str, magnitude: float, duration_s: float, radius_m: float) -> None:
    """One action as the bridge times it and the Nano runs it (effort over a duration), then a
    short settle, the pitch held on the ToF throughout."""
    m = plan_motion(primitive, magnitude, duration_s, ActionConfig(), radius_m)
    e = m.effort_permille / 1000
    v = {"UP": e, "DOWN": -e}.get(primitive, 0.0)
    y = {"LEFT": e, "RIGHT": -e}.get(primitive, 0.0)
    for _ in range(int(round(m.duration_ms / 1000 / DT))):
        robot.step(DT, v, y, hold_pitch(robot))
    for _ in range(10):
        robot.step(DT, 0.0, 0.0, hold_pitch(robot))


def _inspect(plant, planner, cfg, goal: InspectGoal, max_steps: int = 150):
    robot = SimRobot(plant, RobotState(0, 0.05, 0.0), seed=3)
    for _ in range(90):  # settle the pitch hold before the goal
        robot.step(DT, 0.0, 0.0, hold_pitch(robot))
    h = RecedingHorizon(planner, cfg)

    def now() -> int:
        return int(robot.time * S)

    h.on_map(now())
    h.on_pose(now(), robot.camera_pose(), "ok", now())
    out = h.set_goal("insp", goal, now())
    poses, pitches, coverage = [robot.camera_pose()], [robot.pitch], [h.inspector.coverage(planner).fraction]
    while h.state in ("executing", "waiting") and len(poses) <= max_steps:
        if out.actions and out.actions[0].primitive == "STOP":
            break
        if out.actions:
            a = out.actions[0]
            _execute(robot, a.primitive, a.magnitude, a.duration_s, a.radius_m)
            h.on_action_status(a.id, "done", "", now(), now())
        else:  # a primitive banned (it did not move the robot): the next pose replans
            _execute(robot, "STOP", 0.0, 0.0, 0.0)
        robot.step(DT, 0.0, 0.0, hold_pitch(robot))  # the next pose is captured after the done
        h.on_map(now())
        out = h.on_pose(now(), robot.camera_pose(), "ok", now())
        poses.append(robot.camera_pose())
        pitches.append(robot.pitch)
        coverage.append(h.inspector.coverage(planner).fraction)
    return h, out, robot, poses, pitches, coverage


@pytest.fixture(scope="module")
def full_run(scene):
    """An inspection whose target cannot be reached: it goes on, exploring when no view gains,
    until the plant is exhausted or the run is cut at ``max_steps``."""
    plant, planner, cfg = scene
    return _inspect(plant, planner, cfg, InspectGoal(REGION, 1.0, 1e4))


def test_inspection_with_the_simulated_robot_sees_the_leaf_underside_and_stops_typed(scene, full_run):
    plant, planner, cfg = scene
    h, out, robot, poses, pitches, coverage = full_run
    # the views of the leaf run out after ~40 actions: it explores on (the stem above, round it)
    # rather than stop early, until cut at max_steps or the reachable plant is exhausted (typed)
    assert (h.state == "executing" and len(poses) > 150) or h.cause == PlannerCause.NO_GOAL_STATE, h.reason
    assert all(b >= a for a, b in zip(coverage, coverage[1:]))
    ins = h.inspector
    seen, total = ins.coverage(planner).by_kind["leaf_underside"]
    assert seen > 0.4 * total, (seen, total)
    # the camera tilt learnt from the measured poses is the pitch the ToF hold keeps
    assert ins.tilt == pytest.approx(float(np.median(pitches)), abs=0.05)
    # booked from the measured poses: the same coverage as the poses give on the true map
    mv = ins.map_view(planner)
    truth = coverage_along(poses, mv.surfels, mv.occupancy, cfg.camera, cfg.inspect)[-1]
    assert truth.seen == ins.coverage(planner).seen


def test_inspection_beats_a_plain_climb_of_the_same_length(scene, full_run):
    """The baseline: UP actions only, as many as the inspection sent, from the same start."""
    plant, planner, cfg = scene
    h, _, _, poses, _, _ = full_run
    robot = SimRobot(plant, RobotState(0, 0.05, 0.0), seed=3)
    for _ in range(90):
        robot.step(DT, 0.0, 0.0, hold_pitch(robot))
    climb = [robot.camera_pose()]
    for _ in range(len(poses) - 1):
        _execute(robot, "UP", 0.006, 0.3, 0.0)
        climb.append(robot.camera_pose())
    mv = h.inspector.map_view(planner)
    inspected = coverage_along(poses, mv.surfels, mv.occupancy, cfg.camera, cfg.inspect)[-1]
    climbed = coverage_along(climb, mv.surfels, mv.occupancy, cfg.camera, cfg.inspect)[-1]
    assert inspected.seen > 1.5 * max(climbed.seen, 1), (inspected, climbed)


def test_an_inspection_with_the_simulated_robot_reaches_a_reachable_target(scene):
    plant, planner, cfg = scene
    h, out, *_ , coverage = _inspect(plant, planner, cfg, InspectGoal(REGION, 0.15, 1e4))
    assert h.state == "reached" and out.status.cause == PlannerCause.COVERAGE_REACHED, h.reason
    assert coverage[-1] >= 0.15 > coverage[0]
