"""The branch-transition test (gamma, epsilon): a switch that breaks the docking geometry is refused."""

from __future__ import annotations

import numpy as np

from services.planner.config import PlannerConfig
from services.planner.planner import Planner, StateGoal
from sim.docking import docking_value

RES = 0.002


def test_sideways_switch_is_refused_and_allowed_without_the_constraint(junction):
    _, trav, obs = junction
    on = Planner(PlannerConfig())
    on.set_map(trav, obs, RES)
    cfg_off = PlannerConfig()
    cfg_off.search.epsilon = 1.01  # |m . b'| <= 1 always: the docking test never refuses
    off = Planner(cfg_off)
    off.set_map(trav, obs, RES)
    assert on.graph.refused_docking.sum() > 0 and off.graph.refused_docking.sum() == 0
    # the same projections exist in both graphs; only the constraint differs
    assert np.array_equal(on.manifold.headings, off.manifold.headings)
    m = on.manifold
    # trunk states on the -y face at the junction: n ~ -y, b ~ +z; the branch leaves along +x = m
    i = np.flatnonzero((m.normals[:, 1] < -0.9) & (np.abs(m.headings[:, 2]) > 0.95)
                       & (m.points[:, 2] > 0.27) & (m.points[:, 2] < 0.31))
    cand = [(a, k) for a in i for k in range(4)
            if off.graph.succ[a, k] >= 0 and abs(m.headings[off.graph.succ[a, k], 0]) > 0.9]
    assert cand, "the map offers sideways switches at the junction"
    for a, k in cand:
        j = off.graph.succ[a, k]
        value = docking_value(m.headings[a], m.normals[a], m.headings[j])
        assert value >= on.config.search.epsilon  # the simulator's docking test fails too
        assert on.graph.succ[a, k] == -1 and on.graph.refused_docking[a, k]


def test_constrained_plan_reorients_before_the_junction(junction):
    """From the side face, reaching the top of the branch needs a crossing in the b-n plane
    (the paper's Olea manoeuvre): the constrained plan crosses with n away from the side."""
    _, trav, obs = junction
    results = {}
    for eps in (0.40, 1.01):
        cfg = PlannerConfig()
        cfg.search.epsilon = eps
        planner = Planner(cfg)
        planner.set_map(trav, obs, RES)
        r = planner.plan(planner.locate([0.0, -0.008, 0.05]), StateGoal([0.2, 0.0, 0.308], normal=[0, 0, 1]))
        assert r.status == "found", r.reason
        results[eps] = r
    for eps, r in results.items():
        b, n = r.headings, r.normals
        cross = int(np.argmax(np.abs(b[:, 0]) > 0.7))  # first state with the branch's heading
        m = np.cross(b[cross - 1], n[cross - 1])
        if eps == 0.40:
            assert abs(np.dot(m, b[cross])) < eps
            for k in range(len(b) - 1):
                if np.dot(b[k], b[k + 1]) < 0.995:
                    assert abs(np.dot(np.cross(b[k], n[k]), b[k + 1])) < eps
    length = {e: np.linalg.norm(np.diff(r.points, axis=0), axis=1).sum() for e, r in results.items()}
    assert length[0.40] >= length[1.01] - 1e-9  # the constraint can only make the path longer
