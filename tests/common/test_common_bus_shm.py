"""Large payloads go to Zenoh in a shared-memory buffer, and arrive the same; without shared
memory, or with the pool full, they go as bytes and arrive all the same. Also the codec's
reused Packer and its shape and reference checks on the decode fast path."""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from common import bus as bus_mod
from common import codec
from common.bus import SHM_MIN_BYTES, SharedPayloads, ZenohBus, _ZenohPublisher
from common.errors import DecodeError
from common.keys import Keys
from common.messages import Frame, Intrinsics
from common.runtime import Service
from common.session import free_port, loopback, open_session


@pytest.fixture
def sessions():
    port = free_port()
    with open_session(loopback(port, listen=True)) as a, open_session(loopback(port)) as b:
        yield a, b


def _matched(pub) -> None:
    deadline = time.monotonic() + 10
    while not pub.matching():
        assert time.monotonic() < deadline, "no match on loopback"
        time.sleep(0.01)


@pytest.mark.timeout(60)
def test_large_payloads_arrive_intact_from_shared_memory_and_after_the_pool_fills(sessions):
    a, b = sessions
    shared = SharedPayloads(pool_bytes=3 << 20)
    # A reliable, blocking publisher: the default one drops a sample when the link is congested
    # (a loaded machine), and this test is about what arrives, not about congestion.
    pub = _ZenohPublisher(a.declare_publisher("stembot/t/big", reliability=zenoh.Reliability.RELIABLE,
                                              congestion_control=zenoh.CongestionControl.BLOCK), shared)
    held = []  # a receiver that keeps every sample keeps its buffers out of the pool
    got = threading.Event()

    def keep(sample) -> None:
        held.append(sample.payload)
        got.set()
    sub = b.declare_subscriber("stembot/t/big", keep)
    _matched(pub)
    sent = [bytes([i]) * (1 << 20) for i in range(1, 7)]  # 6 MB through a 3 MB pool
    for p in sent:
        got.clear()
        pub.put(p)
        assert got.wait(5)
    sub.undeclare()
    assert [h.to_bytes() for h in held] == sent
    assert shared.fallbacks >= 3  # the pool held at most 3, the rest went as bytes


@pytest.mark.timeout(60)
def test_a_pool_that_reclaims_freed_buffers_carries_a_stream_without_falling_back(sessions):
    a, b = sessions
    shared = SharedPayloads(pool_bytes=3 << 20)
    slot = ZenohBus(b).latest("stembot/t/stream")
    pub = _ZenohPublisher(a.declare_publisher("stembot/t/stream"), shared)
    _matched(pub)
    for i in range(20):  # 20 MB through 3 MB: each buffer is freed once the slot copies it out
        p = bytes([i]) * (1 << 20)
        pub.put(p)
        assert slot.take(5.0) == p
    slot.undeclare()
    assert shared.fallbacks == 0


def test_small_payloads_never_touch_the_pool():
    class Recorder:
        def __init__(self) -> None:
            self.puts: list[object] = []

        def put(self, payload: object) -> None:
            self.puts.append(payload)

    shared = SharedPayloads(pool_bytes=1 << 20)
    raw = Recorder()
    pub = _ZenohPublisher(raw, shared)  # type: ignore[arg-type]
    small = bytes(SHM_MIN_BYTES - 1)
    pub.put(small)
    assert raw.puts == [small] and shared._provider is None  # not even created
    pub.put(bytes(SHM_MIN_BYTES))
    assert type(raw.puts[-1]).__name__ == "ZBytes" and len(raw.puts[-1]) == SHM_MIN_BYTES  # type: ignore[arg-type]


def test_without_shared_memory_large_payloads_go_as_bytes(monkeypatch, caplog):
    import zenoh.shm

    def refuse(size):
        raise RuntimeError("no /dev/shm here")
    monkeypatch.setattr(zenoh.shm.ShmProvider, "default_backend", refuse)
    shared = SharedPayloads()
    big = bytes(SHM_MIN_BYTES * 2)
    with caplog.at_level("INFO", logger=bus_mod.__name__):
        assert shared.zbytes(big) is None
        assert shared.zbytes(big) is None  # tried once, not per message
    assert sum("no shared-memory pool" in r.getMessage() for r in caplog.records) == 1


