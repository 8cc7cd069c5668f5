"""No-progress detection and the approach's hysteresis (services/planner/progress.py), alone and
in the receding horizon: an action that does not move the robot is not sent for ever, and the
approach rule cannot flip between approaching and planning at every step."""

from __future__ import annotations

import numpy as np

from common.messages import PlannerCause
from planner_fixtures import gt_map
from services.planner.config import PlannerConfig
from services.planner.frames import state_camera, state_transform
from services.planner.horizon import RecedingHorizon
from services.planner.planner import Planner, StateGoal
from services.planner.progress import ApproachLatch, Patience, StuckMonitor

RES = 0.004
S = 1_000_000_000
N0 = np.array([0.0, -1.0, 0.0])


def test_a_primitive_that_does_not_move_the_robot_is_reported_and_one_that_moves_it_is_not():
    m = StuckMonitor(window=3, fraction=0.25)
    p = np.zeros(3)
    assert m.pose(0, p, N0) is None
    for k in range(1, 3):
        m.done("LEFT", 0.3, k * 10)
        assert m.pose(k * 10 + 1, p, N0) is None  # two are not yet a pattern
    m.done("LEFT", 0.3, 30)
    assert m.pose(31, p + 1e-4, N0) == "LEFT"
    # turning: the normal rotates by about the commanded angle each time
    m = StuckMonitor(window=3, fraction=0.25)
    m.pose(0, p, N0)
    for k in range(1, 6):
        m.done("LEFT", 0.3, k * 10)
        a = 0.3 * k
        assert m.pose(k * 10 + 1, p, np.array([np.sin(a), -np.cos(a), 0.0])) is None
    # climbing: moves along b
    m = StuckMonitor(window=3, fraction=0.25)
    m.pose(0, p, N0)
    for k in range(1, 6):
        m.done("UP", 0.006, k * 10)
        assert m.pose(k * 10 + 1, p + [0, 0, 0.006 * k], N0) is None
    # mixed primitives are no pattern, and a pose older than the done does not count
    m = StuckMonitor(window=3, fraction=0.25)
    m.pose(0, p, N0)
    for k, prim in enumerate(("UP", "LEFT", "UP", "LEFT"), 1):
        m.done(prim, 0.3, k * 10)
        assert m.pose(k * 10 - 1, p, N0) is None and m.pose(k * 10 + 1, p, N0) is None


def test_the_approach_latch_does_not_flip_between_its_thresholds():
    latch = ApproachLatch(on_map_m=0.010, off_map_m=0.020)
    assert latch.update(0.15) is True  # off the map: approach
    jitter = [0.018, 0.012, 0.019, 0.011, 0.017]
    assert all(latch.update(x) for x in jitter)  # between the thresholds: still approaching
    assert latch.update(0.009) is False  # on the map: plan
    assert not any(latch.update(x) for x in jitter)  # ... and keeps planning there
    assert latch.update(0.025) is True


def test_patience_counts_steps_since_the_last_real_improvement():
    p = Patience(eps=0.002)
    assert [p.step(v) for v in (0.30, 0.25, 0.249, 0.2495, 0.20)] == [0, 0, 1, 2, 0]


def _pose(p, n, b, cfg):
    return state_transform(np.asarray(p, float), n, b) @ state_camera(cfg.camera)


def test_the_approach_rule_does_not_oscillate_with_the_plan_at_the_edge_of_the_map():
    """Once on the map the robot plans, also where the next pose puts it 10-20 mm off mapped stem
    (SLAM jitter, a step DOWN at the lower edge of the map, a late pose under load): it does not
    go back to approaching until it is off the map (a DOWN/UP limit cycle was seen)."""
    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    cfg.horizon.stuck_window = 50  # this test is about the approach alone
    planner = Planner(cfg)
    planner.set_map(trav[trav[:, 2] > 0.15], obs, RES)
    b = np.array([0.0, 0.0, 1.0])
    edge = planner.state(planner.locate([0.0, -0.008, 0.152], N0, b))[0]
    h = RecedingHorizon(planner, cfg)
    t = 0
    h.on_map(t)
    z = edge[2] - 0.05
    h.on_pose(t, _pose([0.0, -0.008, z], N0, b, cfg), "ok", t)
    out = h.set_goal("edge", StateGoal(edge + [0.0, 0.0, 0.06], normal=N0), t)
    causes = [out.status.cause]
    jitter = iter([0.012, 0.018, 0.013, 0.019, 0.012, 0.017])
    for _ in range(30):
        assert h.state == "executing" and out.actions
        a = out.actions[0]
        z += a.magnitude if a.primitive == "UP" else -a.magnitude if a.primitive == "DOWN" else 0.0
        if causes[-1] == PlannerCause.EXECUTING:  # on the map: the next poses land 12-19 mm below it
            below = next(jitter, None)
            if below is None:
                break
            z = edge[2] - below
        t += S
        h.on_action_status(a.id, "done", "", t, t)
        h.on_map(t + 1)
        out = h.on_pose(t + 2, _pose([0.0, -0.008, z], N0, b, cfg), "ok", t + 2)
        causes.append(out.status.cause)
    first_plan = causes.index(PlannerCause.EXECUTING)
    assert first_plan > 0 and set(causes[:first_plan]) == {PlannerCause.EXPLORING}  # it approached first
    assert set(causes[first_plan:]) == {PlannerCause.EXECUTING}, causes  # and then only planned


