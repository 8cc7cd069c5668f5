"""Receding horizon: one action per plan, replan on done + a newer pose, stop and say why."""

from __future__ import annotations

import numpy as np
import pytest

from common.messages import PlannerCause
from planner_fixtures import gt_map
from services.planner.config import PlannerConfig
from services.planner.frames import state_camera, state_transform
from services.planner.horizon import RecedingHorizon
from services.planner.errors import PlannerInputError
from services.planner.planner import Planner, StateGoal

RES = 0.004
S = 1_000_000_000  # ns per second


def _pose_of(planner: Planner, node: int, cfg: PlannerConfig) -> np.ndarray:
    p, n, b = planner.state(node)
    return state_transform(p, n, b) @ state_camera(cfg.camera)


@pytest.fixture()
def setup():
    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav, obs, RES)
    h = RecedingHorizon(planner, cfg)
    start = planner.locate([0.0, -0.008, 0.05])
    return planner, h, cfg, start


def test_closed_loop_reaches_the_goal_one_action_at_a_time(setup):
    planner, h, cfg, node = setup
    t = 0
    h.on_map(t)
    h.on_pose(t, _pose_of(planner, node, cfg), "ok", t)
    out = h.set_goal("g1", StateGoal([0.0, -0.008, 0.15]), t)
    steps = 0
    while out.actions:
        assert len(out.actions) == 1 and out.plan is not None
        action = out.actions[0]
        assert action.primitive == out.plan.primitives[0]
        node = out.plan.nodes[1]  # perfect execution: the robot lands on the planned successor
        t += S // 2
        again = h.on_action_status(action.id, "done", "", t, t)
        assert again.actions == []  # done alone does not replan: it waits for a newer pose
        assert h.state == "executing"
        assert h.on_pose(t - 1, _pose_of(planner, node, cfg), "ok", t).actions == []  # older pose: ignored
        t += S // 10
        h.on_map(t)  # a live map keeps updating; a stale one stops the robot (below)
        out = h.on_pose(t, _pose_of(planner, node, cfg), "ok", t)
        steps += 1
        assert steps < 200
    assert h.state == "reached", h.reason
    assert steps > 10 and out.status.state == "reached" and out.status.cause == PlannerCause.GOAL_REACHED


def test_a_point_goal_off_the_map_is_explored_towards(setup):
    """A point goal whose stem is not mapped: the robot climbs towards it over the mapped stem
    (``explore.unmapped_point_goals``); off, it is not yet mapped at once (the supervisor
    re-sends it while the map grows)."""
    planner, h, cfg, node = setup
    h.on_map(0)
    h.on_pose(0, _pose_of(planner, node, cfg), "ok", 0)
    out = h.set_goal("far", StateGoal([0.03, -0.008, 0.45]), 0)
    assert h.state == "executing" and out.status.cause == PlannerCause.EXPLORING, h.reason
    assert out.plan.explored.target_point[2] > 0.4
    cfg.explore.unmapped_point_goals = False
    h2 = RecedingHorizon(planner, cfg)
    h2.on_map(0)
    h2.on_pose(0, _pose_of(planner, node, cfg), "ok", 0)
    assert h2.set_goal("far", StateGoal([0.03, -0.008, 0.45]), 0).status.cause == PlannerCause.NOT_YET_MAPPED


def test_unreachable_is_reported_once_and_not_retried(setup):
    planner, _, cfg, node = setup
    cfg.explore.unmapped_point_goals = False  # the paper's stop for the unmapped goal
    h = RecedingHorizon(planner, cfg)
    h.on_map(0)
    h.on_pose(0, _pose_of(planner, node, cfg), "ok", 0)
    out = h.set_goal("far", StateGoal([1.0, 1.0, 1.0]), 0)
    assert h.state == "unreachable" and out.actions == [] and out.status.state == "unreachable"
    assert out.status.cause == PlannerCause.NOT_YET_MAPPED
    calls = []
    original = planner.plan
    planner.plan = lambda *a, **k: calls.append(1) or original(*a, **k)
    for k in range(5):
        assert h.on_pose(k + 1, _pose_of(planner, node, cfg), "ok", k + 1).actions == []
        h.tick(k + 1)
    assert calls == [] and h.state == "unreachable"


