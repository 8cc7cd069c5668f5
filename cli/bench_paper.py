"""``stembot bench paper``: the arguments; the bench itself is ``app/paper_bench.py``."""

from __future__ import annotations

import argparse
import json
import os
import sys

from app.paper_bench import PLANTS, __doc__ as BENCH_DOC, format_table, run


def cmd_paper(args: argparse.Namespace) -> int:
    from app.paper_summary import format_runs, format_summary, summarize

    rows, failures = run(args)
    summaries = summarize(rows)
    several = len({r["seed"] for r in rows}) > 1 or any(not r["first_attempt"] for r in rows)
    detail = format_table(rows, label=(lambda r: f"{r['plant']} seed {r['seed']}" + (
        f" attempt {r['attempt']}" if r["attempt"] > 1 else "")) if several else (lambda r: r["plant"]))
    text = format_summary(summaries) + "\n\n" + format_runs(rows)
    doc = {"runs": rows, "plants": [s.as_dict() for s in summaries]}
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "paper.json"), "w") as f:
            json.dump(doc, f, indent=1)
        with open(os.path.join(args.out, "paper.md"), "w") as f:
            f.write(text + "\n\nPer run, every figure, with the paper's:\n\n" + detail + "\n")
    print(json.dumps(doc, indent=1) if args.json else text, flush=True)
    if failures:
        print("stembot bench paper: not a success on " + "; ".join(failures), file=sys.stderr)
        return 1
    return 0


EXAMPLES = """examples:
  stembot bench paper                              # the four plants, seed 0 (about 1-3 min each on a laptop)
  stembot bench paper --runs 10 --out out/paper    # success rates over seeds 0-9, every run's report kept
  stembot bench paper --plants bench_7mm bench_16mm bench_20mm bench_33mm bench_junction90 bench_curve50 --runs 10
  stembot bench paper --plants dracaena olea --seeds 3 7 --json
  stembot bench paper --stem-mesh scan/stem.ply --leaf-mesh scan/leaves.ply --goal 0.01 0 0.25
"""


def add_arguments(sub: argparse._SubParsersAction) -> None:
    from app.mission import add_plant_arguments

    bench = sub.add_parser("bench", help="system benchmarks (the paper's table)",
                           description="System benchmarks over the whole stack.\n\n" + EXAMPLES,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    bsub = bench.add_subparsers(dest="bench_command", metavar="BENCH", required=True)
    p = bsub.add_parser("paper", help="the paper's four plant experiments, our figures beside the paper's",
                        description=EXAMPLES + "\n" + BENCH_DOC, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--plants", nargs="+", metavar="PLANT", help=f"presets to run (default: {' '.join(PLANTS)})")
    p.add_argument("--json", action="store_true",
                   help='print {"runs": [a flat object per run], "plants": [a summary per plant]} as JSON')
    p.add_argument("--out", metavar="DIR", help="keep every run's report in DIR/<plant>/seed<k>/ and the tables in DIR "
                   "(without it, failed runs' reports go to out/bench-paper/<plant>/seed<k>/)")
    runs = p.add_mutually_exclusive_group()
    runs.add_argument("--runs", type=int, default=1, metavar="N",
                      help="run each mission over seeds 0..N-1 (plant and sensor noise; default 1)")
    runs.add_argument("--seeds", type=int, nargs="+", metavar="K", help="run each mission over these seeds")
    p.add_argument("--retries", type=int, default=0, metavar="K",
                   help="re-run a failed run up to K times (rates count first attempts only; default 0)")
    p.add_argument("--timeout", type=float, default=480.0, help="give up on a goal after this many seconds (default 480)")
    p.add_argument("--climb", type=float, default=None, help=argparse.SUPPRESS)  # tests: shorter point-goal climbs
    add_plant_arguments(p)
    p.set_defaults(func=cmd_paper)
