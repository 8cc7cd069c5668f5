"""Inspection goals end to end in the planner: views chosen by gain, coverage that grows, typed stops."""

from __future__ import annotations

import numpy as np
import pytest

from common.messages import Goal, PlannerCause
from services.planner.config import PlannerConfig
from services.planner.errors import PlannerInputError
from services.planner.frames import camera_poses, state_camera, state_transform
from services.planner.horizon import RecedingHorizon
from services.planner.inspect import InspectGoal, Inspector
from services.planner.inspect_surface import STEM, UNDERSIDE, Region
from services.planner.inspect_view import seen_views
from services.planner.node import goal_spec
from services.planner.planner import Planner
from sim.groundtruth import plant_map
from sim.planner_scenes import leafy_stem

RES = 0.004
S = 1_000_000_000
LEAF_BOX = Region((-0.08, 0.012, 0.18), (0.08, 0.2, 0.26))  # the leaf at z = 0.22 towards +y, not the stem


@pytest.fixture(scope="module")
def scene():
    plant, _, start = leafy_stem()
    trav, obs = plant_map(plant, RES).clouds()
    cfg = PlannerConfig()
    cfg.horizon.ahead_s = 0.0
    planner = Planner(cfg)
    planner.set_map(trav, obs, RES)
    return planner, cfg, planner.locate(start, [0.0, 1.0, 0.0])


def _pose(planner: Planner, node: int, cfg: PlannerConfig) -> np.ndarray:
    p, n, b = planner.state(node)
    return state_transform(p, n, b) @ state_camera(cfg.camera)


def test_an_unseen_leaf_underside_attracts_the_view_and_a_seen_one_does_not(scene):
    planner, cfg, start = scene
    ins = Inspector(InspectGoal(LEAF_BOX), cfg)
    surf = ins.map_view(planner).surfels
    assert len(surf) > 100 and np.all(surf.kind == UNDERSIDE)
    choice = ins.next_view(planner, start)
    assert choice is not None and choice.gain >= cfg.inspect.min_gain and len(choice.primitives) > 0
    p, n, b = planner.state(choice.nodes[-1])
    T = camera_poses(p, n, b, cfg.camera)[0]
    mv = ins.map_view(planner)
    _, seen, p_find = seen_views(T, surf.points, surf.normals, mv.occupancy, cfg.camera, cfg.inspect)
    # the chosen view's camera does see these undersides, each found with its probability (the
    # choice's gain is the mean over that pose and the pose rolled by view_roll_deg) ...
    assert p_find.sum() == pytest.approx(choice.gain, rel=0.25) and len(seen) >= cfg.inspect.min_gain
    assert T[2, 3] < 0.22  # ... from below the leaf
    ins.book.mark_seen(surf.codes, uncertainty=0.5)  # seen, but a pest there could still be missed:
    again = ins.next_view(planner, start)  # a closer look is still worth something ...
    assert again is not None and again.gain <= 0.5 * choice.gain + 1e-9
    ins.book.mark_seen(surf.codes)  # ... and once the whole underside is seen for sure, nothing attracts a view
    assert ins.next_view(planner, start) is None