@pytest.mark.parametrize("event, reason, cause", [
    ("lost", "tracking lost", PlannerCause.TRACKING_LOST), ("failed", "action failed", PlannerCause.ACTION_FAILED),
    ("rejected", "action failed", PlannerCause.ACTION_FAILED), ("timeout", "action failed", PlannerCause.ACTION_FAILED),
    ("stale_map", "map stale", PlannerCause.MAP_STALE), ("no_pose", "tracking lost", PlannerCause.TRACKING_LOST),
])
def test_stops_and_says_why(setup, event, reason, cause):
    planner, h, cfg, node = setup
    h.on_map(0)
    h.on_pose(0, _pose_of(planner, node, cfg), "ok", 0)
    out = h.set_goal("g", StateGoal([0.0, -0.008, 0.4]), 0)
    action = out.actions[0]
    if event == "lost":
        out = h.on_pose(S, _pose_of(planner, node, cfg), "lost", S)
    elif event in ("failed", "rejected"):
        out = h.on_action_status(action.id, event, "stalled", S, S)
    elif event == "timeout":
        out = h.tick(int(cfg.horizon.action_timeout_s * S) + 1)
    elif event == "stale_map":
        h.on_action_status(action.id, "done", "", S, S)
        out = h.tick(int(cfg.horizon.map_stale_s * S) + 1)
    else:  # done, then no newer pose
        h.on_action_status(action.id, "done", "", S, S)
        out = h.tick(S + int(cfg.horizon.pose_stale_s * S) + 1)
    assert h.state == "stopped" and reason in h.reason
    assert out.status.state == "stopped" and reason in out.status.reason
    assert out.status.cause == cause and h.cause == cause
    if event in ("lost", "timeout"):
        assert [a.primitive for a in out.actions] == ["STOP"]
    # stopped is final for this goal: nothing more is sent
    assert h.on_pose(10 * S, _pose_of(planner, node, cfg), "ok", 10 * S).actions == []


def test_statuses_of_other_actions_are_ignored_and_cancel_stops(setup):
    planner, h, cfg, node = setup
    h.on_map(0)
    h.on_pose(0, _pose_of(planner, node, cfg), "ok", 0)
    out = h.set_goal("g", StateGoal([0.0, -0.008, 0.4]), 0)
    assert h.on_action_status("someone-else", "failed", "", 1, 1).status is None
    assert h.state == "executing"
    out = h.cancel(2)
    assert h.state == "stopped" and [a.primitive for a in out.actions] == ["STOP"]
    assert out.status.cause == PlannerCause.CANCELLED


def test_waits_for_pose_and_map(setup):
    planner, _, cfg, node = setup
    h = RecedingHorizon(planner, cfg)
    out = h.set_goal("g", StateGoal([0.0, -0.008, 0.4]), 0)
    assert h.state == "waiting" and h.cause == PlannerCause.TRACKING_LOST and out.actions == []
    out = h.on_pose(1, _pose_of(planner, node, cfg), "ok", 1)
    assert h.state == "waiting" and h.cause == PlannerCause.MAP_STALE
    out = h.on_map(2)
    assert h.state == "executing" and len(out.actions) == 1 and out.status.cause == PlannerCause.EXECUTING


