"""Transport cost of the message layer against bare Zenoh, for a 640x480 RGB-D frame and a pose.

examples:
  python -m bench.transport                      # table, both sessions in this process
  python -m bench.transport --processes 1 2      # and with the receiver in a child process
  python -m bench.transport --json               # JSON list of flat rows
  python -m bench.transport --n 500 --duration 3 --messages pose
  python -m bench.transport --stages             # and the layer's latency split by stage

Two Zenoh sessions, peers on loopback (one listens on 127.0.0.1, the other connects; multicast
off), in this process or (``--processes 2``) with the receiver in a child process. For each
message the same bytes travel six ways, three per QoS, each compared with its bare equivalent:

  stream QoS (best effort, drop)             command QoS (reliable, block, express)
  zenoh/stream/callback  floor               zenoh/command/callback  floor
  zenoh/stream/ring      vs callback         zenoh/command/fifo      vs callback
  layer/latest           vs zenoh ring       layer/ordered           vs zenoh fifo

- ``callback``: a bare publisher puts the pre-encoded bytes; the subscriber's callback takes them
  out of Zenoh (``payload.to_bytes()``). Work happens in Zenoh's callback thread.
- ``ring`` / ``fifo``: the same, received through Zenoh's own ``RingChannel(1)`` /
  ``FifoChannel(1024)`` drained by a thread of ours (``recv()`` then ``to_bytes()``): what a
  hand-written Zenoh program pays to keep its work out of the callback, as the layer does.
- ``layer/latest``: ``Output.put(msg)`` (encode + put) -> ``Service.latest`` -> the consumer
  thread's ``get()`` (take the newest, copy it out, decode). What a frame consumer sees.
- ``layer/ordered``: ``Output.put(msg)`` -> ``Service.ordered`` FIFO -> worker decodes -> handler.
  What a command consumer sees.

``ratio_p50``/``ratio_p99`` divide a path's latency by that of the path in ``vs`` (the bare
pattern that does the same job): for the layer rows, that is the overhead of the message layer
(encoding, decoding, its thread hand-off) over bare Zenoh moving the same bytes the same way.
``vs_callback_p50`` compares with the callback floor. The target is ratio_p50 <= 1.2.

Both processes run with glibc's allocator tuned as every service runs (``common/malloc.py``:
freed frame buffers are reused instead of page-faulted in afresh, which costs bare and layer paths
alike ~700 faults per frame); ``--malloc default`` measures without it.

Latency is publish-to-arrival, one message in flight (send, wait for it, repeat), so no queueing
hides in it; the layer's includes encoding and decoding, the bare paths' do not (they send
pre-encoded bytes), which is exactly the overhead the layer adds. Throughput is a producer
putting as fast as it can for ``--duration`` seconds (the layer encodes each message);
``recv_per_s`` counts what the consumer got (a latest-value input, like a ring of one, takes
only the newest, by design). The paths take turns ``--rounds`` times so that a slow spell of a
shared machine falls on all of them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import threading
import time
from typing import Callable

if __package__ in (None, ""):  # run as a file: make the repository root importable, not bench/
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path = [p for p in sys.path if os.path.abspath(p) != here]
    sys.path.insert(0, os.path.dirname(here))

import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from common.bus import ZenohBus, _qos  # noqa: E402
from common.keys import Keys  # noqa: E402
from common.messages import Frame, Intrinsics, Message, Pose  # noqa: E402
from common.runtime import Service  # noqa: E402
from common.session import free_port, loopback, open_session  # noqa: E402

KEYS = Keys("bench")
MALLOC = ["tuned"]  # this run's allocator setting, passed on to the receiver process


def set_malloc(mode: str) -> str:
    """Tune the allocator as services do (``tuned``) or leave glibc's default; returns what holds."""
    MALLOC[0] = mode
    if mode == "tuned":
        try:
            from common.malloc import tune_for_large_payloads
        except ImportError:  # a layer from before the tuning existed: measured as it was
            return "default"
        return "tuned" if tune_for_large_payloads() else "default"
    return "default"


