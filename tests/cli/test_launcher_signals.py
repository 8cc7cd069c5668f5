"""A supervisor killed with SIGTERM (``kill``, a CI timeout) must take its services with it.

Before the fix, ``stembot demo`` / ``stembot bench paper`` ended on SIGTERM without unwinding and
left the router and five service processes running, loading the machine for later work."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from common.session import free_port

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent

SUPERVISOR = textwrap.dedent("""
    import sys, time
    from app.launcher import Launcher, ServiceSpec
    spec = ServiceSpec("sleeper", "sleeper_service")
    with Launcher([spec], listen="tcp/127.0.0.1:" + sys.argv[1], restart=False) as launcher:
        launcher.start_all()
        print("CHILD", launcher.procs["sleeper"].popen.pid, flush=True)
        launcher.run()
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by its parent) counts as gone
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _as_from_a_terminal() -> None:
    """The supervisor starts with both signals at their defaults, as from a shell. Under
    ``nohup`` the test runner and everything it starts inherit an ignored SIGHUP, and the
    launcher rightly leaves an ignored signal ignored."""
    for s in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_DFL)


def _run_and_signal(sig: int, port: int) -> tuple[int, int]:
    proc = subprocess.Popen([sys.executable, "-c", SUPERVISOR, str(port)], cwd=ROOT, stdout=subprocess.PIPE,
                            text=True, env=dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{HERE}"),
                            preexec_fn=_as_from_a_terminal)
    try:
        line = proc.stdout.readline()
        assert line.startswith("CHILD"), line
        child = int(line.split()[1])
        assert _alive(child)
        time.sleep(0.5)
        proc.send_signal(sig)
        rc = proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    return rc, child


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_a_signal_to_the_supervisor_stops_its_services(sig):
    rc, child = _run_and_signal(sig, free_port())
    deadline = time.monotonic() + 5
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(child), "the service outlived its supervisor"
    assert rc == 128 + sig
