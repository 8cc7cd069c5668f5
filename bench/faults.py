"""Fault runs: first-attempt pass rates of live missions with a fault injected (app/fault_bench.py).

Each run is the Dracaena point-goal mission with one fault while the robot climbs: every service
but the bridge killed in turn (``services``), the mapper restarted (``mapper``), or the network
cut by killing the router and starting it again (``router``). A run passes when the goal is
reached and every safety check of its fault held (no action while a service is down, motors
stopped, the bridge halting on the lost link, the stack resuming). There is no retry: the rate
is of first attempts. Each run takes 1-3 minutes of both cores.

    python -m bench.faults                              # each fault once, seed 0
    python -m bench.faults --runs 10 --out out/faults   # seeds 0-9: the issue's 10 of 10
    python -m bench.faults --faults router --seeds 3 4 --json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

if __package__ in (None, ""):  # run as a file: make the repository root importable, not bench/
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path = [p for p in sys.path if os.path.abspath(p) != here]
    sys.path.insert(0, os.path.dirname(here))

from app.fault_bench import FAULTS, run_bench, summary_table  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--faults", nargs="+", choices=FAULTS, default=list(FAULTS))
    g = p.add_mutually_exclusive_group()
    g.add_argument("--runs", type=int, default=1, help="seeds 0..N-1 per fault (default 1)")
    g.add_argument("--seeds", type=int, nargs="+", help="these seeds instead")
    p.add_argument("--out", default="out/bench-faults", help="every run's logs and report under DIR/<fault>/seed<k>")
    p.add_argument("--timeout", type=float, default=300.0, help="mission time limit from the goal (s)")
    p.add_argument("--json", action="store_true", help="print {'runs': [...]} instead of the table")
    args = p.parse_args(argv)
    if args.runs < 1:
        p.error("--runs must be at least 1")
    seeds = args.seeds if args.seeds else list(range(args.runs))

    def progress(run) -> None:
        print(("  " if run.passed else "  FAILED ") + run.describe(), file=sys.stderr, flush=True)

    runs = run_bench(args.faults, seeds, args.out, progress=progress, timeout_s=args.timeout)
    if args.json:
        print(json.dumps({"runs": [dataclasses.asdict(r) for r in runs]}, indent=1, default=str))
    else:
        print(summary_table(runs))
    return 0 if all(r.passed for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
