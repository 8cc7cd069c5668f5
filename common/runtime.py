"""The service runtime every service is built on.

A ``Service`` owns: a liveliness token ``stembot/<robot>/alive/<name>``; latest-value inputs for
streams (a slot of one: the callback keeps only the newest payload, the service's own thread
decodes it, so there is never a backlog); ordered inputs for commands (a FIFO drained by one
worker thread, so commands run in order and never inside a Zenoh callback); publishers declared
once at start; periodic tasks; a ``ServiceInfo`` published every few seconds for
``stembot status``; and shutdown on SIGINT/SIGTERM within ``shutdown_timeout_s``.

A node declares its ``Interface`` (the topics it reads and writes) once; the service then refuses
an input or output outside it, or one whose message class is not the topic's in
``common.keys.TOPICS``, takes each output's QoS kind from that table, and publishes the declared
interface in its ``ServiceInfo``.

A payload that does not decode is logged (rate-limited), counted and dropped; an exception in a
handler is logged with its traceback and the service goes on. Both counts are in the service's
stats.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Generic, Optional, TypeVar

from common.bus import Bus, Fifo, Slot, fifo, latest_slot
from common.config import config_dict
from common.errors import DecodeError, StembotError
from common.keys import QOS_KINDS, TOPICS, Keys
from common.log import RateLimitedLog, log_event
from common.messages import Message, ServiceInfo, now_ns

M = TypeVar("M", bound=Message)
VERSION = "0.1.0"


class InterfaceError(StembotError):
    """A node used a topic outside its declared interface, or with another message class."""


@dataclass(frozen=True)
class Interface:
    """The topics (names of ``common.keys.TOPICS``) a node reads and writes: declared once in its
    module, checked by the runtime, published in ``ServiceInfo``."""

    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = [t for t in (*self.inputs, *self.outputs) if t not in TOPICS]
        if unknown:
            raise InterfaceError(f"unknown topic(s) {', '.join(unknown)}; known: {', '.join(sorted(TOPICS))}")


@dataclass
class TopicStats:
    """Counters of one input or output, for ServiceInfo and ``stembot status``."""

    count: int = 0
    bytes: int = 0
    dropped: int = 0  # inputs: overwritten before being read; outputs: not sent
    bad: int = 0      # inputs: failed to decode
    last_ns: int = 0
    _t0: float = field(default_factory=time.monotonic)

    def hit(self, nbytes: int) -> None:
        self.count += 1
        self.bytes += nbytes
        self.last_ns = time.time_ns()  # (now_ns, without its call: this runs once per message)

    def as_dict(self) -> dict[str, Any]:
        dt = max(time.monotonic() - self._t0, 1e-6)
        return {"count": self.count, "rate_hz": round(self.count / dt, 2), "bytes": self.bytes,
                "dropped": self.dropped, "bad": self.bad, "last_ns": self.last_ns}


class LatestInput(Generic[M]):
    """The newest sample of a stream. ``get`` waits for one not yet read, decodes it, returns it.

    Fed by the bus's ``Slot``: the Zenoh callback only swaps a reference (no copy, no decode), so
    samples that arrive while the service is busy are dropped without costing it anything, and
    the service's own thread copies and decodes only the one it reads."""

    def __init__(self, service: "Service", topic: str, cls: type[M], slot: Slot) -> None:
        self.service, self.topic, self.cls = service, topic, cls
        self.stats = TopicStats()
        self._slot = slot

    def get(self, timeout: float | None = None) -> Optional[M]:
        """Newest unread message, or None on timeout/stop. Bad payloads are dropped and counted."""
        deadline = None if timeout is None else time.monotonic() + timeout
        stop = self.service._stop
        while not stop.is_set():
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return None
            payload = self._slot.take(remaining, stop)
            self.stats.dropped = self._slot.dropped
            if payload is None:
                return None
            msg = self.service._decode(self.topic, self.cls, payload, self.stats)
            if msg is not None:
                return msg
        return None

    def wake(self) -> None:
        self._slot.wake()


class Output(Generic[M]):
    """A publisher declared once; ``put`` encodes and sends one message."""

    def __init__(self, service: "Service", topic: str, key: str, kind: str) -> None:
        self.topic, self.key, self.kind = topic, key, kind
        self._pub = service.bus.publisher(key, kind)
        self._put = self._pub.put
        self.stats = TopicStats()

    def put(self, msg: Message) -> None:
        data = msg.encode()
        self._put(data)
        self.stats.hit(len(data))

    def put_bytes(self, data: bytes) -> None:
        self._pub.put(data)
        self.stats.hit(len(data))

    def matching(self) -> bool:
        return self._pub.matching()


