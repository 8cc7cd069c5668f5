"""MCAP recording and replay of raw bus payloads.

A recording stores each payload byte for byte, with its key as the MCAP channel topic, the
message encoding ``msgpack`` and the schema name it carries (``stembot.Frame``, ...), the
receive time as ``log_time`` and, where the payload has one, its own ``stamp_ns`` untouched
inside. MCAP is the container ``ros2 bag`` uses, so ``mcap info`` and Foxglove open the files.

Replay republishes with the recorded inter-arrival timing (scaled by ``rate``). Command keys
(``*/cmd/**``) are not replayed unless asked for by name: replaying old actions into a live rig
would move the robot.

Nothing is lost on a crash beyond the last second: the recorder writes the file header at once and
closes a chunk at least every ``flush_s`` (1 s), so a recorder killed with SIGKILL leaves an MCAP
without its summary whose complete chunks ``read_mcap`` still reads (with one warning), and
``recover_mcap`` (``stembot record --recover``) rewrites into a finished file. Its queue is bounded
in bytes (a writer slower than the bus drops and counts, never grows without end), and a write
error (a full disk) ends the recording with a ``RecordingError`` from ``add`` and ``close``, not a
silently dead writer thread.
"""

from __future__ import annotations

import collections
import logging
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Callable, Iterable, Iterator

from common.bus import Bus, key_matches
from common.codec import read_map
from common.errors import DecodeError, StembotError
from common.keys import topic_of

ENCODING = "msgpack"
PROFILE = "stembot"
MAX_QUEUE_BYTES = 256 * 1024 * 1024  # ~3 s of raw 1280x720 RGB-D at 30 Hz; beyond it messages are dropped
FLUSH_S = 1.0                       # a chunk is closed (and on disk) at least this often
CHUNK_BYTES = 1024 * 1024           # ... or when it holds this much
log = logging.getLogger("recording")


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


class McapFile:
    """One MCAP file being written, in the caller's thread: channels per key, schemas per name.
    ``finish`` writes the summary and fsyncs; until then the complete chunks (``flush``) are
    what a crash leaves. An offline writer that must not drop anything uses this directly."""

    def __init__(self, path: str | os.PathLike, chunk_bytes: int = CHUNK_BYTES) -> None:
        from mcap.writer import Writer

        self.path = Path(path)
        if self.path.parent and not self.path.parent.exists():
            raise RecordingError(f"folder {str(self.path.parent)!r} does not exist")
        try:
            self._fh = open(self.path, "wb")
            self._writer = Writer(self._fh, chunk_size=chunk_bytes, compression=_compression())
            self._writer.start(profile=PROFILE, library="stembot")
            self._fh.flush()  # the header is on disk at once: a kill now leaves an MCAP, not 0 bytes
        except OSError as exc:
            raise RecordingError(f"cannot write {str(self.path)!r}: {exc}") from None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.count = 0
        self.bytes = 0

    def _channel(self, key: str, schema: str) -> int:
        if key not in self._channels:
            sname = f"stembot.{schema or 'unknown'}"
            if sname not in self._schemas:
                self._schemas[sname] = self._writer.register_schema(sname, ENCODING, b"")
            self._channels[key] = self._writer.register_channel(
                key, ENCODING, self._schemas[sname], {"topic": topic_of(key) or ""})
        return self._channels[key]

    def write(self, key: str, payload: bytes, t: int) -> None:
        ch = self._channel(key, schema_of(payload))
        self._writer.add_message(ch, log_time=t, data=payload, publish_time=t, sequence=self.count)
        self.count += 1
        self.bytes += len(payload)

    def flush(self) -> None:
        """Close the open chunk and hand it to the OS: from now on it survives a killed process."""
        self._writer.flush()

    def finish(self) -> None:
        """The summary, then fsync and close: a finished, indexed file."""
        try:
            self._writer.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
        finally:
            self.close()

    def close(self) -> None:
        """Close without the summary (after an error): what is on disk stays readable."""
        try:
            self._fh.close()
        except OSError:
            pass

    @property
    def closed(self) -> bool:
        return self._fh.closed


