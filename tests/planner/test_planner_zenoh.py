"""The planner service as its own process over real Zenoh on loopback (multicast off)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from common.bus import ZenohBus
from common.messages import Action, Goal, MapSnapshot, PlannerStatus, Pose, now_ns
from common.session import free_port, loopback, open_session
from services.planner.config import CameraConfig
from services.planner.frames import state_camera, state_transform
from services.planner.groundtruth import plant_map
from sim.plants import make_plant

REPO = Path(__file__).resolve().parents[2]
RES = 0.004


def test_service_process_sends_one_action_for_a_goal():
    vm = plant_map(make_plant("bench_16mm"), RES)
    snapshot = MapSnapshot(epoch=0, seq=0, stamp_ns=now_ns(), resolution=RES, classes=vm.classes,
                           keys=vm.keys, logodds=vm.logodds).encode()
    # the robot on the stem's -y face at z = 5 cm, heading up, through the planner's camera mount
    T = state_transform(np.array([0.0, -0.008, 0.05]), np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    T = T @ state_camera(CameraConfig())
    port = free_port()
    settings = loopback(port, listen=True, robot="plantest")
    keys = settings.keys
    actions, statuses = [], []
    lock = threading.Lock()
    with open_session(settings) as session:
        bus = ZenohBus(session)
        q = bus.queryable(keys.topic("map/snapshot"), lambda key, params: snapshot)
        subs = [bus.subscribe(keys.topic("cmd/action"), lambda k, p: actions.append(Action.decode(p))),
                bus.subscribe(keys.topic("planner/status"), lambda k, p: statuses.append(PlannerStatus.decode(p)))]
        pose_pub = bus.publisher(keys.topic("slam/pose"), "stream")
        goal_pub = bus.publisher(keys.topic("planner/goal"), "command")
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        proc = subprocess.Popen([sys.executable, "-m", "services.planner", "-e", f"tcp/127.0.0.1:{port}",
                                 "--no-multicast", "--robot", "plantest"],
                                cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 60
            seq = 0
            while time.monotonic() < deadline:
                seq += 1
                pose_pub.put(Pose(seq=seq, stamp_ns=now_ns(), T_world_camera=T).encode())
                with lock:
                    if actions:
                        break
                if seq % 5 == 0:  # until the service has matched and planned
                    goal_pub.put(Goal(id="z1", kind="state", point=np.array([0.0, -0.008, 0.3])).encode())
                time.sleep(0.1)
        finally:
            proc.terminate()
            out, _ = proc.communicate(timeout=20)
            for s in subs:
                s.undeclare()
            q.undeclare()
    log = out.decode(errors="replace")[-3000:]
    assert actions, log
    assert actions[0].primitive == "UP" and actions[0].source == "planner", actions[0]
    assert any(s.state == "executing" for s in statuses), log
    assert proc.returncode == 0, log
