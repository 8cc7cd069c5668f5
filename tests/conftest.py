"""Fixtures shared by the real-Zenoh and CLI tests, the one process-test scaffold: processes that
are always reaped (``Procs``, also each service's own process), a router on a free loopback port,
and sessions of the test process itself (a client, or a listener the service connects to).

Every process runs with multicast scouting off and explicit loopback endpoints, so tests running
side by side on one machine never discover each other.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import pytest

PY = sys.executable
ROOT = Path(__file__).resolve().parents[1]


def wait_for(predicate, timeout: float = 15.0, interval: float = 0.05, what="condition"):
    """Poll ``predicate`` until it returns a truthy value; fail the test with ``what`` on timeout
    (a callable ``what`` is called then, so the message can show the state that was reached)."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what() if callable(what) else what}")
        time.sleep(interval)


def port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


class Procs:
    """Starts ``python -m MODULE ...`` processes; every one still running is stopped at teardown."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.started: list[subprocess.Popen] = []
        self.env = dict(os.environ, STEMBOT_LOG="WARNING", PYTHONUNBUFFERED="1")
        for k in ("ZENOH_MODE", "ZENOH_CONNECT", "ZENOH_LISTEN", "ZENOH_CONFIG", "ZENOH_MULTICAST", "STEMBOT_ROBOT"):
            self.env.pop(k, None)

    def start(self, *args: str, module: str = "cli.main", env: dict | None = None) -> subprocess.Popen:
        n = len(self.started)
        out = open(self.tmp / f"proc{n}.out", "w+")
        err = open(self.tmp / f"proc{n}.err", "w+")
        p = subprocess.Popen([PY, "-m", module, *args], cwd=ROOT, env={**self.env, **(env or {})},
                             stdout=out, stderr=err, text=True)
        p.out_path, p.err_path = out.name, err.name  # type: ignore[attr-defined]
        self.started.append(p)
        return p

    def run(self, *args: str, timeout: float = 30.0, module: str = "cli.main", env: dict | None = None) -> subprocess.CompletedProcess:
        """Run a command to completion (stdout and stderr captured as text)."""
        return subprocess.run([PY, "-m", module, *args], cwd=ROOT, env={**self.env, **(env or {})},
                              capture_output=True, text=True, timeout=timeout)

    def service(self, module: str, port: int, robot: str, *args: str, env: dict | None = None) -> subprocess.Popen:
        """A service process (``python -m MODULE``) connecting to the test's own listening
        session on loopback ``port`` (``listening_bus``), multicast off."""
        return self.start("-e", f"tcp/127.0.0.1:{port}", "--no-multicast", "--robot", robot, *args,
                          module=module, env=env)

    def finish(self, p: subprocess.Popen, timeout: float = 20.0) -> tuple[int, str]:
        """SIGTERM ``p`` and wait; its exit code and the end of its output (for assert messages)."""
        rc, _ = self.stop(p, timeout)
        return rc, self.output(p)[-3000:]

    @staticmethod
    def stop(p: subprocess.Popen, timeout: float = 10.0) -> tuple[int, float]:
        """SIGTERM ``p``; return its exit code and the seconds it took to end."""
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        rc = p.wait(timeout)
        return rc, time.monotonic() - t0

    @staticmethod
    def output(p: subprocess.Popen) -> str:
        return Path(p.out_path).read_text() + Path(p.err_path).read_text()  # type: ignore[attr-defined]

    def close(self) -> None:
        for p in self.started:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.started:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    ps = Procs(tmp_path)
    yield ps
    ps.close()


def start_router(procs: Procs, port: int) -> subprocess.Popen:
    p = procs.start("router", "-l", f"tcp/127.0.0.1:{port}", "--no-multicast")
    wait_for(lambda: port_open(port) or p.poll() is not None, timeout=20, what="the router to listen")
    assert p.poll() is None, procs.output(p)
    return p


@pytest.fixture
def router(procs: Procs) -> str:
    """A router subprocess on a free loopback port; returns its endpoint ``tcp/127.0.0.1:PORT``."""
    from common.session import free_port

    port = free_port()
    start_router(procs, port)
    return f"tcp/127.0.0.1:{port}"


@contextmanager
def client_bus(endpoint: str, robot: str = "stembot"):
    """A ZenohBus on a client session of this test process, connected to ``endpoint``."""
    from common.bus import ZenohBus
    from common.session import BusSettings, open_session

    with open_session(BusSettings(mode="client", connect=[endpoint], robot=robot, multicast=False)) as session:
        yield ZenohBus(session)


@contextmanager
def listening_bus(robot: str):
    """A ZenohBus on a session of this test process listening on a free loopback port, for a
    service process to connect to (``Procs.service``); yields ``(bus, keys, port)``."""
    from common.bus import ZenohBus
    from common.session import free_port, loopback, open_session

    port = free_port()
    settings = loopback(port, listen=True, robot=robot)
    with open_session(settings) as session:
        yield ZenohBus(session), settings.keys, port


class Received:
    """A subscriber callback that decodes each payload as ``cls`` and keeps it (thread-safe)."""

    def __init__(self, cls) -> None:
        self.cls = cls
        self._items: list = []
        self._lock = threading.Lock()

    def __call__(self, key: str, payload: bytes) -> None:
        msg = self.cls.decode(payload)
        with self._lock:
            self._items.append(msg)

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def items(self) -> list:
        with self._lock:
            return list(self._items)


@pytest.fixture
def zh():
    """The helpers above, for test modules (which cannot import this conftest by name)."""
    import types

    return types.SimpleNamespace(wait_for=wait_for, client_bus=client_bus, start_router=start_router,
                                 port_open=port_open, listening_bus=listening_bus, Received=Received)


def pytest_runtest_logreport(report) -> None:
    """With ``STEMBOT_FAILED_FILE`` set (CI), every failed test's node id is appended to it, so
    that CI can re-run exactly those once and report both attempts (.ci/run)."""
    path = os.environ.get("STEMBOT_FAILED_FILE")
    if path and report.failed:
        with open(path, "a") as f:
            f.write(report.nodeid + "\n")
