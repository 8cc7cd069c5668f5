"""``stembot slam run`` and ``stembot slam eval``: offline SLAM on recorded or simulated frames.

Heavy modules (Open3D, small_gicp, the simulator) are imported inside the commands, so building
the ``stembot`` parser stays fast.
"""

from __future__ import annotations

import argparse
import json
import sys

EXAMPLES = """\
examples:
  stembot slam run --source tum:../shared/datasets/livingroom1_clean_micro --preset room --out est.txt
  stembot slam run --source sim:dracaena --out est.txt --gt-out gt.txt
  stembot slam run --source mcap:run.mcap --out est.txt --set registration.method=gicp
  stembot slam eval --est est.txt --gt gt.txt
  stembot slam eval --est est.txt --gt gt.txt --delta 5 --json
"""


def add_arguments(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("slam", help="offline SLAM: run a backend on frames, evaluate trajectories",
                              description=EXAMPLES + "\nOffline SLAM tools.",
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="slam_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda args: (p.print_help(), 1)[1])

    run = sub.add_parser("run", help="estimate a trajectory (TUM format) from a frame source",
                         description=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("--source", required=True,
                     help="tum:DIR (TUM RGB-D or Open3D layout), mcap:FILE (camera/rgbd), sim:PLANT[:SEED]")
    run.add_argument("--out", required=True, help="estimated trajectory, TUM format")
    run.add_argument("--gt-out", help="also write the source's ground truth here (TUM format)")
    run.add_argument("--preset", choices=("d405", "room"),
                     help="parameter preset (default: the source's: room for tum:, d405 otherwise)")
    run.add_argument("--backend", help="backend name (default from the config: fast)")
    run.add_argument("--config", metavar="FILE", help="settings file (.toml, .json)")
    run.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="override one setting, e.g. --set preprocess.voxel_m=0.005")
    run.add_argument("--intrinsics", metavar="FX,FY,CX,CY", help="tum: camera intrinsics (default PrimeSense 525)")
    run.add_argument("--limit", type=int, help="process at most this many frames")
    run.add_argument("--quiet", action="store_true", help="no per-frame state changes on stderr")
    run.set_defaults(func=cmd_run)

    ev = sub.add_parser("eval", help="ATE (after SE(3) Umeyama alignment) and RPE of a TUM trajectory",
                        description=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    ev.add_argument("--est", required=True, help="estimated trajectory (TUM format)")
    ev.add_argument("--gt", required=True, help="ground-truth trajectory (TUM format)")
    ev.add_argument("--delta", type=int, default=1, help="RPE frame offset (default 1)")
    ev.add_argument("--max-diff-ms", type=float, default=10.0, help="timestamp association window")
    ev.add_argument("--json", action="store_true", help="print one JSON object")
    ev.set_defaults(func=cmd_eval)


def cmd_run(args: argparse.Namespace) -> int:
    from common.config import parse_sets
    from common.errors import StembotError
    from services.slam.backend import make_backend
    from services.slam.config import resolve_config
    from services.slam.replay import run_backend
    from services.slam.sources import open_source
    from services.slam.trajectory_io import write_tum

    try:
        kw = {}
        if args.intrinsics:
            try:
                kw["intrinsics"] = tuple(float(v) for v in args.intrinsics.split(","))
                assert len(kw["intrinsics"]) == 4
            except (ValueError, AssertionError):
                print("error: --intrinsics needs FX,FY,CX,CY", file=sys.stderr)
                return 2
        source = open_source(args.source, **kw)
        overrides = parse_sets(args.set)
        if args.backend:
            overrides["backend"] = args.backend
        cfg = resolve_config(args.preset or source.preset, file=args.config, overrides=overrides)
        backend = make_backend(cfg)
        runner = backend if args.quiet else _LogStates(backend)
        result = run_backend(runner, source.frames(), args.limit)
        n = write_tum(args.out, result.trajectory)
        if args.gt_out and source.ground_truth:
            write_tum(args.gt_out, source.ground_truth)
    except StembotError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"{result.frames} frames, {n} poses written to {args.out}; states {result.states()}; "
          f"{result.loop_closures} loop closures; {result.fps:.1f} frames/s (backend {backend.name}, "
          f"preset {cfg.preset})")
    if source.ground_truth:
        from services.slam.evaluation import EvaluationError, evaluate

        try:
            e = evaluate(result.trajectory, source.ground_truth)
            print(f"ATE RMSE {e.ate_rmse_m * 1e3:.2f} mm over {e.matched} poses; "
                  f"RPE {e.rpe_trans_rmse_m * 1e3:.3f} mm, {e.rpe_rot_rmse_deg:.3f} deg per frame")
        except EvaluationError as exc:
            print(f"no evaluation: {exc}", file=sys.stderr)
    return 0


class _LogStates:
    """Wraps a backend and prints each change of tracking state and each loop closure."""

    def __init__(self, backend) -> None:
        self._b = backend
        self.name = backend.name
        self._last = "ok"

    def process(self, frame):
        est = self._b.process(frame)
        if est.state.value != self._last or est.loop_closed:
            msg = f"frame {est.seq}: {est.state.value}" + (f" ({est.reason})" if est.reason else "")
            if est.loop_closed:
                msg += " [loop closed]"
            print(msg, file=sys.stderr)
            self._last = est.state.value
        return est

    def __getattr__(self, name):
        return getattr(self._b, name)


def cmd_eval(args: argparse.Namespace) -> int:
    from common.errors import StembotError
    from services.slam.evaluation import evaluate
    from services.slam.trajectory_io import read_tum

    try:
        e = evaluate(read_tum(args.est), read_tum(args.gt), rpe_delta=args.delta,
                     max_diff_ns=int(args.max_diff_ms * 1e6))
    except StembotError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(e.as_dict()))
        return 0
    print(f"matched poses      {e.matched}")
    print(f"ATE RMSE           {e.ate_rmse_m * 1e3:.3f} mm  (mean {e.ate_mean_m * 1e3:.3f}, "
          f"median {e.ate_median_m * 1e3:.3f}, max {e.ate_max_m * 1e3:.3f})")
    print(f"RPE trans RMSE     {e.rpe_trans_rmse_m * 1e3:.3f} mm per {e.rpe_delta} frame(s)")
    print(f"RPE rot RMSE       {e.rpe_rot_rmse_deg:.4f} deg per {e.rpe_delta} frame(s)")
    return 0
