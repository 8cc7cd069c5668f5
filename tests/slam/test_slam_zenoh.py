"""The SLAM service as its own process over real Zenoh on loopback (multicast off)."""

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from common.bus import ZenohBus
from common.messages import Frame, Intrinsics, Pose
from common.session import free_port, loopback, open_session

from slam_fixtures import pyramid_depth

REPO = Path(__file__).resolve().parents[2]


def test_service_process_publishes_poses():
    port = free_port()
    settings = loopback(port, listen=True, robot="slamtest")
    keys = settings.keys
    got: list[Pose] = []
    lock = threading.Lock()
    K = Intrinsics(fx=200.0, fy=200.0, cx=63.5, cy=47.5, width=128, height=96)
    with open_session(settings) as session:
        bus = ZenohBus(session)

        def on_pose(key, payload):
            with lock:
                got.append(Pose.decode(payload))

        sub = bus.subscribe(keys.topic("slam/pose"), on_pose)
        pub = bus.publisher(keys.topic("camera/rgbd"), "stream")
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.slam", "-e", f"tcp/127.0.0.1:{port}", "--no-multicast",
             "--robot", "slamtest", "--set", "keyframes.translation_m=0.02"],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 60
            seq = 0
            while time.monotonic() < deadline:
                pub.put(Frame(seq=seq, stamp_ns=1_000_000 + seq * 33_000_000, intrinsics=K,
                              depth_scale=10000.0, depth=pyramid_depth()).encode())
                seq += 1
                time.sleep(0.05)
                with lock:
                    if len(got) >= 5:
                        break
        finally:
            proc.terminate()
            out, _ = proc.communicate(timeout=20)
            sub.undeclare()
    assert len(got) >= 5, out.decode(errors="replace")[-3000:]
    assert all(p.state == "ok" for p in got)
    assert proc.returncode == 0, out.decode(errors="replace")[-3000:]
