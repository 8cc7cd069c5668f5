"""``stembot plan``: plan once on a saved map and draw it.

examples:
  stembot plan --plant bench_junction90 --start 0 -0.008 0.05 --goal 0.2 0 0.292 --plot plan.png
  stembot plan --plant leafy --visible 0 0.1 0.4 --start 0 0.008 0.05
  stembot plan --plant olea --resolution 0.003 --save-snapshot olea.msgpack --start 0 0 0.05 --goal 0 0 0.5
  stembot plan --snapshot olea.msgpack --start 0 0 0.05 --goal 0 0 0.5 --set search.heuristic=graph
  stembot map build --source tum:olea_tum --out olea_tum.msgpack   # a map from a data-set folder
  stembot plan --snapshot olea_tum.msgpack --start 0.0075 -0.0045 0.2 --goal 0.0015 0.0045 0.3 --plot ''

A snapshot file is a MapSnapshot message as bytes (what ``map/snapshot`` answers) or an .npz
with keys, logodds, classes and resolution. ``--plant`` builds the map from a simulated plant's
ground truth instead.
"""

from __future__ import annotations

import argparse
import json
import sys
from itertools import groupby
from pathlib import Path

import numpy as np

from common.errors import StembotError
from services.planner.config import PlannerConfig
from services.planner.planner import Planner, StateGoal, VisibilityGoal
from sim.groundtruth import VoxelMap, plant_map


def add_arguments(subparsers) -> None:
    """Register ``plan`` with an argparse subparsers object."""
    p = subparsers.add_parser("plan", help="plan on a saved map (or a simulated plant) and plot it",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--snapshot", metavar="FILE", help="MapSnapshot bytes or .npz map")
    src.add_argument("--plant", metavar="NAME", help="simulated plant (sim.plants) or 'leafy' (a stem with a leaf)")
    p.add_argument("--resolution", type=float, default=0.002, help="voxel size for --plant (m, default 0.002)")
    p.add_argument("--start", nargs=3, type=float, required=True, metavar=("X", "Y", "Z"),
                   help="robot position (snapped to the nearest traversable voxel)")
    p.add_argument("--start-normal", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="robot's outward normal (default: the map's, outwards)")
    p.add_argument("--start-heading", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="robot's heading along the stem (default: the map's, distal = up)")
    goal = p.add_mutually_exclusive_group(required=True)
    goal.add_argument("--goal", nargs=3, type=float, metavar=("X", "Y", "Z"), help="state goal point")
    goal.add_argument("--visible", nargs=3, type=float, metavar=("X", "Y", "Z"), help="visibility goal: target point")
    p.add_argument("--goal-normal", nargs=3, type=float, metavar=("X", "Y", "Z"), help="require n . this > 0")
    p.add_argument("--goal-heading", nargs=3, type=float, metavar=("X", "Y", "Z"), help="require b . this > 0")
    p.add_argument("--plot", metavar="PNG", default="plan.png", help="where to draw the plan (default plan.png; '' = none)")
    p.add_argument("--save-snapshot", metavar="FILE", help="write the map used as MapSnapshot bytes")
    p.add_argument("--steps", action="store_true", help="print every step, not runs of equal primitives")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="planner setting, e.g. search.heuristic=graph (repeatable)")
    p.set_defaults(func=run)


def load_map(args) -> VoxelMap:
    if args.plant:
        if args.plant == "leafy":
            from sim.planner_scenes import leafy_stem
            plant = leafy_stem()[0]
        else:
            from sim.plants import make_plant
            plant = make_plant(args.plant)
        return plant_map(plant, args.resolution)
    return load_snapshot_map(args.snapshot)


