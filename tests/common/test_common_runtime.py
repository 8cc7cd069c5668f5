"""The service runtime over the in-process bus: latest-value and ordered inputs, bad input,
handler failures, periodic tasks, ServiceInfo, liveliness, signals and shutdown."""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest

from common.bus import MemoryBus
from common.keys import Keys
from common.messages import Action, EStop, MapSnapshot, Pose, ServiceInfo
from common.runtime import Service

pytestmark = pytest.mark.timeout(60)
KEYS = Keys("t1")


def pose(seq: int) -> Pose:
    return Pose(seq=seq, stamp_ns=seq, T_world_camera=np.eye(4))


def wait_until(pred, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


@dataclass
class Settings:
    rate_hz: float = 5.0


@pytest.fixture
def bus():
    return MemoryBus()


@pytest.fixture
def svc(bus):
    s = Service("unit", bus, KEYS, settings=Settings(), info_period_s=0.05)
    yield s
    s.close()


def test_latest_input_keeps_only_the_newest(bus, svc):
    poses = svc.latest("slam/pose", Pose)
    svc.start()
    for i in range(50):
        bus.put(KEYS.topic("slam/pose"), pose(i).encode())
    got = poses.get(timeout=1.0)
    assert got.seq == 49
    assert poses.get(timeout=0.2) is None  # no backlog: the 49 older ones are gone
    assert poses.stats.dropped == 49 and poses.stats.count == 1
    bus.put(KEYS.topic("slam/pose"), pose(50).encode())
    assert poses.get(timeout=1.0).seq == 50


def test_latest_input_wakes_a_waiting_reader(bus, svc):
    poses = svc.latest("slam/pose", Pose)
    svc.start()
    got = []
    t = threading.Thread(target=lambda: got.append(poses.get(timeout=5.0)))
    t.start()
    time.sleep(0.1)
    bus.put(KEYS.topic("slam/pose"), pose(3).encode())
    t.join(5)
    assert got and got[0].seq == 3


def test_ordered_input_preserves_order(bus, svc):
    seen = []
    svc.ordered("cmd/action", Action, lambda a: seen.append(a.id))
    svc.start()
    ids = [f"a{i}" for i in range(300)]
    for i in ids:
        bus.put(KEYS.topic("cmd/action"), Action(id=i, primitive="UP", magnitude=0.01).encode())
    wait_until(lambda: len(seen) == len(ids))
    assert seen == ids


def test_bad_message_is_logged_dropped_and_the_service_goes_on(bus, svc, caplog):
    poses = svc.latest("slam/pose", Pose)
    seen = []
    svc.ordered("cmd/estop", EStop, lambda e: seen.append(e.engaged))
    svc.start()
    with caplog.at_level(logging.WARNING):
        bus.put(KEYS.topic("slam/pose"), b"\x00garbage")
        assert poses.get(timeout=0.3) is None
        bus.put(KEYS.topic("slam/pose"), EStop(engaged=True).encode())  # valid bytes, wrong type
        assert poses.get(timeout=0.3) is None
        bus.put(KEYS.topic("slam/pose"), pose(1).encode())
        assert poses.get(timeout=1.0).seq == 1
        bus.put(KEYS.topic("cmd/estop"), b"\xff\xff")
        bus.put(KEYS.topic("cmd/estop"), EStop(engaged=True).encode())
        wait_until(lambda: seen == [True])
    assert poses.stats.bad == 2
    assert svc._inputs["cmd/estop"].stats.bad == 1
    assert any("dropped a bad message" in r.getMessage() for r in caplog.records)
    assert not svc.stopping


def test_handler_exception_does_not_kill_the_service(bus, svc, caplog):
    seen = []

    def handler(a: Action) -> None:
        if a.id == "boom":
            raise RuntimeError("handler bug")
        seen.append(a.id)

    svc.ordered("cmd/action", Action, handler)
    svc.start()
    with caplog.at_level(logging.ERROR):
        for i in ("a", "boom", "b"):
            bus.put(KEYS.topic("cmd/action"), Action(id=i, primitive="STOP").encode())
        wait_until(lambda: seen == ["a", "b"])
    assert svc.errors == 1 and not svc.stopping
    assert any(r.exc_info and "handler bug" in str(r.exc_info[1]) for r in caplog.records)


def test_periodic_task_and_its_failures(bus, svc):
    ticks = []

    def tick():
        ticks.append(time.monotonic())
        if len(ticks) == 2:
            raise ValueError("one bad tick")

    svc.every(0.02, tick, name="tick")
    svc.start()
    wait_until(lambda: len(ticks) >= 6)
    assert svc.errors >= 1 and not svc.stopping


def test_crashed_worker_stops_the_service_with_exit_code_1(bus):
    s = Service("crashy", bus, KEYS, info_period_s=10)

    def worker():
        raise RuntimeError("worker bug")

    s.spawn(worker, name="w")
    assert s.run() == 1 and s.crashed


def test_service_info_published(bus, svc):
    infos = []
    bus.subscribe(KEYS.info("unit"), lambda k, p: infos.append(ServiceInfo.decode(p)))
    svc.latest("slam/pose", Pose)
    out = svc.output("planner/plan")
    svc.extra_stats = lambda: {"frames_done": 7}
    svc.start()
    wait_until(lambda: len(infos) >= 2)
    info = infos[-1]
    assert info.name == "unit" and info.pid == os.getpid()
    assert info.inputs == [KEYS.topic("slam/pose")] and out.key in info.outputs
    assert info.settings == {"rate_hz": 5.0}
    assert info.stats["frames_done"] == 7 and "slam/pose" in info.stats["inputs"]


def test_output_put_encodes_and_counts(bus, svc):
    out = svc.output("slam/pose")
    got = []
    bus.subscribe(KEYS.topic("slam/pose"), lambda k, p: got.append(Pose.decode(p).seq))
    svc.start()
    assert out.matching()
    for i in range(3):
        out.put(pose(i))
    assert got == [0, 1, 2] and out.stats.count == 3


def test_queryable(bus, svc):
    snap = MapSnapshot(epoch=1, seq=2, stamp_ns=3, resolution=0.005, classes=["a"],
                       keys=np.zeros((1, 3), np.int32), logodds=np.zeros((1, 1), np.float32))
    svc.queryable("map/snapshot", lambda params: snap if params != "none" else None)
    svc.start()
    (key, payload), = bus.get(KEYS.topic("map/snapshot"))
    assert MapSnapshot.decode(payload).seq == 2
    assert bus.get(KEYS.topic("map/snapshot") + "?none") == []


def test_liveliness_token_present_then_gone(bus):
    events = []
    bus.watch_alive(KEYS.alive_all, lambda k, up: events.append((k, up)))
    s = Service("lively", bus, KEYS, info_period_s=10)
    assert bus.alive(KEYS.alive_all) == []
    s.start()
    assert bus.alive(KEYS.alive_all) == [KEYS.alive("lively")]
    s.close()
    s.close()  # idempotent
    assert bus.alive(KEYS.alive_all) == []
    assert events == [(KEYS.alive("lively"), True), (KEYS.alive("lively"), False)]


@pytest.fixture
def restore_signals():
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


def test_sigterm_stops_run_quickly_and_closes(bus, restore_signals):
    s = Service("sig", bus, KEYS, info_period_s=0.05)
    poses = s.latest("slam/pose", Pose)
    got = []

    def main():
        while not s.stopping:
            p = poses.get()  # blocks with no timeout: stop must still wake it
            if p is not None:
                got.append(p.seq)

    threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGTERM)).start()
    t0 = time.monotonic()
    rc = s.run(main)
    assert rc == 0 and time.monotonic() - t0 < 0.3 + 2.0 + 1.0
    assert bus.alive(KEYS.alive_all) == []
    assert not [t for t in s._threads if t.is_alive()]


