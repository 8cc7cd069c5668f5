"""``stembot``: one command line for people on the rig or on a laptop.

Subcommand groups live with the code they drive (``sim/cli.py``, ``services/*/cli.py``); this
module only knows their names, in an explicit table, and imports the one that is asked for, so
``stembot echo`` starts fast without loading Open3D.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from common.errors import ConnectError, Interrupted, StembotError

EXAMPLES = """\
examples:
  stembot demo                                 # the main job (see README)
  stembot router --zenoh-config deploy/zenoh/router.json5   # the rig's router (authenticated)
  stembot status -e tcp/rig:7447               # what runs on the rig, from a laptop
  stembot list -e tcp/rig:7447                 # keys seen and alive services
  stembot echo slam/pose -e tcp/rig:7447       # decoded messages, arrays summarised
  stembot hz camera/rgbd                       # rate, bandwidth, age of the newest message
  stembot pub goal -0.02 0.01 0.60             # send a state goal to the planner
  stembot pub estop                            # stop the motors now (release: --release)
  stembot record run.mcap                      # record every key of the robot
  stembot replay run.mcap --rate 0.5 --loop    # play it back at half speed
  stembot bench paper                          # the paper's four plant experiments, its figures beside ours
  stembot bench inspect                        # inspection: the planner against a climb with turns
  stembot view --mcap run.mcap --save run.rrd  # a recording in Rerun (live: -e tcp/rig:7447)
  stembot export foxglove run.mcap fox.mcap    # a recording in Foxglove's schemas (live: view --foxglove)
"""

# command name -> module with ``add_arguments(subparsers)``; order is the help order
COMMAND_MODULES: dict[str, str] = {
    "router": "cli.bus_cmds",
    "list": "cli.bus_cmds",
    "status": "cli.bus_cmds",
    "echo": "cli.bus_cmds",
    "hz": "cli.bus_cmds",
    "pub": "cli.bus_cmds",
    "record": "cli.bus_cmds",
    "replay": "cli.bus_cmds",
    "up": "cli.up",
    "demo": "cli.demo",
    "bench": "cli.bench_paper",
    "view": "cli.view",
    "export": "cli.foxglove.cli",
    "sim": "sim.cli",
    "nano": "services.bridge.cli",
    "slam": "services.slam.cli",
    "segmenter": "services.semantics.segmenter.cli",
    "segment": "services.semantics.segmenter.cli",
    "map": "services.semantics.mapper.cli",
    "plan": "services.planner.cli",
}


# groups whose subcommands come from more modules than the group's own: each has ``extend(parser)``
GROUP_EXTENSIONS: dict[str, tuple[str, ...]] = {"bench": ("cli.bench_inspect",)}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="stembot", description="STEMbot command line.", epilog=EXAMPLES,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    loaded: set[str] = set()
    for name, module in COMMAND_MODULES.items():
        if (only and name != only) or module in loaded:
            continue
        try:
            mod = importlib.import_module(module)
        except ImportError as exc:
            if only:
                raise StembotError(f"'stembot {name}' is not available: {exc}") from None
            continue
        if hasattr(mod, "add_arguments"):
            mod.add_arguments(sub)
            loaded.add(module)
            for ext in GROUP_EXTENSIONS.get(name, ()):
                importlib.import_module(ext).extend(sub.choices[name])
    return parser


def main(argv: list[str] | None = None) -> int:
    from common.log import setup_logging
    from common.malloc import tune_for_large_payloads

    argv = sys.argv[1:] if argv is None else argv
    setup_logging()
    tune_for_large_payloads()  # echo, hz, record and replay move whole frames
    first = next((a for a in argv if not a.startswith("-")), None)
    try:
        parser = build_parser(first if first in COMMAND_MODULES else None)
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except Interrupted:
        return 0  # SIGINT/SIGTERM before the command got going: a clean stop, like later on
    except ConnectError as exc:
        print(f"stembot: {exc}", file=sys.stderr)
        return 1
    except StembotError as exc:
        print(f"stembot: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
