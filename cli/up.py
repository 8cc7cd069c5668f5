"""``stembot up``: the whole stack as local processes, with a live status table.

The table holds each service's latest ``ServiceInfo`` and its age (``cli/live_table.py``): a row
is marked STALE when its info is older than three publish periods and DOWN when the service's
liveliness token went, never blanked. Under it, one line of mission state, the same line as
``stembot status`` and the mission's progress (``app/mission_state.py``).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

from app.launcher import Launcher, default_services
from app.live_feed import feed_mission_state, feed_table, undeclare
from cli.live_table import LiveTable
from app.mission_state import MissionStateTracker
from common.bus import ZenohBus
from common.errors import StembotError
from common.session import BusSettings, open_session


def screen(table: LiveTable, mission: MissionStateTracker, events: list[str]) -> str:
    """One refresh: the service table, the mission line, and the launcher's events since the last."""
    return "\n".join([table.render(), "", "mission: " + mission.line(), *(f"  {e}" for e in events)])


def cmd_up(args: argparse.Namespace) -> int:
    specs = default_services(args.sim)
    if args.only:
        wanted = {s.strip() for s in args.only.split(",") if s.strip()}
        unknown = wanted - {s.name for s in specs}
        if unknown:
            raise StembotError(f"--only: unknown services {', '.join(sorted(unknown))}; known: {', '.join(s.name for s in specs)}")
        specs = [s for s in specs if s.name in wanted]
    launcher = Launcher(specs, listen=args.listen, robot=args.robot, restart=not args.no_restart, log_dir=args.log_dir)
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: launcher.stop())
    tty = sys.stdout.isatty()
    print(f"router on {args.listen}; laptops join with: stembot status -e tcp/<this-host>:{args.listen.rsplit(':', 1)[-1]}",
          flush=True)
    table = LiveTable(expected=[s.name for s in specs])
    mission = MissionStateTracker()
    last = [0.0]
    with launcher:
        launcher.start_all()
        settings = BusSettings(mode="client", connect=[launcher.endpoint], robot=args.robot, multicast=False)
        with open_session(settings) as session:
            bus = ZenohBus(session)
            handles = feed_table(bus, settings.keys, table) + feed_mission_state(bus, settings.keys, mission)

            def tick() -> None:
                now = time.monotonic()
                if now - last[0] < (1.0 if tty else args.print_every):
                    return
                last[0] = now
                text = screen(table, mission, list(launcher.events))
                launcher.events.clear()
                print(("\x1b[2J\x1b[H" if tty else "") + text, flush=True)

            t_start = time.monotonic()
            try:
                launcher.run(tick=tick, until=(lambda: time.monotonic() - t_start > args.duration) if args.duration else None)
            finally:
                undeclare(handles)
    print("stopped", flush=True)
    return 0


def add_arguments(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="start a router and every service as local processes",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="examples:\n  stembot up --sim dracaena\n  stembot up --only slam,mapper\n"
                              "  stembot up --listen tcp/0.0.0.0:7447 --log-dir logs/\n")
    p.add_argument("--sim", metavar="PLANT", help="run the bridge on the simulator with this plant")
    p.add_argument("--only", metavar="SERVICES", help="comma-separated subset: slam,segmenter,mapper,planner,bridge")
    p.add_argument("--listen", default="tcp/127.0.0.1:7447",
                   help="router endpoint (default tcp/127.0.0.1:7447: this host only; tcp/0.0.0.0:7447 lets "
                        "laptops in, unauthenticated)")
    p.add_argument("--robot", default="stembot", help="robot id")
    p.add_argument("--no-restart", action="store_true", help="do not restart a service that exits")
    p.add_argument("--log-dir", help="write each process's log to DIR/<name>.log")
    p.add_argument("--duration", type=float, default=0, help="stop after this many seconds")
    p.add_argument("--print-every", type=float, default=5.0, help="status period when not on a terminal (s)")
    p.set_defaults(func=cmd_up)
