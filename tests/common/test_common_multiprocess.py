"""Services as separate processes over real Zenoh on loopback, explicit endpoints, multicast off:
peers, a router with several clients (two robot ids), a client started before its router, and
shutdown on SIGTERM."""

from __future__ import annotations

import threading
import time

import pytest

from common.bus import ZenohBus
from common.keys import Keys
from common.messages import Pose, ServiceInfo
from common.session import BusSettings, free_port, open_session

pytestmark = pytest.mark.timeout(120)
SHUTDOWN_BOUND_S = 2.0 + 1.0  # the 2 s contract plus slack for a loaded machine


class Infos:
    """The newest ServiceInfo of each service of one robot, as seen by a bus."""

    def __init__(self, bus: ZenohBus, keys: Keys) -> None:
        self.by_name: dict[str, ServiceInfo] = {}
        self._lock = threading.Lock()
        self._sub = bus.subscribe(keys.info_all, self._on)

    def _on(self, key: str, payload: bytes) -> None:
        info = ServiceInfo.decode(payload)
        with self._lock:
            self.by_name[info.name] = info

    def received(self, name: str = "demo-listener") -> int:
        with self._lock:
            info = self.by_name.get(name)
        return int(info.stats.get("received", 0)) if info else 0

    def close(self) -> None:
        self._sub.undeclare()


def assert_stops_cleanly(procs, *ps) -> None:
    for p in ps:
        rc, took = procs.stop(p)
        assert rc == 0, f"exit code {rc}: {procs.output(p)}"
        assert took < SHUTDOWN_BOUND_S, f"took {took:.2f} s to stop after SIGTERM"


def test_peers(procs, zh):
    ep_a, ep_b = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    talker = procs.start("talker", "-l", ep_a, "--no-multicast", module="cli.demo")
    listener = procs.start("listener", "--mode", "peer", "-l", ep_b, "-e", ep_a, "--no-multicast", module="cli.demo")
    zh.wait_for(lambda: zh.port_open(int(ep_b.rsplit(":", 1)[1])), what="the listener peer to listen")
    settings = BusSettings(mode="peer", connect=[ep_a, ep_b], multicast=False)
    with open_session(settings) as session:
        bus = ZenohBus(session)
        infos = Infos(bus, settings.keys)
        zh.wait_for(lambda: infos.received() >= 5, timeout=30, what="the listener peer to receive poses")
        alive = bus.alive(settings.keys.alive_all, timeout=2.0)
        assert settings.keys.alive("demo-talker") in alive and settings.keys.alive("demo-listener") in alive
        infos.close()
    assert_stops_cleanly(procs, listener, talker)


def test_router_with_several_clients(procs, zh, router):
    talker1 = procs.start("talker", "-e", router, "--robot", "r1", "--no-multicast", module="cli.demo")
    listener1 = procs.start("listener", "-e", router, "--robot", "r1", "--no-multicast", module="cli.demo")
    talker2 = procs.start("talker", "-e", router, "--robot", "r2", "--rate", "20", "--no-multicast", module="cli.demo")
    seen: dict[str, int] = {}
    lock = threading.Lock()

    def on_pose(key: str, payload: bytes) -> None:
        Pose.decode(payload)
        with lock:
            seen[key] = seen.get(key, 0) + 1

    with zh.client_bus(router) as bus:  # this test process is one more client
        infos = Infos(bus, Keys("r1"))
        sub = bus.subscribe("stembot/*/slam/pose", on_pose)
        zh.wait_for(lambda: infos.received() >= 5, timeout=30, what="the r1 listener to receive poses")
        zh.wait_for(lambda: len(seen) == 2, timeout=15, what="poses of both robots")
        assert set(seen) == {"stembot/r1/slam/pose", "stembot/r2/slam/pose"}
        assert bus.alive(Keys("r1").alive_all, timeout=2.0) == ["stembot/r1/alive/demo-listener", "stembot/r1/alive/demo-talker"]
        assert bus.alive(Keys("r2").alive_all, timeout=2.0) == ["stembot/r2/alive/demo-talker"]
        sub.undeclare()
        infos.close()
        assert_stops_cleanly(procs, talker2)
        zh.wait_for(lambda: bus.alive(Keys("r2").alive_all, timeout=1.0) == [], timeout=10,
                    what="the stopped talker's liveliness token to go")
    assert_stops_cleanly(procs, listener1, talker1, procs.started[0])  # started[0] is the router


def test_client_started_before_the_router_connects_when_it_appears(procs, zh):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    talker = procs.start("talker", "-e", ep, "--no-multicast", module="cli.demo")
    listener = procs.start("listener", "-e", ep, "--no-multicast", module="cli.demo")
    time.sleep(1.5)  # both are up and retrying against a port nobody listens on
    assert talker.poll() is None and listener.poll() is None
    router = zh.start_router(procs, port)
    with zh.client_bus(ep) as bus:
        infos = Infos(bus, Keys("stembot"))
        zh.wait_for(lambda: infos.received() >= 5, timeout=40, what="the early clients to find the router")
        infos.close()
    assert_stops_cleanly(procs, talker, listener, router)