def test_ordered_input_drops_and_counts_beyond_maxsize(bus, svc):
    release = threading.Event()
    seen: list[str] = []

    def slow(a: Action) -> None:
        release.wait(10)
        seen.append(a.id)

    svc.ordered("cmd/action", Action, slow, maxsize=3)
    svc.start()
    for i in range(10):  # the first is taken by the worker at once; 3 wait; the rest are dropped
        bus.put(KEYS.topic("cmd/action"), Action(id=f"a{i}", primitive="UP").encode())
    release.set()
    stats = svc._inputs["cmd/action"].stats
    wait_until(lambda: len(seen) + stats.dropped == 10)
    assert seen == sorted(seen, key=lambda s: int(s[1:]))  # in order
    assert stats.dropped >= 10 - 1 - 3  # one in the handler, three waiting: the rest dropped, counted
    assert svc.info().stats["inputs"]["cmd/action"]["dropped"] == stats.dropped


def test_an_ordered_input_is_bounded_in_bytes_as_well_as_in_count():
    """A flood of large payloads (a hostile client on a subscribed key) is dropped and counted
    once the waiting bytes reach the bound, however few they are; taking frees the room."""
    from common.bus import Fifo

    q = Fifo(maxsize=1000, max_bytes=10_000)
    for _ in range(5):
        q.offer(b"x" * 4000)
    assert q.bytes == 8000 and q.dropped == 3  # two fit, the next three would pass 10 kB
    assert q.take(0.1) == b"x" * 4000 and q.bytes == 4000
    q.offer(b"y" * 6000)  # room again
    assert q.dropped == 3 and q.bytes == 10_000
    q.offer(b"z")
    assert q.dropped == 4


