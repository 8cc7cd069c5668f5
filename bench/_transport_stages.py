"""Where the message layer's time goes: one message's latency split at each hand-over.

``python -m bench.transport --stages`` runs this beside the path table. One message in flight
(as in the latency phase there), the latest-value path of the layer taken apart into the very
calls ``Output.put`` and ``LatestInput.get`` make, each stamped with ``perf_counter_ns`` (one
clock: both sessions are in this process; the stamp in the callback wraps ``Slot.offer`` in one
Python call more):

  encode     ``msg.encode()``                                (sender thread)
  transit    the layer's ``Publisher.put(payload)`` called -> the subscriber's callback offers
             the sample to the ``Slot`` (the put's copy: of a large payload into a shared-memory
             buffer, of a small one into Zenoh's own; Zenoh's network; its callback thread)
  hand-off   offered -> ``Slot.take`` returns in the consumer thread, with the payload copied
             out of Zenoh (the thread wake-up, and ``ZBytes`` -> ``bytes``)
  decode     ``cls.decode(payload)``: unpack and validate  (consumer thread)

``put_us`` is the part of ``transit`` the sender spends in its put call (Zenoh may deliver
before the call returns, so it is not a stage of its own).

``bare ring`` is bare Zenoh's ``RingChannel(1)`` drained by a thread (the path ``layer/latest``
is compared with), measured in turns with the staged path; ``bare ring shm`` is the same bare
program handing a large payload over as the layer does (a shared-memory buffer it fills;
equal to ``bare ring`` below ``SHM_MIN_BYTES``), for the layer's cost over that. The CPU columns
are the codec's thread CPU time in a tight loop, which a loaded machine inflates much less than
wall time: the gap between them and the ``encode``/``decode`` stages is what the thread switches
around those stages cost (cold caches; on a loaded machine, waiting for a core).
"""

from __future__ import annotations

import threading
import time
from typing import Callable

import numpy as np
import zenoh

from common.bus import SHM_MIN_BYTES, SharedPayloads, ZenohBus, _qos
from common.messages import Message

STAGES = ("encode", "transit", "hand-off", "decode")


#: how long one message may take before it counts as lost (best effort may drop one on a loaded
#: machine), and the share of lost messages beyond which the figures mean nothing
LOST_AFTER_S = 2.0
MAX_LOST_SHARE = 0.1


class _Losses:
    """Counts messages that never arrived; past ``MAX_LOST_SHARE`` of ``n`` the run is refused."""

    def __init__(self, what: str, n: int) -> None:
        self.what, self.limit, self.count = what, max(1, int(n * MAX_LOST_SHARE)), 0

    def arrived(self, done: threading.Event) -> bool:
        """Wait for the message in flight; False (counted) when it is lost. A late one that comes
        after the wait is let pass before the next message goes, so it cannot stand for that one."""
        if done.wait(LOST_AFTER_S):
            done.clear()
            return True
        self.count += 1
        if self.count > self.limit:
            raise RuntimeError(f"{self.count} {self.what} messages were lost on loopback")
        time.sleep(0.05)
        done.clear()
        return False