def load_snapshot_map(file: str) -> VoxelMap:
    """A snapshot file (``stembot map build|save``: MapSnapshot bytes, or .npz) as a VoxelMap;
    ``StembotError`` naming the file when it is missing, unreadable or holds no traversable class."""
    from common.errors import DecodeError
    from common.messages import MapSnapshot

    path = Path(file)
    if not path.is_file():
        raise StembotError(f"snapshot file {file!r} does not exist")
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                vm = VoxelMap(np.asarray(z["keys"], np.int32), np.asarray(z["logodds"], np.float32),
                              [str(c) for c in z["classes"]], float(z["resolution"]))
        else:
            snap = MapSnapshot.decode(path.read_bytes())
            vm = VoxelMap(snap.keys, snap.logodds, list(snap.classes), snap.resolution)
    except (DecodeError, KeyError, ValueError, OSError) as exc:
        raise StembotError(f"{file}: not a map snapshot ({exc})") from None
    if "traversable" not in vm.classes:
        raise StembotError(f"{file}: the map has no 'traversable' class (classes {vm.classes}); the planner "
                           "climbs traversable voxels")
    return vm


def save_snapshot(vm: VoxelMap, path: str) -> None:
    from common.messages import MapSnapshot, now_ns
    snap = MapSnapshot(epoch=0, seq=0, stamp_ns=now_ns(), resolution=vm.resolution, classes=vm.classes,
                       keys=np.asarray(vm.keys, np.int32), logodds=np.asarray(vm.logodds, np.float32))
    Path(path).write_bytes(snap.encode())


def _config(sets: list[str]) -> PlannerConfig:
    from common.config import load_config, parse_sets
    return load_config(PlannerConfig, overrides=parse_sets(sets))


def run(args) -> int:
    try:
        cfg = _config(args.set)
        vm = load_map(args)
        if args.save_snapshot:
            save_snapshot(vm, args.save_snapshot)
        trav, obs = vm.clouds()
        planner = Planner(cfg)
        planner.set_map(trav, obs, vm.resolution)
        start = planner.locate(args.start, args.start_normal, args.start_heading)
        if args.goal:
            goal = StateGoal(args.goal, args.goal_normal, args.goal_heading)
        else:
            goal = VisibilityGoal(args.visible)
        result = planner.plan(start, goal, near_to=args.start)
    except (StembotError, OSError) as exc:
        print(f"stembot plan: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"status": result.status, "cause": result.cause.value, "reason": result.reason,
                          "actions": len(result.primitives),
                          "primitives": result.primitives, "magnitudes": [round(m, 6) for m in result.magnitudes],
                          "path": np.round(result.points, 5).tolist(), "expansions": result.expansions,
                          "planning_ms": round(result.planning_ms, 3), "goal_states": result.goal_count,
                          "map_build_ms": round(planner.last_build_ms, 1), "centroids": len(trav)}))
    else:
        print(f"map: {len(trav)} traversable, {len(obs)} obstacle voxels at {vm.resolution * 1e3:g} mm "
              f"(built in {planner.last_build_ms:.0f} ms)")
        print(f"plan: {result.status}" + (f" ({result.reason})" if result.reason else ""))
        print(f"  {len(result.primitives)} actions, {result.expansions} expansions, {result.planning_ms:.1f} ms, "
              f"{result.goal_count} goal state(s)")
        if result.ok:
            p = result.points
            print(f"  start {np.round(p[0], 4).tolist()}  end {np.round(p[-1], 4).tolist()}  "
                  f"length {np.linalg.norm(np.diff(p, axis=0), axis=1).sum():.3f} m")
            pairs = list(zip(result.primitives, result.magnitudes))
            if args.steps:
                for k, (prim, mag) in enumerate(pairs):
                    print(f"  {k:4d} {prim:5s} {mag:.4f} {'m' if prim in ('UP', 'DOWN') else 'rad'}")
            else:
                for prim, run_ in groupby(pairs, key=lambda x: x[0]):
                    mags = [m for _, m in run_]
                    unit = "m" if prim in ("UP", "DOWN") else "rad"
                    print(f"  {prim:5s} x{len(mags):<4d} {sum(mags):.4f} {unit}")
    if args.plot:
        from services.planner.plot import plot_plan
        plot_plan(args.plot, trav, obs, result, start=args.start, goal_point=args.goal, target=args.visible)
        if not args.json:
            print(f"plot: {args.plot}")
    return 0 if result.ok else 1


def main(argv: list[str] | None = None) -> int:
    import signal
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)  # `stembot plan ... | head` ends quietly
    parser = argparse.ArgumentParser(prog="stembot")
    add_arguments(parser.add_subparsers(dest="cmd", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
