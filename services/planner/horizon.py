"""Receding-horizon execution (paper, "Receding Horizon Re-planning"), as a pure state machine.

On a goal it plans from the newest pose and sends only the first action of the plan. It then
waits for that action's status ``done`` and for a pose newer than that, and plans again from
the new pose, so drift and slip are corrected at every step. It stops, and says why, when:

* the goal is reached (the start state already satisfies the goal test): ``reached``;
* no plan exists (no goal state, or every reachable state searched) and exploring the mapped
  manifold (``Planner.explore``, budget ``explore.*``) has nothing better to offer or is spent:
  ``unreachable``, reported once and not retried until a new goal arrives;
* the map is older than ``map_stale_s`` while a goal is active: ``stopped`` / "map stale";
* SLAM reports tracking ``lost``, or no newer pose arrives within ``pose_stale_s`` after an
  action: ``stopped`` / "tracking lost";
* the action is ``failed`` or ``rejected``, or no ``done`` comes within ``action_timeout_s``:
  ``stopped`` / "action failed";
* the goal is cancelled, or ``max_steps`` actions were sent: ``stopped``;
* actions end ``done`` but do not move the robot (``progress.StuckMonitor``): the primitive is
  banned there and the planner takes another way; after ``stuck_max_bans``: ``stopped``.

Every status carries a typed ``PlannerCause``; the text ``reason`` is for logs only.

A goal (new or re-sent) waits (``waiting``, nothing sent) while the newest pose is older than
``pose_stale_s``, no map with traversable stem has arrived, or the map is older than
``map_stale_s``: a service that is down or restarting never makes the planner act on old data.
A pose stamped further in the future than the hosts' clock offset allowance
(``common.messages.CLOCK_OFFSET_S``) is dropped as bad: it would otherwise count as fresh for as
long as it is ahead, and as newer than any action's end.

Sending ahead (``horizon.ahead_s`` > 0, beyond the paper's stop-and-go): once the bridge reports
the action ``running``, the first pose captured during that motion, when the motion's expected end
is at most ``ahead_s`` away, is moved forward by the part of the action still to run (the relative
motion between the plan's first two states, scaled by the fraction left) and the planner plans from
that predicted end state. Its first action is sent at once with a deadline (the expected end plus
``ahead_deadline_s``); the bridge queues it and starts it when the running one ends, so the robot
does not stop between steps. At most one action waits behind the running one, and an action is
only ever sent from a pose captured during the motion before it: when poses or the map go stale
nothing more is sent and the motors stop at the end of the queued motion. A stop for any reason
with an action queued sends STOP (which also clears the bridge's queue). When the prediction lands
at the goal, off the map or nowhere, nothing is sent ahead and the step ends like the paper's
(done, newer pose, replan); an action sent ahead that misses its deadline is dropped by the bridge
and treated the same way.

Every input is a method taking the current time (ns); every method returns the ``Output`` to
publish, so the node only translates messages and a test drives it with plain calls.
No I/O, no Zenoh, no clock of its own.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from common.messages import CLOCK_OFFSET_S, PlannerCause, stamp_is_fresh
from services.planner.config import PlannerConfig
from services.planner.errors import PlannerInputError
from services.planner.frames import camera_poses, in_frustum, state_camera, state_from_camera_pose, state_transform
from services.planner.goals import StateGoal, VisibilityGoal, state_meets_goal
from services.planner.inspect import InspectGoal, Inspector
from services.planner.junction import branch_heading, docking_yaw, faces, parent_continues, yawed
from services.planner.planner import Planner, PlanResult, PlanStatus
from services.planner.progress import ApproachLatch, Ban, Patience, StuckMonitor

ACTIVE = ("planning", "executing", "waiting")


@dataclass
class ActionCommand:
    """An action to send on ``cmd/action`` (magnitude: metres for UP/DOWN, radians for LEFT/RIGHT)."""

    id: str
    primitive: str
    magnitude: float
    duration_s: float
    deadline_ns: int = 0
    ahead: bool = False  # sent ahead, to start when the running action ends
    radius_m: float = 0.0  # LEFT/RIGHT: the stem radius the turn is about (Action.radius_m)


@dataclass
class StatusReport:
    """The planner's state for ``planner/status``: ``cause`` is what consumers act on."""

    state: str
    reason: str
    goal_id: str
    step: int
    cause: PlannerCause = PlannerCause.NONE


@dataclass
class Output:
    """What one input produced."""

    actions: list[ActionCommand] = field(default_factory=list)
    plan: PlanResult | None = None
    status: StatusReport | None = None


_VIEW_WAIT = "at a view of the target; waiting for a map that holds a frame from it"