def test_a_start_below_the_mapped_stem_approaches_it_and_a_start_beside_it_stops():
    # The camera sees the stem only from ~10 cm ahead of the body: at the start the robot stands
    # below its map and must climb towards it; a robot beside no mapped stem must not move.
    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    keep = trav[:, 2] > 0.15
    planner.set_map(trav[keep], obs, RES)
    node = planner.locate([0.0, -0.008, 0.20])
    p, n, b = planner.state(node)
    for z, expect in ((0.05, "UP"), (0.25, None)):
        h = RecedingHorizon(planner, cfg)
        h.on_map(0)
        below = p + (z - p[2]) * np.array([0.0, 0.0, 1.0])
        h.on_pose(0, state_transform(below, n, [0.0, 0.0, 1.0]) @ state_camera(cfg.camera), "ok", 0)
        side = below + (0.0 if expect else 0.08) * n
        h2 = RecedingHorizon(planner, cfg)
        h2.on_map(0)
        h2.on_pose(0, state_transform(side, n, [0.0, 0.0, 1.0]) @ state_camera(cfg.camera), "ok", 0)
        out = (h if expect else h2).set_goal("g", StateGoal(p + [0, 0, 0.05]), 0)
        if expect:
            assert [a.primitive for a in out.actions] == ["UP"] and h.state == "executing", h.reason
            assert out.status.cause == PlannerCause.EXPLORING
            assert 0 < out.actions[0].magnitude <= cfg.search.delta_l_voxels * RES + 1e-9
            # like any action: the next one only after 'done' and a newer pose
            newer = h.on_pose(5, state_transform(below, n, [0.0, 0.0, 1.0]) @ state_camera(cfg.camera), "ok", 5)
            assert newer.actions == []
            h.on_action_status(out.actions[0].id, "done", "", 6, 6)
            again = h.on_pose(7, state_transform(below + [0, 0, 0.004], n, [0.0, 0.0, 1.0]) @ state_camera(cfg.camera), "ok", 7)
            assert [a.primitive for a in again.actions] == ["UP"]
        else:
            assert out.actions == [] and h2.state == "stopped" and h2.cause == PlannerCause.START_OFF_MAP


def test_a_gap_in_the_mapped_stem_is_explored_to_look_at_it_and_the_plan_takes_over_once_mapped():
    """Live, the camera maps the stem ahead in patches: a goal whose states are mapped but cut
    off from the start by an unmapped band is not given up; the robot explores its patch to
    where its camera looks at the nearest goal state across the gap (the camera maps 7-50 cm
    ahead, so that is where the gap fills in). With nothing better left and the gap still
    unmapped it is "no path", said as such; once the gap is mapped the plan takes over."""
    from services.planner.frames import in_frustum

    _, trav, obs = gt_map("bench_16mm", RES)
    keep = (trav[:, 2] < 0.09) | (trav[:, 2] > 0.13)  # a 4 cm band the camera has not seen
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav[keep], obs, RES)
    h = RecedingHorizon(planner, cfg)
    node = planner.locate([0.0, -0.008, 0.03])
    t = 0
    h.on_map(t)
    h.on_pose(t, _pose_of(planner, node, cfg), "ok", t)
    goal = StateGoal([0.0, -0.008, 0.16])
    out = h.set_goal("gap", goal, t)
    scores = []  # (the robot's score, its target's)
    while out.actions and out.status.cause == PlannerCause.EXPLORING:
        scores.append((out.plan.explored.start_score, out.plan.explored.score))
        node = out.plan.nodes[1]  # perfect execution
        t += S
        h.on_action_status(out.actions[0].id, "done", "", t, t)
        h.on_map(t + 1)
        out = h.on_pose(t + 2, _pose_of(planner, node, cfg), "ok", t + 2)
        assert len(scores) < 100
    assert scores and scores[-1][1] < scores[0][0] - cfg.explore.margin_m  # it went somewhere better
    assert h.state == "unreachable" and h.cause == PlannerCause.NO_PATH, h.reason
    cut_off = h.last_plan.goals.points
    assert in_frustum(_pose_of(planner, node, cfg)[None], cut_off[0], cfg.camera)[0]  # it looks at the gap's far side
    # the camera maps the gap: the re-sent goal plans through to the goal
    p, n, b = planner.state(node)
    planner.set_map(trav, obs, RES)
    node = planner.locate(p, n, b)  # the same state in the new map version
    h.on_map(t + 3)
    h.on_pose(t + 4, _pose_of(planner, node, cfg), "ok", t + 4)
    out = h.set_goal("gap", goal, t + 4)
    assert out.status.cause == PlannerCause.EXECUTING and out.plan.points[-1][2] > 0.15


