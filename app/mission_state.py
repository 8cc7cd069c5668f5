"""The one line of mission state that ``stembot up``, ``stembot status`` and the mission's progress
line all print: the planner's state and cause, the current goal, the last action, SLAM tracking.

It lives here, in one place, so that the three never disagree about what the robot is doing.
``MissionStateTracker`` is pure (no bus, an injected clock): whoever subscribes decodes the
messages and hands them to ``on_message`` (``app/live_feed.py`` for the commands, the mission's
own subscriber for ``stembot demo``); ``mission_state_line`` turns a snapshot into text.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Callable

from common.messages import Action, ActionStatus, Goal, Message, PlannerStatus, Pose, ServiceInfo

Clock = Callable[[], float]


@dataclass(frozen=True)
class MissionStateConfig:
    """When a part of the line says how old it is: a repeated message that stopped coming means
    its sender is gone or cut off, and the last value alone would hide that."""

    pose_stale_s: float = 2.0      # slam/pose streams at the camera rate: 2 s without one is news
    status_stale_s: float = 5.0    # planner/status repeats every 1 s (services/planner/node.py)


@dataclass(frozen=True)
class Seen:
    """A message and when (on the tracker's clock) it arrived."""

    msg: Message
    at: float


@dataclass(frozen=True)
class MissionState:
    """A snapshot of the mission as seen on the bus; ``None``: nothing heard yet (the line says ``?``)."""

    now: float
    planner: Seen | None = None          # latest PlannerStatus
    planner_info: dict | None = None     # the planner's ServiceInfo stats (state/reason) before any status
    goal: Goal | None = None             # latest Goal sent to the planner (cancels clear it)
    action: Seen | None = None           # latest Action sent to the bridge (STOP included)
    action_status: ActionStatus | None = None  # the latest status of that action
    pose: Seen | None = None             # latest slam/pose


class MissionStateTracker:
    """Keeps the latest of each message the mission line needs; thread-safe (bus callbacks)."""

    def __init__(self, config: MissionStateConfig | None = None, clock: Clock = time.monotonic) -> None:
        self.config = config or MissionStateConfig()
        self._clock = clock
        self._lock = threading.Lock()
        self._planner: Seen | None = None
        self._planner_info: dict | None = None
        self._goal: Goal | None = None
        self._action: Seen | None = None
        self._action_status: ActionStatus | None = None
        self._pose: Seen | None = None

    def on_message(self, msg: Message) -> None:
        """Take any decoded message; those the line does not use are ignored."""
        now = self._clock()
        with self._lock:
            if isinstance(msg, PlannerStatus):
                self._planner = Seen(msg, now)
            elif isinstance(msg, Goal):
                self._goal = None if msg.kind == "cancel" else msg
            elif isinstance(msg, Action):
                if self._action is None or self._action.msg.id != msg.id:  # type: ignore[attr-defined]
                    self._action_status = None
                self._action = Seen(msg, now)
            elif isinstance(msg, ActionStatus):
                if self._action is not None and self._action.msg.id == msg.id:  # type: ignore[attr-defined]
                    self._action_status = msg
            elif isinstance(msg, Pose):
                self._pose = Seen(msg, now)
            elif isinstance(msg, ServiceInfo) and msg.name == "planner" and "state" in msg.stats:
                self._planner_info = {"state": msg.stats.get("state"), "reason": msg.stats.get("reason", ""),
                                      "cause": msg.stats.get("cause", "none")}

    def snapshot(self) -> MissionState:
        with self._lock:
            return MissionState(now=self._clock(), planner=self._planner, planner_info=self._planner_info,
                                goal=self._goal, action=self._action, action_status=self._action_status,
                                pose=self._pose)

    def line(self) -> str:
        return mission_state_line(self.snapshot(), self.config)


def _ago(seconds: float) -> str:
    return f"{seconds:.0f} s ago"


def _planner_part(s: MissionState, cfg: MissionStateConfig) -> str:
    if s.planner is not None:
        st: PlannerStatus = s.planner.msg  # type: ignore[assignment]
        text = f"planner {st.state}" + _cause_part(st.cause) + (f" ({st.reason})" if st.reason else "")
        age = s.now - s.planner.at
        return text + (f" (last status {_ago(age)})" if age > cfg.status_stale_s else "")
    if s.planner_info and s.planner_info.get("state"):
        reason = s.planner_info.get("reason") or ""
        return (f"planner {s.planner_info['state']}" + _cause_part(str(s.planner_info.get("cause") or "none"))
                + (f" ({reason})" if reason else ""))
    return "planner ?"


def _cause_part(cause: str) -> str:
    """The planner's typed cause after its state (nothing for "none", as before a goal)."""
    return "" if cause in ("", "none") else f" [{cause}]"


def _goal_part(s: MissionState) -> str:
    goal_id = s.planner.msg.goal_id if s.planner is not None else ""  # type: ignore[attr-defined]
    g = s.goal
    if g is not None and (not goal_id or g.id == goal_id):
        x, y, z = (float(v) for v in g.point)
        return f"goal {g.id} ({g.kind} {x:+.3f} {y:+.3f} {z:+.3f} m)"
    if s.planner is None:
        return "goal ?"  # neither a goal nor a planner status heard yet
    return f"goal {goal_id}" if goal_id else "goal none"


def _action_part(s: MissionState) -> str:
    if s.action is None:
        return "last action ?"  # none heard since this view started
    a: Action = s.action.msg  # type: ignore[assignment]
    if a.primitive in ("UP", "DOWN"):
        size = f" {a.magnitude * 1000:.1f} mm"
    elif a.primitive in ("LEFT", "RIGHT"):
        size = f" {math.degrees(a.magnitude):.1f} deg"
    else:
        size = ""
    done = s.action_status.state if s.action_status is not None else "sent"
    return f"last action {a.primitive}{size} ({done}, {_ago(s.now - s.action.at)})"


def _slam_part(s: MissionState, cfg: MissionStateConfig) -> str:
    if s.pose is None:
        return "slam ?"
    age = s.now - s.pose.at
    text = f"slam {s.pose.msg.state}"  # type: ignore[attr-defined]
    return text + (f" (last pose {_ago(age)})" if age > cfg.pose_stale_s else "")  # poses stopped: say since when


def mission_state_line(state: MissionState, config: MissionStateConfig | None = None) -> str:
    """``planner waiting (map update), goal g1 (state +0.000 +0.010 +0.600 m), last action UP
    7.5 mm (done, 1 s ago), slam ok``: the one rendering of the mission state."""
    cfg = config or MissionStateConfig()
    return ", ".join((_planner_part(state, cfg), _goal_part(state), _action_part(state), _slam_part(state, cfg)))
