"""The serial link to the Nano: open by pyserial URL, read in a thread, reconnect with back-off.

Framing lives in ``protocol.FrameParser`` (no I/O); this module owns the port. Every I/O error,
whatever its type, ends in one place (the reader loop's ``except``): the port is closed,
``on_disconnect`` is called with the reason, and the loop tries to open the URL again, backing off
from ``reconnect_initial_s`` to ``reconnect_max_s``. Nothing here knows about actions.
"""

from __future__ import annotations

import logging
import threading
from typing import Callable, Optional

import serial

from common.counters import Counters
from common.errors import StembotError
from services.bridge import protocol as P

log = logging.getLogger("bridge.link")


class LinkDown(StembotError):
    """The port is not open (unplugged, not found, or it just failed)."""


class LinkStats(Counters):
    """Port opens and losses, and the bytes and frames that crossed it."""

    NAMES = ("connects", "disconnects", "bytes_in", "bytes_out", "frames_out")


class SerialLink:
    """One serial port, its reader thread and its reconnect loop.

    ``on_packet`` runs in the reader thread for every decoded packet and must not block;
    ``on_connect`` / ``on_disconnect(reason)`` likewise. ``send`` is thread-safe."""

    def __init__(self, url: str, baud: int = 115200, *, on_packet: Callable[[P.Packet], None],
                 on_connect: Callable[[], None] = lambda: None,
                 on_disconnect: Callable[[str], None] = lambda reason: None,
                 reconnect_initial_s: float = 0.05, reconnect_max_s: float = 1.0,
                 open_port: Callable[..., serial.SerialBase] = serial.serial_for_url):
        self.url, self.baud = url, baud
        self.on_packet, self.on_connect, self.on_disconnect = on_packet, on_connect, on_disconnect
        self.backoff = (reconnect_initial_s, reconnect_max_s)
        self._open_port = open_port
        self._port: Optional[serial.SerialBase] = None
        self._write_lock = threading.Lock()
        self._closed = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._seq = P.SeqCounter()
        self.parser = P.FrameParser()
        self.stats = LinkStats()

    @property
    def connected(self) -> bool:
        return self._port is not None

    def start(self) -> "SerialLink":
        self._thread = threading.Thread(target=self._run, name="bridge-serial", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._closed.set()
        self._drop("closed")
        if self._thread and self._thread is not threading.current_thread():
            self._thread.join(2.0)

    def send(self, msg: P.Message) -> int:
        """Encode and write one message; returns its sequence number. ``LinkDown`` if not open."""
        with self._write_lock:
            port = self._port
            if port is None:
                raise LinkDown(f"{self.url} is not connected")
            seq = self._seq()
            frame = P.encode(msg, seq)
            try:
                port.write(frame)
            except (serial.SerialException, OSError, ValueError, TypeError) as exc:
                # pyserial raises several types once the device is gone; all mean the same.
                self.stats.last_error = f"write: {exc}"
                self._drop(f"write failed: {exc}")
                raise LinkDown(f"{self.url}: write failed: {exc}") from None
            self.stats.bytes_out += len(frame)
            self.stats.frames_out += 1
            return seq

    def _drop(self, reason: str) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # closing a vanished device may raise anything; it is gone either way
                pass

    def _run(self) -> None:
        delay = self.backoff[0]
        while not self._closed.is_set():
            try:
                port = self._open_port(self.url, baudrate=self.baud, timeout=0.02, write_timeout=0.5)
                port.reset_input_buffer()  # bytes the Nano wrote while nobody listened are stale
            except (serial.SerialException, OSError, ValueError) as exc:
                self.stats.last_error = f"open: {exc}"
                self._closed.wait(delay)
                delay = min(delay * 2, self.backoff[1])
                continue
            delay = self.backoff[0]
            self.parser = P.FrameParser()
            self._port = port
            self.stats.connects += 1
            log.info("connected to %s", self.url)
            self._guard(self.on_connect)
            reason = "closed"
            try:
                while not self._closed.is_set() and self._port is port:
                    data = port.read(max(1, min(port.in_waiting, 4096)))
                    if data:
                        self.stats.bytes_in += len(data)
                        for pkt in self.parser.feed(data):
                            self._guard(self.on_packet, pkt)
            except (serial.SerialException, OSError, ValueError, TypeError, AttributeError) as exc:
                # Unplugging shows up as SerialException ("returned no data"), OSError (EIO),
                # or TypeError/AttributeError when the port object was closed under the read.
                reason = f"{type(exc).__name__}: {exc}"
                self.stats.last_error = reason
            if self._port is port:
                self._drop(reason)
            elif reason == "closed":
                reason = self.stats.last_error or "closed"
            self.stats.disconnects += 1
            if self._closed.is_set():
                log.info("link to %s closed", self.url)
            else:
                log.warning("link to %s lost: %s", self.url, reason)
            self._guard(self.on_disconnect, reason)

    @staticmethod
    def _guard(fn: Callable, *args) -> None:
        try:
            fn(*args)
        except Exception:
            log.exception("link callback %s failed", getattr(fn, "__name__", fn))