class RecedingHorizon:
    """Plan, send the first action, wait for done + a newer pose, replan."""

    def __init__(self, planner: Planner, config: PlannerConfig | None = None, id_prefix: str = "plan") -> None:
        self.planner = planner
        self.config = config or planner.config
        self.state = "idle"
        self.reason = ""
        self.cause = PlannerCause.NONE
        self.goal_id = ""
        self.goal: StateGoal | VisibilityGoal | InspectGoal | None = None
        self.inspector: Inspector | None = None  # an inspection goal's coverage and views (kept after it ends)
        self.step = 0
        self._new_goal_progress()
        self._ids = itertools.count(1)
        self._prefix = id_prefix
        self._pose: tuple[int, np.ndarray] | None = None  # (stamp_ns, T_world_camera)
        self._map_ns: int | None = None
        self._map_frame_seq: int | None = None  # the newest frame fused into the installed map (None: unknown)
        self._pose_seq: int | None = None       # the frame of the newest pose
        self._view_seq: int | None = None       # the frame of the first pose at a view of the target
        self._goal_ns = 0
        self._action: ActionCommand | None = None
        self._sent_ns = 0
        self._done_ns: int | None = None  # set when the action is done, cleared by the replan
        self._motion: np.ndarray | None = None  # the running action's planned T_state0_state1
        self._run_ns: int | None = None  # bridge stamp of the running action's "running"
        self._next: ActionCommand | None = None  # sent ahead, queued behind the running action
        self._next_motion: np.ndarray | None = None
        self._next_sent_ns = 0
        self._no_ahead = False  # planning ahead was tried for the running action and declined
        self.sent_ahead = 0
        self.future_poses = 0  # poses dropped for a stamp beyond the clock offset allowance
        self.last_plan: PlanResult | None = None
        self._decided_offset = float("inf")  # the start offset of the last ``_decide``

    # -- inputs -------------------------------------------------------------------------------
    def set_goal(self, goal_id: str, goal: StateGoal | VisibilityGoal | InspectGoal, now_ns: int) -> Output:
        """A new goal replaces the old one; any action in flight is allowed to finish first. The
        same goal re-sent (an operator's or the supervisor's resume) keeps the bans: a primitive
        seen to stall or not move the robot somewhere still does, and without them the resumed
        goal sent the same stalling action again, 20 times in a row."""
        bans = self._bans if goal_id == self.goal_id else []
        # the same inspection re-sent keeps what it saw and its clock (Inspector.for_goal)
        self.inspector = Inspector.for_goal(goal, self.config, self.inspector if goal_id == self.goal_id else None, now_ns)
        self.goal_id, self.goal, self.step = goal_id, goal, 0
        self._view_seq = None
        self._new_goal_progress()
        self._bans = list(bans)
        if self._pose is not None:  # where the first action starts from: the no-progress baseline
            p, n, _ = state_from_camera_pose(self._pose[1], self.config.camera)
            self._stuck.pose(self._pose[0], p, n)
        self._goal_ns = now_ns
        if self._action is not None and self._done_ns is None:
            return self._set("executing", "new goal; waiting for the action in flight", PlannerCause.EXECUTING)
        self._action = None
        self._done_ns = None
        return self._try_plan(now_ns)

    def cancel(self, now_ns: int, reason: str = "cancelled") -> Output:
        """Drop the goal and stop the robot."""
        out = self._stop("stopped", reason, PlannerCause.CANCELLED, send_stop=self.state in ACTIVE)
        self.goal = None
        return out

    def on_map(self, now_ns: int, frame_seq: int | None = None) -> Output:
        """The planner's map was updated (the node already called ``planner.set_map``);
        ``frame_seq``: the newest camera frame fused into it, where known."""
        self._map_ns = now_ns
        if frame_seq is not None:
            self._map_frame_seq = max(int(frame_seq), self._map_frame_seq if self._map_frame_seq is not None else -1)
        if self.state == "waiting" and self._action is None:
            return self._try_plan(now_ns)
        return Output()

    def on_pose(self, stamp_ns: int, T_world_camera: np.ndarray, tracking: str, now_ns: int,
                seq: int | None = None) -> Output:
        """A SLAM pose (capture time ``stamp_ns``, tracking state ok / lost / relocalised; ``seq``
        the camera frame it is of, where known)."""
        if int(stamp_ns) - now_ns > CLOCK_OFFSET_S * 1e9:
            self.future_poses += 1  # a broken clock or a forged pose: never fresh, never "newer"
            return Output()
        if tracking == "lost":
            self._pose = None
            if self.state in ACTIVE:
                return self._stop("stopped", "tracking lost: SLAM reports the pose as lost",
                                  PlannerCause.TRACKING_LOST, send_stop=True)
            return Output()
        self._pose = (int(stamp_ns), np.asarray(T_world_camera, float))
        self._pose_seq = None if seq is None else int(seq)
        if self.inspector is not None and self.goal is not None and self.state == "executing" and self.planner.graph \
                is not None and len(self.planner.graph):
            self.inspector.observe(self.planner, self._pose[1])  # throttled: once per step or so
        if self.goal is not None and self.state == "executing":
            stuck = self._check_stuck(int(stamp_ns))
            if stuck is not None:
                return stuck
        if self.state == "waiting" and self._action is None:
            return self._try_plan(now_ns)
        if self._done_ns is not None and stamp_ns > self._done_ns:
            return self._try_plan(now_ns)
        if self._may_plan_ahead(int(stamp_ns), now_ns):
            return self._plan_ahead(int(stamp_ns), now_ns)
        return Output()

    def on_action_status(self, action_id: str, state: str, reason: str, stamp_ns: int, now_ns: int,
                         duration_s: float = 0.0) -> Output:
        """``cmd/status`` for an action; statuses of other actions are ignored."""
        if self._next is not None and action_id == self._next.id:
            if state in ("failed", "rejected"):  # never started (queue full, deadline): the step
                self._next, self._next_motion = None, None  # ends the paper's way instead
                self._no_ahead = True
            elif state in ("running", "done") and self._action is not None:
                self._promote(stamp_ns)  # its predecessor's done was lost: it ended anyway
            else:
                return Output()
        if self._action is None or action_id != self._action.id:
            return Output()
        if state == "running":
            self._run_ns = int(stamp_ns) if stamp_ns else now_ns
            if duration_s > 0:  # the bridge stretched a motion that needs more than full effort
                self._action.duration_s = float(duration_s)
            return Output()
        if state == "failed" and self._run_ns is not None and self.goal is not None:
            replan = self._ban_failed(reason, stamp_ns, now_ns)  # it ran and stalled: another way
            if replan is not None:
                return replan
        if state in ("failed", "rejected"):
            if self._action.ahead and self._run_ns is None and self._next is None:
                # Sent ahead and failed before it ever ran (the robot reached its start after the
                # deadline): it never moved. Replan from a pose newer than now, like after a done.
                self._done_ns = max(int(stamp_ns), self._sent_ns) if stamp_ns else max(now_ns, self._sent_ns)
                return self._set("executing", f"{action_id} failed before it ran ({reason or state}); "
                                 "waiting for a newer pose", PlannerCause.EXECUTING)
            self._action = None
            if self.goal is None:
                return Output()
            return self._stop("stopped", f"action failed: {action_id} {state}" + (f" ({reason})" if reason else ""),
                              PlannerCause.ACTION_FAILED, send_stop=False)
        if state == "done":
            self._stuck.done(self._action.primitive, self._action.magnitude, int(stamp_ns) if stamp_ns else now_ns)
        if state == "done" and self._next is not None:
            self._promote(stamp_ns)
            return self._set("executing", f"{action_id} done; {self._action.id}, sent ahead, runs", self.cause)
        if state == "done":
            self._done_ns = max(int(stamp_ns), self._sent_ns) if stamp_ns else max(now_ns, self._sent_ns)
            if self.goal is None:
                self._action = None
                return Output()
            if self._pose is not None and self._pose[0] > self._done_ns:
                return self._try_plan(now_ns)
            return self._set("executing", "action done; waiting for a newer pose", self.cause)
        return Output()

    def tick(self, now_ns: int) -> Output:
        """Time-based checks: action timeout, missing pose after an action, stale map."""
        h = self.config.horizon
        if self.state not in ACTIVE:
            return Output()
        spent = self._inspect_budget(now_ns)
        if spent is not None:
            return spent
        since_map = now_ns - (self._map_ns if self._map_ns is not None else self._goal_ns)
        if since_map > h.map_stale_s * 1e9:
            what = "no map received" if self._map_ns is None else "no map update"
            if self.state == "waiting" and self._action is None:  # nothing moves: wait for the mapper
                return self._wait("waiting for a map" if self._map_ns is None else "waiting for a map update",
                                  PlannerCause.MAP_STALE)
            return self._stop("stopped", f"map stale: {what} for {since_map / 1e9:.1f} s", PlannerCause.MAP_STALE,
                              send_stop=True)
        if self._action is not None and self._done_ns is None and now_ns - self._sent_ns > h.action_timeout_s * 1e9:
            return self._stop("stopped", f"action failed: no 'done' for {self._action.id} within "
                              f"{h.action_timeout_s:g} s", PlannerCause.ACTION_FAILED, send_stop=True)
        if self._done_ns is not None and now_ns - max(self._done_ns, self._sent_ns) > h.pose_stale_s * 1e9:
            return self._stop("stopped", f"tracking lost: no pose newer than the action within {h.pose_stale_s:g} s",
                              PlannerCause.TRACKING_LOST, send_stop=False)
        if self.state == "waiting" and self._pose is None and now_ns - self._goal_ns > h.pose_stale_s * 1e9:
            return self._stop("stopped", f"tracking lost: no pose within {h.pose_stale_s:g} s of the goal",
                              PlannerCause.TRACKING_LOST, send_stop=False)
        return Output()

    # -- sending ahead ------------------------------------------------------------------------
    def _promote(self, stamp_ns: int) -> None:
        """The action sent ahead becomes the running one."""
        assert self._next is not None
        self._action, self._motion, self._sent_ns = self._next, self._next_motion, self._next_sent_ns
        self._next, self._next_motion = None, None
        self._run_ns, self._done_ns, self._no_ahead = None, None, False

    def _may_plan_ahead(self, stamp_ns: int, now_ns: int) -> bool:
        h = self.config.horizon
        if h.ahead_s <= 0 or self.goal is None or self.state != "executing" or self._no_ahead:
            return False
        if self._action is None or self._done_ns is not None or self._next is not None or self._run_ns is None:
            return False
        if self._action.primitive == "STOP" or stamp_ns < self._run_ns:
            return False  # only a pose captured during the motion may start the next one
        end = self._run_ns + int(self._action.duration_s * 1e9)
        return end - now_ns <= h.ahead_s * 1e9

    def _plan_ahead(self, stamp_ns: int, now_ns: int) -> Output:
        """Plan from the running action's predicted end state; queue the first action of that plan."""
        assert self._pose is not None and self._action is not None and self._run_ns is not None
        h = self.config.horizon
        self._no_ahead = True  # one try per running action
        dur = max(self._action.duration_s, 1e-3)
        end_ns = self._run_ns + int(dur * 1e9)
        left = float(np.clip((end_ns - stamp_ns) / (dur * 1e9), 0.0, 1.0))
        motion = self._motion if self._motion is not None else _straight_motion(self._action)
        if motion is None:
            return Output()
        C = state_camera(self.config.camera)
        T_pred = self._pose[1] @ np.linalg.inv(C) @ _fraction(motion, left) @ C
        p, n, b = state_from_camera_pose(T_pred, self.config.camera)
        if self.step >= h.max_steps:
            return Output()
        step = self._decide(p, n, b, ahead=True)
        if step is None or isinstance(step, _Stop):
            return Output()  # the step after this one decides (and says why)
        if _OPPOSITE.get(step.primitive) == self._action.primitive:
            # A reversal planned from a *predicted* pose: the prediction overshot (or the goal is
            # one step away). Sent ahead, RIGHT then LEFT then RIGHT... is a limit cycle that
            # never reaches the goal; decided from the measured pose after this action instead.
            return Output()
        self._commit(step)
        self._latch.update(self._decided_offset)
        action = ActionCommand(f"{self._prefix}-{self.goal_id}-{next(self._ids)}", step.primitive, step.magnitude,
                               h.action_duration_s, deadline_ns=end_ns + int(h.ahead_deadline_s * 1e9), ahead=True,
                               radius_m=step.radius_m)
        self._next, self._next_motion, self._next_sent_ns = action, step.motion, now_ns
        self._view_seq = None
        self.step += 1
        self.sent_ahead += 1
        out = self._set("executing", f"step {self.step}: {action.primitive} {action.magnitude:.4f} "
                        f"(sent ahead; {step.why})", step.cause)
        out.actions.append(action)
        out.plan = step.plan
        return out

    # -- internals ----------------------------------------------------------------------------
    def _try_plan(self, now_ns: int) -> Output:
        if self.goal is None:
            return Output()
        h = self.config.horizon
        if self._pose is None:
            return self._wait("waiting for a pose", PlannerCause.TRACKING_LOST)
        if not stamp_is_fresh(self._pose[0], now_ns, h.pose_stale_s):
            # Never act on an old pose (SLAM down or restarting): wait for a fresh one.
            return self._wait("waiting for a fresh pose", PlannerCause.TRACKING_LOST)
        if self.planner.graph is None or self._map_ns is None or len(self.planner.graph) == 0:
            return self._wait("waiting for a map", PlannerCause.MAP_STALE)
        if now_ns - self._map_ns > h.map_stale_s * 1e9:
            return self._wait("waiting for a map update", PlannerCause.MAP_STALE)
        if self.step >= self.config.horizon.max_steps:
            return self._stop("stopped", f"gave up after {self.step} actions", PlannerCause.BUDGET_EXHAUSTED,
                              send_stop=False)
        spent = self._inspect_budget(now_ns)
        if spent is not None:
            return spent
        if self._awaiting_view_map():  # standing at a view: nothing to decide until a map from it
            return self._wait(_VIEW_WAIT, PlannerCause.NOT_YET_MAPPED)
        p, n, b = state_from_camera_pose(self._pose[1], self.config.camera)
        step = self._decide(p, n, b, ahead=False)
        self._done_ns = None
        if isinstance(step, _Stop) and step.cause == PlannerCause.GOAL_REACHED and self._view_seq is None \
                and self._confirms_views():
            self._view_seq = self._pose_seq  # the first pose here: the map must hold this frame or a later one
            if self._awaiting_view_map():
                return self._wait(_VIEW_WAIT, PlannerCause.NOT_YET_MAPPED)
        if isinstance(step, _Stop):
            out = self._stop(step.state, step.reason, step.cause, send_stop=False)
            out.plan = step.plan
            return out
        assert step is not None
        self._commit(step)
        out = self._send(now_ns, step.primitive, step.magnitude, step.why, step.cause, step.radius_m)
        self._motion = step.motion
        out.plan = step.plan
        return out

    def _decide(self, p: np.ndarray, n: np.ndarray, b: np.ndarray, ahead: bool) -> "_Step | _Stop | None":
        """What to do from state (p, n, b): the approach, a plan, exploring, or a stop. Nothing
        here changes the horizon's counters (``_commit`` does, for the step actually sent), so a
        step planned ahead and then declined leaves no trace. ``ahead``: from a predicted state."""
        assert self.goal is not None
        hc = self.config.horizon
        if not ahead and isinstance(self.goal, StateGoal) and \
                state_meets_goal(self.goal, p, n, b, self.config.search.d_goal):
            return _Stop("reached", f"goal reached after {self.step} actions (the robot's own state meets it)",
                         PlannerCause.GOAL_REACHED)
        if not ahead and isinstance(self.goal, VisibilityGoal) and self._camera_sees(p, n, b):
            return _Stop("reached", f"goal reached after {self.step} actions (the robot's own camera sees the target)",
                         PlannerCause.GOAL_REACHED)
        offset = self.planner.start_offset(p, n, b)
        # Ahead, the latch is read at the predicted state and updated only if the step is sent
        # (``_plan_ahead``): read as it stood, a robot whose every step went out ahead never left
        # the approach (olea: 89 approach steps up to a knot, on mapped stem from the 19th).
        approach = self._latch.peek(offset) if ahead else self._latch.update(offset)
        self._decided_offset = offset
        try:
            start: int | None = self.planner.locate(p, n, b)
            error = ""
        except PlannerInputError as exc:
            start, error = None, str(exc)
        if start is None or approach:
            behind = self._point_goal_behind(p, b)
            if behind is not None:
                # the robot climbed past a point goal it could not locate on the map: it came up that
                # stem, so it goes back down towards the goal rather than on up to the next mapped stem
                return _Step("DOWN", min(behind, self._max_step()), f"approach: the goal is {behind * 1000:.0f} mm "
                             "back down the stem", PlannerCause.EXPLORING)
            ahead_m = self._mapped_stem_ahead(p, b)
            if ahead_m is not None:
                if not ahead and self._approach_progress.best - ahead_m <= self._approach_progress.eps \
                        and self._approach_progress.since + 1 > hc.approach_patience:
                    return _Stop("stopped", f"start not on the map: {hc.approach_patience} approach actions got "
                                 f"no nearer the mapped stem {ahead_m * 1000:.0f} mm ahead ({error or 'at its edge'})",
                                 PlannerCause.START_OFF_MAP)
                if self._banned("UP", p, n):
                    # UP stalled here (a knot under the wheels): yaw round it first, then climb on
                    turn = [t for t in ("LEFT", "RIGHT") if not self._banned(t, p, n)]
                    if not turn:
                        return None if ahead else _Stop("stopped", "start not on the map and UP, LEFT and RIGHT "
                                                        "all failed here", PlannerCause.ACTION_FAILED)
                    angle = math.radians(min(hc.stall_ban_deg + 15.0, 180.0))
                    return _Step(turn[0], angle, f"approach: UP stalled here; {turn[0]} "
                                 f"{math.degrees(angle):.0f} deg round the stem first", PlannerCause.EXPLORING)
                return _Step("UP", self._approach_step(ahead_m), f"approach: mapped stem {ahead_m * 1000:.0f} mm ahead",
                             PlannerCause.EXPLORING, approach_m=ahead_m)
            if start is None:
                return None if ahead else _Stop("stopped", f"start not on the map: {error}", PlannerCause.START_OFF_MAP)
        assert start is not None
        if self.inspector is not None:
            return self._inspect(start, ahead)
        result = self.planner.plan(start, self.goal, near_to=p, bans=self._bans)
        if not ahead:
            self.last_plan = result
        if result.status == PlanStatus.AT_GOAL:
            return None if ahead else _Stop("reached", f"goal reached after {self.step} actions",
                                            PlannerCause.GOAL_REACHED, plan=result)
        if result.status == PlanStatus.FOUND:
            docking = self._dock_first(result, start, p, n, b)
            if docking is not None:
                return docking
            return _Step(result.primitives[0], float(result.magnitudes[0]),
                         f"{len(result.primitives)} actions to go, {result.planning_ms:.1f} ms", PlannerCause.EXECUTING,
                         radius_m=_radius(result), motion=_plan_motion(result), plan=result)
        return self._explore(start, result, ahead, p, n, b)

    def _explore(self, start: int, failed: PlanResult, ahead: bool, p: np.ndarray, n: np.ndarray,
                 b: np.ndarray) -> "_Step | _Stop | None":
        """No plan to a goal state: move along the mapped manifold to where one may appear
        (``Planner.explore``), within the budget and while it makes progress; else stop."""
        assert self.goal is not None
        ec = self.config.explore
        point_unmapped = isinstance(self.goal, StateGoal) and failed.cause == PlannerCause.NOT_YET_MAPPED
        if ec.max_steps <= 0 or (point_unmapped and not ec.unmapped_point_goals):  # the paper's stop
            return None if ahead else _Stop("unreachable", failed.reason, failed.cause, plan=failed)
        if self._explore_steps >= ec.max_steps:
            return None if ahead else _Stop("unreachable", f"exploring spent its budget of {ec.max_steps} actions "
                                            f"without a plan to a goal state ({failed.reason})",
                                            PlannerCause.BUDGET_EXHAUSTED, plan=failed)
        axis = self._stem_axis(start, b)
        if failed.cause == PlannerCause.NO_PATH:
            # a point goal cut off within the camera's blind reach ahead (it sees the stem only from
            # offset_b + near in front of the body on): no view maps that gap, climbing through does
            blind = self.config.camera.offset_b + self.config.camera.near
            toward = self._toward_point_goal(p, n, b, axis, start, failed.reason, within_m=blind)
            if toward is not None:
                return toward
        result = self.planner.explore(start, self.goal, failed, bans=self._bans, keep=self._explore_keep)
        if result is None:
            # goal states cut off across an unmapped band (no path) are for the camera to map first,
            # unless the robot's own scrap of map is all it can reach (a handful of states)
            isolated = failed.cause != PlannerCause.NO_PATH or failed.expansions <= ISOLATED_STATES
            # nothing mapped leads nearer, but the robot stands on a stem that runs towards the goal
            # (it climbs on a stem, whatever the map holds): follow it, within the budget
            toward = self._toward_point_goal(p, n, b, axis, start, failed.reason) if isolated else None
            if toward is None and isolated:
                toward = self._climb_to_mapped_stem(p, n, b, failed.reason)
            if toward is not None:
                return toward
            cause = PlannerCause.NO_PATH if failed.cause == PlannerCause.NO_PATH else PlannerCause.NO_GOAL_STATE
            return None if ahead else _Stop("unreachable", f"{failed.reason}; no reachable mapped state is nearer "
                                            "to it than the robot's", cause, plan=failed)
        assert result.explored is not None
        score = result.explored.start_score
        if not ahead and self._explore_progress.best - score <= self._explore_progress.eps \
                and self._explore_progress.since + 1 > ec.patience:
            return _Stop("unreachable", f"exploring made no progress for {ec.patience} actions (score "
                         f"{self._explore_progress.best * 1e3:.0f} mm; {failed.reason})",
                         PlannerCause.BUDGET_EXHAUSTED, plan=failed)
        docking = self._dock_first(result, start, p, n, b)
        if docking is not None:  # exploring climbs into a branch switch too
            docking.cause, docking.explore_score = PlannerCause.EXPLORING, score
            docking.explore_target = result.explored.target_point
            return docking
        return _Step(result.primitives[0], float(result.magnitudes[0]), result.reason, PlannerCause.EXPLORING,
                     radius_m=_radius(result), motion=_plan_motion(result), plan=result,
                     explore_score=score, explore_target=result.explored.target_point)

    def _inspect(self, start: int, ahead: bool) -> "_Step | _Stop | None":
        """An inspection goal's step (``services/planner/inspect.py``): book what the measured
        camera sees, stop at the coverage target, else go towards the most gain per cost."""
        ins = self.inspector
        assert ins is not None
        if not ahead:
            assert self._pose is not None
            ins.observe(self.planner, self._pose[1], force=True)
            ins.stood_on(*self.planner.state(start))
            ins.learn_tilt(self.planner, start, self._pose[1])
        cov = ins.coverage(self.planner)
        figures = f"coverage {cov.fraction:.1%} of {cov.total} target surfels"
        if cov.total and cov.fraction >= ins.coverage_target:
            return None if ahead else _Stop("reached", f"{figures} (target {ins.coverage_target:.0%}) after "
                                            f"{self.step} actions", PlannerCause.COVERAGE_REACHED)
        choice = ins.next_view(self.planner, start, self._bans)
        if choice is None:
            return None if ahead else _Stop("unreachable", f"{figures}: no reachable view gains "
                                            f"{ins.cfg.min_gain} unseen or uncertain ones", PlannerCause.NO_GOAL_STATE)
        result = ins.plan_result(self.planner, choice)
        return _Step(result.primitives[0], float(result.magnitudes[0]),
                     f"{figures}; view {len(result.primitives)} actions away gains {choice.gain:.0f}",
                     PlannerCause.EXECUTING, radius_m=_radius(result), motion=_plan_motion(result), plan=result)

    def _inspect_budget(self, now_ns: int) -> Output | None:
        """An inspection goal past its time budget stops (``budget_exhausted``), with a STOP
        when an action may still run."""
        ins = self.inspector
        if ins is None or self.goal is None or now_ns - ins.started_ns <= ins.budget_s * 1e9:
            return None
        cov = ins.coverage(self.planner) if self.planner.graph is not None and len(self.planner.graph) else None
        seen = f"coverage {cov.fraction:.1%}" if cov is not None else "no map"
        return self._stop("stopped", f"inspection time budget of {ins.budget_s:g} s spent ({seen})",
                          PlannerCause.BUDGET_EXHAUSTED, send_stop=self._action is not None)

    def _commit(self, step: "_Step") -> None:
        """Count a step that is being sent against the approach's and the exploration's budgets."""
        if step.approach_m is not None:
            self._approach_progress.step(step.approach_m)
        else:
            self._approach_progress = Patience(0.001)
        if step.explore_score is not None:
            self._explore_steps += 1
            self._explore_progress.step(step.explore_score)
            self._explore_keep = step.explore_target
        elif step.approach_m is None:  # a plan to a goal state: exploring is over
            self._explore_keep = None
            self._explore_progress = Patience(self.config.explore.progress_m)

    def _new_goal_progress(self) -> None:
        """Fresh budgets and monitors for a new (or re-sent) goal."""
        h, e = self.config.horizon, self.config.explore
        self._latch = ApproachLatch(h.approach_on_map_m, self.config.search.max_start_offset)
        self._approach_progress = Patience(0.001)
        self._explore_progress = Patience(e.progress_m)
        self._explore_steps = 0
        self._explore_keep: np.ndarray | None = None
        self._stuck = StuckMonitor(h.stuck_window, h.stuck_fraction)
        self._bans: list[Ban] = []
        self._bans_since_progress = 0
        self._ban_origin: np.ndarray | None = None

    def _check_stuck(self, stamp_ns: int) -> Output | None:
        """Feed the measured state to the no-progress monitor; a primitive that does not move the
        robot is banned around here (the next plan takes another way); too many: action_failed."""
        assert self._pose is not None
        h = self.config.horizon
        p, n, _ = state_from_camera_pose(self._pose[1], self.config.camera)
        if self._ban_origin is not None and np.linalg.norm(p - self._ban_origin) > 2 * self._ban_radius():
            self._bans_since_progress, self._ban_origin = 0, None  # it got somewhere since
        stuck = self._stuck.pose(stamp_ns, p, n)
        if stuck is None:
            return None
        self._bans.append(Ban(tuple(float(v) for v in p), stuck, self._ban_radius()))
        self._bans_since_progress += 1
        if self._ban_origin is None:
            self._ban_origin = p
        if self._bans_since_progress >= h.stuck_max_bans:
            return self._stop("stopped", f"action failed: {self._bans_since_progress} primitives in a row did not "
                              f"move the robot (the last: {stuck} x {h.stuck_window})",
                              PlannerCause.ACTION_FAILED, send_stop=True)
        return self._set(self.state, f"{stuck} x {h.stuck_window} did not move the robot: not planned within "
                         f"{self._ban_radius() * 1e3:.0f} mm of here any more", self.cause)

    def _ban_failed(self, reason: str, stamp_ns: int, now_ns: int) -> Output | None:
        """The running action failed after it started (a motor stall on a knot): ban its primitive
        around here, on this side of the stem (``horizon.stall_ban_deg``), and replan from a pose
        newer than the failure, so the planner yaws round the obstacle or takes another way. None
        (the caller stops, ``action_failed``) when off, without a pose, or after
        ``stuck_max_bans`` bans without the robot getting anywhere."""
        h = self.config.horizon
        assert self._action is not None
        prim = self._action.primitive
        if h.stall_ban_deg <= 0 or self._pose is None or prim not in _OPPOSITE:
            return None
        p, n, _ = state_from_camera_pose(self._pose[1], self.config.camera)
        if self._ban_origin is not None and np.linalg.norm(p - self._ban_origin) > 2 * self._ban_radius():
            self._bans_since_progress, self._ban_origin = 0, None
        self._bans.append(Ban(tuple(float(v) for v in p), prim, self._ban_radius(), tuple(float(v) for v in n),
                              h.stall_ban_deg))
        self._bans_since_progress += 1
        if self._ban_origin is None:
            self._ban_origin = p
        if self._bans_since_progress >= h.stuck_max_bans:
            return None
        failed_id = self._action.id
        out = Output()
        if self._next is not None:  # the bridge's queue still holds the action sent ahead: clear it
            out.actions.append(ActionCommand(f"{self._prefix}-stop-{next(self._ids)}", "STOP", 0.0, 0.0))
        self._next, self._next_motion, self._run_ns, self._motion, self._action = None, None, None, None, None
        self._done_ns = max(int(stamp_ns), self._sent_ns) if stamp_ns else max(now_ns, self._sent_ns)
        status = self._set("executing", f"{failed_id} failed ({reason or 'failed'}): {prim} not planned within "
                           f"{self._ban_radius() * 1e3:.0f} mm of here on this side of the stem; replanning",
                           self.cause)
        status.actions = out.actions
        return status

    def _dock_first(self, result: PlanResult, start: int, p: np.ndarray, n: np.ndarray,
                    b: np.ndarray) -> "_Step | None":
        """The docking test on the robot's own normal ``n`` where the plan switches onto a branch
        within ``horizon.docking_lookahead_m`` (``services/planner/junction.py``): not facing the
        branch, it yaws to face it first (before an UP or instead of the plan's yaw); facing it, a
        planned yaw that would turn it away becomes an UP. None: the plan's first step stands
        (no switch ahead, the branch on the far side, UP or the yaw banned here: after a stall
        the guard's yaw back and the plan's way round made a LEFT / RIGHT limit cycle)."""
        h, s = self.config.horizon, self.config.search
        first = result.primitives[0]
        if h.docking_guard <= 0 or first == "DOWN" or self._banned("UP", p, n):
            return None  # UP stalled here: the plan's way round, not a yaw back to face the branch
        switch = branch_heading(result.points, result.headings, b, h.docking_lookahead_m)
        if switch is None:
            return None
        b, branch, at = switch  # the yaw is about the parent's axis (the body's own leans and pitches over)
        n = n - float(n @ b) * b
        if np.linalg.norm(n) < 1e-6 or float(branch @ n) <= 0.0:
            return None
        n = n / np.linalg.norm(n)
        m = self.planner.manifold
        radius = float(self.planner.graph.radius[start >> 2]) if self.planner.graph is not None else 0.0
        radius = max(radius, 0.002)
        if m is None or not parent_continues(m.points, m.tree, p - radius * n, b, at, radius):
            return None  # a bend, not a junction: the body follows it
        limit = h.docking_guard * s.epsilon
        ahead = f"{len(result.primitives)} actions to go"
        if faces(n, b, branch, limit):
            if first == "UP":
                return None
            sign = 1.0 if first == "LEFT" else -1.0
            if faces(yawed(n, b, sign * float(result.magnitudes[0])), b, branch, limit):
                return None
            return _Step("UP", self._max_step(), f"a branch switch ahead: UP, not the plan's {first}, which would "
                         f"turn the body away from the branch ({ahead})", PlannerCause.EXECUTING, plan=result)
        angle = docking_yaw(n, b, branch, limit)
        if angle is None:
            return None
        turn = "LEFT" if angle > 0 else "RIGHT"
        if self._banned(turn, p, n):
            return None
        return _Step(turn, min(abs(angle), math.radians(45.0)), f"a branch switch ahead: {turn} "
                     f"{math.degrees(abs(angle)):.0f} deg to face the branch before climbing into it "
                     f"({ahead})", PlannerCause.EXECUTING, radius_m=radius, plan=result)

    def _confirms_views(self) -> bool:
        """A visibility goal's "reached" must stand on a map that fused a frame from the view
        (``horizon.confirm_view``); without frame numbers (offline, tests) the map decides as it is."""
        return isinstance(self.goal, VisibilityGoal) and self.config.horizon.confirm_view \
            and self._pose_seq is not None and self._map_frame_seq is not None

    def _awaiting_view_map(self) -> bool:
        """At a view (``_view_seq``: its first pose's frame, kept while the robot stands, since
        later poses come faster than fusions) whose frame no installed map holds yet."""
        return self._view_seq is not None and self._map_frame_seq is not None and self._map_frame_seq < self._view_seq

    def _camera_sees(self, p: np.ndarray, n: np.ndarray, b: np.ndarray) -> bool:
        """A visibility goal's test on the robot's own measured state: the target in its camera's
        frustum, nothing mapped in between. Live, a goal node one tiny step away was planned to
        with DOWN 0.9 mm for a minute (the measured pose never located on that very node)."""
        assert isinstance(self.goal, VisibilityGoal)
        voxels = self.planner.voxels
        if voxels is None:
            return False
        cam, vis = self.config.camera, self.config.visibility
        T = camera_poses(p, n, b, cam)
        target = np.asarray(self.goal.target, float)
        if not in_frustum(T, target, cam)[0] or np.linalg.norm(T[0, :3, 3] - target) > vis.max_view_m:
            return False
        res = voxels.resolution
        return not voxels.segment_blocked(T[:, :3, 3], target, vis.step_voxels * res, vis.skip_voxels * res)[0]

    def _banned(self, primitive: str, p: np.ndarray, n: np.ndarray) -> bool:
        """Is ``primitive`` banned for a robot at (``p``, ``n``)?"""
        return any(b.primitive == primitive and b.covers(p, n) for b in self._bans)

    def _ban_radius(self) -> float:
        return 2.0 * self._max_step()

    def _send(self, now_ns: int, primitive: str, magnitude: float, why: str, cause: PlannerCause,
              radius_m: float = 0.0) -> Output:
        action = ActionCommand(f"{self._prefix}-{self.goal_id}-{next(self._ids)}", primitive, magnitude,
                               self.config.horizon.action_duration_s, radius_m=radius_m)
        self._action, self._sent_ns, self._done_ns = action, now_ns, None
        self._motion, self._run_ns, self._no_ahead = None, None, False
        self._view_seq = None  # the robot moves on: a view it reaches next is confirmed afresh
        self.step += 1
        out = self._set("executing", f"step {self.step}: {primitive} {magnitude:.4f} ({why})", cause)
        out.actions.append(action)
        return out

    def _along_stem_to_point_goal(self, p: np.ndarray, b: np.ndarray, axis: np.ndarray | None = None) -> float | None:
        """Signed distance along the robot's stem line to a point goal that lies on it (within
        ``approach_radius_m``); else None. The line is the body's heading ``b`` or the stem's
        axis under the robot (``axis``), whichever passes nearer the goal: the pitch loop tilts
        the body ~17 degrees off the stem, 50 mm off the axis over a 17 cm climb (a tomato's
        start on a scrap of map stopped on "no reachable state nearer" 176 mm below its goal)."""
        if not isinstance(self.goal, StateGoal):
            return None
        d = np.asarray(self.goal.point) - p
        best = None
        for line in (b, axis):
            if line is None:
                continue
            along = float(np.dot(d, line))
            off = float(np.linalg.norm(d - along * line))
            if off <= self.config.horizon.approach_radius_m and (best is None or off < best[1]):
                best = (along, off)
        return None if best is None else best[0]

    def _stem_axis(self, start: int, b: np.ndarray) -> np.ndarray | None:
        """The manifold's heading at the start node, signed along the body's heading ``b``; None
        where it lies more than ``STEM_AXIS_MAX_DEG`` off ``b`` (a heading from a few voxels of
        map, not the stem: the body rides on the stem, pitched back only ~17 degrees)."""
        graph = self.planner.graph
        if graph is None:
            return None
        axis = np.asarray(graph.state(start)[2], float)
        dot = float(np.dot(axis, b))
        if abs(dot) < math.cos(math.radians(STEM_AXIS_MAX_DEG)):
            return None
        return axis if dot >= 0 else -axis

    def _toward_point_goal(self, p: np.ndarray, n: np.ndarray, b: np.ndarray, axis: np.ndarray | None,
                           start: int, why: str, within_m: float | None = None) -> "_Step | None":
        """A step straight towards a point goal on the robot's own stem, without the map: UP or
        DOWN along the stem while it is more than d_goal along it (at most ``within_m`` ahead,
        when given), then a yaw round the stem towards it at its height. None when the goal is
        not on the robot's stem line, or is reached by neither (the own-state test decides)."""
        along = self._along_stem_to_point_goal(p, b, axis)
        if along is None:
            return None
        d_goal = self.config.search.d_goal
        if abs(along) > d_goal:
            if within_m is not None and not (0 < along <= within_m):
                return None
            step = min(abs(along), self._max_step())
            return _Step("UP" if along > 0 else "DOWN", step, f"{why}; following the stem "
                         f"{abs(along) * 1000:.0f} mm {'up' if along > 0 else 'down'} towards the goal",
                         PlannerCause.EXPLORING, explore_score=abs(along))
        # at the goal's height: the goal lies round the stem from the robot's face
        line = axis if axis is not None else b
        r = float(self.planner.graph.radius[start >> 2]) if self.planner.graph is not None else 0.0
        m = np.cross(b, n)
        u = np.asarray(self.goal.point) - (p - r * n)
        u = u - float(np.dot(u, line)) * line
        angle = math.atan2(float(np.dot(u, m)), float(np.dot(u, n)))
        if abs(angle) < math.radians(10.0):
            return None
        turn = "LEFT" if angle > 0 else "RIGHT"  # LEFT moves the contact along b x n
        if self._banned(turn, p, n):
            return None
        magnitude = min(abs(angle), math.radians(45.0))
        return _Step(turn, magnitude, f"{why}; at the goal's height, {turn} {math.degrees(abs(angle)):.0f} deg "
                     "round the stem towards it", PlannerCause.EXPLORING, radius_m=r,
                     explore_score=float(np.linalg.norm(np.asarray(self.goal.point) - p)))

    def _climb_to_mapped_stem(self, p: np.ndarray, n: np.ndarray, b: np.ndarray, why: str) -> "_Step | None":
        """UP towards mapped stem ahead, beyond the robot's own scrap of map (two steps): where the
        robot's few states lead nowhere, the stem it stands on still does, and standing still the
        camera maps nothing new (olea: the approach ended 13 mm below mapped stem on a scrap of one
        state, and five re-sends of a visibility goal found the same). Scored by the distance to
        the goal's point, so exploring's patience stops a climb that leads away from it."""
        ahead_m = self._mapped_stem_ahead(p, b, beyond=2.0 * self._max_step())
        if ahead_m is None or self._banned("UP", p, n):
            return None
        point = getattr(self.goal, "point", None)
        point = getattr(self.goal, "target", None) if point is None else point
        if point is None:
            return None
        return _Step("UP", self._approach_step(ahead_m), f"{why}; climbing to the mapped stem "
                     f"{ahead_m * 1000:.0f} mm ahead", PlannerCause.EXPLORING,
                     explore_score=float(np.linalg.norm(np.asarray(point, float) - p)))

    def _point_goal_behind(self, p: np.ndarray, b: np.ndarray) -> float | None:
        """How far back along the heading ``b`` a point goal lies, when the robot has passed it by
        more than d_goal (None otherwise, and for visibility goals)."""
        if not isinstance(self.goal, StateGoal):
            return None
        along = float(np.dot(np.asarray(self.goal.point) - p, b))
        return -along if along < -self.config.search.d_goal else None

    def _approach_step(self, ahead: float) -> float:
        """UP towards mapped stem ``ahead`` m away: one step, not less than half of one (a
        mapped point 1 mm ahead that still leaves the start off the map must not make the robot
        creep millimetre by millimetre)."""
        step = self._max_step()
        return max(min(ahead, step), 0.5 * step)

    def _max_step(self) -> float:
        """One UP action's length: the planner's linear step."""
        return self.config.search.delta_l_voxels * self.planner.resolution

    def _mapped_stem_ahead(self, p: np.ndarray, b: np.ndarray, beyond: float = 0.0) -> float | None:
        """Distance along the body heading ``b`` to the nearest mapped stem that the robot stands
        on the continuation of: a traversable centroid ahead (more than ``beyond``, within
        ``approach_max_m``, within 45 degrees of ``b``) whose stem axis, the manifold's heading
        there, extended back passes within ``approach_radius_m`` of the contact point; or one
        within that distance of the body's own axis line. The stem's own axis holds where the
        body is pitched or the stem leans or bends away from the body's line (an imported scan's
        wavy stem, 13 cm of unmapped stem under the robot); None when there is none (or off)."""
        h = self.config.horizon
        m = self.planner.manifold
        if h.approach_max_m <= 0 or m is None or not len(m.points):
            return None
        rel = m.points - p
        t = rel @ b
        dist = np.linalg.norm(rel, axis=1)
        ahead = (t > max(beyond, 0.0)) & (t <= h.approach_max_m) & (t >= dist * np.cos(np.radians(45)))
        if not ahead.any():
            return None
        idx = np.flatnonzero(ahead)
        r, hb = rel[idx], m.headings[idx]
        along_axis = np.linalg.norm(r - np.einsum("ij,ij->i", r, hb)[:, None] * hb, axis=1)
        along_body = np.linalg.norm(r - t[idx, None] * b, axis=1)
        ok = (along_axis <= h.approach_radius_m) | (along_body <= h.approach_radius_m)
        return float(t[idx][ok].min()) if ok.any() else None

    def _wait(self, reason: str, cause: PlannerCause) -> Output:
        """``waiting`` for ``reason``; reported once, not at every pose."""
        if self.state == "waiting" and self.reason == reason:
            return Output()
        return self._set("waiting", reason, cause)

    def _set(self, state: str, reason: str, cause: PlannerCause) -> Output:
        self.state, self.reason, self.cause = state, reason, PlannerCause(cause)
        return Output(status=StatusReport(state, reason, self.goal_id, self.step, self.cause))

    def _stop(self, state: str, reason: str, cause: PlannerCause, send_stop: bool) -> Output:
        out = self._set(state, reason, cause)
        send_stop = send_stop or self._next is not None  # STOP also clears the bridge's queue
        self._next, self._next_motion, self._run_ns = None, None, None
        if send_stop:
            out.actions.append(ActionCommand(f"{self._prefix}-stop-{next(self._ids)}", "STOP", 0.0, 0.0))
        self._action = None
        self._done_ns = None
        if state != "executing":
            self.goal = None if state in ("reached", "unreachable", "stopped") else self.goal
        return out