class Service:
    """Base runtime of one service process. Use as a context manager, call ``run()``."""

    def __init__(self, name: str, bus: Bus, keys: Keys, *, settings: Any = None,
                 info_period_s: float = 2.0, shutdown_timeout_s: float = 2.0) -> None:
        self.name, self.bus, self.keys, self.settings = name, bus, keys, settings
        self.log = logging.getLogger(name)
        self._warn = RateLimitedLog(self.log)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._handles: list[object] = []
        self._inputs: dict[str, Any] = {}
        self._outputs: dict[str, Output] = {}
        self._latest: list[LatestInput] = []
        self._fifos: list[Fifo] = []
        self.errors = 0
        self.crashed = False
        self.started_ns = now_ns()
        self.info_period_s = info_period_s
        self.shutdown_timeout_s = shutdown_timeout_s
        self.extra_stats: Callable[[], dict[str, Any]] | None = None
        self._token: object | None = None
        self._closed = False
        self.interface: Interface | None = None

    def declare(self, interface: Interface) -> None:
        """Fix the topics this service may read and write (once; a node calls it first)."""
        if self.interface is not None and self.interface != interface:
            raise InterfaceError(f"service {self.name} already declared {self.interface}")
        self.interface = interface

    def _check(self, topic: str, side: str, cls: type | None = None) -> None:
        declared = None if self.interface is None else getattr(self.interface, side)
        if declared is not None and topic not in declared:
            raise InterfaceError(f"service {self.name}: {topic!r} is not among its declared {side} "
                                 f"({', '.join(declared) or 'none'})")
        if cls is not None and topic in TOPICS and getattr(cls, "SCHEMA", None) != TOPICS[topic].schema:
            raise InterfaceError(f"service {self.name}: {topic!r} carries {TOPICS[topic].schema}, "
                                 f"not {getattr(cls, 'SCHEMA', cls)}")

    # -- declaration -------------------------------------------------------------------------
    def add_handle(self, handle: object) -> None:
        """Something declared on the session (a listener) that ``close`` undeclares with the rest."""
        self._handles.append(handle)

    def latest(self, topic: str, cls: type[M], *, key: str | None = None) -> LatestInput[M]:
        self._check(topic, "inputs", cls)
        slot = latest_slot(self.bus, key or self.keys.topic(topic))
        inp: LatestInput[M] = LatestInput(self, topic, cls, slot)
        self._handles.append(slot)
        self._inputs[topic] = inp
        self._latest.append(inp)
        return inp

    def ordered(self, topic: str, cls: type[M], handler: Callable[[M], None], *, key: str | None = None,
                maxsize: int = 1024) -> None:
        """Every message of ``topic`` reaches ``handler`` in order, in one worker thread.

        Fed by the bus's ``Fifo``: the callback only appends the sample (no copy); beyond
        ``maxsize`` waiting messages new ones are dropped and counted, so a stuck handler never
        blocks Zenoh's receive path (Zenoh's own FIFO channel would block it when full)."""
        self._check(topic, "inputs", cls)
        q = fifo(self.bus, key or self.keys.topic(topic), maxsize)
        stats = TopicStats()

        def drain() -> None:
            while not self._stop.is_set():
                payload = q.take(0.5)
                stats.dropped = q.dropped
                if payload is not None:
                    msg = self._decode(topic, cls, payload, stats)
                    if msg is not None:
                        self._guard(f"handler for {topic}", handler, msg)

        self._fifos.append(q)
        self._inputs[topic] = type("OrderedInput", (), {"stats": stats})()
        self.spawn(drain, name=f"in:{topic}")
        self._handles.append(q)

    def output(self, topic: str, kind: str | None = None, *, key: str | None = None,
               qos: str | None = None) -> Output:
        """A publisher of ``topic`` with the topic's QoS kind from ``common.keys.TOPICS``.

        ``kind``, if given, must agree with the table (a node's statement of what it expects);
        ``qos`` replaces the table's kind, for a bench or test that measures another kind."""
        self._check(topic, "outputs")
        table = TOPICS[topic].qos if topic in TOPICS else None
        if kind is not None and table is not None and kind != table:
            raise InterfaceError(f"{topic!r} is a {table} topic (common.keys.TOPICS), not {kind}")
        chosen = qos or table or kind or "stream"
        if chosen not in QOS_KINDS:
            raise InterfaceError(f"QoS kind {chosen!r} is not one of {QOS_KINDS}")
        out = Output(self, topic, key or self.keys.topic(topic), chosen)
        self._outputs[topic] = out
        return out

    def queryable(self, topic: str, handler: Callable[[str], Optional[Message]]) -> None:
        """Answer queries on ``topic``; ``handler(parameters)`` returns a message or None."""
        self._check(topic, "outputs")
        def answer(key: str, params: str) -> bytes | None:
            msg = self._guard(f"query on {topic}", handler, params)
            return msg.encode() if msg is not None else None
        self._handles.append(self.bus.queryable(self.keys.topic(topic), answer))

    def every(self, period_s: float, fn: Callable[[], None], *, name: str = "") -> None:
        """Call ``fn`` every ``period_s`` seconds (drift-free) until stop."""
        def loop() -> None:
            next_t = time.monotonic()
            while not self._stop.is_set():
                next_t += period_s
                self._guard(name or getattr(fn, "__name__", "periodic"), fn)
                delay = next_t - time.monotonic()
                if delay < 0:
                    next_t = time.monotonic()
                    delay = 0
                self._stop.wait(delay)
        self.spawn(loop, name=name or f"every:{getattr(fn, '__name__', '')}")

    def spawn(self, fn: Callable[[], None], *, name: str = "worker") -> threading.Thread:
        """Run ``fn`` in a daemon thread; an exception in it is logged and stops the service."""
        def body() -> None:
            try:
                fn()
            except Exception:
                self.log.exception("worker %s crashed; stopping the service", name)
                self.errors += 1
                self.crashed = True
                self.stop()
        t = threading.Thread(target=body, name=f"{self.name}:{name}", daemon=True)
        self._threads.append(t)
        if self._token is not None:
            t.start()
        return t

    # -- helpers ------------------------------------------------------------------------------
    def _decode(self, topic: str, cls: type[M], payload: bytes, stats: TopicStats) -> Optional[M]:
        try:
            msg = cls.decode(payload)
        except DecodeError as exc:
            stats.bad += 1
            self._warn.warning(f"bad:{topic}", "dropped a bad message", topic=topic, error=str(exc))
            return None
        stats.hit(len(payload))
        return msg

    def _guard(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception as exc:
            self.errors += 1
            self.log.exception("%s failed: %s", what, exc)
            return None

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def wait(self, seconds: float) -> bool:
        """Sleep up to ``seconds``; True if the service is stopping."""
        return self._stop.wait(seconds)

    def stop(self) -> None:
        self._stop.set()
        for inp in self._latest:
            inp.wake()

    def info(self) -> ServiceInfo:
        stats: dict[str, Any] = {"errors": self.errors}
        stats["inputs"] = {t: i.stats.as_dict() for t, i in self._inputs.items()}
        stats["outputs"] = {t: o.stats.as_dict() for t, o in self._outputs.items()}
        if self.extra_stats:
            stats.update(self._guard("extra_stats", self.extra_stats) or {})
        return ServiceInfo(
            name=self.name, stamp_ns=now_ns(), pid=os.getpid(), host=socket.gethostname(), version=VERSION,
            inputs=([self.keys.topic(t) for t in self.interface.inputs] if self.interface is not None
                    else [self.keys.topic(t) if t in TOPICS else t for t in self._inputs]),
            outputs=([self.keys.topic(t) for t in self.interface.outputs] if self.interface is not None
                     else [o.key for o in self._outputs.values()]),
            settings=config_dict(self.settings) if self.settings is not None else {},
            stats=stats, started_ns=self.started_ns,
        )

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        """Declare the liveliness token and start workers (``run`` calls this)."""
        if self._token is not None:
            return
        info_out = Output(self, "info", self.keys.info(self.name), TOPICS["info"].qos)
        self._token = self.bus.token(self.keys.alive(self.name))
        for t in self._threads:
            if not t.is_alive() and t.ident is None:
                t.start()
        self.every(self.info_period_s, lambda: info_out.put(self.info()), name="info")
        log_event(self.log, logging.INFO, "started", robot=self.keys.robot, pid=os.getpid())

    def run(self, main: Callable[[], None] | None = None) -> int:
        """Start, run ``main`` in this thread (or just wait), stop on SIGINT/SIGTERM. Returns an exit code."""
        self._install_signals()
        self.start()
        try:
            if main is not None:
                main()
            while not self._stop.is_set():
                self._stop.wait(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            self.close()
        return 1 if self.crashed else 0

    def _install_signals(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        def on_signal(signum: int, frame: Any) -> None:
            log_event(self.log, logging.INFO, "signal, shutting down", signal=signal.Signals(signum).name)
            self.stop()
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)

    def close(self) -> None:
        """Stop workers (bounded wait), undeclare everything. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self.stop()
        for q in self._fifos:
            q.wake()  # the worker sees the stop at once
        deadline = time.monotonic() + self.shutdown_timeout_s
        for t in self._threads:
            if t is not threading.current_thread() and t.is_alive():
                t.join(max(0.0, deadline - time.monotonic()))
        for h in self._handles + ([self._token] if self._token is not None else []):
            try:
                h.undeclare()  # type: ignore[attr-defined]
            except Exception:
                pass
        self._handles.clear()
        self._token = None
        log_event(self.log, logging.INFO, "stopped", errors=self.errors)

    def __enter__(self) -> "Service":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def backend_shorthand(argv: list[str] | None, setting: str, choices) -> list[str]:
    """``argv`` with ``--backend NAME`` turned into ``--set <setting>=NAME``: the swappable
    services' one-word way to pick a backend, checked against ``choices`` before any bus opens."""
    import argparse
    import sys

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--backend", choices=sorted(choices))
    known, rest = pre.parse_known_args(sys.argv[1:] if argv is None else argv)
    return rest + (["--set", f"{setting}={known.backend}"] if known.backend else [])


def run_service(name: str, config_cls: type, build: Callable[[Service, Any], Optional[Callable[[], None]]],
                argv: list[str] | None = None, description: str = "", env_prefix: str | None = None,
                module: str | None = None) -> int:
    """Entry point shared by every service's ``__main__``.

    Parses the bus flags and ``--config``/``--set``, resolves and prints the config, opens the one
    Zenoh session of the process (closed on every path), lets ``build(service, config)`` declare
    inputs, outputs and workers (it may return a function to run in the main thread), and runs
    until SIGINT/SIGTERM. A bad setting exits 2 with one clear message before anything opens.
    """
    import argparse

    from common.bus import ZenohBus
    from common.config import add_config_arguments, config_from_args, config_summary
    from common.errors import ConfigError, Interrupted, StembotError
    from common.log import setup_logging
    from common.malloc import tune_for_large_payloads
    from common.session import add_bus_arguments, bus_settings, open_session, watch_transports

    parser = argparse.ArgumentParser(prog=f"python -m {module or f'services.{name}'}", description=description,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(parser)
    add_config_arguments(parser)
    parser.add_argument("--log-level", default=None, help="DEBUG, INFO, WARNING (default STEMBOT_LOG or INFO)")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    tune_for_large_payloads()  # frames are allocated afresh several times each: reuse, not page faults
    log = logging.getLogger(name)
    try:
        bus_cfg = bus_settings(args)
        cfg = config_from_args(config_cls, args, env_prefix or f"STEMBOT_{name.upper().replace('-', '_')}_")
    except ConfigError as exc:
        log.error("bad configuration: %s", exc)
        return 2
    log_event(log, logging.INFO, "config", bus=bus_cfg.describe(), settings=config_summary(cfg))
    # handlers first: a client waits for its router as long as it takes, and a SIGTERM meanwhile
    # must still end the process cleanly (``Service.run`` installs its own once it runs)
    stop = threading.Event()
    early: list[Service] = []

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()
        for svc in early:
            svc.stop()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
    try:
        session = open_session(bus_cfg, stop)
    except Interrupted:
        log_event(log, logging.INFO, "stopped before the session opened")
        return 0
    except StembotError as exc:  # ConfigError, or ConnectError where a timeout was configured
        log.error("%s", exc)
        return 2
    with session:
        links = watch_transports(session, log)
        with Service(name, ZenohBus(session), bus_cfg.keys, settings=cfg) as svc:
            svc.add_handle(links)
            early.append(svc)
            if stop.is_set():
                return 0
            try:
                main = build(svc, cfg)
            except ConfigError as exc:
                log.error("bad configuration: %s", exc)
                return 2
            return svc.run(main)
