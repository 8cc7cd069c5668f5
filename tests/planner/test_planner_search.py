"""A*: unreachable goals are reported (bounded, not retried), engines agree, options work."""

from __future__ import annotations

import numpy as np
import pytest

from planner_fixtures import gt_map
from services.planner.astar import astar, have_compiled
from services.planner.config import PlannerConfig
from services.planner.errors import PlannerInputError
from services.planner.goals import GoalStates, goal_mask, paper_heuristic
from services.planner.planner import Planner, StateGoal

RES = 0.002


@pytest.fixture(scope="module")
def two_stems():
    """The 16 mm bench plus a second, separate stem 10 cm away: its top cannot be reached."""
    _, trav, obs = gt_map("bench_16mm", RES)
    other = trav[trav[:, 2] < 0.3] + np.array([0.1, 0.0, 0.0])
    return np.concatenate([trav, other]), obs


def test_goal_on_a_disconnected_stem_is_unreachable_and_the_search_ends(two_stems):
    trav, obs = two_stems
    planner = Planner()
    planner.set_map(trav, obs, RES)
    start = planner.locate([0.0, -0.008, 0.05])
    result = planner.plan(start, StateGoal([0.1, -0.008, 0.25]))
    assert result.status == "unreachable"
    assert "every state reachable from the start was searched" in result.reason
    # the search exhausted the start's component (both sign combinations of its centroids at most)
    first_stem = int(np.sum(trav[:, 0] < 0.05))
    assert 0 < result.expansions <= 4 * first_stem


def test_graph_heuristic_proves_unreachable_without_searching(two_stems):
    trav, obs = two_stems
    cfg = PlannerConfig()
    cfg.search.heuristic = "graph"
    planner = Planner(cfg)
    planner.set_map(trav, obs, RES)
    result = planner.plan(planner.locate([0.0, -0.008, 0.05]), StateGoal([0.1, -0.008, 0.25]))
    assert result.status == "unreachable" and result.expansions == 0


def test_goal_off_the_map_and_budget_exhaustion(two_stems):
    trav, obs = two_stems
    planner = Planner()
    planner.set_map(trav, obs, RES)
    start = planner.locate([0.0, -0.008, 0.05])
    far = planner.plan(start, StateGoal([1.0, 1.0, 1.0]))
    assert far.status == "unreachable" and "within d_goal" in far.reason and far.expansions == 0
    cfg = PlannerConfig()
    cfg.search.max_expansions = 50
    tight = Planner(cfg)
    tight.set_map(trav, obs, RES)
    r = tight.plan(tight.locate([0.0, -0.008, 0.05]), StateGoal([0.0, -0.008, 0.45]))
    assert r.status == "unreachable" and "50 expansions" in r.reason


def test_start_off_the_map_raises(two_stems):
    trav, obs = two_stems
    planner = Planner()
    planner.set_map(trav, obs, RES)
    with pytest.raises(PlannerInputError, match="not on the map"):
        planner.locate([0.5, 0.5, 0.5])
    with pytest.raises(PlannerInputError):
        Planner().locate([0, 0, 0])  # no map yet
    for bad in ([0.0, 0.0, 0.0], [np.nan, 1.0, 0.0], [1.0, 0.0]):  # a start normal is a direction
        with pytest.raises(PlannerInputError, match="start normal"):
            planner.locate([0.0, -0.008, 0.05], bad)


def test_at_goal_already():
    _, trav, obs = gt_map("bench_16mm", RES)
    planner = Planner()
    planner.set_map(trav, obs, RES)
    r = planner.plan(planner.locate([0.0, -0.008, 0.2]), StateGoal([0.0, -0.008, 0.205]))
    assert r.status == "at_goal" and r.primitives == [] and r.ok


@pytest.mark.skipif(not have_compiled(), reason="numba not installed")
def test_compiled_and_python_engines_give_the_same_plan():
    _, trav, obs = gt_map("bench_junction90", RES)
    planner = Planner()
    planner.set_map(trav, obs, RES)
    start = planner.locate([0.0, -0.008, 0.05])
    goals = GoalStates.single(StateGoal([0.24, 0.0, 0.292]))
    mask = goal_mask(planner.graph, goals, 0.01)
    h = paper_heuristic(planner.graph, goals, 1.0)
    a = astar(planner.graph, start, mask, h, engine="python")
    b = astar(planner.graph, start, mask, h, engine="compiled")
    assert a.found and b.found
    assert a.nodes == b.nodes and a.primitives == b.primitives and a.expansions == b.expansions