def test_a_start_whose_own_side_of_the_stem_is_unmapped_approaches_instead_of_planning_from_a_flank():
    """At the lower edge of the live map only the stem's flanks may be mapped beside the robot
    (the camera sees its own side of the stem from ~12 cm ahead on). The nearest flank centroid,
    60+ degrees round the stem, is not where the robot is: planning from it made the plan start
    with a DOWN or a turn the robot was not in a state to make, and the robot cycled DOWN / UP
    (a live mission in containers, 400 actions at 130 mm from its goal). The start counts only
    stem facing the robot's normal: it climbs on towards its own side of the stem instead."""
    _, trav, obs = gt_map("bench_16mm", RES)
    r = np.linalg.norm(trav[:, :2], axis=1)
    facing = -trav[:, 1] / np.maximum(r, 1e-9)  # cos of the angle from the -y side
    keep = (trav[:, 2] > 0.20) | ((trav[:, 2] > 0.15) & (facing < np.cos(np.radians(60))))
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav[keep], obs, RES)
    p, n, b = np.array([0.0, -0.008, 0.16]), np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    assert planner.start_offset(p) < cfg.horizon.approach_on_map_m  # a flank is that near...
    assert planner.start_offset(p, n) > 0.03  # ...its own side only 4 cm up
    with pytest.raises(PlannerInputError, match="facing"):
        planner.locate(p, n, b)
    flank = planner.state(planner.locate(p))  # position alone (the paper's rule) takes the flank
    assert abs(float(flank[1] @ n)) < np.cos(np.radians(45))
    h = RecedingHorizon(planner, cfg)
    h.on_map(0)
    h.on_pose(0, state_transform(p, n, b) @ state_camera(cfg.camera), "ok", 0)
    out = h.set_goal("g", StateGoal([0.0, -0.008, 0.26]), 0)
    assert [a.primitive for a in out.actions] == ["UP"] and "approach" in h.reason, h.reason
    assert h.cause == PlannerCause.EXPLORING


def test_max_start_angle_is_checked():
    from common.errors import ConfigError
    cfg = PlannerConfig()
    cfg.search.max_start_angle_deg = 0.0
    with pytest.raises(ConfigError, match="max_start_angle_deg"):
        cfg.validate()


def test_a_pose_stamped_in_the_future_is_never_fresh(setup):
    """A pose from beyond the hosts' clock offset allowance (a clock an hour ahead, or a forged
    stamp) is dropped: it would otherwise stay fresh for an hour. One within it is a pose."""
    from common.messages import CLOCK_OFFSET_S

    planner, h, cfg, node = setup
    t = 100 * S
    h.on_map(t)
    h.on_pose(t + 3600 * S, _pose_of(planner, node, cfg), "ok", t)
    out = h.set_goal("g1", StateGoal([0.0, -0.008, 0.15]), t)
    assert out.actions == [] and h.state == "waiting" and h.future_poses == 1
    out = h.on_pose(t + int(0.8 * CLOCK_OFFSET_S * S), _pose_of(planner, node, cfg), "ok", t)
    assert h.state == "executing" and len(out.actions) == 1


def test_a_start_far_below_the_mapped_stem_approaches_it_when_the_body_leans_off_the_stem_line():
    """An imported tomato never started: the map held the stem from 19 cm up, the robot sat at
    6 cm, and the body's axis line (pitched on the stem, the stem wavy) passed more than
    ``approach_radius_m`` beside the mapped stem 13 cm ahead: "start not on the map". The stem's
    own axis, extended back from the mapped stem, runs through the robot: it approaches."""
    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav[trav[:, 2] > 0.19], obs, RES)
    p = np.array([0.0, -0.008, 0.06])
    lean = np.radians(25)
    n = np.array([0.0, -np.cos(lean), np.sin(lean)])
    b = np.array([0.0, np.sin(lean), np.cos(lean)])  # heading tilted 25 deg off the stem
    rel = planner.traversable_points() - p
    t = rel @ b
    off_line = np.linalg.norm(rel - t[:, None] * b, axis=1)
    assert off_line[(t > 0) & (t < cfg.horizon.approach_max_m)].min() > cfg.horizon.approach_radius_m
    h = RecedingHorizon(planner, cfg)
    h.on_map(0)
    h.on_pose(0, state_transform(p, n, b) @ state_camera(cfg.camera), "ok", 0)
    out = h.set_goal("g", StateGoal([0.0, -0.008, 0.30]), 0)
    assert [a.primitive for a in out.actions] == ["UP"] and h.cause == PlannerCause.EXPLORING, h.reason


