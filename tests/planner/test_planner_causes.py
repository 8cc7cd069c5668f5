"""Typed planner outcomes: the cause on the wire, and what the mission supervisor does per cause."""

from __future__ import annotations

import pytest

from app.mission_policy import MAP_GROWS, RECOVERABLE, Decision, Limits, decide
from common.errors import DecodeError
from common.messages import PlannerCause, PlannerStatus, decode_any


def test_the_cause_travels_and_an_unknown_one_is_one_clear_decode_error():
    msg = PlannerStatus(state="reached", reason="goal reached after 3 actions", cause=PlannerCause.GOAL_REACHED,
                        goal_id="g", step=3)
    back = PlannerStatus.decode(msg.encode())
    assert back.cause == PlannerCause.GOAL_REACHED and PlannerCause(back.cause) is PlannerCause.GOAL_REACHED
    assert PlannerStatus.decode(PlannerStatus(state="idle").encode()).cause == PlannerCause.NONE
    forged = msg.encode().replace(b"goal_reached", b"goal_reachex")
    assert forged != msg.encode()
    with pytest.raises(DecodeError, match="cause"):
        PlannerStatus.decode(forged)
    with pytest.raises(DecodeError, match="cause"):
        decode_any(forged)


LIMITS = Limits(max_resumes=2, unmapped_retries=1)


def _status(state: str, cause: PlannerCause) -> PlannerStatus:
    return PlannerStatus(state=state, reason="text nobody parses", cause=cause, goal_id="g")


@pytest.mark.parametrize("state, cause, expect", [
    ("reached", PlannerCause.GOAL_REACHED, Decision.REACHED),
    ("executing", PlannerCause.EXECUTING, Decision.CONTINUE),
    ("executing", PlannerCause.EXPLORING, Decision.CONTINUE),
    ("waiting", PlannerCause.MAP_STALE, Decision.CONTINUE),
    ("waiting", PlannerCause.TRACKING_LOST, Decision.CONTINUE),
    ("stopped", PlannerCause.TRACKING_LOST, Decision.RESEND),
    ("stopped", PlannerCause.MAP_STALE, Decision.RESEND),
    ("stopped", PlannerCause.ACTION_FAILED, Decision.RESEND),
    ("stopped", PlannerCause.START_OFF_MAP, Decision.RESEND),
    ("stopped", PlannerCause.ESTOP, Decision.GIVE_UP),
    ("stopped", PlannerCause.CANCELLED, Decision.GIVE_UP),
    ("stopped", PlannerCause.BUDGET_EXHAUSTED, Decision.GIVE_UP),
    ("unreachable", PlannerCause.NOT_YET_MAPPED, Decision.RESEND_WHEN_MAPPED),
    ("unreachable", PlannerCause.NO_GOAL_STATE, Decision.RESEND_WHEN_MAPPED),
    ("unreachable", PlannerCause.NO_PATH, Decision.RESEND_WHEN_MAPPED),
    ("unreachable", PlannerCause.BUDGET_EXHAUSTED, Decision.GIVE_UP),
])
def test_the_supervisor_decides_on_the_cause(state, cause, expect):
    assert decide(_status(state, cause), resumes=0, retries=0, limits=LIMITS) == expect


def test_the_supervisor_gives_up_when_its_re_sends_are_spent():
    for cause in RECOVERABLE:
        assert decide(_status("stopped", cause), resumes=2, retries=0, limits=LIMITS) == Decision.GIVE_UP
    for cause in MAP_GROWS:
        assert decide(_status("unreachable", cause), resumes=0, retries=1, limits=LIMITS) == Decision.GIVE_UP


def test_the_reason_text_does_not_change_a_decision():
    a = PlannerStatus(state="stopped", reason="tracking lost: no pose", cause=PlannerCause.BUDGET_EXHAUSTED)
    b = PlannerStatus(state="stopped", reason="gave up", cause=PlannerCause.TRACKING_LOST)
    assert decide(a, 0, 0, LIMITS) == Decision.GIVE_UP and decide(b, 0, 0, LIMITS) == Decision.RESEND