@pytest.mark.timeout(60)
def test_a_frame_through_the_service_layer_decodes_the_same(sessions):
    a, b = sessions
    keys = Keys("shmtest")
    rng = np.random.default_rng(1)
    frame = Frame(seq=3, stamp_ns=10, intrinsics=Intrinsics(300.0, 300.0, 32.0, 24.0, 64, 48), depth_scale=1000.0,
                  depth=rng.integers(0, 4000, (48, 64), dtype=np.uint16),
                  rgb=rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
    big = dataclasses.replace(frame, seq=4, depth=rng.integers(0, 4000, (480, 640), dtype=np.uint16),
                              rgb=rng.integers(0, 256, (480, 640, 3), dtype=np.uint8),
                              intrinsics=Intrinsics(430.0, 430.0, 320.0, 240.0, 640, 480))
    with Service("rx", ZenohBus(b), keys) as rx, Service("tx", ZenohBus(a), keys) as tx:
        inp = rx.latest("camera/rgbd", Frame)
        out = tx.output("camera/rgbd")
        rx.start()
        tx.start()
        deadline = time.monotonic() + 10
        while not out.matching():
            assert time.monotonic() < deadline
            time.sleep(0.01)
        for msg in (frame, big):
            out.put(msg)
            got = inp.get(timeout=5)
            assert got is not None and got.seq == msg.seq
            assert np.array_equal(got.depth, msg.depth) and np.array_equal(got.rgb, msg.rgb)


def test_the_reused_packer_is_clean_after_a_failed_pack_and_per_thread():
    obj = {"schema": "X", "v": 1, "data": memoryview(b"abc"), "xs": [1, 2.5, "s"]}
    expected = msgpack.packb(obj, use_bin_type=True)
    with pytest.raises(TypeError):
        codec.packb({"bad": [1, {"deeper": object()}]})
    assert codec.packb(obj) == expected
    results: list[bytes] = []

    def pack_many(i: int) -> None:
        mine = {**obj, "i": i}
        want = msgpack.packb(mine, use_bin_type=True)
        results.extend(codec.packb(mine) == want for _ in range(500))  # type: ignore[misc]
    threads = [threading.Thread(target=pack_many, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(results) == 2000 and all(results)


@pytest.mark.parametrize("shape", [[0, codec.MAX_ELEMENTS + 1], [codec.MAX_ELEMENTS + 1, 0], [-1, 4], [True, 4],
                                   [4, 4.0], (4, 4), [1] * 7, "4x4"])
def test_forged_shapes_are_refused(shape):
    with pytest.raises(DecodeError):
        codec.decode_array({"dtype": "|u1", "shape": shape, "data": b""}, "t")


def test_empty_and_plain_shapes_decode():
    assert codec.decode_array({"dtype": "<u2", "shape": [0, 5], "data": b""}, "t").shape == (0, 5)
    assert codec.decode_array({"dtype": "<u2", "shape": [], "data": b"\x01\x00"}, "t") == 1


CHILD = """
import sys, time
from common.bus import SHARED, ZenohBus
from common.session import BusSettings, open_session
with open_session(BusSettings(mode="client", connect=[sys.argv[1]], multicast=False)) as s:
    pub = ZenohBus(s).publisher("stembot/t/cross", "stream")
    deadline = time.monotonic() + 20
    while not pub.matching():
        assert time.monotonic() < deadline, "no subscriber"
        time.sleep(0.01)
    for i in range(1, 4):
        pub.put(bytes([i]) * (1 << 20))
        time.sleep(0.2)
    print("pool", SHARED._provider is not None, "fallbacks", SHARED.fallbacks, flush=True)
"""


@pytest.mark.timeout(90)
def test_large_payloads_from_another_process_through_a_router_arrive_intact(router, zh):
    import subprocess
    import sys

    got: list[bytes] = []
    with zh.client_bus(router) as bus:
        sub = bus.subscribe("stembot/t/cross", lambda key, payload: got.append(payload))
        child = subprocess.run([sys.executable, "-c", CHILD, router], capture_output=True, text=True, timeout=60,
                               cwd=Path(__file__).resolve().parents[2])  # the repository root: ``common`` imports
        assert child.returncode == 0, child.stderr
        zh.wait_for(lambda: len(got) == 3, timeout=10, what="three large payloads")
        sub.undeclare()
    assert got == [bytes([i]) * (1 << 20) for i in range(1, 4)]
    assert "pool True fallbacks 0" in child.stdout  # they went from the shared-memory pool


def test_a_pool_whose_api_fails_is_switched_off_and_bytes_go_instead(caplog):
    class Changed:  # a shared-memory API that is not the one this code was written for
        def alloc(self, *args):
            raise TypeError("alloc() takes 1 positional argument")

    shared = SharedPayloads()
    shared._provider = Changed()
    with caplog.at_level("WARNING", logger=bus_mod.__name__):
        assert shared.zbytes(bytes(SHM_MIN_BYTES)) is None
        assert shared.zbytes(bytes(SHM_MIN_BYTES)) is None
    assert shared._failed and shared._provider is None
    assert sum("switched off" in r.getMessage() for r in caplog.records) == 1