def test_a_robot_standing_at_a_point_goal_has_reached_it_though_that_side_of_the_stem_is_unmapped():
    """The camera looks up the stem, so the stem where the robot stands may never be mapped: the
    paper's goal condition is checked on the robot's own state (from its pose) as well."""
    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav[trav[:, 2] > 0.25], obs, RES)  # only the stem well above the robot
    node = planner.locate([0.0, -0.008, 0.30])
    p, n, b = planner.state(node)
    here = p + (0.10 - p[2]) * np.array([0.0, 0.0, 1.0])
    pose = state_transform(here, n, [0.0, 0.0, 1.0]) @ state_camera(cfg.camera)
    for goal, expect in ((StateGoal(here + 0.004 * n), PlannerCause.GOAL_REACHED),
                         (StateGoal(here + [0.0, 0.0, 0.03]), PlannerCause.EXPLORING),
                         (StateGoal(here, normal=-n), PlannerCause.EXPLORING)):
        h = RecedingHorizon(planner, cfg)
        h.on_map(0)
        h.on_pose(0, pose, "ok", 0)
        out = h.set_goal("g", goal, 0)
        assert out.status.cause == expect, h.reason
        assert (h.state == "reached") == (expect == PlannerCause.GOAL_REACHED)


def test_a_robot_off_the_map_above_a_point_goal_goes_back_down_not_on_up():
    """Off the map past a point goal, the approach would climb on to the next mapped stem; the
    robot came up that stem, so it retraces it towards the goal."""
    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav[trav[:, 2] > 0.30], obs, RES)
    node = planner.locate([0.0, -0.008, 0.35])
    p, n, b = planner.state(node)
    here = p + (0.20 - p[2]) * np.array([0.0, 0.0, 1.0])
    pose = state_transform(here, n, [0.0, 0.0, 1.0]) @ state_camera(cfg.camera)
    for goal_z, primitive in ((0.15, "DOWN"), (0.25, "UP")):
        h = RecedingHorizon(planner, cfg)
        h.on_map(0)
        h.on_pose(0, pose, "ok", 0)
        out = h.set_goal("g", StateGoal(here + [0.0, 0.0, goal_z - 0.20]), 0)
        assert [a.primitive for a in out.actions] == [primitive], h.reason
        assert out.status.cause == PlannerCause.EXPLORING


def test_a_robot_on_an_isolated_scrap_of_map_follows_its_stem_towards_a_point_goal():
    """A scrap of mapped stem round the robot and nothing else (the segmenter missed the rest): no
    mapped state leads nearer, so the robot follows the stem it stands on, up or down."""
    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav, obs, RES)
    node = planner.locate([0.0, -0.008, 0.20])
    p, n, b = planner.state(node)
    near = np.linalg.norm(trav - p, axis=1) < 0.006  # the robot's own few voxels
    planner.set_map(trav[near], obs, RES)
    node = planner.locate(p)
    p, n, b = planner.state(node)
    pose = state_transform(p, n, b) @ state_camera(cfg.camera)
    for dz, primitive in ((0.10, "UP"), (-0.10, "DOWN")):
        h = RecedingHorizon(planner, cfg)
        h.on_map(0)
        h.on_pose(0, pose, "ok", 0)
        out = h.set_goal("g", StateGoal(p + dz * np.asarray(b)), 0)
        assert out.status.cause == PlannerCause.EXPLORING, h.reason
        assert out.actions and out.actions[0].primitive == primitive, h.reason


def _scrap(z: float, plant: str = "bench_16mm"):
    """``plant`` with only the robot's own few voxels at height ``z`` mapped: (planner, cfg, p, n, b)."""
    _, trav, obs = gt_map(plant, RES)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav, obs, RES)
    p, n, b = planner.state(planner.locate([0.0, -0.008, z]))
    planner.set_map(trav[np.linalg.norm(trav - p, axis=1) < 0.006], obs, RES)
    p, n, b = planner.state(planner.locate(p))
    return planner, cfg, np.asarray(p), np.asarray(n), np.asarray(b)


