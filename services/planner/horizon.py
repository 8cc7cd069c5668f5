"""Receding-horizon execution (paper, "Receding Horizon Re-planning"), as a pure state machine.

On a goal it plans from the newest pose and sends only the first action of the plan. It then
waits for that action's status ``done`` and for a pose newer than that, and plans again from
the new pose, so drift and slip are corrected at every step. It stops, and says why, when:

* the goal is reached (the start state already satisfies the goal test): ``reached``;
* no plan exists (no goal state, or every reachable state searched): ``unreachable``, reported
  once and not retried until a new goal arrives;
* the map is older than ``map_stale_s`` while a goal is active: ``stopped`` / "map stale";
* SLAM reports tracking ``lost``, or no newer pose arrives within ``pose_stale_s`` after an
  action: ``stopped`` / "tracking lost";
* the action is ``failed`` or ``rejected``, or no ``done`` comes within ``action_timeout_s``:
  ``stopped`` / "action failed";
* the goal is cancelled, or ``max_steps`` actions were sent: ``stopped``.

Every input is a method taking the current time (ns); every method returns the ``Output`` to
publish, so the node only translates messages and a test drives it with plain calls.
No I/O, no Zenoh, no clock of its own.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from services.planner.config import PlannerConfig
from services.planner.errors import PlannerInputError
from services.planner.frames import state_from_camera_pose
from services.planner.goals import StateGoal, VisibilityGoal
from services.planner.planner import Planner, PlanResult

ACTIVE = ("planning", "executing", "waiting")


@dataclass
class ActionCommand:
    """An action to send on ``cmd/action`` (magnitude: metres for UP/DOWN, radians for LEFT/RIGHT)."""

    id: str
    primitive: str
    magnitude: float
    duration_s: float


@dataclass
class StatusReport:
    """The planner's state for ``planner/status``."""

    state: str
    reason: str
    goal_id: str
    step: int


@dataclass
class Output:
    """What one input produced."""

    actions: list[ActionCommand] = field(default_factory=list)
    plan: PlanResult | None = None
    status: StatusReport | None = None


