"""A small transport interface with two implementations: Zenoh, and an in-process bus.

Services talk to a ``Bus``, never to Zenoh directly, so the same service code runs over real
Zenoh (``ZenohBus``) and, in tests and notebooks, over ``MemoryBus``, which delivers in-process
with the same key-expression matching and the same "callback must not block" discipline.

Publication kinds map to Zenoh QoS:
- ``stream`` (frames, poses, deltas): best effort, congestion control DROP, priority DATA; a
  slow consumer loses old samples instead of slowing the producer.
- ``command`` (actions, e-stop, status): reliable, congestion control BLOCK, INTERACTIVE_HIGH
  priority, express (no batching delay).
- ``state`` (telemetry, info): reliable, DROP, DATA_LOW.

A large payload (``SHM_MIN_BYTES`` and up: frames, labels, map deltas) is handed to Zenoh in a
shared-memory buffer the publisher fills (``SharedPayloads``), not as ``bytes``: Zenoh would copy
``bytes`` into a buffer of its own and then, for a peer on the same host, copy that again into its
shared memory (``transport/shared_memory/transport_optimization``, on by default); the filled
buffer is the one copy after encoding. A peer on another host gets the same bytes over TCP.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import zenoh

from common.keys import QOS_KINDS

Callback = Callable[[str, bytes], None]
PUB_KINDS = QOS_KINDS  # the kinds of common.keys.TOPICS


class Publisher(Protocol):
    def put(self, payload: bytes) -> None: ...
    def matching(self) -> bool: ...


class Bus(Protocol):
    """What a service needs from a transport."""

    def subscribe(self, key: str, callback: Callback) -> object: ...
    def latest(self, key: str) -> "Slot": ...
    def fifo(self, key: str, maxsize: int) -> "Fifo": ...
    def publisher(self, key: str, kind: str = "stream") -> Publisher: ...
    def queryable(self, key: str, handler: Callable[[str, str], bytes | None]) -> object: ...
    def get(self, key: str, timeout: float = 2.0) -> list[tuple[str, bytes]]: ...
    def token(self, key: str) -> object: ...
    def alive(self, key: str, timeout: float = 1.0) -> list[str]: ...
    def watch_alive(self, key: str, callback: Callable[[str, bool], None]) -> object: ...
    def watch_links(self, callback: Callable[[str, bool], None]) -> object: ...


_WAKE = object()  # put into a slot by ``wake``: makes a waiting ``take`` look at its stop event


class _Inbox:
    """What ``Slot`` and ``Fifo`` share: a queue that ``wake`` interrupts, and the subscriber
    handle that ``undeclare`` releases."""

    _q: queue.SimpleQueue
    handle: object

    def wake(self) -> None:
        self._q.put(_WAKE)

    def undeclare(self) -> None:
        if self.handle is not None:
            self.handle.undeclare()  # type: ignore[attr-defined]
            self.handle = None


class Slot(_Inbox):
    """The newest payload of a key: a slot of one, where a new sample replaces an unread one.

    The subscriber callback only swaps a reference (it never copies, never decodes, never
    blocks): over Zenoh the slot holds the sample's ``ZBytes``, so a sample that is replaced
    before anyone reads it is never copied out of Zenoh at all, and a flood costs the callback
    thread a few microseconds per sample instead of a copy of every frame. ``take`` copies out the
    one sample that is read. ``dropped`` counts the samples replaced unread.

    Built on a C ``SimpleQueue`` holding at most the newest item (``offer`` takes out an unread
    one first): its hand-off between threads is ~3x quicker than a ``threading.Condition``'s."""

    def __init__(self) -> None:
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._replaced = 0  # counted by the offering thread
        self._skipped = 0   # counted by the taking thread (offers from several threads at once)
        self.handle: object = None  # the subscriber feeding the slot (undeclared by ``undeclare``)

    @property
    def dropped(self) -> int:
        return self._replaced + self._skipped

    def offer(self, item: object) -> None:
        if self._q.qsize():
            try:
                if self._q.get_nowait() is not _WAKE:
                    self._replaced += 1
            except queue.Empty:  # taken meanwhile
                pass
        self._q.put(item)

    def take(self, timeout: float | None = None, stop: threading.Event | None = None) -> bytes | None:
        """The unread payload, waiting up to ``timeout`` s (None: forever) for one; None on
        timeout or once ``stop`` is set (``wake`` makes a waiting ``take`` look at it)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                item = self._q.get(timeout=remaining) if remaining != 0.0 else self._q.get_nowait()
            except queue.Empty:
                return None
            while self._q.qsize():  # more than one: offers raced; keep the newest
                try:
                    newer = self._q.get_nowait()
                except queue.Empty:
                    break
                if item is not _WAKE:
                    self._skipped += 1
                item = newer
            if item is not _WAKE:
                return item if type(item) is bytes else bytes(item)  # type: ignore[call-overload]  # ZBytes: the one copy
            if (stop is not None and stop.is_set()) or remaining == 0.0:
                return None



#: what one ordered input may hold waiting, whatever its count limit: a flood of large payloads
#: (a hostile or broken client) is dropped and counted instead of pinning the host's memory
FIFO_MAX_BYTES = 64 << 20


class Fifo(_Inbox):
    """Payloads of a key in arrival order, for one consumer; beyond ``maxsize`` waiting ones, or
    ``max_bytes`` of them, a new payload is dropped and counted (``dropped``), so a stuck
    consumer never blocks the producer nor fills the memory. Like ``Slot`` it holds Zenoh's
    ``ZBytes`` (as Zenoh's own FIFO channel does) and the consumer copies each out, so the
    callback costs a few microseconds, never a frame copy."""

    def __init__(self, maxsize: int, max_bytes: int = FIFO_MAX_BYTES) -> None:
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.maxsize = maxsize
        self.max_bytes = max_bytes
        self.dropped = 0  # counted by the offering thread
        self.bytes = 0    # waiting, under the lock (offered by one thread, taken by another)
        self._lock = threading.Lock()
        self.handle: object = None

    def offer(self, item: object) -> None:
        size = len(item)  # type: ignore[arg-type]
        with self._lock:
            if self._q.qsize() >= self.maxsize or self.bytes + size > self.max_bytes:
                self.dropped += 1
                return
            self.bytes += size
        self._q.put(item)

    def take(self, timeout: float | None = None) -> bytes | None:
        """The oldest waiting payload, or None on timeout or after ``wake``."""
        try:
            item = self._q.get(timeout=timeout)
        except queue.Empty:
            return None
        if item is _WAKE:
            return None
        with self._lock:
            self.bytes -= len(item)  # type: ignore[arg-type]
        return item if type(item) is bytes else bytes(item)  # type: ignore[call-overload]



def latest_slot(bus: Bus, key: str) -> Slot:
    """``bus.latest(key)``, or a slot fed by ``bus.subscribe`` for a bus that has no ``latest``."""
    if hasattr(bus, "latest"):
        return bus.latest(key)
    slot = Slot()
    slot.handle = bus.subscribe(key, lambda k, payload: slot.offer(payload))
    return slot


def fifo(bus: Bus, key: str, maxsize: int) -> Fifo:
    """``bus.fifo(key, maxsize)``, or a FIFO fed by ``bus.subscribe`` for a bus that has no ``fifo``."""
    if hasattr(bus, "fifo"):
        return bus.fifo(key, maxsize)
    q = Fifo(maxsize)
    q.handle = bus.subscribe(key, lambda k, payload: q.offer(payload))
    return q


def _qos(kind: str) -> dict:
    if kind not in PUB_KINDS:
        raise ValueError(f"publication kind {kind!r} is not one of {PUB_KINDS}")
    if kind == "command":
        return dict(reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK,
                    priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
    if kind == "stream":
        return dict(reliability=zenoh.Reliability.BEST_EFFORT, congestion_control=zenoh.CongestionControl.DROP,
                    priority=zenoh.Priority.DATA)
    return dict(reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA_LOW)


#: payloads from this size on go to Zenoh in a shared-memory buffer (below it the copy is cheap
#: and a ``bytes`` put is quicker than an allocation in the pool)
SHM_MIN_BYTES = 64 << 10
#: the pool of one process's publishers: 10 RGB-D frames of 640x480 in flight (a slot holds at most
#: one unread sample per subscriber, so this is ample); when it is full a put falls back to bytes
SHM_POOL_BYTES = 16 << 20


class SharedPayloads:
    """A process's shared-memory pool for large payloads, created on first use.

    ``zbytes(payload)`` copies the payload into a buffer of the pool and wraps it (no further copy
    by Zenoh); it returns None where there is no pool (a Zenoh built without shared memory, no
    ``/dev/shm``, a container's limit) or no room in it now, and the caller puts the bytes as
    they are: a publisher never waits for shared memory, and loses nothing without it."""

    def __init__(self, pool_bytes: int = SHM_POOL_BYTES) -> None:
        self.pool_bytes = pool_bytes
        self._provider: Any = None
        self._policy: Any = None
        self._failed = False
        self._lock = threading.Lock()
        self.fallbacks = 0  # puts that went as bytes because the pool was full

    def _open(self) -> Any:
        with self._lock:
            if self._provider is None and not self._failed:
                try:
                    import zenoh.shm as shm

                    self._provider = shm.ShmProvider.default_backend(self.pool_bytes)
                    self._policy = shm.GarbageCollect()  # reclaim freed buffers, then try once: never block
                except Exception as exc:  # no shared-memory support here: bytes it is, for good
                    self._failed = True
                    logging.getLogger(__name__).info("no shared-memory pool for large payloads (%s): "
                                                     "putting bytes", exc)
        return self._provider

    def zbytes(self, payload: bytes) -> "zenoh.ZBytes | None":
        provider = self._provider or self._open()
        if provider is None:
            return None
        n = len(payload)
        try:
            buf = provider.alloc(n, self._policy)
            buf[0:n] = payload  # the one copy; ZBytes takes the buffer over without another
            return zenoh.ZBytes(buf)
        except zenoh.ZError:  # the pool is full (receivers still hold its buffers)
            self.fallbacks += 1
            return None
        except Exception as exc:  # an API this code does not know (zenoh.shm is unstable): bytes from now on
            self._disable(exc)
            return None

    def _disable(self, exc: Exception) -> None:
        with self._lock:
            self._provider, self._failed = None, True
        logging.getLogger(__name__).warning("shared-memory payloads switched off (%s): putting bytes", exc)


SHARED = SharedPayloads()


class _ZenohPublisher:
    def __init__(self, pub: zenoh.Publisher, shared: SharedPayloads | None = SHARED) -> None:
        self._pub = pub
        self._put = pub.put
        self._shared = shared

    def put(self, payload: bytes) -> None:
        if self._shared is not None and len(payload) >= SHM_MIN_BYTES and type(payload) is bytes:
            zb = self._shared.zbytes(payload)
            if zb is not None:
                self._put(zb)
                return
        self._put(payload)

    def matching(self) -> bool:
        return bool(self._pub.matching_status.matching)


class ZenohBus:
    """``Bus`` over an open Zenoh session (the caller owns and closes the session)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session

    def subscribe(self, key: str, callback: Callback) -> object:
        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                callback(str(sample.key_expr), sample.payload.to_bytes())
        return self.session.declare_subscriber(key, on_sample)

    def latest(self, key: str) -> Slot:
        slot = Slot()
        put = zenoh.SampleKind.PUT

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == put:
                slot.offer(sample.payload)  # the ZBytes: copied only if it is ever read
        slot.handle = self.session.declare_subscriber(key, on_sample)
        return slot

    def fifo(self, key: str, maxsize: int) -> Fifo:
        q = Fifo(maxsize)
        put = zenoh.SampleKind.PUT

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == put:
                q.offer(sample.payload)
        q.handle = self.session.declare_subscriber(key, on_sample)
        return q

    def publisher(self, key: str, kind: str = "stream") -> Publisher:
        return _ZenohPublisher(self.session.declare_publisher(key, **_qos(kind)))

    def queryable(self, key: str, handler: Callable[[str, str], bytes | None]) -> object:
        # The reply is built in a worker thread: building a whole-map snapshot in the zenoh
        # callback would stall the session's other callbacks.
        def on_query(query: zenoh.Query) -> None:
            def answer() -> None:
                try:
                    payload = handler(str(query.key_expr), str(query.parameters))
                    if payload is not None:
                        query.reply(query.key_expr, payload)
                finally:
                    query.drop()
            threading.Thread(target=answer, daemon=True, name="query").start()
        return self.session.declare_queryable(key, on_query)

    def get(self, key: str, timeout: float = 2.0) -> list[tuple[str, bytes]]:
        out = []
        for reply in self.session.get(key, timeout=timeout):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return out

    def token(self, key: str) -> object:
        return self.session.liveliness().declare_token(key)

    def alive(self, key: str, timeout: float = 1.0) -> list[str]:
        return sorted(str(r.ok.key_expr) for r in self.session.liveliness().get(key, timeout=timeout) if r.ok is not None)

    def watch_alive(self, key: str, callback: Callable[[str, bool], None]) -> object:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
        return self.session.liveliness().declare_subscriber(key, on_sample, history=True)

    def watch_links(self, callback: Callable[[str, bool], None]) -> object:
        """``callback(kind, gained)`` for each router or peer this session gains or loses (kind
        ``"router"`` or ``"peer"``): a client that loses its router is not always told that the
        tokens behind it went, so whoever must stop on that loss watches the link itself."""
        def on_event(event: Any) -> None:
            callback(str(event.transport.whatami).lower(), event.kind == zenoh.SampleKind.PUT)
        return self.session.info.declare_transport_events_listener(on_event, history=False)


def key_matches(expr: str, key: str) -> bool:
    return zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(key))


@dataclass
class _Sub:
    key: str
    callback: Callback


class _MemoryPublisher:
    def __init__(self, bus: "MemoryBus", key: str) -> None:
        self._bus, self._key = bus, key

    def put(self, payload: bytes) -> None:
        self._bus.put(self._key, payload)

    def matching(self) -> bool:
        return any(key_matches(s.key, self._key) for s in list(self._bus._subs))


class _Handle:
    def __init__(self, undeclare: Callable[[], None]) -> None:
        self._undeclare = undeclare

    def undeclare(self) -> None:
        self._undeclare()


class MemoryBus:
    """An in-process ``Bus``: delivery is synchronous in the publishing thread, like a Zenoh
    callback, so services must hand work off exactly as they do over Zenoh. ``sent`` records
    every put for assertions."""

    def __init__(self) -> None:
        self._subs: list[_Sub] = []
        self._queryables: list[tuple[str, Callable[[str, str], bytes | None]]] = []
        self._tokens: dict[int, str] = {}
        self._watchers: list[tuple[str, Callable[[str, bool], None]]] = []
        self._link_watchers: list[Callable[[str, bool], None]] = []
        self._lock = threading.Lock()
        self.sent: list[tuple[str, bytes]] = []

    def subscribe(self, key: str, callback: Callback) -> object:
        sub = _Sub(key, callback)
        with self._lock:
            self._subs.append(sub)
        return _Handle(lambda: self._remove(self._subs, sub))

    def _remove(self, items: list, item: object) -> None:
        with self._lock:
            if item in items:
                items.remove(item)

    def latest(self, key: str) -> Slot:
        slot = Slot()
        slot.handle = self.subscribe(key, lambda k, payload: slot.offer(payload))
        return slot

    def fifo(self, key: str, maxsize: int) -> Fifo:
        q = Fifo(maxsize)
        q.handle = self.subscribe(key, lambda k, payload: q.offer(payload))
        return q

    def put(self, key: str, payload: bytes) -> None:
        with self._lock:
            self.sent.append((key, payload))
            subs = [s for s in self._subs if key_matches(s.key, key)]
        for s in subs:
            s.callback(key, payload)

    def publisher(self, key: str, kind: str = "stream") -> Publisher:
        _qos(kind)
        return _MemoryPublisher(self, key)

    def queryable(self, key: str, handler: Callable[[str, str], bytes | None]) -> object:
        item = (key, handler)
        with self._lock:
            self._queryables.append(item)
        return _Handle(lambda: self._remove(self._queryables, item))

    def get(self, key: str, timeout: float = 2.0) -> list[tuple[str, bytes]]:
        key, _, params = key.partition("?")
        out = []
        for qkey, handler in list(self._queryables):
            if key_matches(qkey, key):
                payload = handler(qkey, params)
                if payload is not None:
                    out.append((qkey, payload))
        return out

    def token(self, key: str) -> object:
        h = _Handle(lambda: self._drop_token(id(h)))
        with self._lock:
            self._tokens[id(h)] = key
        for wkey, cb in list(self._watchers):
            if key_matches(wkey, key):
                cb(key, True)
        return h

    def _drop_token(self, ident: int) -> None:
        with self._lock:
            key = self._tokens.pop(ident, None)
        if key:
            for wkey, cb in list(self._watchers):
                if key_matches(wkey, key):
                    cb(key, False)

    def alive(self, key: str, timeout: float = 1.0) -> list[str]:
        return sorted(k for k in self._tokens.values() if key_matches(key, k))

    def watch_alive(self, key: str, callback: Callable[[str, bool], None]) -> object:
        item = (key, callback)
        with self._lock:
            self._watchers.append(item)
            existing = [k for k in self._tokens.values() if key_matches(key, k)]
        for k in existing:
            callback(k, True)
        return _Handle(lambda: self._remove(self._watchers, item))

    def watch_links(self, callback: Callable[[str, bool], None]) -> object:
        with self._lock:
            self._link_watchers.append(callback)
        return _Handle(lambda: self._remove(self._link_watchers, callback))

    def link_event(self, kind: str, gained: bool) -> None:
        """What a Zenoh transport event would report (tests: a router lost or back)."""
        for cb in list(self._link_watchers):
            cb(kind, gained)
