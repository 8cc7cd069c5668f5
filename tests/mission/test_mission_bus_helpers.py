"""The supervisor's bus helpers shared by point-goal and inspection missions (``app/mission.py``)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from app.mission import MissionConfig, MissionLog, decoding, put_when_matched, wait_for_stack
from common.errors import StembotError
from common.messages import Pests


class _Pub:
    def __init__(self, matched_after: int | None):
        self.asks, self.matched_after, self.sent = 0, matched_after, []

    def matching(self) -> bool:
        self.asks += 1
        return self.matched_after is not None and self.asks > self.matched_after

    def put(self, payload: bytes) -> None:
        self.sent.append((self.asks, payload))


def test_a_payload_goes_out_as_soon_as_a_subscriber_matches():
    pub = _Pub(matched_after=2)
    put_when_matched(pub, b"goal")
    assert pub.sent == [(3, b"goal")]


def test_a_payload_goes_out_anyway_when_nobody_matches_in_time():
    pub = _Pub(matched_after=None)
    put_when_matched(pub, b"goal", wait_s=0.1)
    assert pub.sent == [(2, b"goal")]


def test_decoding_hands_over_good_messages_and_counts_bad_ones():
    got, bad = [], []
    cb = decoding(Pests, got.append, lambda: bad.append(1))
    good = Pests(stamp_ns=5)
    cb("k", good.encode())
    cb("k", b"\x00 not a message")
    assert [p.stamp_ns for p in got] == [5] and bad == [1]


class _Stack:
    def __init__(self, procs):
        self.procs = {name: None for name in procs}
        self.watched = 0

    def watch_once(self) -> None:
        self.watched += 1


def _bus(alive):
    return SimpleNamespace(alive=lambda key, timeout: [f"stembot/alive/{n}" for n in alive])


def test_the_stack_is_up_once_everyone_is_alive_with_a_pose_and_a_map():
    log = MissionLog()
    log.poses.append((0, 0, np.eye(4), "tracking", 0.0, 0.0))
    log.map_voxels = 10
    stack = _Stack(["slam", "mapper"])
    wait_for_stack(stack, _bus(["slam", "mapper", "bridge"]), SimpleNamespace(alive_all="*"), log,
                   MissionConfig(quiet=True, startup_timeout_s=5.0))
    assert stack.watched == 1


def test_a_stack_that_does_not_come_up_names_what_is_missing():
    log = MissionLog()
    cfg = MissionConfig(quiet=True, startup_timeout_s=0.3, out_dir="out/x")
    with pytest.raises(StembotError, match=r"not alive: mapper; poses: 0, map voxels: 0\); see out/x/logs"):
        wait_for_stack(_Stack(["slam", "mapper"]), _bus(["slam"]), SimpleNamespace(alive_all="*"), log, cfg)


def test_each_planner_status_of_the_goal_is_taken_once():
    """The planner repeats its status every second; the supervisor acts on each one once, and
    never on another goal's."""
    from app.mission import GoalStatuses, MissionLog
    from common.messages import PlannerStatus

    log = MissionLog()
    statuses = GoalStatuses("g")
    a = PlannerStatus(state="executing", goal_id="g", stamp_ns=1)
    log.planner += [(0.0, a), (0.1, PlannerStatus(state="reached", goal_id="other", stamp_ns=2)), (0.2, a)]
    assert statuses.take(log) == [a]
    b = PlannerStatus(state="reached", goal_id="g", stamp_ns=3)
    log.planner += [(0.3, a), (0.4, b)]
    assert statuses.take(log) == [b] and statuses.take(log) == []
