"""Local launcher: a router and every service as separate processes (``stembot up``).

Without Docker this is how the stack runs on one machine: the launcher starts a Zenoh router
listening on ``--listen`` (default ``tcp/127.0.0.1:7447``: this host only, since it has no
authentication; ``tcp/0.0.0.0:7447`` lets a laptop join), then each
service as ``python -m services.<name>`` connected to it with multicast off, shows a live status
table read from the services' own ``info`` messages, restarts a service that dies (unless
``--no-restart``), and on Ctrl-C stops them all (SIGTERM, then SIGKILL after a grace period).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

from app.mission_settings import ServiceSettings
from common.errors import StembotError


@dataclass
class ServiceSpec:
    """How to start one service process."""

    name: str
    module: str
    args: list[str] = field(default_factory=list)
    env: dict[str, str] = field(default_factory=dict)

    def command(self, endpoint: str) -> list[str]:
        return [sys.executable, "-m", self.module, "-e", endpoint, "--no-multicast", *self.args]


# The stack, in start order. The bridge comes last so that the frames it sends find their
# consumers already subscribed.
def default_services(sim: str | None, *, detector: bool = False) -> list[ServiceSpec]:
    """The stack's services; ``detector`` adds the pest detector (inspection missions): a point
    goal does not need it, and on two cores it would take frames' CPU from SLAM."""
    bridge_args = ServiceSettings("bridge", {"mode": "sim", "camera.source": "sim", "sim.plant": sim}).launcher_args() if sim else []
    return [
        ServiceSpec("slam", "services.slam"),
        ServiceSpec("segmenter", "services.semantics.segmenter"),
        ServiceSpec("mapper", "services.semantics.mapper"),
        *([ServiceSpec("detector", "services.semantics.detector")] if detector else []),
        ServiceSpec("planner", "services.planner"),
        ServiceSpec("bridge", "services.bridge", bridge_args),
    ]


@dataclass
class _Proc:
    spec: ServiceSpec
    popen: subprocess.Popen | None = None
    restarts: int = 0
    started: float = 0.0
    log: object | None = None


class Launcher:
    """Starts, watches and stops a router and a set of service processes."""

    def __init__(self, services: list[ServiceSpec], *, listen: str = "tcp/127.0.0.1:7447",
                 connect_host: str = "127.0.0.1", robot: str = "stembot", restart: bool = True,
                 log_dir: str | None = None, env: dict[str, str] | None = None, grace_s: float = 5.0) -> None:
        self.listen = listen
        port = listen.rsplit(":", 1)[-1]
        self.endpoint = f"tcp/{connect_host}:{port}"
        self.robot, self.restart, self.grace_s = robot, restart, grace_s
        self.log_dir = log_dir
        self.env = dict(os.environ, STEMBOT_ROBOT=robot, PYTHONUNBUFFERED="1", **(env or {}))
        self.router: subprocess.Popen | None = None
        self.procs = {s.name: _Proc(s) for s in services}
        self._stop = threading.Event()
        self.events: list[str] = []

    def _open_log(self, name: str):
        if not self.log_dir:
            return None
        os.makedirs(self.log_dir, exist_ok=True)
        return open(os.path.join(self.log_dir, f"{name}.log"), "ab")

    def start_router(self) -> None:
        cmd = [sys.executable, "-m", "cli.main", "router", "-l", self.listen, "--no-multicast"]
        log = self._open_log("router")
        self.router = subprocess.Popen(cmd, env=self.env, stdout=log or subprocess.DEVNULL,
                                       stderr=log or None, start_new_session=True)
        time.sleep(0.3)
        if self.router.poll() is not None:
            raise StembotError(f"the router did not start on {self.listen} (port in use?)")

    def start(self, name: str) -> None:
        p = self.procs[name]
        env = dict(self.env, **p.spec.env)
        p.log = p.log or self._open_log(name)
        p.popen = subprocess.Popen(p.spec.command(self.endpoint), env=env, stdout=p.log or None,
                                   stderr=subprocess.STDOUT if p.log else None, start_new_session=True)
        p.started = time.monotonic()
        self.events.append(f"started {name} (pid {p.popen.pid})")

    def start_all(self) -> None:
        if self.router is None:
            self.start_router()
        for name in self.procs:
            self.start(name)

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Kill one service (fault injection in tests); the watcher restarts it if enabled."""
        p = self.procs[name]
        if p.popen and p.popen.poll() is None:
            p.popen.send_signal(sig)

    def watch_once(self) -> None:
        for name, p in self.procs.items():
            if p.popen is not None and p.popen.poll() is not None and not self._stop.is_set():
                code = p.popen.returncode
                self.events.append(f"{name} exited with code {code}")
                p.popen = None
                if self.restart:
                    p.restarts += 1
                    self.start(name)

    def alive(self) -> dict[str, bool]:
        return {n: p.popen is not None and p.popen.poll() is None for n, p in self.procs.items()}

    def run(self, until: Callable[[], bool] | None = None, tick: Callable[[], None] | None = None,
            period_s: float = 1.0) -> None:
        """Watch until ``until()`` is true or stop() is called (Ctrl-C calls stop)."""
        while not self._stop.is_set():
            self.watch_once()
            if tick:
                tick()
            if until and until():
                break
            self._stop.wait(period_s)

    def stop(self) -> None:
        self._stop.set()

    def shutdown(self) -> None:
        self._stop.set()
        procs = [p.popen for p in self.procs.values() if p.popen is not None]
        for pop in reversed(procs):
            if pop.poll() is None:
                pop.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        for pop in procs:
            try:
                pop.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pop.kill()
                pop.wait()
        if self.router is not None and self.router.poll() is None:
            self.router.send_signal(signal.SIGTERM)
            try:
                self.router.wait(self.grace_s)
            except subprocess.TimeoutExpired:
                self.router.kill()
        for p in self.procs.values():
            if p.log:
                p.log.close()  # type: ignore[attr-defined]

    def __enter__(self) -> "Launcher":
        # SIGTERM / SIGHUP (``kill``, a closed terminal, a CI timeout) would end this process
        # without unwinding, leaving every service and the router running. Where nobody handles
        # them yet (``stembot up`` does), turn them into SystemExit in the main thread so that
        # ``__exit__`` shuts the stack down.
        self._old_handlers: dict[int, object] = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGHUP):
                if signal.getsignal(sig) in (signal.SIG_DFL, None):
                    self._old_handlers[sig] = signal.signal(sig, _exit_on_signal)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig in self._old_handlers:
            signal.signal(sig, signal.SIG_IGN)  # a second signal must not cut the shutdown short
        try:
            self.shutdown()
        finally:
            for sig, old in self._old_handlers.items():
                signal.signal(sig, old)  # type: ignore[arg-type]
            self._old_handlers = {}


def _exit_on_signal(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)