def test_heuristic_heading_term_and_goal_signs():
    _, trav, obs = gt_map("bench_16mm", RES)
    planner = Planner()
    planner.set_map(trav, obs, RES)
    g = planner.graph
    i = int(np.argmin(np.linalg.norm(trav - [0.0, -0.008, 0.3], axis=1)))
    goals = GoalStates.single(StateGoal(trav[i], normal=g.manifold.normals[i], heading=g.manifold.headings[i]))
    h = paper_heuristic(g, goals, 1.0)
    mask = goal_mask(g, goals, 0.01)
    assert h[4 * i] == pytest.approx(0.0, abs=1e-6)          # same place, same heading
    assert h[4 * i + 1] == pytest.approx(np.pi, abs=1e-6)    # heading reversed: + w_theta * pi
    assert mask[4 * i] and not mask[4 * i + 1] and not mask[4 * i + 2]  # b and n must agree


def test_weighted_astar_expands_less():
    _, trav, obs = gt_map("bench_33mm", RES)
    res = {}
    for w in (1.0, 2.0):
        cfg = PlannerConfig()
        cfg.search.weight = w
        planner = Planner(cfg)
        planner.set_map(trav, obs, RES)
        res[w] = planner.plan(planner.locate([0.0165, 0.0, 0.05]), StateGoal([-0.0165, 0.0, 0.45]))
        assert res[w].status == "found"
    assert res[2.0].expansions < res[1.0].expansions


@pytest.mark.parametrize("plant,radius", [("bench_16mm", 0.008), ("bench_20mm", 0.010)])
def test_turns_carry_the_stem_radius_and_a_steady_angle(plant, radius):
    """A LEFT/RIGHT action's radius is the stem's (the bridge times the turn with it, so the yaw
    wheels drive the step's length along the bark), and its angle is the step over that radius:
    no edge's normal noise becomes a 90-degree turn."""
    _, trav, obs = gt_map(plant, RES)
    planner = Planner()
    planner.set_map(trav, obs, RES)
    g = planner.graph
    mid = np.flatnonzero((trav[:, 2] > 0.08) & (trav[:, 2] < 0.25))  # away from the ends
    r = g.radius[mid]
    assert abs(np.median(r) - radius) < 0.25 * radius, np.median(r)
    node = 4 * int(mid[len(mid) // 2])
    for prim in (2, 3):  # LEFT, RIGHT
        i, d = node >> 2, g.node_dirs[node, prim]
        assert g.radius_of(node, prim) == pytest.approx(g.radius[i])
        assert g.magnitude_of(node, prim) == pytest.approx(g.cost[i, d] / g.radius[i])
    turns = g.magnitude[mid][:, 2:]
    assert turns.max() < np.radians(60)
    assert g.radius_of(node, 0) == 0.0  # UP


def test_a_target_no_stem_point_sees_yet_is_explored_towards_along_the_mapped_stem():
    """A visibility target beyond the camera's range from all of the mapped stem (the paper's
    Olea and Monstera targets start 0.56 m away): the plan says not yet mapped, and exploring
    climbs the mapped stem towards it (so the camera maps what lies beyond); standing at the
    top of the mapped stem, nothing reachable is nearer to a view, and exploring says so."""
    from common.messages import PlannerCause
    from services.planner.goals import VisibilityGoal

    _, trav, obs = gt_map("bench_16mm", RES)
    low = trav[trav[:, 2] < 0.12]
    planner = Planner()
    planner.set_map(low, obs[obs[:, 2] < 0.12], RES)
    target = VisibilityGoal((0.03, 0.0, 0.75))  # > 0.5 m from every mapped stem point
    start = planner.locate([0.0, -0.008, 0.03])
    result = planner.plan(start, target)
    assert result.status == "unreachable" and result.cause == PlannerCause.NOT_YET_MAPPED
    explored = planner.explore(start, target, result)
    assert explored is not None and explored.status == "found" and explored.cause == PlannerCause.EXPLORING
    assert explored.points[-1][2] > 0.1 and "UP" in explored.primitives
    assert explored.explored.score < explored.explored.start_score
    top = planner.locate(explored.points[-1], explored.normals[-1], explored.headings[-1])
    assert planner.explore(top, target, planner.plan(top, target)) is None