def make_frame(seq: int = 0) -> Frame:
    rng = np.random.default_rng(0)
    h, w = 480, 640
    return Frame(seq=seq, stamp_ns=time.time_ns(), intrinsics=Intrinsics(430.0, 430.0, w / 2, h / 2, w, h),
                 depth_scale=10000.0, depth=rng.integers(0, 5000, (h, w), dtype=np.uint16),
                 rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8))


def make_pose(seq: int = 0) -> Pose:
    T = np.eye(4)
    T[:3, 3] = [0.01, 0.02, 0.3]
    return Pose(seq=seq, stamp_ns=time.time_ns(), T_world_camera=T, inliers=500, residual=0.001, latency_ms=12.0)


class Receiver:
    """Counts arrivals, records the time of each, and wakes the sender."""

    def __init__(self, on_hit=None) -> None:
        self.ev = threading.Event()
        self.t_ns = 0
        self.times: list[int] = []
        self.count = 0
        self.nbytes = 0
        self.on_hit = on_hit

    def hit(self, nbytes: int) -> None:
        self.t_ns = time.perf_counter_ns()
        self.times.append(self.t_ns)
        self.count += 1
        self.nbytes += nbytes
        self.ev.set()
        if self.on_hit is not None:
            self.on_hit()


def wait_matched(matching, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not matching():
        if time.monotonic() > deadline:
            raise RuntimeError("publisher and subscriber did not match on loopback")
        time.sleep(0.01)


def topic_of(name: str) -> str:
    return "camera/rgbd" if name == "frame" else "slam/pose"


def data_key(name: str, kind: str, path: str) -> str:
    return f"{KEYS.prefix}/{path}/{kind}/{topic_of(name)}"


def make_receiver(session: zenoh.Session, name: str, kind: str, path: str, recv: Receiver) -> Callable[[], None]:
    """Declare the receiving side of one path; returns its closer.

    ``callback``: the sample is taken out in the zenoh callback (the floor). ``ring``/``fifo``:
    zenoh's own RingChannel(1)/FifoChannel, drained by a thread of ours: what a hand-written zenoh
    program pays to keep work out of the callback, as the layer does. ``layer``: the runtime's
    LatestInput (stream) or ordered input (command), with decoding."""
    key = data_key(name, kind, path)
    if path == "callback":
        sub = session.declare_subscriber(key, lambda sample: recv.hit(len(sample.payload.to_bytes())))
        return sub.undeclare
    if path in ("ring", "fifo"):
        sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(1) if path == "ring" else zenoh.handlers.FifoChannel(1024))
        handler = sub.handler  # recv() on the handler, so undeclaring the subscriber can close it

        def drain() -> None:
            try:
                while True:
                    recv.hit(len(handler.recv().payload.to_bytes()))
            except zenoh.ZError:  # the channel is closed: the subscriber was undeclared
                pass

        drainer = threading.Thread(target=drain, daemon=True)
        drainer.start()

        def close() -> None:
            sub.undeclare()
            drainer.join(2.0)
        return close
    cls = Frame if name == "frame" else Pose
    nbytes = len(make_msg(name).encode())
    svc = Service("bench-sub", ZenohBus(session), KEYS, info_period_s=3600)
    if kind == "stream":
        inp = svc.latest(topic_of(name), cls, key=key)

        def consume() -> None:
            while not svc.stopping:
                if inp.get(timeout=0.1) is not None:
                    recv.hit(nbytes)

        svc.spawn(consume, name="consume")
    else:
        svc.ordered(topic_of(name), cls, lambda m: recv.hit(nbytes), key=key)
    svc.start()
    return svc.close