def test_latest_input_over_zenoh_takes_the_newest_of_a_flood():
    # the slot holds zenoh's ZBytes and copies out only what is read
    from common.bus import ZenohBus
    from common.messages import Frame, Intrinsics
    from common.session import free_port, loopback, open_session

    port = free_port()
    h, w = 120, 160
    frames = [Frame(seq=i, stamp_ns=i, intrinsics=Intrinsics(100.0, 100.0, w / 2, h / 2, w, h), depth_scale=1000.0,
                    depth=np.full((h, w), i, np.uint16)) for i in range(40)]
    with open_session(loopback(port, listen=True)) as sa, open_session(loopback(port)) as sb:
        with Service("sub", ZenohBus(sb), KEYS, info_period_s=60) as sub, Service("pub", ZenohBus(sa), KEYS, info_period_s=60) as pub:
            inp = sub.latest("camera/rgbd", Frame)
            out = pub.output("camera/rgbd", qos="command")  # reliable: every frame arrives, so the last one is 39
            sub.start()
            pub.start()
            wait_until(out.matching)
            for f in frames:
                out.put(f)
            newest = None
            deadline = time.monotonic() + 10
            while (newest is None or newest.seq != 39) and time.monotonic() < deadline:
                got = inp.get(timeout=1.0)
                newest = got or newest
            assert newest is not None and newest.seq == 39 and int(newest.depth[0, 0]) == 39
            assert inp.stats.count + inp.stats.dropped == 40 and inp.stats.bad == 0
            assert inp.get(timeout=0.2) is None  # nothing left behind


def test_allocator_tuning_stops_page_faults_on_frame_sized_buffers():
    import subprocess
    import sys

    code = (
        "import resource, sys, zenoh\n"
        "from common.malloc import tune_for_large_payloads\n"
        "ok = tune_for_large_payloads() if sys.argv[1] == 'tuned' else True\n"
        "b = bytes(1536000)\n"
        "zenoh.ZBytes(b).to_bytes()\n"
        "n0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt\n"
        "for _ in range(20): zenoh.ZBytes(b).to_bytes()\n"
        "print(ok, (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - n0) / 20)\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", code, "tuned"], capture_output=True, text=True, timeout=60, env=env)
    assert out.returncode == 0, out.stderr
    ok, faults = out.stdout.split()
    assert ok == "True" and float(faults) < 20  # a fresh 1.5 MB buffer would be ~375 faults each
