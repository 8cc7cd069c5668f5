"""The planner service: the only module of the planner that talks to the bus.

Inputs: ``map/delta`` (ordered; a gap or a late start fetches ``map/snapshot``), ``slam/pose``
(newest only), ``planner/goal`` and ``cmd/status`` (ordered). Outputs: ``cmd/action``
(command QoS: reliable, blocking, high priority), ``planner/plan`` and ``planner/status``.
Map versions are built in a worker thread (``Planner.build_map``) and installed under the lock,
so a slow rebuild never delays a status or a pose. Everything else is ``RecedingHorizon``.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import uuid

import numpy as np

from common.durable import write_atomic
from common.map_replica import DUPLICATE, GAP, MapReplica
from common.messages import (Action, ActionStatus, Goal, MapDelta, MapSnapshot, Plan, PlannerCause, PlannerStatus, Pose,
                             now_ns)
from common.runtime import Interface, Service
from services.planner.config import PlannerConfig
from services.planner.errors import PlannerInputError
from services.planner.goals import StateGoal, VisibilityGoal
from services.planner.horizon import Output, RecedingHorizon
from services.planner.inspect import InspectGoal, Region
from services.planner.mapinput import split_voxels
from services.planner.planner import Planner

# map/snapshot is queried (at start and after a gap in the deltas), not subscribed
INTERFACE = Interface(inputs=("map/delta", "map/snapshot", "slam/pose", "planner/goal", "cmd/status"),
                      outputs=("cmd/action", "planner/plan", "planner/status"))
MAP_REBUILD_MIN_S = 0.2  # coalesce bursts of deltas into one rebuild
STATUS_REPEAT_S = 1.0  # the current planner/status again, with the stamp of its change (see _repeat_status)
RESUME_TOUCH_S = 2.0  # the goal file's mtime is refreshed this often while the goal is active ...
RESUME_MAX_AGE_S = 30.0  # ... so a file older than this is a dead run's goal, not this mission's
FINAL_STOPS = (PlannerCause.CANCELLED, PlannerCause.BUDGET_EXHAUSTED)  # a "stopped" that ends the goal for good


class PlannerNode:
    """Wires a ``Service`` to a ``Planner`` and a ``RecedingHorizon``."""

    def __init__(self, service: Service, config: PlannerConfig, planner: Planner | None = None) -> None:
        self.svc, self.config = service, config
        service.declare(INTERFACE)
        self.log = logging.getLogger("planner")
        self.planner = planner or Planner(config)
        # Action ids must never repeat, also across a restart of this service (the bridge rejects
        # an id it accepted before): a token per process.
        self.horizon = RecedingHorizon(self.planner, config, id_prefix=f"plan-{uuid.uuid4().hex[:6]}")
        self.replica = MapReplica()
        self._last_status: PlannerStatus | None = None  # repeated by _repeat_status
        self._lock = threading.Lock()
        self._map_dirty = threading.Event()
        self._need_snapshot = True
        self._installed = (-1, -1)
        self._fused_seq = -1  # the newest camera frame a map delta fused (frame_seq), for confirm_view
        self.actions = service.output("cmd/action")
        self.plans = service.output("planner/plan")
        self.status = service.output("planner/status")
        self.pose_in = service.latest("slam/pose", Pose)
        service.ordered("map/delta", MapDelta, self._on_delta)
        service.ordered("planner/goal", Goal, self._on_goal)
        service.ordered("cmd/status", ActionStatus, self._on_status)
        service.spawn(self._pose_loop, name="pose")
        service.spawn(self._map_loop, name="map")
        service.every(STATUS_REPEAT_S, self._repeat_status, name="status")
        service.extra_stats = self._stats
        self._resume_goal()

    # -- handlers (worker threads) -----------------------------------------------------------
    def _on_delta(self, delta: MapDelta) -> None:
        with self._lock:
            result = self.replica.apply_delta(delta)
            if result != DUPLICATE:
                self._fused_seq = max(self._fused_seq, int(delta.frame_seq))
            if result == GAP:
                self._need_snapshot = True
        if result != DUPLICATE:
            self._map_dirty.set()

    def _on_goal(self, goal: Goal) -> None:
        now = now_ns()
        with self._lock:
            if goal.kind == "cancel":
                out = self.horizon.cancel(now, f"cancelled by goal {goal.id}")
            else:
                try:
                    spec = goal_spec(goal)
                except PlannerInputError as exc:
                    self.log.warning("dropped goal %s: %s", goal.id, exc)
                    return
                out = self.horizon.set_goal(goal.id, spec, now)
                self._save_goal(goal)
            self._publish(out)

    # -- crash recovery: the active goal survives a restart ----------------------------------
    def _save_goal(self, goal: Goal) -> None:
        path = self.config.resume_file
        if not path:
            return
        try:
            write_atomic(path, lambda fh: fh.write(goal.encode()))
        except OSError as exc:
            self.log.warning("cannot write the resume file %s: %s", path, exc)

    def _drop_goal(self) -> None:
        path = self.config.resume_file
        if path and os.path.exists(path):
            try:
                os.remove(path)
            except OSError as exc:
                self.log.warning("cannot remove the resume file %s: %s", path, exc)

    def _resume_goal(self) -> None:
        path = self.config.resume_file
        if not path or not os.path.isfile(path):
            return
        try:
            age = time.time() - os.path.getmtime(path)
            if age > RESUME_MAX_AGE_S:
                self.log.info("ignoring resume file %s: not refreshed for %.0f s (an old run's goal)", path, age)
                self._drop_goal()
                return
            with open(path, "rb") as fh:
                goal = Goal.decode(fh.read())
        except Exception as exc:  # unreadable: say so and start idle
            self.log.warning("ignoring resume file %s: %s", path, exc)
            return
        self.log.info("resuming goal %s from %s", goal.id, path)
        self._on_goal(goal)

    def _on_status(self, status: ActionStatus) -> None:
        with self._lock:
            self._publish(self.horizon.on_action_status(status.id, status.state, status.reason,
                                                        status.stamp_ns, now_ns(), status.duration_s))

    def _pose_loop(self) -> None:
        touched = 0.0
        while not self.svc.stopping:
            pose = self.pose_in.get(timeout=0.05)
            with self._lock:
                if pose is not None:
                    self._publish(self.horizon.on_pose(pose.stamp_ns, pose.T_world_camera, pose.state, now_ns(), seq=pose.seq))
                self._publish(self.horizon.tick(now_ns()))
                active = self.horizon.goal is not None
            path = self.config.resume_file
            if path and active and time.monotonic() - touched > RESUME_TOUCH_S:
                touched = time.monotonic()
                try:
                    os.utime(path)
                except OSError:
                    pass

    def _map_loop(self) -> None:
        last = 0.0
        while not self.svc.stopping:
            if self._need_snapshot:
                self._fetch_snapshot()
            if not self._map_dirty.wait(0.1):
                continue
            wait = MAP_REBUILD_MIN_S - (time.monotonic() - last)
            if wait > 0 and self.svc.wait(wait):
                return
            self._map_dirty.clear()
            with self._lock:
                if not self.replica.ready:
                    continue
                r = self.replica
                version = (r.epoch, r.seq)
                keys, logodds, classes, res = r.keys.copy(), r.logodds.copy(), list(r.classes), r.resolution
                fused = self._fused_seq
            try:
                trav, obs = split_voxels(keys, logodds, classes, res)
                built = self.planner.build_map(trav, obs, res)
            except PlannerInputError as exc:
                self.log.warning("map %s not usable: %s", version, exc)
                continue
            last = time.monotonic()
            with self._lock:
                self.planner.install(built)
                self._installed = version
                self._publish(self.horizon.on_map(now_ns(), frame_seq=fused if fused >= 0 else None))

    def _fetch_snapshot(self) -> None:
        replies = self.svc.bus.get(self.svc.keys.topic("map/snapshot"), timeout=2.0)
        for _, payload in replies:
            try:
                snap = MapSnapshot.decode(payload)
            except Exception as exc:  # a bad reply is dropped like any bad message
                self.log.warning("bad map snapshot: %s", exc)
                continue
            with self._lock:
                self.replica.apply_snapshot(snap)
                self._need_snapshot = False
            self._map_dirty.set()
            return
        self.svc.wait(0.5)  # no mapper yet: try again soon, never spin

    # -- output -------------------------------------------------------------------------------
    def _publish(self, out: Output) -> None:
        stamp = now_ns()
        for a in out.actions:
            self.actions.put(Action(id=a.id, primitive=a.primitive, magnitude=float(a.magnitude),
                                    duration_s=float(a.duration_s), deadline_ns=int(a.deadline_ns),
                                    radius_m=float(a.radius_m),
                                    stamp_ns=stamp, source="planner"))
        if out.plan is not None:
            r = out.plan
            self.plans.put(Plan(goal_id=self.horizon.goal_id, stamp_ns=stamp,
                                path=np.asarray(r.points, float).reshape(-1, 3),
                                normals=np.asarray(r.normals, float).reshape(-1, 3),
                                headings=np.asarray(r.headings, float).reshape(-1, 3),
                                primitives=list(r.primitives), expansions=int(r.expansions),
                                planning_ms=float(r.planning_ms), map_epoch=self._installed[0],
                                map_seq=self._installed[1]))
        if out.status is not None:
            s = out.status
            if s.state in ("reached", "unreachable") or (s.state == "stopped" and self.horizon.goal is None
                                                          and s.cause in FINAL_STOPS):
                self._drop_goal()
            msg = PlannerStatus(state=s.state, reason=s.reason, cause=s.cause.value, goal_id=s.goal_id, step=s.step,
                                stamp_ns=stamp)
            self._last_status = msg
            self.status.put(msg)
            self.log.info("%s: %s", s.state, s.reason)

    def _repeat_status(self) -> None:
        """planner/status is published when the state changes, and a state topic may lose a sample
        (congestion control DROP: a slow subscriber's queue at the router overflows). Lost, a
        "stopped" left an operator's supervisor believing "waiting" for minutes (the container
        CI, a loaded host, the robot network just back). Repeated every ``STATUS_REPEAT_S`` with
        the stamp of the change, a subscriber converges within a second and tells a repeat from a
        new status by ``(goal_id, stamp_ns)``."""
        with self._lock:  # never a repeat of an older status after a newer one
            if self._last_status is not None:
                self.status.put(self._last_status)

    def _coverage(self) -> float | None:
        """The inspection goal's coverage on the planner's map (None: no inspection)."""
        if not self._lock.acquire(timeout=0.5):  # the info loop never waits long on a replan
            return None
        try:
            ins, g = self.horizon.inspector, self.planner.graph
            if ins is None or g is None or not len(g):
                return None
            return round(ins.coverage(self.planner).fraction, 4)
        finally:
            self._lock.release()

    def _stats(self) -> dict:
        g = self.planner.graph
        return {"state": self.horizon.state, "reason": self.horizon.reason, "cause": self.horizon.cause.value,
                "map": list(self._installed),
                "sent_ahead": self.horizon.sent_ahead, "future_poses": self.horizon.future_poses,
                "centroids": 0 if g is None else len(g.manifold), "build_ms": round(self.planner.last_build_ms, 1),
                "coverage": self._coverage(),
                "last_plan_ms": round(self.horizon.last_plan.planning_ms, 2) if self.horizon.last_plan else None}


def goal_spec(goal: Goal) -> StateGoal | VisibilityGoal | InspectGoal:
    """The planner's goal for a ``Goal`` message (not a cancel); bad values: ``PlannerInputError``."""
    if goal.kind == "state":
        return StateGoal(goal.point, goal.normal, goal.heading)
    if goal.kind == "visibility":
        return VisibilityGoal(goal.point)
    if goal.kind == "inspect":
        return InspectGoal(None if goal.region is None else Region.from_box(goal.region),
                           goal.coverage or None, goal.budget_s or None)
    raise PlannerInputError(f"goal kind {goal.kind!r} is not a goal to plan for")


def build(service: Service, config: PlannerConfig):
    """``run_service`` hook: declare everything; the service's own loop does the rest."""
    config.validate()
    PlannerNode(service, config)
    return None
