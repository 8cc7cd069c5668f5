"""The SLAM service as its own process over real Zenoh on loopback (multicast off)."""

import time

from common.messages import Frame, Intrinsics, Pose

from slam_fixtures import pyramid_depth


def test_service_process_publishes_poses(procs, zh):
    got = zh.Received(Pose)
    K = Intrinsics(fx=200.0, fy=200.0, cx=63.5, cy=47.5, width=128, height=96)
    with zh.listening_bus("slamtest") as (bus, keys, port):
        sub = bus.subscribe(keys.topic("slam/pose"), got)
        pub = bus.publisher(keys.topic("camera/rgbd"), "stream")
        proc = procs.service("services.slam", port, "slamtest", "--set", "keyframes.translation_m=0.02")
        try:
            deadline = time.monotonic() + 60
            seq = 0
            while time.monotonic() < deadline and len(got) < 5:
                pub.put(Frame(seq=seq, stamp_ns=1_000_000 + seq * 33_000_000, intrinsics=K,
                              depth_scale=10000.0, depth=pyramid_depth()).encode())
                seq += 1
                time.sleep(0.05)
        finally:
            rc, out = procs.finish(proc)
            sub.undeclare()
    assert len(got) >= 5, out
    assert all(p.state == "ok" for p in got.items())
    assert rc == 0, out