STEM_AXIS_MAX_DEG = 35.0
"""The stem's axis under the robot counts only within this angle of the body's heading (the pitch
loop tilts the body ~17 degrees off the stem; a scrap of map's heading can point anywhere)."""

ISOLATED_STATES = 16
"""A start whose search reaches no more states than this stands on a scrap of map (a few voxels of
its own stem), not on a mapped stem cut off from the goal by a gap."""


@dataclass
class _Step:
    """One action to send, and why (``_decide``)."""

    primitive: str
    magnitude: float
    why: str
    cause: PlannerCause
    radius_m: float = 0.0
    motion: np.ndarray | None = None
    plan: PlanResult | None = None
    approach_m: float | None = None         # an approach step: the mapped stem's distance ahead
    explore_score: float | None = None      # an exploring step: the robot's score ...
    explore_target: np.ndarray | None = None  # ... and where it is going


@dataclass
class _Stop:
    """The goal ends here: final state, typed cause, text (``_decide``)."""

    state: str
    reason: str
    cause: PlannerCause
    plan: PlanResult | None = None

_OPPOSITE = {"UP": "DOWN", "DOWN": "UP", "LEFT": "RIGHT", "RIGHT": "LEFT"}


def _plan_motion(result: PlanResult) -> np.ndarray | None:
    """T_state0_state1: the planned relative motion of the plan's first action."""
    if len(result.points) < 2:
        return None
    S0 = state_transform(result.points[0], result.normals[0], result.headings[0])
    S1 = state_transform(result.points[1], result.normals[1], result.headings[1])
    return np.linalg.inv(S0) @ S1


def _radius(result: PlanResult) -> float:
    return float(result.radii[0]) if result.radii else 0.0


def _straight_motion(action: ActionCommand) -> np.ndarray | None:
    """UP / DOWN without a plan (the approach): a straight move along the heading (state x)."""
    if action.primitive not in ("UP", "DOWN"):
        return None
    T = np.eye(4)
    T[0, 3] = action.magnitude if action.primitive == "UP" else -action.magnitude
    return T


def _fraction(T: np.ndarray, f: float) -> np.ndarray:
    """A fraction ``f`` of the relative motion ``T`` (rotation vector and translation scaled)."""
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(Rotation.from_matrix(T[:3, :3]).as_rotvec() * f).as_matrix()
    out[:3, 3] = T[:3, 3] * f
    return out
