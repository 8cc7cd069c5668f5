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
