"""Bus commands for people: router, list, status, echo, hz, pub, record, replay.

Every command takes the same connection flags (``--connect tcp/HOST:7447`` and friends), so it
works the same on the rig and on a laptop that joins the rig's router as a client. A command
gives up on an endpoint that does not answer within ``--timeout`` seconds (exit 1, saying so);
SIGINT/SIGTERM end it cleanly at any point, also while it still waits for the router.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
import uuid
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from common.bus import ZenohBus
from common.errors import DecodeError, StembotError
from common.keys import TOPICS, Keys, topic_of
from common.messages import EStop, Goal, ServiceInfo, decode_any, now_ns
from common.session import BusSettings, add_bus_arguments, bus_settings, open_session
from cli.format import human_bytes, render, table
from app.live_feed import feed_mission_state, undeclare
from app.mission_state import MissionStateTracker


def _stop_event() -> threading.Event:
    """An event set by SIGINT/SIGTERM, so long commands exit cleanly and close their session."""
    ev = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, lambda *_: ev.set())
    return ev


def resolve_key(keys: Keys, key: str) -> str:
    """A topic name (``slam/pose``) becomes the robot's full key; a full key expression stays."""
    if key.startswith("stembot/") or key.startswith("**"):
        return key
    return f"{keys.prefix}/{key}"


def _settings(args: argparse.Namespace) -> BusSettings:
    return bus_settings(args)


def _open(s: BusSettings, stop: threading.Event):
    """The command's session; the stop event (set by SIGINT/SIGTERM) also ends the wait for it.
    A wait of more than a second is announced, so nobody stares at a silent terminal."""
    wait = f" (up to {s.connect_timeout_s:g} s)" if s.connect_timeout_s is not None else ""
    notice = threading.Timer(1.0, lambda: print(f"waiting for {', '.join(s.connect) or 'the bus'}{wait}; Ctrl-C to stop",
                                                file=sys.stderr, flush=True))
    notice.daemon = True
    notice.start()
    try:
        return open_session(s, stop)
    finally:
        notice.cancel()


# --------------------------------------------------------------------------------------------
def cmd_router(args: argparse.Namespace) -> int:
    s = _settings(args)
    s.mode = "router"
    if not s.listen and not s.config_file:
        s.listen = [f"tcp/127.0.0.1:{args.port}"]   # no config, no authentication: this host only
    if s.tls_certificate:  # --tls-cert/--tls-key: TLS only, the tcp/ listeners become tls/ ones
        s.listen = s.listen_over_tls()
    stop = _stop_event()
    with _open(s, stop) as session:
        # the e-stop latch (cli/estop.py): the newest cmd/estop of each robot, answered to the
        # bridge's queries, so an e-stop sent while the bridge was away holds when it is back
        from cli.estop import EStopLatch

        latch = EStopLatch()

        def answer(query) -> None:
            for key, payload in latch.answer(str(query.key_expr)):
                query.reply(key, payload)

        handles = [ZenohBus(session).subscribe("stembot/*/cmd/estop", latch.offer),  # noqa: F841 (held)
                   session.declare_queryable("stembot/*/cmd/estop", answer)]
        print(f"router up: {s.describe()} (Ctrl-C to stop)", flush=True)
        print(f"router id {session.info.zid()}", flush=True)
        t_start = time.monotonic()
        while not stop.wait(0.2):
            if args.duration and time.monotonic() - t_start > args.duration:
                break
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    s = _settings(args)
    keys = s.keys
    seen: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    lock = threading.Lock()

    def on_sample(key: str, payload: bytes) -> None:
        with lock:
            seen[key][0] += 1
            seen[key][1] += len(payload)

    stop = _stop_event()
    with _open(s, stop) as session:
        bus = ZenohBus(session)
        sub = bus.subscribe("stembot/**", on_sample)
        stop.wait(args.duration)
        alive = bus.alive("stembot/*/alive/*", timeout=1.0)
        sub.undeclare()
    with lock:
        rows = [{"key": k, "messages": n, "rate_hz": f"{n / args.duration:.1f}", "bytes": human_bytes(b),
                 "schema": TOPICS[t].schema if (t := topic_of(k)) in TOPICS else ""} for k, (n, b) in sorted(seen.items())]
    if args.json:
        print(json.dumps({"keys": rows, "alive": alive}))
        return 0
    print(table(rows, ["key", "schema", "messages", "rate_hz", "bytes"]))
    print("\nalive: " + (", ".join(a.split("/alive/")[-1] + f" ({a.split('/')[1]})" for a in alive) or "none"))
    return 0


