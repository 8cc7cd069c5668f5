"""What feeds the scene: an MCAP recording (``view_mcap``) or a live bus (``view_live``).

Both hand each payload with its time to ``Scene.handle`` and what comes back to the sink. For a
recording the time is its ``log_time`` (when the recorder received the message), so the Rerun
timeline is the recording's own; live it is the time the viewer received it.

Live, the subscriber callback only files the payload in an ``Inbox`` (it never blocks and never
calls Zenoh); the viewer's loop drains it. Images (``camera/rgbd``, ``semantics/labels``) keep
only the newest per key when the viewer falls behind, as every consumer of frames does; the
other keys are kept in order (a skipped map delta would be a gap; poses draw the trajectory).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Callable, Iterable

from common.bus import Bus
from common.keys import Keys, topic_of
from common.recording import read_mcap
from cli.viewer.scene import Scene

NEWEST_ONLY = frozenset({"camera/rgbd", "semantics/labels"})

Log = Callable[[int, list], None]  # the sink's log(t_ns, entities)


class Inbox:
    """Payloads from the subscriber thread to the viewer loop: in order, newest-only for images,
    bounded (``dropped`` counts what was lost to either rule)."""

    def __init__(self, maxlen: int = 20_000) -> None:
        self._items: deque = deque()
        self._maxlen = maxlen
        self._newest: dict[str, int] = {}
        self._n = 0
        self._cond = threading.Condition()
        self.dropped = 0

    def put(self, key: str, payload: bytes, t_ns: int | None = None) -> None:
        t_ns = time.time_ns() if t_ns is None else t_ns
        with self._cond:
            self._n += 1
            if topic_of(key) in NEWEST_ONLY:
                if key in self._newest:
                    self.dropped += 1  # counted now, skipped when taken (unless already taken)
                self._newest[key] = self._n
            self._items.append((self._n, key, payload, t_ns))
            if len(self._items) > self._maxlen:
                self._items.popleft()
                self.dropped += 1
            self._cond.notify()

    def take(self, timeout: float) -> list[tuple[str, bytes, int]]:
        """Everything waiting (up to ``timeout`` s for the first), images superseded since skipped."""
        with self._cond:
            if not self._items:
                self._cond.wait(timeout)
            items, self._items = list(self._items), deque()
            newest, self._newest = self._newest, {}
        out = []
        for n, key, payload, t_ns in items:
            if key in newest and newest[key] != n:
                continue
            out.append((key, payload, t_ns))
        return out


def view_mcap(path: str, scene: Scene, log: Log, keys: Iterable[str] | None = None,
              stop: threading.Event | None = None) -> int:
    """Show a recording from start to end as fast as it reads; returns the messages read."""
    n, t = 0, 0
    log(0, scene.start())
    for m in read_mcap(path, keys):
        if stop is not None and stop.is_set():
            break
        t = m.log_time_ns
        log(t, scene.handle(m.key, m.payload, t))
        n += 1
    log(t, scene.flush(t))
    return n


def view_live(bus: Bus, keys: Keys, scene: Scene, log: Log, stop: threading.Event, duration_s: float = 0.0,
              on_progress: Callable[[int], None] | None = None) -> tuple[int, int]:
    """Show the robot's keys until ``stop`` is set (or ``duration_s`` has passed, if > 0); returns
    the payloads shown and those dropped (images superseded while the viewer was busy).

    The map starts from ``map/snapshot`` and asks for it again (every ``snapshot_retry_s``) while
    the replica has a gap; replies come through the inbox like any other payload."""
    inbox = Inbox()
    snapshot_key = keys.topic("map/snapshot")
    fetching = threading.Event()
    last_fetch = [float("-inf")]

    def fetch_snapshot() -> None:
        try:
            for _key, payload in bus.get(snapshot_key, timeout=2.0):
                inbox.put(snapshot_key, payload)
        finally:
            fetching.clear()

    def maybe_fetch() -> None:
        now = time.monotonic()
        if scene.map_exact or fetching.is_set() or now - last_fetch[0] < scene.config.snapshot_retry_s:
            return
        last_fetch[0] = now
        fetching.set()
        threading.Thread(target=fetch_snapshot, name="view-snapshot", daemon=True).start()

    n = 0
    log(time.time_ns(), scene.start())
    sub = bus.subscribe(keys.everything, inbox.put)
    t_start = time.monotonic()
    try:
        while not stop.is_set():
            maybe_fetch()
            for key, payload, t_ns in inbox.take(timeout=0.2):
                log(t_ns, scene.handle(key, payload, t_ns))
                n += 1
            now_ns = time.time_ns()
            log(now_ns, scene.tick(now_ns))
            if on_progress:
                on_progress(n)
            if duration_s and time.monotonic() - t_start >= duration_s:
                break
    finally:
        sub.undeclare()  # type: ignore[attr-defined]
        for _ in range(50):  # a snapshot query in flight ends within its timeout
            if not fetching.is_set():
                break
            time.sleep(0.05)
    for key, payload, t_ns in inbox.take(timeout=0):
        log(t_ns, scene.handle(key, payload, t_ns))
        n += 1
    now_ns = time.time_ns()
    log(now_ns, scene.flush(now_ns))
    return n, inbox.dropped