class McapRecorder:
    """Writes payloads to an MCAP file from any thread; the writing happens in its own thread
    so a subscriber callback only enqueues.

    ``max_queue_bytes`` bounds what waits for the writer (``dropped`` counts what did not fit);
    ``flush_s`` is the most a killed recorder loses. A write error stops the recording: ``error``
    holds it, and ``add`` and ``close`` raise it, so the recording ends with it."""

    def __init__(self, path: str | os.PathLike, *, max_queue_bytes: int = MAX_QUEUE_BYTES,
                 flush_s: float = FLUSH_S, chunk_bytes: int = CHUNK_BYTES) -> None:
        self._file = McapFile(path, chunk_bytes)
        self.path = self._file.path
        self._q: collections.deque = collections.deque()
        self._cv = threading.Condition()
        self._queued = 0  # bytes waiting in _q
        self._closing = False
        self.max_queue_bytes, self.flush_s = int(max_queue_bytes), float(flush_s)
        self.dropped = 0
        self.error: RecordingError | None = None
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    @property
    def count(self) -> int:
        return self._file.count

    @property
    def bytes(self) -> int:
        return self._file.bytes

    def add(self, key: str, payload: bytes, log_time_ns: int | None = None) -> bool:
        """Queue one payload; False when it was dropped (the queue's bytes are full). Raises the
        writer's ``RecordingError`` once writing has failed."""
        t = time.time_ns() if log_time_ns is None else log_time_ns
        with self._cv:
            if self.error is not None:
                raise self.error
            if self._closing:
                raise RecordingError(f"recording {str(self.path)!r} is closed")
            if self._q and self._queued + len(payload) > self.max_queue_bytes:
                self.dropped += 1
                return False
            self._q.append((key, payload, t))
            self._queued += len(payload)
            self._cv.notify()
        return True

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # a full disk, a vanished device: the recording ends, loudly
            with self._cv:
                self.error = RecordingError(f"writing {str(self.path)!r} failed after {self.count} messages: "
                                            f"{type(exc).__name__}: {exc}")
                self._q.clear()
                self._queued = 0
            log.error("%s", self.error)
            try:
                self._file.flush()  # what was written before stays readable, if the disk still takes it
            except Exception:
                pass

    def _next(self, wait_s: float | None) -> tuple | None:
        """The next queued item, waiting at most ``wait_s`` (None: until one comes or close)."""
        with self._cv:
            if not self._q and not self._closing:
                self._cv.wait(wait_s)
            if not self._q:
                return None
            item = self._q.popleft()
            self._queued -= len(item[1])
            return item

    def _loop(self) -> None:
        unflushed, flushed_at = False, time.monotonic()
        while True:
            left = max(0.0, self.flush_s - (time.monotonic() - flushed_at))
            item = self._next(left if unflushed else None)
            if item is not None:
                self._file.write(*item)
                unflushed = True
            elif self._closing:
                return
            if unflushed and time.monotonic() - flushed_at >= self.flush_s:
                self._file.flush()
                unflushed, flushed_at = False, time.monotonic()

    def close(self) -> None:
        """Write what is queued and the summary, fsync, close; raises the writer's error if it had one."""
        if self._file.closed:
            if self.error is not None:
                raise self.error
            return
        with self._cv:
            self._closing = True
            self._cv.notify()
        self._thread.join()
        if self.error is None:
            try:
                self._file.finish()
            except OSError as exc:
                self.error = RecordingError(f"finishing {str(self.path)!r} failed: {type(exc).__name__}: {exc}")
        self._file.close()
        if self.error is not None:
            raise self.error

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_mcap(path: str | os.PathLike, keys: Iterable[str] | None = None) -> Iterator[Recorded]:
    """Messages of a recording in log-time order, optionally only keys matching ``keys``
    (key expressions, e.g. ``stembot/*/camera/rgbd``). A recording that was never closed (its
    recorder killed, its disk full) gives the messages of its complete chunks, in file order
    (= receive order), and one warning."""
    from mcap.reader import make_reader

    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"recording {str(p)!r} does not exist")
    exprs = list(keys or [])

    def wanted(topic: str) -> bool:
        return not exprs or any(key_matches(e, topic) for e in exprs)

    with open(p, "rb") as fh:
        if not _finished(fh):  # killed or cut short: every complete chunk, in file order
            yield from (m for m in _read_unfinished(p, fh) if wanted(m.key))
            return
    try:
        with open(p, "rb") as fh:
            reader = make_reader(fh)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                if not wanted(channel.topic):
                    continue
                name = schema.name.removeprefix("stembot.") if schema is not None else ""
                yield Recorded(channel.topic, bytes(message.data), int(message.log_time), name)
    except RecordingError:
        raise
    except Exception as exc:  # mcap raises its own and struct errors on damaged files
        raise RecordingError(f"recording {str(p)!r} is not a readable MCAP file: {exc}") from None


