"""What the mission supervisor does with a planner status: decided on its typed cause only.

Like an operator, the supervisor re-sends the goal when the planner stopped for a reason that
goes away (a service restarted, tracking recovered, the map caught up), and a few times when
the live map may still grow the goal's states (``MAP_GROWS``); anything else ends the mission.
Pure: ``decide`` takes the status and the counters and returns a ``Decision``; the loop in
``app/mission.py`` acts on it and counts.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from common.messages import PlannerCause, PlannerStatus

RECOVERABLE = frozenset({PlannerCause.MAP_STALE, PlannerCause.TRACKING_LOST, PlannerCause.ACTION_FAILED,
                         PlannerCause.START_OFF_MAP})
"""Causes of "stopped" that go away by themselves (a service back, a pose again, the map under
the robot fused): the goal is re-sent, up to ``max_resumes`` times."""
MAP_GROWS = frozenset({PlannerCause.NOT_YET_MAPPED, PlannerCause.NO_GOAL_STATE, PlannerCause.NO_PATH})
"""Causes of "unreachable" that a growing live map can take back: the goal's stem (or a stem point
that sees the target) is not mapped yet, or not yet joined to the robot's stem by mapped voxels.
The planner explores for them itself; the goal is re-sent after a few fusions, a few times."""


class Decision(StrEnum):
    """The supervisor's answer to one planner status."""

    CONTINUE = "continue"        # the planner works on it (or waits): nothing to do
    REACHED = "reached"          # the mission is done
    RESEND = "resend"            # re-send the goal now (after a short pause)
    RESEND_WHEN_MAPPED = "resend_when_mapped"  # re-send after ``unmapped_wait_s``, when the map has grown
    GIVE_UP = "give_up"          # the mission ends, not reached


@dataclass(frozen=True)
class Limits:
    """How often the supervisor re-sends (``MissionConfig.max_resumes``, ``unmapped_retries``)."""

    max_resumes: int = 20
    unmapped_retries: int = 5


def decide(status: PlannerStatus, resumes: int, retries: int, limits: Limits) -> Decision:
    """The decision for ``status`` given the re-sends made so far (``resumes`` after a stop,
    ``retries`` after an unreachable)."""
    cause = PlannerCause(status.cause)
    if status.state == "reached":
        return Decision.REACHED
    if status.state == "unreachable":
        return Decision.RESEND_WHEN_MAPPED if cause in MAP_GROWS and retries < limits.unmapped_retries \
            else Decision.GIVE_UP
    if status.state == "stopped":
        return Decision.RESEND if cause in RECOVERABLE and resumes < limits.max_resumes else Decision.GIVE_UP
    return Decision.CONTINUE