def gather_status(bus: ZenohBus, keys: Keys, wait_s: float, settle_s: float = 0.5,
                  stop: threading.Event | None = None) -> list[dict[str, Any]]:
    """Alive services and their latest ServiceInfo (published every ~2 s).

    Liveliness is watched for the whole wait (a service that comes up meanwhile is shown alive,
    one that goes is shown gone); the wait ends early once every alive service has sent its info
    and nothing has changed for ``settle_s``."""
    infos: dict[str, ServiceInfo] = {}
    alive: set[str] = set()
    lock = threading.Lock()
    changed = [time.monotonic()]

    def on_info(key: str, payload: bytes) -> None:
        try:
            info = ServiceInfo.decode(payload)
        except DecodeError:
            return
        with lock:
            if info.name not in infos:
                changed[0] = time.monotonic()
            infos[info.name] = info

    def on_alive(key: str, up: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        with lock:
            if (name in alive) != up:
                changed[0] = time.monotonic()
            (alive.add if up else alive.discard)(name)

    subs = [bus.subscribe(keys.info_all, on_info), bus.watch_alive(keys.alive_all, on_alive)]
    deadline = time.monotonic() + wait_s
    stop = stop or threading.Event()
    while not stop.wait(0.05) and time.monotonic() < deadline:
        with lock:
            if alive and alive <= set(infos) and time.monotonic() - changed[0] >= settle_s:
                break
    for sub in subs:
        sub.undeclare()  # type: ignore[attr-defined]
    with lock:
        up, got = set(alive), dict(infos)
    rows = []
    for name in sorted(up | set(got)):
        info = got.get(name)
        row: dict[str, Any] = {"service": name, "alive": name in up}
        if info:
            outs = info.stats.get("outputs", {})
            ins = info.stats.get("inputs", {})
            row.update(pid=info.pid, host=info.host, uptime_s=round((now_ns() - info.started_ns) / 1e9, 1),
                       errors=info.stats.get("errors", 0),
                       inputs={keys.relative(k): v for k, v in ins.items()},
                       outputs={keys.relative(k): v for k, v in outs.items()},
                       settings=info.settings)
            for k, v in info.stats.items():
                if k not in ("inputs", "outputs", "errors"):
                    row[k] = v
        rows.append(row)
    return rows


def cmd_status(args: argparse.Namespace) -> int:
    s = _settings(args)
    stop = _stop_event()
    mission = MissionStateTracker()
    with _open(s, stop) as session:
        bus = ZenohBus(session)
        handles = feed_mission_state(bus, s.keys, mission)  # heard during the wait, like the infos
        rows = gather_status(bus, s.keys, args.wait, stop=stop)
        undeclare(handles)
    if args.json:
        print(json.dumps(rows, default=str))
        return 0
    if not rows:
        print(f"no services alive for robot {s.keys.robot!r} ({s.describe()})")
        return 1
    flat = []
    for r in rows:
        outs = r.get("outputs", {})
        ins = r.get("inputs", {})
        flat.append({
            "service": r["service"], "alive": "yes" if r["alive"] else "NO", "pid": r.get("pid", ""),
            "host": r.get("host", ""), "up_s": r.get("uptime_s", ""), "errors": r.get("errors", ""),
            "in": ", ".join(f"{k} {v.get('rate_hz', 0)}Hz" for k, v in ins.items()),
            "out": ", ".join(f"{k} {v.get('rate_hz', 0)}Hz" for k, v in outs.items() if k != "info"),
        })
    print(table(flat, ["service", "alive", "pid", "host", "up_s", "errors", "in", "out"]))
    print("\nmission: " + mission.line())
    return 0


def cmd_echo(args: argparse.Namespace) -> int:
    s = _settings(args)
    key = resolve_key(s.keys, args.key)
    stop = _stop_event()
    count = [0]
    pending: list[tuple[str, bytes]] = []
    cond = threading.Condition()

    def on_sample(k: str, payload: bytes) -> None:
        with cond:
            pending.append((k, payload))
            del pending[:-64]  # a terminal cannot keep up with frames: keep the newest
            cond.notify()

    with _open(s, stop) as session:
        sub = ZenohBus(session).subscribe(key, on_sample)
        while not stop.is_set():
            with cond:
                cond.wait(0.2)
                batch, pending[:] = list(pending), []
            for k, payload in batch:
                try:
                    text = render(decode_any(payload), as_json=args.json)
                except DecodeError as exc:
                    text = json.dumps({"key": k, "error": str(exc)}) if args.json else f"(undecodable, {len(payload)} bytes: {exc})"
                print(text if args.json else f"--- {k}\n{text}", flush=True)
                count[0] += 1
                if args.count and count[0] >= args.count:
                    stop.set()
                    break
        sub.undeclare()
    return 0


def cmd_hz(args: argparse.Namespace) -> int:
    s = _settings(args)
    key = resolve_key(s.keys, args.key)
    stop = _stop_event()
    lock = threading.Lock()
    stats: dict[str, dict[str, Any]] = defaultdict(lambda: {"n": 0, "bytes": 0, "last": 0.0, "stamp_age": None})

    def on_sample(k: str, payload: bytes) -> None:
        t = time.time()
        with lock:
            st = stats[k]
            st["n"] += 1
            st["bytes"] += len(payload)
            st["last"] = t

    t_start = time.time()
    rows: list[dict[str, Any]] = []
    with _open(s, stop) as session:
        sub = ZenohBus(session).subscribe(key, on_sample)
        window_start, prev = t_start, {}
        while not stop.wait(args.window):
            now = time.time()
            with lock:
                snap = {k: dict(v) for k, v in stats.items()}
            rows = []
            for k, v in sorted(snap.items()):
                p = prev.get(k, {"n": 0, "bytes": 0})
                dt = now - window_start
                rows.append({"key": k, "rate_hz": round((v["n"] - p["n"]) / dt, 2),
                             "bandwidth": human_bytes((v["bytes"] - p["bytes"]) / dt) + "/s",
                             "age_s": round(now - v["last"], 3) if v["last"] else None, "total": v["n"]})
            prev, window_start = snap, now
            if not args.json:
                print(table(rows) if rows else f"no messages on {key} yet", flush=True)
            if args.duration and now - t_start >= args.duration:
                break
        sub.undeclare()
    if args.json:
        print(json.dumps(rows))
    return 0


def cmd_pub(args: argparse.Namespace) -> int:
    s = _settings(args)
    keys = s.keys
    if args.what == "goal":
        region = None if args.region is None else ",".join(args.region)
        msg = goal_message(args.values, visible=args.visible, region=region, coverage=args.coverage,
                           budget_s=args.budget, goal_id=args.id)
        key, kind = keys.topic("planner/goal"), TOPICS["planner/goal"].qos
    elif args.what == "cancel":
        msg = Goal(id=args.id or "cancel", kind="cancel", point=np.zeros(3), stamp_ns=now_ns())
        key, kind = keys.topic("planner/goal"), TOPICS["planner/goal"].qos
    else:
        return _pub_estop(args, s)
    stop = _stop_event()
    with _open(s, stop) as session:
        pub = ZenohBus(session).publisher(key, kind)
        deadline = time.monotonic() + args.wait
        while not pub.matching() and time.monotonic() < deadline:
            time.sleep(0.05)
        matched = pub.matching()
        for _ in range(args.repeat):
            pub.put(msg.encode())
            time.sleep(0.05)
        time.sleep(0.2)  # let the reliable put leave before the session closes
    print(f"sent {msg.SCHEMA} to {key}" + ("" if matched else " (no subscriber matched: nobody may have received it)"))
    return 0 if matched else 1


def goal_message(values: list[str], visible: bool = False, region: str | None = None, coverage: float = 0.0,
                 budget_s: float = 0.0, goal_id: str | None = None) -> Goal:
    """The ``Goal`` of ``stembot pub goal X Y Z [--visible]`` or ``stembot pub goal inspect
    [--region xmin,ymin,zmin,xmax,ymax,zmax] [--coverage F] [--budget S]``; bad input is one
    ``StembotError`` saying what is wrong."""
    gid = goal_id or f"goal-{uuid.uuid4().hex[:8]}"
    if values[:1] == ["inspect"]:
        if len(values) != 1 or visible:
            raise StembotError("pub goal inspect takes no X Y Z and no --visible (the region is --region BOX)")
        box = None
        if region is not None:
            try:
                box = np.array([float(v) for v in region.replace(" ", ",").split(",") if v], float)
            except ValueError:
                box = np.zeros(0)
            if box.shape != (6,) or not np.isfinite(box).all():
                raise StembotError(f"--region takes six numbers xmin,ymin,zmin,xmax,ymax,zmax (metres), got {region!r}")
        if not (0.0 <= coverage <= 1.0) or not (0.0 <= budget_s <= 1e6):
            raise StembotError(f"pub goal inspect: --coverage must be within 0..1 and --budget within 0..1e6 s "
                               f"(0: the planner's default), got {coverage:g} and {budget_s:g}")
        try:
            return Goal(id=gid, kind="inspect", point=np.zeros(3), region=box, coverage=float(coverage),
                        budget_s=float(budget_s), stamp_ns=now_ns())
        except (ValueError, DecodeError) as exc:
            raise StembotError(f"pub goal inspect: {exc}") from None
    if region is not None or coverage or budget_s:
        raise StembotError("--region, --coverage and --budget belong to pub goal inspect")
    try:
        point = np.array([float(v) for v in values], float)
    except ValueError:
        point = np.zeros(0)
    if point.shape != (3,) or not np.isfinite(point).all():
        raise StembotError("pub goal takes X Y Z (metres, world frame), or inspect")
    return Goal(id=gid, kind="visibility" if visible else "state", point=point, stamp_ns=now_ns())


def _pub_estop(args: argparse.Namespace, s: BusSettings) -> int:
    """Send an e-stop (or its release) and republish it until the bridge's robot/state shows it;
    exit 0 only then (cli/estop.py says what each other outcome means)."""
    from cli.estop import EStopConfirmation, Outcome, explain

    if not (args.every > 0 and args.wait > 0):
        raise StembotError(f"pub estop: --every and --wait must be > 0 s (got {args.every:g} and {args.wait:g})")
    keys = s.keys
    engaged = not args.release
    msg = EStop(engaged=engaged, reason=args.reason, stamp_ns=now_ns(), source=f"cli:{s.user or 'anonymous'}")
    conf = EStopConfirmation(engaged=engaged)
    stop = _stop_event()
    with _open(s, stop) as session:
        bus = ZenohBus(session)
        pub = bus.publisher(keys.topic("cmd/estop"), "command")
        sub = bus.subscribe(keys.topic("robot/state"), lambda k, p: conf.on_state(p))
        deadline = time.monotonic() + args.wait
        try:
            while not conf.confirmed and time.monotonic() < deadline and not stop.is_set():
                pub.put(msg.encode())   # the same command (same stamp) again: the bridge applies it once
                stop.wait(args.every)
            latched = False
            if not conf.confirmed:
                try:
                    latched = any(EStop.decode(p).stamp_ns == msg.stamp_ns
                                  for _, p in bus.get(keys.topic("cmd/estop"), timeout=1.0))
                except DecodeError:
                    latched = False
        finally:
            sub.undeclare()
            time.sleep(0.2)  # let the last reliable put leave before the session closes
    outcome = conf.final()
    print(explain(outcome, engaged=engaged, user=s.user, latched=latched, wait_s=args.wait),
          file=sys.stdout if outcome is Outcome.CONFIRMED else sys.stderr)
    return 0 if outcome is Outcome.CONFIRMED else 1


def cmd_record(args: argparse.Namespace) -> int:
    from common.recording import McapRecorder, RecordingError

    if args.recover:
        return _recover(args)
    s = _settings(args)
    exprs = [resolve_key(s.keys, k) for k in (args.keys or [])] or [s.keys.everything]
    stop = _stop_event()

    def on(key: str, payload: bytes) -> None:
        try:
            rec.add(key, payload)
        except RecordingError:  # the writer failed: the loop below ends the recording with it
            pass

    with _open(s, stop) as session, McapRecorder(args.file) as rec:
        bus = ZenohBus(session)
        subs = [bus.subscribe(e, on) for e in exprs]
        print(f"recording {', '.join(exprs)} to {args.file} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        t_start = time.monotonic()
        last_print = t_start
        while not stop.wait(0.1):
            if rec.error is not None:  # raised by the recorder's close, below: exit 2 with it
                break
            now = time.monotonic()
            if args.duration and now - t_start >= args.duration:
                break
            if now - last_print >= 2.0 and not args.quiet:
                print(f"  {rec.count} messages, {human_bytes(rec.bytes)}", file=sys.stderr, flush=True)
                last_print = now
        for sub in subs:
            sub.undeclare()
    dropped = f"; {rec.dropped} dropped: the disk was slower than the bus" if rec.dropped else ""
    print(f"recorded {rec.count} messages ({human_bytes(rec.bytes)}) to {args.file}{dropped}", file=sys.stderr)
    return 0


def _recover(args: argparse.Namespace) -> int:
    """``stembot record --recover FILE``: the readable messages of a recording whose recorder was
    killed (or whose disk filled) rewritten into a finished file beside it."""
    from common.recording import recover_mcap

    src = Path(args.file)
    dst = Path(args.output) if args.output else src.with_name(src.stem + ".recovered.mcap")
    n = recover_mcap(src, dst)
    print(f"recovered {n} messages from {src} to {dst}", file=sys.stderr)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from common.recording import read_mcap, replay

    s = _settings(args)
    exprs = [resolve_key(s.keys, k) for k in (args.keys or [])]
    msgs = list(read_mcap(args.file, exprs or None))
    if not msgs:
        raise StembotError(f"{args.file}: no messages" + (f" on {', '.join(exprs)}" if exprs else ""))
    include_cmd = any("cmd/" in e for e in exprs)
    stop = _stop_event()
    span = (msgs[-1].log_time_ns - msgs[0].log_time_ns) / 1e9
    print(f"replaying {len(msgs)} messages over {span / args.rate:.1f} s from {args.file}", file=sys.stderr, flush=True)
    with _open(s, stop) as session:
        n = replay(ZenohBus(session), msgs, rate=args.rate, loop=args.loop, stop=stop, include_commands=include_cmd)
        time.sleep(0.3)
    print(f"replayed {n} messages", file=sys.stderr)
    return 0


def add_arguments(sub: argparse._SubParsersAction) -> None:
    def mk(name: str, help_: str, examples: str, func) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_, epilog="examples:\n" + examples,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        add_bus_arguments(p)
        if name != "router":  # a router, like a service, waits for its peers as long as it takes
            p.add_argument("--timeout", dest="connect_timeout", type=float, default=5.0, metavar="S",
                           help="give up when the --connect endpoints do not answer within S seconds (default 5)")
        p.set_defaults(func=func)
        return p

    p = mk("router", "run an embedded Zenoh router",
           "  stembot router                    # listens on tcp/127.0.0.1:7447 (this host only)\n"
           "  stembot router -l tcp/0.0.0.0:7447   # every interface: only with a config that authenticates\n"
           "  stembot router --zenoh-config deploy/zenoh/router.json5\n", cmd_router)
    p.add_argument("--port", type=int, default=7447, help="port when no --listen is given (default 7447)")
    p.add_argument("--duration", type=float, default=0, help="stop after this many seconds (0 = run until Ctrl-C)")

    p = mk("list", "list keys seen and alive services", "  stembot list -e tcp/rig:7447\n", cmd_list)
    p.add_argument("--duration", type=float, default=2.0, help="listen this long (s)")
    p.add_argument("--json", action="store_true", help="print JSON")

    p = mk("status", "alive services, what they read and publish, their rates",
           "  stembot status\n  stembot status -e tcp/rig:7447 --json\n", cmd_status)
    p.add_argument("--wait", type=float, default=3.0, help="wait this long for service info (s)")
    p.add_argument("--json", action="store_true", help="print JSON")

    p = mk("echo", "print decoded messages of a key",
           "  stembot echo slam/pose\n  stembot echo 'stembot/*/cmd/**' --count 5\n", cmd_echo)
    p.add_argument("key", help="topic name (slam/pose) or full key expression")
    p.add_argument("--count", type=int, default=0, help="exit after this many messages")
    p.add_argument("--json", action="store_true", help="one JSON object per line")

    p = mk("hz", "rate, bandwidth and age of the newest message of a key",
           "  stembot hz camera/rgbd\n  stembot hz 'stembot/**' --duration 5 --json\n", cmd_hz)
    p.add_argument("key", help="topic name or key expression")
    p.add_argument("--window", type=float, default=1.0, help="averaging window (s)")
    p.add_argument("--duration", type=float, default=0, help="exit after this many seconds")
    p.add_argument("--json", action="store_true", help="print the last window as JSON and exit")

    p = mk("pub", "send a goal, a cancel, or an e-stop",
           "  stembot pub goal -0.02 0.01 0.60\n  stembot pub goal 0 0.05 0.9 --visible\n"
           "  stembot pub goal inspect\n  stembot pub goal inspect --region=-0.2,-0.2,0.1,0.2,0.2,0.5 --coverage 0.8\n"
           "  stembot pub estop\n  stembot pub estop --release\n  stembot pub cancel\n", cmd_pub)
    p.add_argument("what", choices=["goal", "estop", "cancel"])
    p.add_argument("values", nargs="*", help="goal: X Y Z in metres, or inspect")
    p.add_argument("--visible", action="store_true", help="goal: a target to observe, not a point to reach")
    p.add_argument("--region", nargs="+", metavar="BOX",
                   help="goal inspect: the box xmin,ymin,zmin,xmax,ymax,zmax to inspect (m; default the whole "
                        "plant); write --region=-0.2,... when it starts with a minus, or six numbers with spaces")
    p.add_argument("--coverage", type=float, default=0.0,
                   help="goal inspect: stop at this share of the surface seen (0..1; default the planner's)")
    p.add_argument("--budget", type=float, default=0.0,
                   help="goal inspect: stop after this many seconds (default the planner's)")
    p.add_argument("--id", help="goal id (default random)")
    p.add_argument("--release", action="store_true", help="estop: release instead of engage")
    p.add_argument("--reason", default="operator", help="estop: reason shown in logs")
    p.add_argument("--wait", type=float, default=3.0,
                   help="goal: wait this long for a subscriber; estop: for the bridge's confirmation (s)")
    p.add_argument("--every", type=float, default=0.2, help="estop: republish this often until confirmed (s)")
    p.add_argument("--repeat", type=int, default=1, help="send this many times")

    p = mk("record", "record keys to an MCAP file",
           "  stembot record run.mcap\n  stembot record poses.mcap slam/pose slam/trajectory --duration 60\n"
           "  stembot record --recover run.mcap   # a killed recording -> run.recovered.mcap\n", cmd_record)
    p.add_argument("file")
    p.add_argument("keys", nargs="*", help="topics or key expressions (default: all keys of the robot)")
    p.add_argument("--duration", type=float, default=0, help="stop after this many seconds")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--recover", action="store_true",
                   help="rewrite FILE, left unfinished by a killed recorder, into a finished recording "
                        "(every complete chunk; nothing is recorded)")
    p.add_argument("-o", "--output", help="--recover: where to write (default FILE.recovered.mcap beside it)")

    p = mk("replay", "republish an MCAP recording with its timing",
           "  stembot replay run.mcap\n  stembot replay run.mcap --rate 2 --loop --keys camera/rgbd\n", cmd_replay)
    p.add_argument("file")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    p.add_argument("--loop", action="store_true")
    p.add_argument("--keys", nargs="*", help="only these topics or key expressions (cmd/* only when named)")
