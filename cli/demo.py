"""``stembot demo``: the main job, a full mission in the simulator (``--bus``: the bus alone).

The mission (``app/mission.py``) runs every service as its own process on the simulated
``dracaena``, climbs to the mission's point goal and writes a report (``app/report.py``).
``--plant`` picks another preset (its paper mission: point or visibility goal); ``--stem-mesh``
and ``--leaf-mesh`` with ``--goal X Y Z`` (a point on the stem) or ``--visible X Y Z`` (a target
to observe) run it on a lab's own scanned plant instead.
It exits 0 when the goal is reached, 1 with the reason when not.

``--inspect`` runs an inspection instead (``app/inspect_mission.py``, docs/inspection.md): pests
on the plant (``--pests D`` groups per dm^2 of leaf, drawn by ``--seed``), the detector in the
stack, and the planner's ``inspect`` goal (``--strategy baseline``: a climb with a full turn round
the stem every 3 cm) until its typed end; the report gains coverage, pests found against the
truth by kind, a gallery and a map picture, the recall in time and the path.

``--bus`` is the loopback demo of the message layer: it starts a router, a talker service that publishes poses along a helix at 10 Hz, and a listener
service that subscribes to them (latest-value input) and reports what it received, then shows
``stembot status`` as a laptop would see it and checks that the listener really received the
talker's poses. It exits non-zero with the reason when any step fails.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

from common.bus import ZenohBus
from common.errors import StembotError
from common.log import setup_logging
from common.messages import Pose, now_ns
from common.runtime import Service
from common.session import BusSettings, free_port, loopback, open_session


def _talker(settings: BusSettings, rate_hz: float) -> int:
    with open_session(settings) as session, Service("demo-talker", ZenohBus(session), settings.keys) as svc:
        out = svc.output("slam/pose")
        seq = [0]

        def tick() -> None:
            t = seq[0] / rate_hz
            T = np.eye(4)
            T[:3, 3] = [0.02 * math.cos(t), 0.02 * math.sin(t), 0.01 * t]
            out.put(Pose(seq=seq[0], stamp_ns=now_ns(), T_world_camera=T, inliers=100))
            seq[0] += 1

        svc.every(1.0 / rate_hz, tick, name="talk")
        return svc.run()


def _listener(settings: BusSettings) -> int:
    with open_session(settings) as session, Service("demo-listener", ZenohBus(session), settings.keys) as svc:
        poses = svc.latest("slam/pose", Pose)
        last = {"seq": -1, "n": 0}
        svc.extra_stats = lambda: {"last_seq": last["seq"], "received": last["n"]}

        def loop() -> None:
            while not svc.stopping:
                p = poses.get(timeout=0.5)
                if p is not None:
                    last["seq"], last["n"] = p.seq, last["n"] + 1

        return svc.run(loop)


def cmd_demo(args: argparse.Namespace) -> int:
    if args.bus:
        return bus_demo(args)
    if args.inspect:
        return inspect_demo(args)
    from app.mission import MissionConfig, plant_options, run_mission
    from app.report import write_report

    cfg = MissionConfig(plant=args.plant, seed=args.seed, climb_m=args.climb, timeout_s=args.timeout,
                        out_dir=args.out, port=args.port, **plant_options(args))
    if args.write_env:
        return _write_env(cfg, args.write_env)
    if args.attach:
        from common.session import bus_settings

        cfg.attach = bus_settings(args)
        if not cfg.attach.connect:
            raise StembotError("--attach needs the stack's router: -e tcp/HOST:7447")
        cfg.startup_timeout_s = args.startup_timeout
    result = run_mission(cfg)
    report = write_report(result)
    print(f"[demo] report: {report}")
    if not result.reached:
        print(f"[demo] FAILED: {result.reason}", file=sys.stderr)
        return 1
    print(f"[demo] goal reached in {result.duration_s:.1f} s after {result.steps} actions")
    return 0


def inspect_demo(args: argparse.Namespace) -> int:
    """``--inspect``: the inspection mission (``app/inspect_mission.py``) and its report. Exits 0
    when the mission ran to a typed end of the inspection (coverage, budget, nothing left to
    see), 1 when the stack failed it (tracking lost, actions failed, ...)."""
    from app.inspect_mission import InspectMissionConfig, run_inspection
    from app.mission import MissionConfig, plant_options
    from app.report import write_report
    from common.messages import PlannerCause

    if args.attach or args.write_env:
        raise StembotError("--inspect runs its own stack: no --attach or --write-env")
    out = args.out if args.out != "out/demo" else "out/inspect"
    mcfg = MissionConfig(plant=args.plant, seed=args.seed, climb_m=args.climb, timeout_s=args.timeout,
                         out_dir=out, port=args.port, **plant_options(args))
    cfg = InspectMissionConfig(mission=mcfg, pests=args.pests, strategy=args.strategy,
                               region=tuple(args.region) if args.region else None, coverage=args.coverage or 0.0,
                               budget_s=args.budget)
    result = run_inspection(cfg)
    report = write_report(result.mission, inspection=result)
    f = result.figures
    print(f"[demo] report: {report}")
    print(f"[demo] {cfg.strategy}: ended {result.mission.cause.value} after {result.mission.duration_s:.1f} s, "
          f"{result.mission.steps} actions; underside pests found {f.recall_under:.0%} of {len(f.under_ids)}, "
          f"all {f.recall_all:.0%} of {len(f.truth_ids)}, precision {f.precision:.2f}; coverage undersides "
          f"{f.coverage_fraction('leaf_underside'):.0%}, stems {f.coverage_fraction('stem'):.0%}")
    typed_ends = {PlannerCause.COVERAGE_REACHED, PlannerCause.BUDGET_EXHAUSTED, PlannerCause.NO_GOAL_STATE}
    if result.mission.cause not in typed_ends:
        print(f"[demo] FAILED: {result.mission.reason}", file=sys.stderr)
        return 1
    return 0


def _write_env(cfg, path: str) -> int:
    """The services' settings of this mission as an env file (``KEY='value'`` lines, sh-quoted),
    for containers that the supervisor then joins with ``--attach``."""
    import shlex

    from app.mission import mission_env

    lines = [f"{k}={shlex.quote(v)}" for k, v in sorted(mission_env(cfg).items())]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path + ".tmp", "w") as f:
        f.write(f"# stembot demo --write-env: plant {cfg.plant}, seed {cfg.seed}, climb {cfg.climb_m}\n")
        f.write("\n".join(lines) + "\n")
    os.replace(path + ".tmp", path)
    print(f"[demo] {len(lines)} settings written to {path}")
    return 0


def bus_demo(args: argparse.Namespace) -> int:
    port = args.port or free_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = dict(os.environ, STEMBOT_LOG=os.environ.get("STEMBOT_LOG", "WARNING"))
    py = sys.executable
    procs: list[subprocess.Popen] = []
    print(f"[demo] router on {ep}", flush=True)
    try:
        procs.append(subprocess.Popen([py, "-m", "cli.main", "router", "-l", ep, "--no-multicast"], env=env,
                                      stdout=subprocess.DEVNULL))
        time.sleep(0.5)
        for role in ("talker", "listener"):
            print(f"[demo] starting {role}", flush=True)
            procs.append(subprocess.Popen([py, "-m", "cli.demo", role, "-e", ep, "--no-multicast"], env=env))
        print(f"[demo] running for {args.duration:.0f} s", flush=True)
        time.sleep(args.duration)
        status = subprocess.run([py, "-m", "cli.main", "status", "-e", ep, "--no-multicast", "--json"],
                                env=env, capture_output=True, text=True, timeout=30)
        rows = json.loads(status.stdout or "[]")
        subprocess.run([py, "-m", "cli.main", "status", "-e", ep, "--no-multicast"], env=env, timeout=30)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
    by = {r["service"]: r for r in rows}
    for name in ("demo-talker", "demo-listener"):
        if not by.get(name, {}).get("alive"):
            print(f"[demo] FAILED: {name} is not alive", file=sys.stderr)
            return 1
    received = by["demo-listener"].get("received", 0)
    if received < args.duration * 5:
        print(f"[demo] FAILED: the listener received only {received} poses", file=sys.stderr)
        return 1
    print(f"[demo] ok: the listener received {received} poses through the router")
    return 0


def add_arguments(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run a full mission in the simulator and write a report",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="examples:\n  stembot demo\n  stembot demo --plant bench_junction90 --out out/junction\n"
                              "  stembot demo --climb 0.15 --timeout 120\n  stembot demo --bus\n"
                              "  stembot demo --stem-mesh scan/stem.ply --leaf-mesh scan/leaves.ply --goal 0.01 0 0.25\n"
                              "  stembot demo --plant olea --visible -0.04 0.13 0.60   # a target of one's own\n"
                              "  stembot demo --write-env out/mission.env     # settings for a containerised stack\n"
                              "  stembot demo --inspect --plant tomato --pests 2 --seed 1   # find the pests\n"
                              "  stembot demo --attach -e tcp/127.0.0.1:7447 --user operator --password-file deploy/zenoh/secrets/operator.password\n")
    p.add_argument("--plant", default="dracaena", help="simulated plant (default dracaena)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--climb", type=float, default=None, help="state goals: metres up the main stem (default: the mission's)")
    p.add_argument("--timeout", type=float, default=480.0, help="give up after this many seconds (default 480)")
    p.add_argument("--out", default="out/demo", help="report folder (default out/demo)")
    p.add_argument("--bus", action="store_true", help="only the loopback bus demo (router, talker, listener)")
    p.add_argument("--duration", type=float, default=4.0, help="--bus: seconds to run (default 4)")
    p.add_argument("--port", type=int, default=0, help="router port (default: a free one)")
    i = p.add_argument_group("inspection (--inspect: find the pests, app/inspect_mission.py)")
    i.add_argument("--inspect", action="store_true", help="an inspection mission instead of the point goal")
    i.add_argument("--pests", type=float, default=2.0, metavar="D",
                   help="pest groups per dm^2 of leaf, drawn by --seed (default 2)")
    i.add_argument("--strategy", choices=["planner", "baseline"], default="planner",
                   help="planner: an inspect goal; baseline: climb with a full turn every 3 cm (default planner)")
    i.add_argument("--region", nargs=6, type=float, metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                   help="inspect only this box (m; default the whole plant)")
    i.add_argument("--coverage", type=float, default=None, metavar="F", help="coverage target (default the planner's)")
    i.add_argument("--budget", type=float, default=240.0, metavar="S", help="time budget in s (default 240)")
    from app.mission import add_plant_arguments
    add_plant_arguments(p)
    p.add_argument("--write-env", metavar="FILE", help="write the services' settings of this mission as an env file and exit")
    p.add_argument("--attach", action="store_true",
                   help="start nothing: supervise the stack behind -e ENDPOINT (compose sim profile; docs/deployment.md)")
    p.add_argument("--startup-timeout", type=float, default=300.0, metavar="S",
                   help="--attach: wait this long for every service, a pose and a map (default 300)")
    from common.session import add_bus_arguments
    add_bus_arguments(p)
    p.set_defaults(func=cmd_demo)


def main(argv: list[str] | None = None) -> int:
    from common.session import add_bus_arguments, bus_settings

    setup_logging()
    parser = argparse.ArgumentParser(prog="python -m cli.demo")
    parser.add_argument("role", choices=["talker", "listener"])
    parser.add_argument("--rate", type=float, default=10.0)
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    settings = bus_settings(args)
    return _talker(settings, args.rate) if args.role == "talker" else _listener(settings)


if __name__ == "__main__":
    sys.exit(main())
