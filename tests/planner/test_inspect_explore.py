"""An inspection whose reachable views gain nothing explores the stem instead of stopping.

Live, the camera maps leaves 15-30 cm ahead while the thin stem under them is mapped only near
the camera, so every reachable view's camera is beyond the pest range of any underside: the
planner's own coverage stayed 0.0 % and it stopped ``no_goal_state`` (the dracaena and tomato
missions). Here the map is grown so: stem voxels within 3 cm of where the camera has been,
leaves within 25 cm.
"""

from __future__ import annotations

import numpy as np
import pytest

from common.messages import PlannerCause
from services.planner.config import PlannerConfig
from services.planner.frames import state_camera, state_transform
from services.planner.horizon import RecedingHorizon
from services.planner.inspect import InspectGoal, Inspector
from services.planner.inspect_surface import Region
from services.planner.planner import Planner
from sim.groundtruth import plant_map
from sim.planner_scenes import leafy_stem

RES = 0.004
STEM_M = 0.03  # the thin stem is mapped only near the camera
S = 1_000_000_000
REGION = Region((-0.1, -0.1, 0.05), (0.1, 0.2, 0.3))


@pytest.fixture(scope="module")
def full():
    plant, _, start = leafy_stem()
    trav, obs = plant_map(plant, RES).clouds()
    return trav, obs, start


def _pose(planner: Planner, node: int, cfg: PlannerConfig) -> np.ndarray:
    return state_transform(*planner.state(node)) @ state_camera(cfg.camera)


class _GrowingMap:
    """Stem voxels within ``stem_m`` of the camera positions so far, leaf voxels within ``leaf_m``."""

    def __init__(self, trav, obs, stem_m: float, leaf_m: float) -> None:
        self.trav, self.obs, self.stem_m, self.leaf_m = trav, obs, stem_m, leaf_m
        self.cams: list[np.ndarray] = []

    def grow(self, planner: Planner) -> None:
        c = np.array(self.cams)
        near = [P[np.min(np.linalg.norm(P[:, None, :] - c[None], axis=2), axis=1) <= r]
                for P, r in ((self.trav, self.stem_m), (self.obs, self.leaf_m))]
        planner.set_map(near[0], near[1], RES)


def _run(full, goal: InspectGoal, max_steps: int):
    trav, obs, start_point = full
    cfg = PlannerConfig()
    cfg.horizon.ahead_s = 0.0
    planner = Planner(cfg)
    world = _GrowingMap(trav, obs, stem_m=STEM_M, leaf_m=0.25)
    world.cams.append(np.asarray(start_point, float))  # the robot stands on mapped stem
    world.grow(planner)
    node = planner.locate(start_point, [0.0, 1.0, 0.0])
    h = RecedingHorizon(planner, cfg)
    t = 0
    h.on_map(t)
    T = _pose(planner, node, cfg)
    world.cams.append(T[:3, 3])
    world.grow(planner)
    h.on_map(t)
    h.on_pose(t, _pose(planner, planner.locate(start_point, [0.0, 1.0, 0.0]), cfg), "ok", t)
    out = h.set_goal("explore", goal, t)
    steps, heights = 0, []
    while out.actions and out.actions[0].primitive != "STOP" and steps < max_steps:
        assert out.plan is not None and out.status.cause == PlannerCause.EXECUTING, out.status.reason
        p, n, b = planner.state(out.plan.nodes[1])
        heights.append(p[2])
        T = state_transform(p, n, b) @ state_camera(cfg.camera)
        world.cams.append(T[:3, 3])
        t += S // 2
        h.on_action_status(out.actions[0].id, "done", "", t, t)
        t += S // 10
        world.grow(planner)
        h.on_map(t)
        out = h.on_pose(t, T, "ok", t)
        steps += 1
    return h, out, planner, heights


def test_no_view_gains_yet_the_inspection_climbs_to_the_leaf_and_sees_its_underside(full):
    goal = InspectGoal(REGION, coverage_target=0.2, budget_s=1e4)
    h, out, planner, heights = _run(full, goal, max_steps=150)
    cov = h.inspector.coverage(planner)
    assert h.state == "reached" and out.status.cause == PlannerCause.COVERAGE_REACHED, h.reason
    assert cov.by_kind["leaf_underside"][0] > 50
    assert max(heights) > 0.10  # it climbed towards the leaf before any view of it gained


def test_a_plant_seen_from_everywhere_reachable_is_exhausted_and_says_so(full):
    """Every reachable state's camera already booked: nothing left to explore, a typed stop."""
    trav, obs, start_point = full
    cfg = PlannerConfig()
    planner = Planner(cfg)
    low = trav[trav[:, 2] < 0.12]
    planner.set_map(low, np.zeros((0, 3)), RES)  # a bare stem: no target but the stem itself
    ins = Inspector(InspectGoal(REGION), cfg)
    start = planner.locate(start_point, [0.0, 1.0, 0.0])
    assert ins.next_view(planner, start) is not None  # cameras not booked yet: it explores
    graph = planner.graph
    for node in range(len(graph)):
        p, n, b = planner.state(node)
        ins.observe(planner, ins.camera_poses(p[None], n[None], b[None])[0], force=True)
    assert ins.next_view(planner, start) is None
