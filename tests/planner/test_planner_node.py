"""The planner service over an in-process bus: snapshot fetch, goal, one action per replan."""

from __future__ import annotations

import threading
import time

import numpy as np

from common.bus import MemoryBus
from common.keys import Keys
from common.messages import (ActionStatus, Goal, MapDelta, MapSnapshot, Plan, PlannerCause, PlannerStatus, Pose,
                             decode_any, now_ns)
from common.runtime import Service
from services.planner.config import PlannerConfig
from services.planner.frames import state_camera, state_transform
from services.planner.node import PlannerNode
from sim.groundtruth import plant_map
from sim.plants import make_plant

RES = 0.004


def _wait(cond, timeout=20.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_node_runs_a_goal_to_reached_over_the_bus():
    vm = plant_map(make_plant("bench_16mm"), RES)
    keys = Keys("t1")
    bus = MemoryBus()
    snapshot = MapSnapshot(epoch=1, seq=5, stamp_ns=now_ns(), resolution=RES, classes=vm.classes,
                           keys=vm.keys, logodds=vm.logodds).encode()
    bus.queryable(keys.topic("map/snapshot"), lambda key, params: snapshot)
    got: list = []
    lock = threading.Lock()

    def record(key, payload):
        with lock:
            got.append(decode_any(payload))

    for topic in ("cmd/action", "planner/plan", "planner/status"):
        bus.subscribe(keys.topic(topic), record)
    cfg = PlannerConfig()
    with Service("planner", bus, keys, settings=cfg) as svc:
        node = PlannerNode(svc, cfg)
        svc.start()
        assert _wait(lambda: node.planner.graph is not None), "map from the snapshot"
        # a delta the replica already has (seq 5) is a duplicate: ignored
        bus.put(keys.topic("map/delta"), MapDelta(epoch=1, seq=5, stamp_ns=now_ns(), resolution=RES,
                                                  classes=vm.classes, keys=vm.keys[:1],
                                                  logodds=vm.logodds[:1]).encode())
        time.sleep(0.05)
        assert node.replica.seq == 5 and len(node.replica.keys) == len(vm.keys)
        planner = node.planner
        state = planner.locate([0.0, -0.008, 0.05])

        def pose(stamp, node_id):
            p, n, b = planner.state(node_id)
            T = state_transform(p, n, b) @ state_camera(cfg.camera)
            bus.put(keys.topic("slam/pose"), Pose(seq=stamp, stamp_ns=stamp, T_world_camera=T).encode())

        pose(now_ns(), state)
        bus.put(keys.topic("planner/goal"), Goal(id="g1", kind="state", point=np.array([0.0, -0.008, 0.12])).encode())
        handled = 0
        for _ in range(100):
            ok = _wait(lambda: any(isinstance(m, PlannerStatus) and m.state in ("reached", "unreachable", "stopped")
                                   for m in got) or sum(type(m).__name__ == "Action" for m in got) > handled)
            assert ok
            with lock:
                actions = [m for m in got if type(m).__name__ == "Action"]
                plans = [m for m in got if isinstance(m, Plan)]
                final = [m for m in got if isinstance(m, PlannerStatus) and m.state in ("reached", "unreachable", "stopped")]
            if final:
                break
            action = actions[handled]
            handled += 1
            assert action.primitive in ("UP", "DOWN", "LEFT", "RIGHT") and action.magnitude > 0
            # the robot executes it perfectly: it lands on the plan's next state
            nxt = planner.locate(plans[-1].path[1], plans[-1].normals[1], plans[-1].headings[1])
            bus.put(keys.topic("cmd/status"), ActionStatus(id=action.id, state="done", stamp_ns=now_ns()).encode())
            time.sleep(0.002)
            pose(now_ns(), nxt)
        assert final and final[0].state == "reached", final
        assert final[0].cause == PlannerCause.GOAL_REACHED  # the typed cause travels with the status
        assert handled > 5
        # exactly one action was sent per plan
        assert len(actions) == handled


def test_the_status_is_repeated_with_the_stamp_of_its_change():
    """planner/status goes out on every change and again every second: a subscriber that lost
    the sample (congestion control DROP at a slow link) still learns the planner stopped, and
    tells a repeat from a new status by (goal_id, stamp_ns)."""
    keys = Keys("t2")
    bus = MemoryBus()
    got: list[PlannerStatus] = []
    lock = threading.Lock()

    def record(key, payload):
        with lock:
            got.append(PlannerStatus.decode(payload))
    bus.subscribe(keys.topic("planner/status"), record)
    cfg = PlannerConfig()
    with Service("planner", bus, keys, settings=cfg) as svc:
        PlannerNode(svc, cfg)
        svc.start()
        bus.put(keys.topic("planner/goal"), Goal(id="g1", kind="state", point=np.array([0.0, 0.0, 0.1])).encode())
        assert _wait(lambda: len(got) >= 1, 5.0)
        with lock:
            first = got[0]
        assert first.state == "waiting" and first.goal_id == "g1"  # no pose, no map yet
        assert _wait(lambda: len(got) >= 3, 5.0), got
        with lock:
            repeats = list(got[1:3])
    assert all((r.goal_id, r.stamp_ns, r.state, r.reason) == (first.goal_id, first.stamp_ns, first.state, first.reason)
               for r in repeats), repeats