def test_an_action_that_does_not_move_the_robot_is_banned_there_and_then_it_is_an_action_failure():
    """The simulator ignores a yaw while the robot is in a junction transition or without
    contact: the robot turned LEFT for ever with the camera standing still. After a few such
    actions the planner no longer plans that primitive there (it tries another way), and when
    nothing moves the robot it stops with action_failed instead of spinning."""
    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav, obs, RES)
    start = planner.locate([0.0, -0.008, 0.10], N0)
    p, n, b = planner.state(start)
    h = RecedingHorizon(planner, cfg)
    t = 0
    h.on_map(t)
    h.on_pose(t, _pose(p, n, b, cfg), "ok", t)
    out = h.set_goal("round", StateGoal([0.0, 0.008, 0.10], normal=[0.0, 1.0, 0.0]), t)  # the far side
    first = out.actions[0].primitive
    assert first in ("LEFT", "RIGHT")
    sent = [first]
    for _ in range(40):
        if h.state != "executing":
            break
        t += S
        if out.actions:
            h.on_action_status(out.actions[0].id, "done", "", t, t)
        h.on_map(t + 1)
        out = h.on_pose(t + 2, _pose(p, n, b, cfg), "ok", t + 2)  # the robot never moves
        if out.actions and out.actions[0].primitive != "STOP":
            sent.append(out.actions[0].primitive)
    w = cfg.horizon.stuck_window
    assert sent[:w] == [first] * w and sent[w] != first  # banned after `window`: another way
    assert h.state == "stopped" and h.cause == PlannerCause.ACTION_FAILED, (h.state, h.reason)
    assert len(sent) <= w * cfg.horizon.stuck_max_bans + 1


def test_an_action_that_stalls_is_banned_on_that_side_and_the_robot_yaws_round_and_climbs_on():
    """A knot above the torque limit stalls UP (the bridge: ``failed``, motor stall, after
    ``running``). Seen live on olea: the planner stopped, the supervisor re-sent the goal and the
    same UP stalled again, 20 times. Now UP is banned there on that side of the stem, the planner
    replans from a newer pose, turns round the stem and climbs on the far side; the same goal
    re-sent keeps the ban, a new goal does not."""
    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    planner = Planner(cfg)
    planner.set_map(trav, obs, RES)
    p, n, b = planner.state(planner.locate([0.0, -0.008, 0.10], N0))
    h = RecedingHorizon(planner, cfg)
    t = 0
    h.on_map(t)
    h.on_pose(t, _pose(p, n, b, cfg), "ok", t)
    goal = StateGoal([0.0, -0.008, 0.25])
    out = h.set_goal("knot", goal, t)
    assert out.actions[0].primitive == "UP"
    t += S
    h.on_action_status(out.actions[0].id, "running", "", t, t)
    out = h.on_action_status(out.actions[0].id, "failed", "motor stall (torque limit)", t + 1, t + 1)
    assert h.state == "executing" and h.cause != PlannerCause.ACTION_FAILED, (h.state, h.reason)
    assert not [a for a in out.actions if a.primitive != "STOP"]  # nothing new before a newer pose
    h.on_map(t + 2)
    out = h.on_pose(t + 3, _pose(p, n, b, cfg), "ok", t + 3)  # the robot stands at the knot
    assert out.actions and out.actions[0].primitive in ("LEFT", "RIGHT"), (h.reason, out.actions)
    # the same goal re-sent (the supervisor's resume) still avoids the knot; a new goal forgets it
    h.cancel(t + 4)  # stopped (an operator, a service restart) ...
    out = h.set_goal("knot", goal, t + 4)  # ... and re-sent
    assert out.actions and out.actions[0].primitive in ("LEFT", "RIGHT"), (h.reason, out.actions)
    fresh = RecedingHorizon(planner, cfg)
    fresh._bans = list(h._bans)
    fresh.on_map(t + 4)
    fresh.on_pose(t + 4, _pose(p, n, b, cfg), "ok", t + 4)
    assert fresh.set_goal("other", goal, t + 5).actions[0].primitive == "UP"
    # executed as planned: the robot turns until it is clear of the knot's side, then climbs
    n_stall, sent = n.copy(), []
    for _ in range(12):
        if not out.actions or h.state != "executing":
            break
        a = out.actions[0]
        sent.append(a.primitive)
        if a.primitive == "UP":
            break
        assert out.plan is not None and len(out.plan.points) > 1
        p, n, b = out.plan.points[1], out.plan.normals[1], out.plan.headings[1]
        t += S
        h.on_action_status(a.id, "running", "", t, t)
        h.on_action_status(a.id, "done", "", t + 1, t + 1)
        h.on_map(t + 2)
        out = h.on_pose(t + 3, _pose(p, n, b, cfg), "ok", t + 3)
    assert sent and sent[-1] == "UP", sent
    assert np.degrees(np.arccos(np.clip(n @ n_stall, -1, 1))) > cfg.horizon.stall_ban_deg


