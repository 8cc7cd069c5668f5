"""The planner service as its own process over real Zenoh on loopback (multicast off)."""

from __future__ import annotations

import time

import numpy as np

from common.messages import Action, Goal, MapSnapshot, PlannerStatus, Pose, now_ns
from services.planner.config import CameraViewConfig
from services.planner.frames import state_camera, state_transform
from sim.groundtruth import plant_map
from sim.plants import make_plant

RES = 0.004


def test_service_process_sends_one_action_for_a_goal(procs, zh):
    vm = plant_map(make_plant("bench_16mm"), RES)
    snapshot = MapSnapshot(epoch=0, seq=0, stamp_ns=now_ns(), resolution=RES, classes=vm.classes,
                           keys=vm.keys, logodds=vm.logodds).encode()
    # the robot on the stem's -y face at z = 5 cm, heading up, through the planner's camera mount
    T = state_transform(np.array([0.0, -0.008, 0.05]), np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    T = T @ state_camera(CameraViewConfig())
    actions, statuses = zh.Received(Action), zh.Received(PlannerStatus)
    with zh.listening_bus("plantest") as (bus, keys, port):
        q = bus.queryable(keys.topic("map/snapshot"), lambda key, params: snapshot)
        subs = [bus.subscribe(keys.topic("cmd/action"), actions), bus.subscribe(keys.topic("planner/status"), statuses)]
        pose_pub = bus.publisher(keys.topic("slam/pose"), "stream")
        goal_pub = bus.publisher(keys.topic("planner/goal"), "command")
        proc = procs.service("services.planner", port, "plantest")
        try:
            deadline = time.monotonic() + 60
            seq = 0
            while time.monotonic() < deadline and not len(actions):
                seq += 1
                pose_pub.put(Pose(seq=seq, stamp_ns=now_ns(), T_world_camera=T).encode())
                if seq % 5 == 0:  # until the service has matched and planned
                    goal_pub.put(Goal(id="z1", kind="state", point=np.array([0.0, -0.008, 0.3])).encode())
                time.sleep(0.1)
        finally:
            rc, log = procs.finish(proc)
            for s in subs:
                s.undeclare()
            q.undeclare()
    first = actions.items()[0] if len(actions) else None
    assert first is not None, log
    assert first.primitive == "UP" and first.source == "planner", first
    assert any(s.state == "executing" for s in statuses.items()), log
    assert rc == 0, log
