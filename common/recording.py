"""MCAP recording and replay of raw bus payloads.

A recording stores each payload byte for byte, with its key as the MCAP channel topic, the
message encoding ``msgpack`` and the schema name it carries (``stembot.Frame``, ...), the
receive time as ``log_time`` and, where the payload has one, its own ``stamp_ns`` untouched
inside. MCAP is the container ``ros2 bag`` uses, so ``mcap info`` and Foxglove open the files.

Replay republishes with the recorded inter-arrival timing (scaled by ``rate``). Command keys
(``*/cmd/**``) are not replayed unless asked for by name: replaying old actions into a live rig
would move the robot.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

from common.bus import Bus, key_matches
from common.codec import read_map
from common.errors import DecodeError, StembotError
from common.keys import topic_of

ENCODING = "msgpack"
PROFILE = "stembot"


class RecordingError(StembotError):
    """A recording cannot be read or written."""


@dataclass
class Recorded:
    key: str
    payload: bytes
    log_time_ns: int
    schema: str = ""


def schema_of(payload: bytes) -> str:
    """The ``schema`` a payload names in its map ("" if none): the tail of arrays is not read."""
    try:
        s = read_map(payload, "recording")[0].get("schema")
    except DecodeError:
        return ""
    return s if isinstance(s, str) else ""


def _compression():
    from mcap.writer import CompressionType

    try:
        import lz4  # noqa: F401
        return CompressionType.LZ4
    except ImportError:
        try:
            import zstandard  # noqa: F401
            return CompressionType.ZSTD
        except ImportError:
            return CompressionType.NONE


class McapRecorder:
    """Writes payloads to an MCAP file from any thread; the writing happens in its own thread
    so a subscriber callback only enqueues."""

    def __init__(self, path: str | os.PathLike) -> None:
        from mcap.writer import Writer

        self.path = Path(path)
        if self.path.parent and not self.path.parent.exists():
            raise RecordingError(f"folder {str(self.path.parent)!r} does not exist")
        self._fh = open(self.path, "wb")
        self._writer = Writer(self._fh, compression=_compression())
        self._writer.start(profile=PROFILE, library="stembot")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._seq = 0
        self._q: queue.Queue = queue.Queue()
        self.count = 0
        self.bytes = 0
        self._thread = threading.Thread(target=self._loop, name="mcap-writer", daemon=True)
        self._thread.start()

    def add(self, key: str, payload: bytes, log_time_ns: int | None = None) -> None:
        self._q.put((key, payload, time.time_ns() if log_time_ns is None else log_time_ns))

    def _channel(self, key: str, schema: str) -> int:
        if key not in self._channels:
            sname = f"stembot.{schema or 'unknown'}"
            if sname not in self._schemas:
                self._schemas[sname] = self._writer.register_schema(sname, ENCODING, b"")
            self._channels[key] = self._writer.register_channel(
                key, ENCODING, self._schemas[sname], {"topic": topic_of(key) or ""})
        return self._channels[key]

    def _loop(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            key, payload, t = item
            ch = self._channel(key, schema_of(payload))
            self._writer.add_message(ch, log_time=t, data=payload, publish_time=t, sequence=self._seq)
            self._seq += 1
            self.count += 1
            self.bytes += len(payload)

    def close(self) -> None:
        if self._fh.closed:
            return
        self._q.put(None)
        self._thread.join()
        self._writer.finish()
        self._fh.close()

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_mcap(path: str | os.PathLike, keys: Iterable[str] | None = None) -> Iterator[Recorded]:
    """Messages of a recording in log-time order, optionally only keys matching ``keys``
    (key expressions, e.g. ``stembot/*/camera/rgbd``)."""
    from mcap.reader import make_reader

    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"recording {str(p)!r} does not exist")
    exprs = list(keys or [])
    try:
        with open(p, "rb") as fh:
            reader = make_reader(fh)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                if exprs and not any(key_matches(e, channel.topic) for e in exprs):
                    continue
                name = schema.name.removeprefix("stembot.") if schema is not None else ""
                yield Recorded(channel.topic, bytes(message.data), int(message.log_time), name)
    except RecordingError:
        raise
    except Exception as exc:  # mcap raises its own and struct errors on damaged files
        raise RecordingError(f"recording {str(p)!r} is not a readable MCAP file: {exc}") from None


def is_command_key(key: str) -> bool:
    return (topic_of(key) or "").startswith("cmd/")


def replay(bus: Bus, messages: Iterable[Recorded], *, rate: float = 1.0, loop: bool = False,
           stop: threading.Event | None = None, include_commands: bool = False,
           on_message: Callable[[Recorded], None] | None = None) -> int:
    """Publish recorded messages with their original timing; returns how many were sent."""
    if rate <= 0:
        raise ValueError("rate must be > 0")
    items = [m for m in messages if include_commands or not is_command_key(m.key)]
    if not items:
        return 0
    pubs = {}
    for m in items:
        if m.key not in pubs:
            pubs[m.key] = bus.publisher(m.key, "command" if is_command_key(m.key) else "stream")
    # a put before the subscriber has matched is lost: give discovery a moment
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and not all(p.matching() for p in pubs.values()):
        time.sleep(0.02)
    sent = 0
    stop = stop or threading.Event()
    while True:
        t0_rec = items[0].log_time_ns
        t0 = time.perf_counter()
        for m in items:
            target = t0 + (m.log_time_ns - t0_rec) / 1e9 / rate
            while True:
                delay = target - time.perf_counter()
                if delay <= 0 or stop.is_set():
                    break
                time.sleep(min(delay, 0.05) if delay > 0.002 else 0)
            if stop.is_set():
                return sent
            pubs[m.key].put(m.payload)
            sent += 1
            if on_message:
                on_message(m)
        if not loop or stop.is_set():
            return sent