def test_a_stall_ban_covers_its_side_of_the_stem_only():
    from services.planner.progress import Ban
    ban = Ban((0.0, -0.008, 0.1), "UP", 0.015, tuple(N0), 75.0)
    assert ban.covers(np.array([0.0, -0.008, 0.105]), N0)
    assert not ban.covers(np.array([0.0, -0.008, 0.105]), np.array([0.0, 1.0, 0.0]))  # the far side
    assert not ban.covers(np.array([0.0, -0.008, 0.13]), N0)  # beyond its radius
    assert Ban((0.0, -0.008, 0.1), "UP", 0.015).covers(np.array([0.0, -0.008, 0.105]), np.array([1.0, 0, 0]))


def test_an_approach_whose_steps_all_go_out_ahead_ends_on_the_map():
    """Sending ahead (``horizon.ahead_s``), every step is planned from a predicted pose. The
    approach latch was only read there, never updated: live on olea the robot approached for 89
    steps, on mapped stem from the 19th, until a knot stalled it 33 cm up. Now the latch follows
    the predicted state of each step sent, and the robot plans once it is on the map."""
    _, trav, obs = gt_map("bench_16mm", RES)
    cfg = PlannerConfig()
    cfg.horizon.stuck_window = 50
    planner = Planner(cfg)
    planner.set_map(trav[trav[:, 2] > 0.15], obs, RES)
    b = np.array([0.0, 0.0, 1.0])
    h = RecedingHorizon(planner, cfg)
    t, z = 0, 0.10
    h.on_map(t)
    h.on_pose(t, _pose([0.0, -0.008, z], N0, b, cfg), "ok", t)
    out = h.set_goal("climb", StateGoal([0.0, -0.008, 0.32]), t)
    running = out.actions[0]
    assert out.status.cause == PlannerCause.EXPLORING  # off the map: the approach
    dur = int(cfg.horizon.action_duration_s * S)
    ahead_causes, ahead_z = [], []
    for _ in range(30):
        assert running.primitive == "UP", running
        h.on_action_status(running.id, "running", "", t, t)
        mid = t + dur // 3  # a pose a third into the motion: the next step is planned ahead from it
        h.on_map(mid)
        out = h.on_pose(mid, _pose([0.0, -0.008, z + running.magnitude / 3], N0, b, cfg), "ok", mid)
        queued = [a for a in out.actions if a.ahead]
        assert queued, h.reason  # every step goes out ahead, as in the live run
        ahead_causes.append(out.status.cause)
        ahead_z.append(z + running.magnitude)
        t += dur
        z += running.magnitude
        h.on_action_status(running.id, "done", "", t, t)  # the queued one runs now
        running = queued[0]
        if z > 0.22:
            break
    on_map = [c for c, zz in zip(ahead_causes, ahead_z) if zz > 0.15 + 0.01 + 0.0075]
    assert on_map and set(on_map) == {PlannerCause.EXECUTING}, list(zip(ahead_z, ahead_causes))