def test_a_pitched_robot_on_a_scrap_of_map_follows_the_stem_axis_not_its_body_line():
    """The pitch loop tilts the body ~17 degrees back off the stem, so the body's own line passes
    50 mm beside a goal 17 cm up the stem: a tomato start stopped on "no reachable mapped state
    is nearer". The stem's axis under the robot runs through the goal: it climbs."""
    planner, cfg, p, n, b = _scrap(0.10)
    goal = p + 0.17 * b
    tilt = np.radians(17)
    bp, np_ = np.cos(tilt) * b + np.sin(tilt) * n, np.cos(tilt) * n - np.sin(tilt) * b
    d = goal - p
    assert np.linalg.norm(d - (d @ bp) * bp) > cfg.horizon.approach_radius_m  # off the body's line
    h = RecedingHorizon(planner, cfg)
    h.on_map(0)
    h.on_pose(0, state_transform(p, np_, bp) @ state_camera(cfg.camera), "ok", 0)
    out = h.set_goal("g", StateGoal(goal), 0)
    assert out.actions and out.actions[0].primitive == "UP", h.reason
    assert h.cause == PlannerCause.EXPLORING and "following the stem" in h.reason


@pytest.mark.parametrize("side, primitive", [(1.0, "LEFT"), (-1.0, "RIGHT")])
def test_at_a_point_goals_height_the_robot_yaws_round_the_stem_towards_it(side, primitive):
    """At the goal's height, the goal a quarter turn round and cut off from the robot's face by
    unmapped bands both ways round (no path): no view from the robot's patch maps them (they are
    beside it, not ahead), so it turns towards the goal, the short way round (LEFT moves the
    contact along b x n)."""
    _, trav, obs = gt_map("bench_33mm", RES)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav, obs, RES)
    p, n, b = (np.asarray(v) for v in planner.state(planner.locate([0.0165, 0.0, 0.20])))
    a0 = np.arctan2(p[1], p[0])
    rel = (np.arctan2(trav[:, 1], trav[:, 0]) - a0 + np.pi) % (2 * np.pi) - np.pi
    cut = (np.abs(rel) > np.radians(20)) & (np.abs(rel) < np.radians(80))
    planner.set_map(trav[~cut], obs, RES)
    p, n, b = (np.asarray(v) for v in planner.state(planner.locate(p, n, b)))
    m = np.cross(b, n)
    goal = p - 0.0165 * n + side * 0.0165 * m
    h = RecedingHorizon(planner, cfg)
    h.on_map(0)
    h.on_pose(0, state_transform(p, n, b) @ state_camera(cfg.camera), "ok", 0)
    out = h.set_goal("g", StateGoal(goal), 0)
    assert out.actions and out.actions[0].primitive == primitive, h.reason
    assert "round the stem towards it" in h.reason


def test_a_point_goal_cut_off_within_the_cameras_blind_reach_is_climbed_to_not_looked_at():
    """The camera sees the stem only from ~12 cm ahead of the body (its mount plus the D405's
    7 cm), so a gap between the robot's patch and a goal 9 cm up can never be mapped by looking
    at it: the robot climbs through (before, it explored down and round the stem to look, and a
    live tomato turned onto its stake)."""
    _, trav, obs = gt_map("bench_16mm", RES)
    keep = (trav[:, 2] < 0.09) | (trav[:, 2] > 0.13)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav[keep], obs, RES)
    node = planner.locate([0.0, -0.008, 0.06])
    h = RecedingHorizon(planner, cfg)
    h.on_map(0)
    h.on_pose(0, _pose_of(planner, node, cfg), "ok", 0)
    out = h.set_goal("g", StateGoal([0.0, -0.008, 0.15]), 0)
    assert out.actions and out.actions[0].primitive == "UP", h.reason
    assert "following the stem" in h.reason
    # beyond the blind reach the gap is for the camera to map: exploring as before
    h = RecedingHorizon(planner, cfg)
    h.on_map(0)
    h.on_pose(0, _pose_of(planner, planner.locate([0.0, -0.008, 0.02]), cfg), "ok", 0)
    h.set_goal("g2", StateGoal([0.0, -0.008, 0.15]), 0)
    assert "following the stem" not in h.reason