def make_sender(session: zenoh.Session, name: str, kind: str, path: str):
    """(send(i), matching(), close()) of the sending side of one path."""
    key = data_key(name, kind, path)
    if path != "layer":
        payload = make_msg(name).encode()
        pub = session.declare_publisher(key, **_qos(kind))
        return (lambda i: pub.put(payload)), (lambda: pub.matching_status.matching), pub.undeclare
    msg = make_msg(name)
    msgs = [dataclasses.replace(msg, seq=i) for i in range(8)]  # built ahead: not part of the cost
    svc = Service("bench-pub", ZenohBus(session), KEYS, info_period_s=3600)
    out = svc.output(topic_of(name), key=key, qos=kind)
    svc.start()
    return (lambda i: out.put(msgs[i % 8])), out.matching, svc.close


def make_msg(name: str) -> Message:
    return make_frame() if name == "frame" else make_pose()


def measure(send, wait_arrival, n: int, warmup: int, duration: float) -> dict:
    """Latency phase (one message in flight: send, wait for it, repeat), then a throughput phase
    (send as fast as possible for ``duration``). Returns send times; the caller pairs them with
    the receiver's arrival times."""
    sends, lost = [], 0
    for i in range(warmup + n):
        t0 = time.perf_counter_ns()
        send(i)
        if not wait_arrival():
            lost += 1
        sends.append(t0)
        time.sleep(0.001)  # let the receiving side go back to waiting, as between real messages
    time.sleep(0.1)
    sent = 0
    t_start = time.perf_counter()
    t_end = t_start + duration
    while time.perf_counter() < t_end:
        send(sent)
        sent += 1
    elapsed = time.perf_counter() - t_start
    time.sleep(0.2)  # stragglers
    return {"sends": sends, "lost": lost, "sent": sent, "elapsed_s": elapsed, "warmup": warmup}


def pair(m: dict, times: list[int], count: int, nbytes: int, n_latency: int) -> dict:
    """Latencies of the latency phase (arrival minus send), throughput of the other."""
    lat = [(t - s) / 1e3 for s, t in zip(m["sends"], times[:n_latency])][m["warmup"]:] if m["lost"] == 0 else []
    per = nbytes / max(count, 1)
    recv = count - min(count, n_latency)
    return {"lat_us": lat, "lost": m["lost"], "sent": m["sent"], "recv": recv, "recv_bytes": recv * per,
            "elapsed_s": m["elapsed_s"]}


def one_path_in_process(sa: zenoh.Session, sb: zenoh.Session, name: str, kind: str, path: str,
                        n: int, warmup: int, duration: float) -> dict:
    recv = Receiver()
    close_rx = make_receiver(sb, name, kind, path, recv)
    send, matching, close_tx = make_sender(sa, name, kind, path)
    try:
        wait_matched(matching)

        def arrival() -> bool:
            ok = recv.ev.wait(2.0)
            recv.ev.clear()
            return ok

        m = measure(send, arrival, n, warmup, duration)
        return pair(m, recv.times, recv.count, recv.nbytes, n + warmup)
    finally:
        close_tx()
        close_rx()


def one_path_two_processes(sa: zenoh.Session, endpoint: str, name: str, kind: str, path: str,
                           n: int, warmup: int, duration: float) -> dict:
    """The receiver runs in a child process; it acks each arrival on a bare key so the sender
    keeps one message in flight, and reports its arrival times (CLOCK_MONOTONIC, shared by
    every process of the machine) when told to stop."""
    import subprocess

    ack = threading.Event()
    ack_sub = sa.declare_subscriber(f"{KEYS.prefix}/ack", lambda s: ack.set())
    stop_pub = sa.declare_publisher(f"{KEYS.prefix}/stop", **_qos("command"))
    child = subprocess.Popen([sys.executable, "-m", "bench.transport", "--role", "recv", "--connect", endpoint,
                              "--messages", name, "--kind", kind, "--path", path, "--acks", str(n + warmup),
                              "--malloc", MALLOC[0]],
                             stdout=subprocess.PIPE, text=True)
    send, matching, close_tx = make_sender(sa, name, kind, path)
    try:
        assert child.stdout is not None
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("receiver process did not start")
        wait_matched(matching)
        wait_matched(lambda: stop_pub.matching_status.matching)

        def arrival() -> bool:
            ok = ack.wait(2.0)
            ack.clear()
            return ok

        m = measure(send, arrival, n, warmup, duration)
        stop_pub.put(b"stop")
        report = json.loads(child.stdout.readline())
        child.wait(10)
        return pair(m, report["times"], report["count"], report["bytes"], n + warmup)
    finally:
        close_tx()
        ack_sub.undeclare()
        stop_pub.undeclare()
        if child.poll() is None:
            child.kill()
            child.wait()


