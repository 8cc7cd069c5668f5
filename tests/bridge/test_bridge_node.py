"""The bridge service: through the in-process bus (sim mode, every topic), and as its own process
over real Zenoh on loopback."""

from __future__ import annotations

import threading
from contextlib import contextmanager
import time

import numpy as np

from common.bus import MemoryBus
from common.keys import Keys
from common.messages import Action, ActionStatus, EStop, Frame, Pose, RobotState, TofReading
from common.runtime import Service
from services.bridge.config import BridgeConfig, CameraSourceConfig, SimConfig
from services.bridge.node import BridgeNode


def _decoded(bus: MemoryBus, keys: Keys, topic: str, cls):
    key = keys.topic(topic)
    return [cls.decode(p) for k, p in list(bus.sent) if k == key]


@contextmanager
def _sim_bridge(robot: str, camera: CameraSourceConfig, planner: bool = False):
    """A started sim-mode bridge on the memory bus (with a planner's liveliness token when asked),
    stopped and closed on the way out; yields ``(bus, keys, svc, node, token)``."""
    bus, keys = MemoryBus(), Keys(robot)
    cfg = BridgeConfig(mode="sim", sim=SimConfig(plant="bench_16mm"), camera=camera)
    cfg.actions.settle_s = 0.05
    svc = Service("bridge", bus, keys, settings=cfg)
    node = BridgeNode(svc, cfg)
    token = [bus.token(keys.alive("planner"))] if planner else [None]
    svc.start()
    node.start()
    try:
        assert node.core.wait_ready(5.0)
        yield bus, keys, svc, node, token
    finally:
        if token[0] is not None:
            token[0].undeclare()
        svc.stop()
        node.close()
        svc.close()


def test_node_in_sim_mode_over_the_memory_bus(zh):
    camera = CameraSourceConfig(source="sim", rate_hz=5.0, rgb_codec="jpeg", depth_codec="png")
    with _sim_bridge("nodetest", camera) as (bus, keys, svc, node, _):
        status = lambda: _decoded(bus, keys, "cmd/status", ActionStatus)  # noqa: E731
        bus.put(keys.topic("cmd/action"), Action(id="n1", primitive="UP", magnitude=0.002).encode())
        zh.wait_for(lambda: [s.state for s in status() if s.id == "n1"][-1:] == ["done"],
                    what=lambda: f"n1 done: {[(s.state, s.reason) for s in status() if s.id == 'n1']} {node.stats()}")
        assert [s.state for s in status() if s.id == "n1"] == ["accepted", "running", "done"]
        bus.put(keys.topic("cmd/action"), Action(id="n2", primitive="LEFT", duration_s=2.0).encode())
        zh.wait_for(lambda: any(s.id == "n2" and s.state == "running" for s in status()))
        bus.put(keys.topic("cmd/estop"), EStop(engaged=True, reason="operator").encode())
        zh.wait_for(lambda: any(s.id == "n2" and s.state == "failed" for s in status()))
        assert [s.reason for s in status() if s.id == "n2"][-1] == "e-stop"
        zh.wait_for(lambda: any(s.estop for s in _decoded(bus, keys, "robot/state", RobotState)))
        bus.put(keys.topic("cmd/action"), b"\x93garbage")  # a bad payload is dropped, not fatal
        zh.wait_for(lambda: len(_decoded(bus, keys, "camera/rgbd", Frame)) >= 2)
        frames = _decoded(bus, keys, "camera/rgbd", Frame)
        f = frames[-1]
        assert f.source == "sim" and f.depth_codec == "png" and f.rgb_codec == "jpeg"
        assert f.depth.shape == (240, 424) and f.rgb.shape == (240, 424, 3) and f.depth_scale == 10000.0
        assert [x.seq for x in frames] == list(range(len(frames)))
        # the stem is in view (under e-stop the PID is off too, and the body may tip back and
        # look past the stem in later frames: that is the robot, not the camera)
        assert max(np.count_nonzero(x.depth) for x in frames) > 1000
        truth = _decoded(bus, keys, "sim/truth", Pose)
        assert truth and truth[0].seq == frames[0].seq
        tofs = _decoded(bus, keys, "robot/tof", TofReading)
        assert len(tofs) > 20 and tofs[-1].valid and 0.005 < tofs[-1].distance_m < 0.05
        assert node.stats()["core"]["done"] == 1
        assert svc.errors == 0