def _run(planner, cfg, start, goal, max_steps=400, dt=S // 2):
    """Closed loop with perfect execution: the robot lands on the planned successor."""
    h = RecedingHorizon(planner, cfg)
    t, node = 0, start
    h.on_map(t)
    h.on_pose(t, _pose(planner, node, cfg), "ok", t)
    out = h.set_goal("insp", goal, t)
    coverage, views = [h.inspector.coverage(planner).fraction], [node]
    while out.actions and out.actions[0].primitive != "STOP" and len(views) <= max_steps:
        assert out.plan is not None and out.status.cause == PlannerCause.EXECUTING
        node = out.plan.nodes[1]
        t += dt
        h.on_action_status(out.actions[0].id, "done", "", t, t)
        t += S // 10
        h.on_map(t)
        out = h.on_pose(t, _pose(planner, node, cfg), "ok", t)
        coverage.append(h.inspector.coverage(planner).fraction)
        views.append(node)
    return h, out, coverage, views


def test_an_inspect_goal_climbs_and_turns_until_the_coverage_target(scene):
    planner, cfg, start = scene
    region = Region((-0.1, -0.1, 0.05), (0.1, 0.2, 0.3))
    h, out, coverage, views = _run(planner, cfg, start, InspectGoal(region, coverage_target=0.3, budget_s=1e4))
    assert h.state == "reached" and out.status.cause == PlannerCause.COVERAGE_REACHED, h.reason
    assert coverage[-1] >= 0.3 > coverage[0]
    assert all(b >= a for a, b in zip(coverage, coverage[1:]))  # booked, never lost
    assert len(set(views)) > 10  # it moved: climbing and turning round the stem
    heights = [planner.state(v)[0][2] for v in views]
    assert max(heights) - heights[0] > 0.05
    normals = np.array([planner.state(v)[1] for v in views])
    assert normals[:, 0].max() - normals[:, 0].min() > 1.0  # round the stem, not only up its front


def test_an_inspect_goal_stops_on_its_time_budget(scene):
    planner, cfg, start = scene
    h, out, coverage, views = _run(planner, cfg, start, InspectGoal(coverage_target=1.0, budget_s=3.0))
    assert h.state == "stopped" and out.status.cause == PlannerCause.BUDGET_EXHAUSTED, h.reason
    assert 3 <= len(views) <= 7  # 0.6 s a step
    assert coverage[-1] > coverage[0]


def test_the_goal_message_and_its_planner_goal():
    box = np.array([-0.1, -0.1, 0.0, 0.1, 0.1, 0.5])
    msg = Goal(id="i", kind="inspect", point=np.zeros(3), region=box, coverage=0.8, budget_s=120.0)
    back = Goal.decode(msg.encode())
    spec = goal_spec(back)
    assert isinstance(spec, InspectGoal) and spec.region == Region((-0.1, -0.1, 0.0), (0.1, 0.1, 0.5))
    assert spec.coverage_target == 0.8 and spec.budget_s == 120.0
    whole = goal_spec(Goal(id="w", kind="inspect", point=np.zeros(3)))
    assert whole.region is None and whole.coverage_target is None and whole.budget_s is None
    with pytest.raises(ValueError, match="min < max"):
        Goal(id="b", kind="inspect", point=np.zeros(3), region=np.array([0, 0, 0, 1, 1, -1.0]))
    with pytest.raises(ValueError, match="inspect goal"):
        Goal(id="s", kind="state", point=np.zeros(3), region=box)
    with pytest.raises(PlannerInputError, match="coverage target"):
        InspectGoal(coverage_target=1.5)
    with pytest.raises(PlannerInputError, match="budget"):
        InspectGoal(budget_s=-1.0)


def test_a_resent_inspection_keeps_its_coverage_and_its_clock(scene):
    """The supervisor re-sends a goal under its id after a stop: the inspection goes on."""
    planner, cfg, start = scene
    goal = InspectGoal(Region((-0.1, -0.1, 0.05), (0.1, 0.2, 0.3)), coverage_target=1.0, budget_s=5.0)
    h, out, coverage, views = _run(planner, cfg, start, goal, max_steps=4)
    first = h.inspector
    t = 6 * (S // 2 + S // 10)  # 3.6 s after the goal
    seen = first.coverage(planner).seen
    assert seen > 0 and h.state == "executing"
    h.set_goal("insp", InspectGoal(goal.region, 1.0, 5.0), t)  # the same goal again
    assert h.inspector is first and first.coverage(planner).seen >= seen
    out = h.tick(t + int(1.5 * S))  # 5.1 s after the first send: the budget ran on
    assert h.state == "stopped" and out.status.cause == PlannerCause.BUDGET_EXHAUSTED, h.reason
    h.set_goal("another", goal, t)  # another goal id: a new inspection, a new clock
    assert h.inspector is not first and h.inspector.started_ns == t


def test_an_inspection_replans_as_the_map_grows(scene):
    """The map holds only what lies within 10 cm of where the camera has been (a live map grows
    as the robot climbs): new surface becomes targets, and the inspection goes on to its target."""
    full, cfg, start = scene
    trav, obs = full.graph.manifold.points, full.graph.obstacle_tree.data
    planner = Planner(cfg)
    cams = [_pose(full, start, cfg)[:3, 3]]

    def grow() -> None:
        c = np.array(cams)
        near = [P[np.min(np.linalg.norm(P[:, None, :] - c[None], axis=2), axis=1) <= 0.10] for P in (trav, obs)]
        planner.set_map(near[0], near[1], RES)

    grow()
    p, n, _ = full.state(start)
    h = RecedingHorizon(planner, cfg)
    t = 0
    h.on_map(t)
    h.on_pose(t, _pose(planner, planner.locate(p, n), cfg), "ok", t)
    out = h.set_goal("grow", InspectGoal(Region((-0.1, -0.1, 0.05), (0.1, 0.2, 0.45)), 0.3, 1e4), t)
    first = h.inspector.map_view(planner).surfels
    steps = 0
    while out.actions and out.actions[0].primitive != "STOP" and steps < 200:
        T = _pose(planner, out.plan.nodes[1], cfg)
        cams.append(T[:3, 3])
        t += S // 2
        h.on_action_status(out.actions[0].id, "done", "", t, t)
        t += S // 10
        grow()
        h.on_map(t)
        out = h.on_pose(t, T, "ok", t)
        steps += 1
    assert h.state == "reached" and out.status.cause == PlannerCause.COVERAGE_REACHED, h.reason
    last = h.inspector.map_view(planner).surfels
    assert len(last) > 1.2 * len(first)  # the map grew under the inspection
    seen_codes = last.codes[h.inspector.book.seen_mask(last)]
    assert (~np.isin(seen_codes, first.codes)).sum() > 50  # and it inspected surface that was not mapped at first


def test_predicted_views_use_the_camera_the_measured_poses_show(scene):
    """A body pitched 0.25 rad away from the stem, located 12 mm along it from its contact point:
    after a few poses, the predicted camera of a located state is where the measured one was."""
    planner, cfg, start = scene
    ins = Inspector(InspectGoal(), cfg)
    c, s = np.cos(0.25), np.sin(0.25)
    pitch = np.eye(4)
    pitch[0, 0], pitch[0, 2], pitch[2, 0], pitch[2, 2] = c, -s, s, c
    shift = np.eye(4)
    shift[0, 3] = -0.012  # the located state lies 12 mm up the stem from the contact point
    node = start
    for _ in range(5):
        measured = state_transform(*planner.state(node)) @ shift @ pitch @ state_camera(cfg.camera)
        ins.learn_tilt(planner, node, measured)
        node = int(planner.graph.node_succ[node, 0])  # UP
    assert ins.tilt == pytest.approx(0.25, abs=1e-9)
    p, n, b = planner.state(node)
    predicted = ins.camera_poses(p, n, b)[0]
    expected = state_transform(p, n, b) @ shift @ pitch @ state_camera(cfg.camera)
    assert np.allclose(predicted, expected, atol=1e-9)
    far = state_transform(p, n, b) @ pitch @ pitch @ pitch @ state_camera(cfg.camera)  # 0.75 rad: mislocated
    assert ins.learn_tilt(planner, node, far) == pytest.approx(0.25, abs=1e-9)


def test_the_stem_the_robot_stands_on_attracts_no_view(scene):
    """The camera looks up its own stem from the mount: that stem's surface within the pest range
    lies below the image. A prediction that sees it (the fixed mount's tilt towards the stem, the
    map's normals on a thin stem) is one the real camera does not bear out, so it gains nothing
    and, with nothing else open, the inspection explores instead (live, such gains held the robot
    at 0.0 % coverage)."""
    planner, cfg, start = scene
    stem_only = Region((-0.02, -0.02, 0.05), (0.02, 0.02, 0.15))
    ins = Inspector(InspectGoal(stem_only), cfg)
    assert np.all(ins.map_view(planner).surfels.kind == STEM)
    choice = ins.next_view(planner, start)
    assert choice is not None and choice.exploring and choice.gain == 0.0
    off = PlannerConfig()
    off.inspect.own_stem_m = 0.0  # counted, the own stem looks like a view worth going to
    blind = Inspector(InspectGoal(stem_only), off).next_view(planner, start)
    assert blind is not None and not blind.exploring and blind.gain >= cfg.inspect.min_gain