def receiver_main(endpoint: str, name: str, kind: str, path: str, acks: int) -> int:
    """The child of ``--processes 2``: receive, ack, report arrival times on stop."""
    from common.session import BusSettings

    done = threading.Event()
    with open_session(BusSettings(mode="peer", connect=[endpoint], multicast=False)) as s:
        ack_pub = s.declare_publisher(f"{KEYS.prefix}/ack", **_qos("command"))

        def on_hit() -> None:  # ack the latency phase only; the flood after it is just counted
            if recv.count <= acks and not done.is_set():
                ack_pub.put(b"a")

        recv = Receiver(on_hit=on_hit)
        stop_sub = s.declare_subscriber(f"{KEYS.prefix}/stop", lambda sample: done.set())
        close = make_receiver(s, name, kind, path, recv)
        wait_matched(lambda: ack_pub.matching_status.matching)
        print("ready", flush=True)
        done.wait(600)
        close()
        print(json.dumps({"times": recv.times, "count": recv.count, "bytes": recv.nbytes}), flush=True)
    return 0


def summarise(parts: list[dict]) -> dict:
    """Pool the rounds of one path: latency percentiles over all samples, throughput over all time."""
    lat = np.array([x for p in parts for x in p["lat_us"]] or [np.nan])
    t = sum(p["elapsed_s"] for p in parts)
    return {"p50_us": round(float(np.percentile(lat, 50)), 1), "p99_us": round(float(np.percentile(lat, 99)), 1),
            "mean_us": round(float(lat.mean()), 1), "samples": int(np.isfinite(lat).sum()), "lost": sum(p["lost"] for p in parts),
            "sent_per_s": round(sum(p["sent"] for p in parts) / t, 1),
            "recv_per_s": round(sum(p["recv"] for p in parts) / t, 1),
            "recv_MB_per_s": round(sum(p["recv_bytes"] for p in parts) / t / 1e6, 1)}


def run(messages: list[str], n: int, warmup: int, duration: float, rounds: int, processes: int) -> list[dict]:
    """Paths of one message take turns, ``rounds`` times, so that a slow spell of a shared machine
    falls on all of them rather than on one."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    rows = []
    with open_session(loopback(port, listen=True)) as sa, open_session(loopback(port)) as sb:
        for name in messages:
            payload_b = len(make_msg(name).encode())
            nn = max((n if name == "pose" else n // 3) // rounds, 10)
            base = {"message": name, "processes": processes, "payload_B": payload_b}
            for kind, channel in (("stream", "ring"), ("command", "fifo")):
                paths = ("callback", channel, "layer")
                parts: dict[str, list[dict]] = {p: [] for p in paths}
                for _ in range(rounds):
                    for p in paths:
                        if processes == 1:
                            r = one_path_in_process(sa, sb, name, kind, p, nn, warmup, duration / rounds)
                        else:
                            r = one_path_two_processes(sa, endpoint, name, kind, p, nn, warmup, duration / rounds)
                        parts[p].append(r)
                res = {p: summarise(parts[p]) for p in paths}
                labels = {"callback": f"zenoh/{kind}/callback", channel: f"zenoh/{kind}/{channel}",
                          "layer": "layer/latest" if kind == "stream" else "layer/ordered"}
                for p in paths:
                    ref = {"callback": None, channel: "callback", "layer": channel}[p]
                    r = res[p]
                    rows.append({**base, "path": labels[p], "vs": labels[ref] if ref else "", **r,
                                 "ratio_p50": _ratio(r["p50_us"], res[ref]["p50_us"]) if ref else None,
                                 "ratio_p99": _ratio(r["p99_us"], res[ref]["p99_us"]) if ref else None,
                                 "vs_callback_p50": _ratio(r["p50_us"], res["callback"]["p50_us"])})
    return rows


def _ratio(a: float, b: float) -> float | None:
    return round(a / b, 2) if b and np.isfinite(a) and np.isfinite(b) else None


def _median_s(fn, reps: int) -> float:
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def codec_costs(messages: list[str], reps: int = 50) -> list[dict]:
    """Encode and decode time alone, without transport, to tell where the layer's time goes."""
    rows = []
    for name in messages:
        msg = make_frame() if name == "frame" else make_pose()
        cls = type(msg)
        payload = msg.encode()
        enc = _median_s(msg.encode, reps)
        dec = _median_s(lambda: cls.decode(payload), reps)
        rows.append({"message": name, "payload_B": len(payload), "path": "codec only",
                     "encode_us": round(enc * 1e6, 1), "decode_us": round(dec * 1e6, 1)})
    return rows