_MAGIC = b"\x89MCAP0\r\n"


def _finished(fh: IO[bytes]) -> bool:
    """True if the file ends like a finished MCAP (the closing magic after a footer); one that
    does not was cut short (a killed recorder, a full disk) and is read record by record."""
    fh.seek(0, os.SEEK_END)
    size = fh.tell()
    if size < 2 * len(_MAGIC):
        return False
    fh.seek(size - len(_MAGIC))
    return fh.read(len(_MAGIC)) == _MAGIC


def _read_unfinished(p: Path, fh: IO[bytes]) -> Iterator[Recorded]:
    """The messages of an unfinished MCAP up to its last complete chunk (CRCs checked), with one
    warning saying how much was read; a file that does not even start like an MCAP is an error."""
    from mcap.records import Channel, Header, Message, Schema
    from mcap.stream_reader import StreamReader

    size = p.stat().st_size
    fh.seek(0)
    records = StreamReader(fh, validate_crcs=True, record_size_limit=size).records
    try:
        first = next(records)
    except Exception as exc:
        raise RecordingError(f"recording {str(p)!r} is not a readable MCAP file: {type(exc).__name__}: {exc}") from None
    if not isinstance(first, Header):
        raise RecordingError(f"recording {str(p)!r} is not a readable MCAP file: no header")
    schemas: dict[int, str] = {}
    topics: dict[int, tuple[str, int]] = {}
    n, why = 0, "the end of the file"
    while True:
        try:
            rec = next(records)
        except StopIteration:
            break
        except Exception as exc:  # the torn chunk (or record) at the end
            why = f"a damaged record ({type(exc).__name__})"
            break
        if isinstance(rec, Schema):
            schemas[rec.id] = rec.name.removeprefix("stembot.")
        elif isinstance(rec, Channel):
            topics[rec.id] = (rec.topic, rec.schema_id)
        elif isinstance(rec, Message) and rec.channel_id in topics:
            topic, schema_id = topics[rec.channel_id]
            n += 1
            yield Recorded(topic, bytes(rec.data), int(rec.log_time), schemas.get(schema_id, ""))
    log.warning("recording %s was not closed (the recorder was killed or its disk filled): read %d messages "
                "up to %s; `stembot record --recover` rewrites it whole", p, n, why)


def recover_mcap(src: str | os.PathLike, dst: str | os.PathLike) -> int:
    """Rewrite the readable messages of ``src`` (finished or not) into a finished MCAP ``dst``;
    returns how many. ``dst`` appears only when complete (written beside it, then renamed)."""
    out = Path(dst)
    tmp = out.with_name(out.name + ".tmp")
    f = McapFile(tmp)
    try:
        for m in read_mcap(src):
            f.write(m.key, m.payload, m.log_time_ns)
        f.finish()
        os.replace(tmp, out)
    except OSError as exc:
        f.close()
        tmp.unlink(missing_ok=True)
        raise RecordingError(f"cannot write {str(out)!r}: {exc}") from None
    except BaseException:
        f.close()
        tmp.unlink(missing_ok=True)
        raise
    return f.count


def is_command_key(key: str) -> bool:
    return (topic_of(key) or "").startswith("cmd/")


def replay(bus: Bus, messages: Iterable[Recorded], *, rate: float = 1.0, loop: bool = False,
           stop: threading.Event | None = None, include_commands: bool = False,
           on_message: Callable[[Recorded], None] | None = None,
           clock: Callable[[], float] = time.perf_counter,
           sleep: Callable[[float], None] = time.sleep) -> int:
    """Publish recorded messages with their original timing; returns how many were sent.

    ``clock`` (seconds) and ``sleep`` pace the replay; a test passes a simulated pair to check the
    schedule without depending on the machine's load."""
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
    deadline = clock() + 2.0
    while clock() < deadline and not all(p.matching() for p in pubs.values()):
        sleep(0.02)
    sent = 0
    stop = stop or threading.Event()
    while True:
        t0_rec = items[0].log_time_ns
        t0 = clock()
        for m in items:
            target = t0 + (m.log_time_ns - t0_rec) / 1e9 / rate
            while True:
                delay = target - clock()
                if delay <= 0 or stop.is_set():
                    break
                sleep(min(delay, 0.05) if delay > 0.002 else 0)
            if stop.is_set():
                return sent
            pubs[m.key].put(m.payload)
            sent += 1
            if on_message:
                on_message(m)
        if not loop or stop.is_set():
            return sent
