"""Exploring the mapped manifold for a goal it does not hold yet (services/planner/explore.py):
the robot moves towards the target along mapped stem while the map grows ahead of its camera,
and the plan to a goal state takes over as soon as one exists."""

from __future__ import annotations

import numpy as np

from common.messages import PlannerCause
from planner_fixtures import gt_map
from services.planner.config import ExploreConfig, PlannerConfig
from services.planner.explore import Scorer, explore
from services.planner.frames import camera_poses, in_frustum, state_camera, state_transform
from services.planner.goals import VisibilityGoal
from services.planner.horizon import RecedingHorizon
from services.planner.planner import Planner

RES = 0.004
S = 1_000_000_000
SEES = 0.25  # the camera maps the stem up to this far above the contact point (D405: 7-50 cm, tilted)


def _pose_of(planner: Planner, node: int, cfg: PlannerConfig) -> np.ndarray:
    p, n, b = planner.state(node)
    return state_transform(p, n, b) @ state_camera(cfg.camera)


def test_a_visibility_target_out_of_view_is_explored_for_until_goal_states_appear_and_then_reached():
    """The paper's Olea case in miniature: the target starts beyond the D405's range from all of
    the mapped stem, so the mapped manifold holds no goal state. The robot climbs and turns
    towards it while its camera maps the stem ahead; once a mapped state sees the target the
    plan goes there, and the final camera pose sees it."""
    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    target = np.array([0.06, 0.0, 0.80])
    z = 0.03
    planner.set_map(trav[trav[:, 2] < z + SEES], obs, RES)
    node = planner.locate([0.0, -0.008, z], [0.0, -1.0, 0.0])
    cam0 = _pose_of(planner, node, cfg)[:3, 3]
    assert np.linalg.norm(cam0 - target) > cfg.visibility.max_range  # nothing can see it yet ...
    assert len(planner.goal_set(VisibilityGoal(tuple(target)))[0]) == 0  # ... from any mapped state
    h = RecedingHorizon(planner, cfg)
    t = 0
    h.on_map(t)
    h.on_pose(t, _pose_of(planner, node, cfg), "ok", t)
    out = h.set_goal("see", VisibilityGoal(tuple(target)), t)
    causes, dist = [out.status.cause], [np.linalg.norm(cam0 - target)]
    for _ in range(150):
        if h.state != "executing":
            break
        p, n, b = planner.state(out.plan.nodes[1])  # perfect execution
        planner.set_map(trav[trav[:, 2] < p[2] + SEES], obs, RES)  # the camera maps what lies ahead
        node = planner.locate(p, n, b)  # the same state in the new map version
        t += S
        h.on_action_status(out.actions[0].id, "done", "", t, t)
        h.on_map(t + 1)
        out = h.on_pose(t + 2, _pose_of(planner, node, cfg), "ok", t + 2)
        causes.append(out.status.cause)
        dist.append(np.linalg.norm(_pose_of(planner, node, cfg)[:3, 3] - target))
    assert h.state == "reached" and h.cause == PlannerCause.GOAL_REACHED, (h.state, h.reason)
    assert causes[0] == PlannerCause.EXPLORING and causes[-2] == PlannerCause.EXECUTING  # the plan finished it
    explored = [d for c, d in zip(causes, dist[1:]) if c == PlannerCause.EXPLORING]
    assert explored[-1] < dist[0] - 0.04  # exploring brought the camera towards the target
    assert max(np.diff(explored)) < 0.01  # ... step by step, not back and forth
    T = _pose_of(planner, node, cfg)
    assert in_frustum(T[None], target, cfg.camera)[0]
    assert not planner.voxels.segment_blocked(T[None, :3, 3], target, RES / 3, 1.5 * RES)[0]


def _line_graph():
    _, trav, obs = gt_map("bench_16mm", RES)
    planner = Planner()
    planner.set_map(trav[trav[:, 2] < 0.2], obs, RES)
    start = planner.locate([0.0, -0.008, 0.05], [0.0, -1.0, 0.0])
    return planner, start


def _towards(point) -> Scorer:
    return Scorer(lambda p, n, b: np.linalg.norm(p - np.asarray(point), axis=1))


def test_exploring_goes_to_the_reachable_state_that_scores_best_and_stops_where_nothing_is_better():
    planner, start = _line_graph()
    cfg = ExploreConfig()
    choice = explore(planner.graph, start, _towards([0.0, -0.008, 0.5]), cfg)
    assert choice is not None and choice.target_point[2] > 0.19  # the top of the mapped stem
    assert choice.score < choice.start_score - 0.1
    # the path is made of real edges of the graph, from the start
    assert choice.nodes[0] == start and len(choice.primitives) == len(choice.nodes) - 1
    for u, v, a in zip(choice.nodes[:-1], choice.nodes[1:], choice.primitives):
        assert planner.graph.node_succ[u, a] == v
    top = choice.nodes[-1]
    assert explore(planner.graph, top, _towards([0.0, -0.008, 0.5]), cfg) is None


def test_the_previous_target_is_kept_against_a_marginally_better_one():
    """Two near-equal places to go (a target straight above the stem's axis is as near from either
    side): the one chosen last step is kept, so the robot does not turn back and forth."""
    planner, start = _line_graph()
    cfg = ExploreConfig(margin_m=0.004)
    pts = planner.graph.manifold.points
    high = pts[pts[:, 2] > 0.18]
    a, b = high[np.argmin(high[:, 0])], high[np.argmax(high[:, 0])]  # both sides of the stem
    bias = {tuple(a): 0.0, tuple(b): -0.002}  # b is 2 mm "better": less than the margin

    def base(p, n, b_):
        j = np.full(len(p), 1.0)
        for q, extra in bias.items():
            j = np.where(np.linalg.norm(p - np.array(q), axis=1) < 1e-9, 0.1 + extra, j)
        return j
    scorer = Scorer(base)
    free = explore(planner.graph, start, scorer, cfg)
    assert free is not None and np.allclose(free.target_point, b)
    kept = explore(planner.graph, start, scorer, cfg, keep=a)
    assert kept is not None and np.allclose(kept.target_point, a)
    bias[tuple(b)] = -0.01  # clearly better: switch
    assert np.allclose(explore(planner.graph, start, Scorer(base), cfg, keep=a).target_point, b)


def test_camera_poses_helper_agrees_with_the_state_frame():
    # the visibility score uses the camera of each candidate state: same as the state's camera pose
    planner, start = _line_graph()
    p, n, b = planner.state(start)
    cfg = PlannerConfig()
    assert np.allclose(camera_poses(p, n, b, cfg.camera)[0], state_transform(p, n, b) @ state_camera(cfg.camera))