def stage_rows(messages: list[str], n: int, warmup: int, rounds: int) -> list[dict]:
    """``bench/_transport_stages.py``'s split of the layer's latest-value path, per message."""
    from bench._transport_stages import stages

    port = free_port()
    with open_session(loopback(port, listen=True)) as sa, open_session(loopback(port)) as sb:
        return [stages(sa, sb, KEYS.prefix, name, make_msg(name), n if name == "pose" else n // 3, warmup, rounds)
                for name in messages]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.transport", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--messages", nargs="+", choices=["frame", "pose"], default=["frame", "pose"])
    ap.add_argument("--n", type=int, default=300, help="latency samples per path for the pose (frame: n/3)")
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--duration", type=float, default=1.5, help="throughput phase per path, all rounds together (s)")
    ap.add_argument("--rounds", type=int, default=3, help="the paths take turns this many times")
    ap.add_argument("--processes", type=int, choices=[1, 2], nargs="+", default=[1],
                    help="1: both sessions in this process; 2: the receiver in a child process (both: 1 2)")
    ap.add_argument("--malloc", choices=["tuned", "default"], default="tuned",
                    help="glibc allocator: tuned as services run it (default), or glibc's default")
    ap.add_argument("--stages", action="store_true",
                    help="also split the layer's latency into encode, transit, hand-off and decode")
    ap.add_argument("--json", action="store_true", help="print a JSON list of flat rows")
    ap.add_argument("--role", choices=["recv"], help=argparse.SUPPRESS)  # the child of --processes 2
    ap.add_argument("--connect", help=argparse.SUPPRESS)
    ap.add_argument("--kind", help=argparse.SUPPRESS)
    ap.add_argument("--path", help=argparse.SUPPRESS)
    ap.add_argument("--acks", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    malloc = set_malloc(args.malloc)
    if args.role == "recv":
        return receiver_main(args.connect, args.messages[0], args.kind, args.path, args.acks)
    rows = [r for p in args.processes for r in run(args.messages, args.n, args.warmup, args.duration, args.rounds, p)]
    rows += codec_costs(args.messages)
    if args.stages:
        rows += stage_rows(args.messages, args.n, args.warmup, args.rounds)
    rows = [{**r, "malloc": malloc} for r in rows]
    if args.json:
        print(json.dumps(rows))
        return 0
    from cli.format import table

    cols = ["message", "processes", "malloc", "path", "vs", "payload_B", "p50_us", "p99_us", "ratio_p50", "ratio_p99",
            "vs_callback_p50", "samples", "sent_per_s", "recv_per_s", "recv_MB_per_s", "lost"]
    print(table([r for r in rows if "p50_us" in r], cols))
    print()
    codec_rows = [r for r in rows if r["path"] == "codec only"]
    print(table(codec_rows, ["message", "path", "payload_B", "encode_us", "decode_us"]))
    if args.stages:
        from bench._transport_stages import COLUMNS

        print()
        print(table([r for r in rows if "total_us" in r], COLUMNS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