def _wait_matched(matching: Callable[[], bool], timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not matching():
        if time.monotonic() > deadline:
            raise RuntimeError("publisher and subscriber did not match on loopback")
        time.sleep(0.01)


def _staged(sa: zenoh.Session, sb: zenoh.Session, key: str, msg: Message, n: int, warmup: int,
            lost: "_Losses") -> list[list[int]]:
    """Per message, the stage durations (ns) of the layer's latest-value path, then the put call's."""
    cls = type(msg)
    slot = ZenohBus(sb).latest(key)
    offer = slot.offer
    t_offer = [0]

    def stamped_offer(item: object) -> None:
        t_offer[0] = time.perf_counter_ns()
        offer(item)
    slot.offer = stamped_offer  # type: ignore[method-assign]  # the subscriber calls it by attribute
    done = threading.Event()
    stop = threading.Event()
    t_rx = [0, 0]

    def consume() -> None:
        while not stop.is_set():
            payload = slot.take(0.1, stop)
            if payload is None:
                continue
            t_rx[0] = time.perf_counter_ns()
            cls.decode(payload)
            t_rx[1] = time.perf_counter_ns()
            done.set()

    worker = threading.Thread(target=consume, daemon=True, name="stages-consumer")
    worker.start()
    pub = ZenohBus(sa).publisher(key, "stream")  # the layer's publisher, as ``Output`` declares it
    rows = []
    try:
        _wait_matched(pub.matching)
        for i in range(warmup + n):
            t0 = time.perf_counter_ns()
            data = msg.encode()
            t1 = time.perf_counter_ns()
            pub.put(data)
            t2 = time.perf_counter_ns()
            if lost.arrived(done) and i >= warmup:
                rows.append([t1 - t0, t_offer[0] - t1, t_rx[0] - t_offer[0], t_rx[1] - t_rx[0], t2 - t1])
            time.sleep(0.001)  # as the path table's latency phase: the consumer goes back to waiting
    finally:
        stop.set()
        slot.wake()
        worker.join(2.0)
        pub._pub.undeclare()  # type: ignore[attr-defined]
        slot.undeclare()
    return rows


def _bare_ring(sa: zenoh.Session, sb: zenoh.Session, key: str, payload: bytes, n: int, warmup: int,
               lost: "_Losses", shared: SharedPayloads | None = None) -> list[int]:
    """Latencies (ns) of bare Zenoh moving the same encoded bytes through a RingChannel(1);
    with ``shared``, a large payload is put from a shared-memory buffer filled per message."""
    sub = sb.declare_subscriber(key, zenoh.handlers.RingChannel(1))
    handler = sub.handler
    done = threading.Event()
    t_rx = [0]

    def drain() -> None:
        try:
            while True:
                handler.recv().payload.to_bytes()
                t_rx[0] = time.perf_counter_ns()
                done.set()
        except zenoh.ZError:  # undeclared
            pass

    worker = threading.Thread(target=drain, daemon=True, name="stages-ring")
    worker.start()
    pub = sa.declare_publisher(key, **_qos("stream"))
    out = []
    shm = shared is not None and len(payload) >= SHM_MIN_BYTES
    try:
        _wait_matched(lambda: pub.matching_status.matching)
        for i in range(warmup + n):
            t0 = time.perf_counter_ns()
            zb = shared.zbytes(payload) if shm else None  # type: ignore[union-attr]
            pub.put(payload if zb is None else zb)
            if lost.arrived(done) and i >= warmup:
                out.append(t_rx[0] - t0)
            time.sleep(0.001)
    finally:
        pub.undeclare()
        sub.undeclare()
        worker.join(2.0)
    return out


def _cpu_us(fn: Callable[[], object], reps: int) -> float:
    """Median thread CPU time of ``fn`` over 7 batches of ``reps`` calls, in us."""
    fn()
    batches = []
    for _ in range(7):
        t = time.thread_time_ns()
        for _ in range(reps):
            fn()
        batches.append((time.thread_time_ns() - t) / reps / 1e3)
    return float(np.median(batches))


def stages(sa: zenoh.Session, sb: zenoh.Session, prefix: str, name: str, msg: Message, n: int, warmup: int,
           rounds: int) -> dict:
    """One flat row: median of each stage, the staged total and the bare ring, in us."""
    staged: list[list[int]] = []
    bare: list[int] = []
    bare_shm: list[int] = []
    payload = msg.encode()
    per = max(n // rounds, 10)
    shared = SharedPayloads()
    total = rounds * (warmup + per)
    lost = {path: _Losses(f"{name} {path}", total) for path in ("layer", "bare", "bare_shm")}
    for r in range(rounds):  # in turns, so that a slow spell of a shared machine falls on all
        staged += _staged(sa, sb, f"{prefix}/stages/{name}/layer/{r}", msg, per, warmup, lost["layer"])
        bare += _bare_ring(sa, sb, f"{prefix}/stages/{name}/bare/{r}", payload, per, warmup, lost["bare"])
        bare_shm += _bare_ring(sa, sb, f"{prefix}/stages/{name}/bare_shm/{r}", payload, per, warmup, lost["bare_shm"],
                               shared)
    arr = np.array(staged, dtype=np.float64) / 1e3
    row: dict = {"message": name, "path": "layer/latest, staged", "payload_B": len(payload), "samples": len(staged)}
    for i, s in enumerate(STAGES):
        row[f"{s}_us"] = round(float(np.median(arr[:, i])), 1)
    row["put_us"] = round(float(np.median(arr[:, len(STAGES)])), 1)
    row["total_us"] = round(float(np.median(arr[:, :len(STAGES)].sum(axis=1))), 1)
    row["bare_ring_us"] = round(float(np.median(bare)) / 1e3, 1)
    row["bare_ring_shm_us"] = round(float(np.median(bare_shm)) / 1e3, 1)
    row["ratio"] = round(row["total_us"] / row["bare_ring_us"], 2) if row["bare_ring_us"] else None
    row["ratio_shm"] = round(row["total_us"] / row["bare_ring_shm_us"], 2) if row["bare_ring_shm_us"] else None
    row["lost"] = sum(x.count for x in lost.values())  # best-effort messages that never arrived (skipped)
    reps = 2000 if len(payload) < 4096 else 200
    row["encode_cpu_us"] = round(_cpu_us(msg.encode, reps), 1)
    row["decode_cpu_us"] = round(_cpu_us(lambda: type(msg).decode(payload), reps), 1)
    return row


COLUMNS = ["message", "payload_B", "samples", *[f"{s}_us" for s in STAGES], "put_us", "total_us",
           "bare_ring_us", "ratio", "bare_ring_shm_us", "ratio_shm", "encode_cpu_us", "decode_cpu_us", "lost"]