def test_service_process_over_zenoh(procs, zh):
    got = zh.Received(ActionStatus)
    with zh.listening_bus("bridgetest") as (bus, keys, port):
        sub = bus.subscribe(keys.topic("cmd/status"), got)
        tof_seen = threading.Event()
        sub2 = bus.subscribe(keys.topic("robot/tof"), lambda k, p: tof_seen.set())
        pub = bus.publisher(keys.topic("cmd/action"), "command")
        proc = procs.service("services.bridge", port, "bridgetest", "--set", "mode=sim", "--set", "camera.source=none",
                             "--set", "actions.settle_s=0.1")
        try:
            assert tof_seen.wait(60), "no robot/tof from the bridge process"
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not any(s.id == "z1" and s.state == "done" for s in got.items()):
                pub.put(Action(id="z1", primitive="UP", magnitude=0.002).encode())
                time.sleep(0.5)
        finally:
            rc, text = procs.finish(proc)
            sub.undeclare()
            sub2.undeclare()
    states = [s.state for s in got.items() if s.id == "z1"]
    # Re-published ids are rejected as duplicates: the action ran once.
    assert states[:3] == ["accepted", "running", "done"], (states, text)
    assert set(states[3:]) <= {"rejected"}
    assert rc == 0, text


def test_motion_stops_when_the_planner_goes_away(zh):
    """The bridge's link-loss safety: the running action and the queue end as soon as the
    planner's liveliness token goes away (its process died, or this host lost the router and
    Zenoh's lease ran out), and the next action after it is back runs normally."""
    with _sim_bridge("halttest", CameraSourceConfig(source="none"), planner=True) as (bus, keys, svc, node, planner):
        status = lambda: _decoded(bus, keys, "cmd/status", ActionStatus)  # noqa: E731
        moving = lambda: [s.moving for s in _decoded(bus, keys, "robot/state", RobotState)]  # noqa: E731
        bus.put(keys.topic("cmd/action"), Action(id="h1", primitive="LEFT", duration_s=2.0).encode())
        bus.put(keys.topic("cmd/action"), Action(id="h2", primitive="UP", magnitude=0.002).encode())
        zh.wait_for(lambda: any(s.id == "h1" and s.state == "running" for s in status()))
        planner[0].undeclare()
        planner[0] = None
        zh.wait_for(lambda: any(s.id == "h1" and s.state == "failed" for s in status()), timeout=5.0)
        assert not any(s.id == "h1" and s.state == "done" for s in status())  # cut short, not run out
        assert [s.reason for s in status() if s.id == "h2"] == ["", "planner gone (process stopped or link to the router lost)"]
        assert node.halts == 1
        zh.wait_for(lambda: moving()[-1:] == [False], timeout=5.0)
        planner[0] = bus.token(keys.alive("planner"))  # back: actions run again, nothing latched
        bus.put(keys.topic("cmd/action"), Action(id="h3", primitive="UP", magnitude=0.002).encode())
        zh.wait_for(lambda: [s.state for s in status() if s.id == "h3"][-1:] == ["done"])


def test_motion_stops_when_the_link_to_the_router_goes(zh):
    """A client-mode bridge that loses its router is not always told that the planner's token
    went; the lost link itself stops the motion (and a lost peer, which is not the router, does
    not)."""
    with _sim_bridge("linktest", CameraSourceConfig(source="none"), planner=True) as (bus, keys, svc, node, planner):
        status = lambda: _decoded(bus, keys, "cmd/status", ActionStatus)  # noqa: E731
        bus.put(keys.topic("cmd/action"), Action(id="l1", primitive="LEFT", duration_s=2.0).encode())
        zh.wait_for(lambda: any(s.id == "l1" and s.state == "running" for s in status()))
        bus.link_event("peer", False)
        time.sleep(0.3)
        assert node.halts == 0 and not any(s.id == "l1" and s.state == "failed" for s in status())
        bus.link_event("router", False)
        zh.wait_for(lambda: any(s.id == "l1" and s.state == "failed" for s in status()), timeout=5.0)
        assert node.halts == 1
        bus.link_event("router", True)  # back: the next action runs
        bus.put(keys.topic("cmd/action"), Action(id="l2", primitive="UP", magnitude=0.002).encode())
        zh.wait_for(lambda: [s.state for s in status() if s.id == "l2"][-1:] == ["done"])