def test_a_robot_on_a_scrap_of_map_climbs_to_the_mapped_stem_ahead_for_a_visibility_goal():
    """A scrap of one state under the robot, the stem mapped again from 4 cm up, a target beyond
    the camera's range: nothing on the scrap leads anywhere, so the robot climbs to the mapped
    stem ahead rather than stand while the supervisor re-sends (olea: five re-sends, no motion)."""
    from services.planner.planner import VisibilityGoal

    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav, obs, RES)
    p, n, b = (np.asarray(v) for v in planner.state(planner.locate([0.0, -0.008, 0.10])))
    keep = (np.linalg.norm(trav - p, axis=1) < 0.006) | (trav[:, 2] > p[2] + 0.04)
    planner.set_map(trav[keep], obs, RES)
    p, n, b = (np.asarray(v) for v in planner.state(planner.locate(p, n, b)))
    h = RecedingHorizon(planner, cfg)
    h.on_map(0)
    h.on_pose(0, state_transform(p, n, b) @ state_camera(cfg.camera), "ok", 0)
    out = h.set_goal("v", VisibilityGoal([0.0, -0.1, 0.9]), 0)  # far above, out of any camera's range
    assert out.actions and out.actions[0].primitive == "UP", h.reason
    assert h.cause == PlannerCause.EXPLORING and "climbing to the mapped stem" in h.reason


def test_a_visibility_goal_is_reached_only_on_a_map_that_holds_a_frame_from_the_view():
    """The live map holds only what the camera has seen: at a view that the current map says sees
    the target, the planner waits for a map that fused a frame from there (a delta's frame_seq at
    or after the first pose's). If that map now has a leaf in between, the goal is not reached
    (olea: five of ten 'reached' views were refused by the simulator's truth)."""
    from services.planner.planner import VisibilityGoal
    from sim.groundtruth import plant_map
    from sim.planner_scenes import leafy_stem

    plant, target, _ = leafy_stem()
    res = 0.002
    trav, obs = plant_map(plant, res).clouds()

    def at_view(confirm: bool):
        cfg = PlannerConfig()
        cfg.horizon.confirm_view = confirm
        planner = Planner(cfg)
        planner.set_map(trav, obs, res)
        goals = planner.goal_set(VisibilityGoal(target))[0]
        T = state_transform(goals.points[0], goals.normals[0], goals.headings[0]) @ state_camera(cfg.camera)
        h = RecedingHorizon(planner, cfg)
        h.on_map(0, frame_seq=10)
        h.on_pose(S, T, "ok", S, seq=12)
        return planner, h, T, h.set_goal("v", VisibilityGoal(target), S)

    planner, h, T, out = at_view(confirm=False)
    assert h.state == "reached", h.reason            # the map as it stands decides
    planner, h, T, out = at_view(confirm=True)
    assert h.state == "waiting" and h.cause == PlannerCause.NOT_YET_MAPPED and not out.actions, h.reason
    h.on_pose(2 * S, T, "ok", 2 * S, seq=20)         # standing: later poses do not move the bar
    assert h.on_map(2 * S, frame_seq=11).actions == [] and h.state == "waiting"
    h.on_map(3 * S, frame_seq=12)
    assert h.state == "reached", h.reason
    # the same view, but the frame from it showed a leaf between the camera and the target
    planner, h, T, out = at_view(confirm=True)
    cam = T[:3, 3]
    leaf = cam + np.outer(np.linspace(0.35, 0.65, 16), target - cam)
    offsets = np.array([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)]) * res
    planner.set_map(trav, np.vstack([obs, (leaf[:, None, :] + offsets[None]).reshape(-1, 3)]), res)
    h.on_map(2 * S, frame_seq=12)
    assert h.state != "reached", h.reason
