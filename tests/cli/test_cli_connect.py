"""Joining the bus from a command line: an absent router is reported after ``--timeout`` (exit 1),
a signal ends a command or a service cleanly while it still waits for its router, and
``stembot status`` watches liveliness for its whole wait."""

from __future__ import annotations

import threading
import time

import pytest

from cli.bus_cmds import gather_status
from common.bus import MemoryBus
from common.keys import Keys
from common.runtime import Service
from common.session import free_port

pytestmark = pytest.mark.timeout(120)


@pytest.mark.parametrize("args", [["status"], ["list"], ["echo", "slam/pose"], ["hz", "slam/pose"],
                                  ["pub", "estop"]], ids=lambda a: a[0])
def test_commands_give_up_on_an_absent_router(procs, args):
    ep = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    t0 = time.monotonic()
    out = procs.run(*args, "-e", ep, "--no-multicast", "--timeout", "1", timeout=60)
    assert out.returncode == 1, (out.returncode, out.stdout, out.stderr)
    assert f"cannot reach {ep} within 1 s" in out.stderr and "Traceback" not in out.stderr
    assert time.monotonic() - t0 < 50  # bounded: without the timeout this would wait forever


def test_sigterm_while_a_command_waits_for_its_router(procs, zh):
    ep = f"tcp/127.0.0.1:{free_port()}"
    p = procs.start("echo", "slam/pose", "-e", ep, "--no-multicast", "--timeout", "600")
    zh.wait_for(lambda: f"waiting for {ep}" in procs.output(p) or p.poll() is not None, timeout=60,
                what="echo to wait for the absent router")
    assert p.poll() is None, procs.output(p)
    rc, _ = procs.stop(p)
    assert rc == 0, procs.output(p)
    assert "Traceback" not in procs.output(p)


def test_sigterm_while_a_service_waits_for_its_router(procs, zh):
    ep = f"tcp/127.0.0.1:{free_port()}"
    p = procs.start("-e", ep, "--no-multicast", module="services.planner", env={"STEMBOT_LOG": "INFO"})
    zh.wait_for(lambda: "config" in procs.output(p) or p.poll() is not None, timeout=60, what="the planner to start")
    time.sleep(0.5)
    assert p.poll() is None, procs.output(p)  # a service waits for its router as long as it takes
    rc, _ = procs.stop(p)
    assert rc == 0, procs.output(p)
    assert "stopped before the session opened" in procs.output(p)


def _service_later(bus: MemoryBus, keys: Keys, name: str, after_s: float, done: threading.Event) -> threading.Thread:
    def run() -> None:
        time.sleep(after_s)
        with Service(name, bus, keys, info_period_s=0.2) as svc:
            svc.start()
            done.wait(30)
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_status_shows_a_service_that_comes_up_during_the_wait():
    bus, keys = MemoryBus(), Keys("st")
    done = threading.Event()
    with Service("early", bus, keys, info_period_s=0.2) as early:
        early.start()
        _service_later(bus, keys, "late", 1.0, done)
        try:
            rows = {r["service"]: r for r in gather_status(bus, keys, wait_s=20.0, settle_s=1.5)}
        finally:
            done.set()
    assert rows["early"]["alive"] and rows["late"]["alive"]
    assert "pid" in rows["late"]  # its info arrived too


def test_status_returns_once_nothing_changes():
    bus, keys = MemoryBus(), Keys("st")
    with Service("solo", bus, keys, info_period_s=0.2) as svc:
        svc.start()
        t0 = time.monotonic()
        rows = gather_status(bus, keys, wait_s=60.0, settle_s=0.3)
        took = time.monotonic() - t0
    assert [r["service"] for r in rows] == ["solo"] and rows[0]["alive"]
    assert took < 30  # the 60 s wait ended early: the service was alive with its info, and stayed so


def test_status_shows_a_service_gone_during_the_wait():
    bus, keys = MemoryBus(), Keys("st")
    svc = Service("brief", bus, keys, info_period_s=0.2)
    svc.start()
    threading.Timer(0.5, svc.close).start()
    rows = gather_status(bus, keys, wait_s=2.0, settle_s=5.0)  # settle longer than the wait: waits it out
    assert [(r["service"], r["alive"]) for r in rows] == [("brief", False)]
