"""``stembot bench inspect``: the arguments; the bench itself is ``app/inspect_bench.py``."""

from __future__ import annotations

import argparse
import json
import sys

from app.inspect_bench import PLANTS, __doc__ as BENCH_DOC

EXAMPLES = """examples:
  stembot bench inspect                                  # five plants, seed 0, both strategies, 120 s each
  stembot bench inspect --plants tomato --runs 2 --budget 60 --out out/inspect
  stembot bench inspect --plants dracaena --strategies planner --reports --json
"""


def cmd_inspect(args: argparse.Namespace) -> int:
    from app.inspect_bench import BenchConfig, format_tables, run_bench, write_outputs

    seeds = tuple(args.seeds) if args.seeds else tuple(range(args.runs))
    cfg = BenchConfig(plants=tuple(args.plants or PLANTS), seeds=seeds, strategies=tuple(args.strategies),
                      pests=args.pests, budget_s=args.budget, region=tuple(args.region) if args.region else None,
                      out_dir=args.out, reports=args.reports)
    rows = run_bench(cfg)
    path = write_outputs(rows, cfg.out_dir)
    if args.json:
        print(json.dumps([r.as_dict() for r in rows], indent=1))
    else:
        print(format_tables(rows), flush=True)
    print(f"[bench inspect] tables in {path}", file=sys.stderr)
    return 1 if any(r.error for r in rows) else 0


def extend(bench: argparse.ArgumentParser) -> None:
    """Add ``inspect`` to the ``bench`` group (``cli/bench_paper.py`` makes the group)."""
    bsub = next(a for a in bench._actions if isinstance(a, argparse._SubParsersAction))
    p = bsub.add_parser("inspect", help="inspection: the planner against a climb with turns, pests found in time",
                        description=EXAMPLES + "\n" + BENCH_DOC, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--plants", nargs="+", metavar="PLANT", help=f"plants (default: {' '.join(PLANTS)})")
    runs = p.add_mutually_exclusive_group()
    runs.add_argument("--runs", type=int, default=1, metavar="N", help="seeds 0..N-1 (plant and pests; default 1)")
    runs.add_argument("--seeds", type=int, nargs="+", metavar="K", help="these seeds")
    p.add_argument("--strategies", nargs="+", choices=["planner", "baseline"], default=["planner", "baseline"])
    p.add_argument("--pests", type=float, default=2.0, metavar="D", help="pest groups per dm^2 of leaf (default 2)")
    p.add_argument("--budget", type=float, default=120.0, metavar="S", help="time budget per run in s (default 120)")
    p.add_argument("--region", nargs=6, type=float, metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                   help="inspect only this box (m; default the whole plant)")
    p.add_argument("--out", default="out/bench-inspect", metavar="DIR", help="runs and tables (default out/bench-inspect)")
    p.add_argument("--reports", action="store_true", help="write each run's full report (slower)")
    p.add_argument("--json", action="store_true", help="print every run as JSON")
    p.set_defaults(func=cmd_inspect)
