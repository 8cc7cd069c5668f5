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
  stembot slam run --source sim:dracaena --backend pin --limit 30 --out est.txt --gt-out gt.txt --mesh-out mesh.ply
  stembot slam eval --est est.txt --gt gt.txt --mesh mesh.ply --surface-gt dracaena
  stembot record run.mcap camera/rgbd robot/state sim/truth slam/pose   # during a mission, then:
  stembot slam replay run.mcap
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
                     help="parameter preset (default: from the data: intrinsics.json's depth_range_m, "
                          "else the depths of the first frames; the choice and why are printed)")
    run.add_argument("--backend", help="backend name (default from the config: fast)")
    run.add_argument("--config", metavar="FILE", help="settings file (.toml, .json)")
    run.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="override one setting, e.g. --set preprocess.voxel_m=0.005")
    run.add_argument("--intrinsics", metavar="FX,FY,CX,CY", help="tum: camera intrinsics (default PrimeSense 525)")
    run.add_argument("--limit", type=int, help="process at most this many frames")
    run.add_argument("--quiet", action="store_true", help="no per-frame state changes on stderr")
    run.add_argument("--mesh-out", metavar="FILE",
                     help="pin backend: write the marching-cubes mesh of the map here (PLY), in the "
                          "estimate's frame (for slam eval --mesh)")
    run.set_defaults(func=cmd_run)

    ev = sub.add_parser("eval", help="ATE (after SE(3) Umeyama alignment) and RPE of a TUM trajectory",
                        description=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    ev.add_argument("--est", required=True, help="estimated trajectory (TUM format)")
    ev.add_argument("--gt", required=True, help="ground-truth trajectory (TUM format)")
    ev.add_argument("--delta", type=int, default=1, help="RPE frame offset (default 1)")
    ev.add_argument("--max-diff-ms", type=float, default=10.0, help="timestamp association window")
    ev.add_argument("--json", action="store_true", help="print one JSON object")
    ev.add_argument("--mesh", metavar="FILE",
                    help="also report the one-way Chamfer distance of this mesh (in the estimate's "
                         "frame, e.g. from slam run --mesh-out) to --surface-gt, after the ATE alignment")
    ev.add_argument("--surface-gt", metavar="PLANT[:SEED]|FILE.ply",
                    help="ground-truth surface: a simulator plant (its labelled surface) or a PLY "
                         "cloud with an integer 'label' property (1 stem, 2 leaf)")
    ev.add_argument("--mesh-samples", type=int, default=20000, help="points sampled on the mesh")
    ev.add_argument("--gt-samples", type=int, default=400000, help="points sampled on a plant's surface")
    ev.add_argument("--coverage-mm", type=float, default=5.0, help="distance for the coverage share")
    ev.set_defaults(func=cmd_eval)

    rp = sub.add_parser("replay", help="a live mission's recording: the live SLAM's poses against the same "
                                       "frames processed offline (ATE raw and aligned, heading)",
                        description=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    rp.add_argument("recording", help="MCAP with camera/rgbd, robot/state, sim/truth and slam/pose")
    rp.add_argument("--preset", choices=("d405", "room"), default="d405", help="settings preset (default d405)")
    rp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override one setting")
    rp.add_argument("--json", action="store_true", help="print the rows as one JSON list")
    rp.set_defaults(func=cmd_replay)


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
        choice = source.choose_preset(args.preset)
        print(choice.message(), flush=True)
        cfg = resolve_config(choice.name, file=args.config, overrides=overrides)
        backend = make_backend(cfg)
        if args.mesh_out and not backend.supports_mesh:
            from services.slam.backend import SlamError

            raise SlamError(f"--mesh-out needs a backend with an implicit map (pin), not {backend.name!r}")
        runner = backend if args.quiet else _LogStates(backend)
        from common.datasets import Progress

        total = source.info.get("frames")
        progress = Progress("SLAM", min(total, args.limit) if total and args.limit else total)

        def counted():
            for frame in source.frames():
                yield frame
                progress.step()

        result = run_backend(runner, counted(), args.limit)
        progress.done()
        n = write_tum(args.out, result.trajectory)
        if args.mesh_out:
            _write_mesh(backend, args.mesh_out)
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


def cmd_replay(args: argparse.Namespace) -> int:
    from cli.format import table
    from common.config import parse_sets
    from common.errors import StembotError
    from services.slam.config import resolve_config
    from services.slam.live_replay import compare, load_live_recording

    try:
        cfg = resolve_config(args.preset, overrides=parse_sets(args.set))
        rec = load_live_recording(args.recording)
        rows = [r.as_dict() for r in compare(rec, cfg)]
    except StembotError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(rows))
        return 0
    print(f"{len(rec.frames)} frames recorded, {len(rec.live)} live poses, {len(rec.states)} robot/state samples, "
          f"{len(rec.truth)} truths")
    print(table(rows, ["run", "poses", "raw_ate_mm", "aligned_ate_mm", "heading_max_deg", "heading_last_deg",
                       "states"]))
    return 0


def _write_mesh(backend, path: str) -> None:
    from services.slam.backend import SlamError

    if not backend.supports_mesh:
        raise SlamError(f"--mesh-out needs a backend with an implicit map (pin), not {backend.name!r}")
    from services.slam.pin.surface import write_mesh

    mesh = backend.mesh()
    write_mesh(path, mesh)
    print(f"mesh: {len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles written to {path}")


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

    if bool(args.mesh) != bool(args.surface_gt):
        print("error: --mesh and --surface-gt go together", file=sys.stderr)
        return 2
    try:
        est, gt = read_tum(args.est), read_tum(args.gt)
        e = evaluate(est, gt, rpe_delta=args.delta, max_diff_ns=int(args.max_diff_ms * 1e6))
        surface = _surface(args, est, gt) if args.mesh else None
    except StembotError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        out = e.as_dict()
        if surface is not None:
            out["surface"] = surface.as_dict()
        print(json.dumps(out))
        return 0
    print(f"matched poses      {e.matched}")
    print(f"ATE RMSE           {e.ate_rmse_m * 1e3:.3f} mm  (mean {e.ate_mean_m * 1e3:.3f}, "
          f"median {e.ate_median_m * 1e3:.3f}, max {e.ate_max_m * 1e3:.3f})")
    print(f"RPE trans RMSE     {e.rpe_trans_rmse_m * 1e3:.3f} mm per {e.rpe_delta} frame(s)")
    print(f"RPE rot RMSE       {e.rpe_rot_rmse_deg:.4f} deg per {e.rpe_delta} frame(s)")
    if surface is not None:
        print(f"mesh -> surface    {surface.mean_m * 1e3:.3f} mm mean, {surface.std_m * 1e3:.3f} std, "
              f"{surface.median_m * 1e3:.3f} median (one-way Chamfer, {surface.samples} mesh samples); "
              f"{100 * surface.coverage:.1f} % of the plant within {surface.coverage_mm:g} mm")
    return 0


def _surface(args: argparse.Namespace, est, gt):
    """One-way Chamfer of ``--mesh`` (aligned by the trajectories' ATE alignment) to ``--surface-gt``."""
    import os

    import numpy as np

    from services.slam.evaluation import EvaluationError, alignment, surface_errors
    from services.slam.pin.surface import read_mesh

    spec = args.surface_gt
    if spec.lower().endswith(".ply") or os.path.isfile(spec):
        from common.errors import StembotError
        from services.semantics.mapper.files import read_ply

        try:
            v = read_ply(spec)
        except (StembotError, ValueError) as exc:
            raise EvaluationError(f"{spec}: {exc}") from None
        if not all(k in v for k in "xyz"):
            raise EvaluationError(f"{spec}: vertices need x, y, z")
        gt_pts = np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64)
        gt_lab = np.asarray(v["label"]).astype(np.int64) if "label" in v else None
    else:
        from sim.plants import list_plants, make_plant

        name, _, seed = spec.partition(":")
        if name not in list_plants():
            raise EvaluationError(f"--surface-gt {spec!r} is neither a PLY file nor a plant "
                                  f"({', '.join(list_plants())})")
        try:
            seed_i = int(seed) if seed else 0
        except ValueError:
            raise EvaluationError(f"plant seed {seed!r} is not an integer") from None
        gt_pts, gt_lab = make_plant(name, seed_i).sample_surface(args.gt_samples, seed=1, labels=(1, 2))
    mesh = read_mesh(args.mesh)
    A = alignment(est, gt, max_diff_ns=int(args.max_diff_ms * 1e6))
    pts = mesh.sample(args.mesh_samples) @ A[:3, :3].T + A[:3, 3]
    return surface_errors(pts, gt_pts, gt_lab, args.coverage_mm)
