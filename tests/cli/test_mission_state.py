"""The one mission-state line (issue 27): planner state and cause, goal, last action, SLAM tracking,
from ``app/mission_state.py``, and the same line in ``stembot up``, ``stembot status`` and the
mission's progress."""

from __future__ import annotations

import types

import numpy as np
import pytest

from app.live_feed import feed_mission_state, undeclare
from cli.live_table import LiveTable
from app.mission import MissionLog, progress_line
from app.mission_state import MissionStateTracker, mission_state_line
from cli.up import screen
from common.bus import MemoryBus
from common.keys import Keys
from common.messages import Action, ActionStatus, Goal, PlannerStatus, Pose, ServiceInfo

pytestmark = pytest.mark.timeout(60)


class FakeClock:
    def __init__(self) -> None:
        self.t = 50.0

    def __call__(self) -> float:
        return self.t


def _pose(state: str = "ok") -> Pose:
    return Pose(seq=1, stamp_ns=1, T_world_camera=np.eye(4), state=state)


def test_nothing_heard_yet_says_so():
    assert MissionStateTracker(clock=FakeClock()).line() == "planner ?, goal ?, last action ?, slam ?"


def test_the_line_has_state_cause_goal_action_and_tracking():
    clock = FakeClock()
    m = MissionStateTracker(clock=clock)
    m.on_message(Goal(id="g1", kind="state", point=np.array([-0.02, 0.01, 0.6])))
    m.on_message(PlannerStatus(state="waiting", reason="waiting for a fresh pose", goal_id="g1"))
    m.on_message(Action(id="a7", primitive="UP", magnitude=0.0075, duration_s=0.5))
    clock.t += 1.0
    m.on_message(ActionStatus(id="a7", state="done"))
    m.on_message(_pose("relocalised"))
    assert m.line() == ("planner waiting (waiting for a fresh pose), goal g1 (state -0.020 +0.010 +0.600 m), "
                        "last action UP 7.5 mm (done, 1 s ago), slam relocalised")


def test_old_parts_say_how_old():
    clock = FakeClock()
    m = MissionStateTracker(clock=clock)
    m.on_message(PlannerStatus(state="executing", goal_id="g2"))
    m.on_message(Action(id="a1", primitive="LEFT", magnitude=np.pi / 6))
    m.on_message(ActionStatus(id="other", state="failed"))  # not the last action's
    m.on_message(_pose())
    clock.t += 35.0
    line = m.line()
    assert "planner executing (last status 35 s ago)" in line
    assert "goal g2," in line  # the goal message itself was not heard: its id from the status
    assert "last action LEFT 30.0 deg (sent, 35 s ago)" in line
    assert line.endswith("slam ok (last pose 35 s ago)")


def test_cancel_clears_the_goal_and_planner_info_stands_in_for_a_status():
    m = MissionStateTracker(clock=FakeClock())
    m.on_message(ServiceInfo(name="planner", stamp_ns=1, stats={"state": "idle", "reason": ""}))
    m.on_message(ServiceInfo(name="slam", stamp_ns=1, stats={"state": "nonsense"}))  # only the planner's counts
    m.on_message(Goal(id="g3", kind="visibility", point=np.zeros(3)))
    assert m.line().startswith("planner idle, goal g3 (visibility +0.000 +0.000 +0.000 m)")
    m.on_message(Goal(id="cancel", kind="cancel", point=np.zeros(3)))
    m.on_message(PlannerStatus(state="idle", reason="cancelled"))
    assert m.line().startswith("planner idle (cancelled), goal none,")


def test_the_feed_decodes_the_bus_into_the_tracker():
    bus, keys = MemoryBus(), Keys("ms")
    m = MissionStateTracker()
    handles = feed_mission_state(bus, keys, m)
    try:
        bus.put(keys.topic("planner/status"), PlannerStatus(state="planning", goal_id="g4").encode())
        bus.put(keys.topic("slam/pose"), _pose("lost").encode())
        bus.put(keys.topic("cmd/action"), b"not a message")  # dropped, not raised
        bus.put(keys.topic("cmd/action"), Action(id="a2", primitive="DOWN", magnitude=0.002).encode())
        bus.put(keys.info("planner"), ServiceInfo(name="planner", stamp_ns=1, stats={"state": "idle"}).encode())
    finally:
        undeclare(handles)
    line = m.line()
    assert line.startswith("planner planning, goal g4, last action DOWN 2.0 mm (sent, 0 s ago), slam lost"), line


def test_up_status_and_progress_print_the_same_line():
    clock = FakeClock()
    log = MissionLog(state=MissionStateTracker(clock=clock))
    log.state.on_message(PlannerStatus(state="executing", reason="step 3", goal_id="m1"))
    log.state.on_message(_pose())
    expected = mission_state_line(log.state.snapshot())
    mission = types.SimpleNamespace(goal_kind="state", goal=np.zeros(3))
    assert f"0 actions, {expected}, moving 0%" in progress_line(log, mission, 12.0)
    assert f"mission: {expected}" in screen(LiveTable(clock=clock), log.state, ["slam restarted"]).splitlines()
    assert "  slam restarted" in screen(LiveTable(clock=clock), log.state, ["slam restarted"]).splitlines()