class RecedingHorizon:
    """Plan, send the first action, wait for done + a newer pose, replan."""

    def __init__(self, planner: Planner, config: PlannerConfig | None = None, id_prefix: str = "plan") -> None:
        self.planner = planner
        self.config = config or planner.config
        self.state = "idle"
        self.reason = ""
        self.goal_id = ""
        self.goal: StateGoal | VisibilityGoal | None = None
        self.step = 0
        self._ids = itertools.count(1)
        self._prefix = id_prefix
        self._pose: tuple[int, np.ndarray] | None = None  # (stamp_ns, T_world_camera)
        self._map_ns: int | None = None
        self._goal_ns = 0
        self._action: ActionCommand | None = None
        self._sent_ns = 0
        self._done_ns: int | None = None  # set when the action is done, cleared by the replan
        self.last_plan: PlanResult | None = None

    # -- inputs -------------------------------------------------------------------------------
    def set_goal(self, goal_id: str, goal: StateGoal | VisibilityGoal, now_ns: int) -> Output:
        """A new goal replaces the old one; any action in flight is allowed to finish first."""
        self.goal_id, self.goal, self.step = goal_id, goal, 0
        self._goal_ns = now_ns
        if self._action is not None and self._done_ns is None:
            return self._set("executing", "new goal; waiting for the action in flight")
        self._action = None
        self._done_ns = None
        return self._try_plan(now_ns)

    def cancel(self, now_ns: int, reason: str = "cancelled") -> Output:
        """Drop the goal and stop the robot."""
        out = self._stop("stopped", reason, send_stop=self.state in ACTIVE)
        self.goal = None
        return out

    def on_map(self, now_ns: int) -> Output:
        """The planner's map was updated (the node already called ``planner.set_map``)."""
        self._map_ns = now_ns
        if self.state == "waiting" and self._action is None:
            return self._try_plan(now_ns)
        return Output()

    def on_pose(self, stamp_ns: int, T_world_camera: np.ndarray, tracking: str, now_ns: int) -> Output:
        """A SLAM pose (capture time ``stamp_ns``, tracking state ok / lost / relocalised)."""
        if tracking == "lost":
            self._pose = None
            if self.state in ACTIVE:
                return self._stop("stopped", "tracking lost: SLAM reports the pose as lost", send_stop=True)
            return Output()
        self._pose = (int(stamp_ns), np.asarray(T_world_camera, float))
        if self.state == "waiting" and self._action is None:
            return self._try_plan(now_ns)
        if self._done_ns is not None and stamp_ns > self._done_ns:
            return self._try_plan(now_ns)
        return Output()

    def on_action_status(self, action_id: str, state: str, reason: str, stamp_ns: int, now_ns: int) -> Output:
        """``cmd/status`` for an action; statuses of other actions are ignored."""
        if self._action is None or action_id != self._action.id:
            return Output()
        if state in ("failed", "rejected"):
            self._action = None
            if self.goal is None:
                return Output()
            return self._stop("stopped", f"action failed: {action_id} {state}" + (f" ({reason})" if reason else ""),
                              send_stop=False)
        if state == "done":
            self._done_ns = max(int(stamp_ns), self._sent_ns) if stamp_ns else max(now_ns, self._sent_ns)
            if self.goal is None:
                self._action = None
                return Output()
            if self._pose is not None and self._pose[0] > self._done_ns:
                return self._try_plan(now_ns)
            return self._set("executing", "action done; waiting for a newer pose")
        return Output()

    def tick(self, now_ns: int) -> Output:
        """Time-based checks: action timeout, missing pose after an action, stale map."""
        h = self.config.horizon
        if self.state not in ACTIVE:
            return Output()
        since_map = now_ns - (self._map_ns if self._map_ns is not None else self._goal_ns)
        if since_map > h.map_stale_s * 1e9:
            what = "no map received" if self._map_ns is None else "no map update"
            return self._stop("stopped", f"map stale: {what} for {since_map / 1e9:.1f} s", send_stop=True)
        if self._action is not None and self._done_ns is None and now_ns - self._sent_ns > h.action_timeout_s * 1e9:
            return self._stop("stopped", f"action failed: no 'done' for {self._action.id} within "
                              f"{h.action_timeout_s:g} s", send_stop=True)
        if self._done_ns is not None and now_ns - max(self._done_ns, self._sent_ns) > h.pose_stale_s * 1e9:
            return self._stop("stopped", f"tracking lost: no pose newer than the action within {h.pose_stale_s:g} s",
                              send_stop=False)
        if self.state == "waiting" and self._pose is None and now_ns - self._goal_ns > h.pose_stale_s * 1e9:
            return self._stop("stopped", f"tracking lost: no pose within {h.pose_stale_s:g} s of the goal",
                              send_stop=False)
        return Output()

    # -- internals ----------------------------------------------------------------------------
    def _try_plan(self, now_ns: int) -> Output:
        if self.goal is None:
            return Output()
        if self._pose is None:
            return self._set("waiting", "waiting for a pose")
        if self.planner.graph is None or self._map_ns is None:
            return self._set("waiting", "waiting for a map")
        if self.step >= self.config.horizon.max_steps:
            return self._stop("stopped", f"gave up after {self.step} actions", send_stop=False)
        p, n, b = state_from_camera_pose(self._pose[1], self.config.camera)
        try:
            start = self.planner.locate(p, n, b)
        except PlannerInputError as exc:
            ahead = self._mapped_stem_ahead(p, b)
            if ahead is None:
                return self._stop("stopped", f"start not on the map: {exc}", send_stop=False)
            return self._send(now_ns, "UP", min(ahead, self._max_step()), f"approach: mapped stem {ahead * 1000:.0f} mm ahead")
        result = self.planner.plan(start, self.goal, near_to=p)
        self.last_plan = result
        self._done_ns = None
        if result.status == "at_goal":
            out = self._stop("reached", f"goal reached after {self.step} actions", send_stop=False)
            out.plan = result
            return out
        if result.status != "found":
            out = self._stop("unreachable", result.reason, send_stop=False)
            out.plan = result
            return out
        out = self._send(now_ns, result.primitives[0], float(result.magnitudes[0]),
                         f"{len(result.primitives)} actions to go, {result.planning_ms:.1f} ms")
        out.plan = result
        return out

    def _send(self, now_ns: int, primitive: str, magnitude: float, why: str) -> Output:
        action = ActionCommand(f"{self._prefix}-{self.goal_id}-{next(self._ids)}", primitive, magnitude,
                               self.config.horizon.action_duration_s)
        self._action, self._sent_ns, self._done_ns = action, now_ns, None
        self.step += 1
        out = self._set("executing", f"step {self.step}: {primitive} {magnitude:.4f} ({why})")
        out.actions.append(action)
        return out

    def _max_step(self) -> float:
        """One UP action's length: the planner's linear step."""
        return self.config.search.delta_l_voxels * self.planner.resolution

    def _mapped_stem_ahead(self, p: np.ndarray, b: np.ndarray) -> float | None:
        """Distance along the body heading ``b`` to the first traversable centroid near its axis
        line, within ``approach_max_m``; None when there is none (or the feature is off)."""
        h = self.config.horizon
        points = self.planner.traversable_points()
        if h.approach_max_m <= 0 or points is None or not len(points):
            return None
        rel = points - p
        t = rel @ b
        lateral = np.linalg.norm(rel - t[:, None] * b, axis=1)
        ok = (t > 0) & (t <= h.approach_max_m) & (lateral <= h.approach_radius_m)
        return float(t[ok].min()) if ok.any() else None

    def _set(self, state: str, reason: str) -> Output:
        self.state, self.reason = state, reason
        return Output(status=StatusReport(state, reason, self.goal_id, self.step))

    def _stop(self, state: str, reason: str, send_stop: bool) -> Output:
        out = self._set(state, reason)
        if send_stop:
            out.actions.append(ActionCommand(f"{self._prefix}-stop-{next(self._ids)}", "STOP", 0.0, 0.0))
        self._action = None
        self._done_ns = None
        if state != "executing":
            self.goal = None if state in ("reached", "unreachable", "stopped") else self.goal
        return out
