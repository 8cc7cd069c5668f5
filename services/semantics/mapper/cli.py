"""``stembot map ...``: build, fetch, inspect, export and evaluate semantic OcTree maps.

Heavy modules (the simulator, scipy, zenoh) are imported inside the commands, so building the
``stembot`` parser stays fast.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

EXAMPLES = """\
examples:
  stembot map build --plant dracaena --frames 60 --out map.msgpack      # simulated climb, GT poses and labels
  stembot map build --source tum:olea_tum --out olea.msgpack --ply olea.ply   # a folder's GT poses and labels/
  stembot map build --source tum:olea_tum --slam fast --segmenter geometric --out olea.msgpack
  stembot map build --source tum:room --poses est.txt --labels seg/labels --set octree.resolution=0.02 \\
      --set octree.max_range=4 --out room.msgpack                            # room scale: longer rays, bigger voxels
  stembot map build --source mcap:run.mcap --poses est.txt --segmenter geometric --out run.msgpack
  stembot map eval --snapshot map.msgpack --gt dracaena                  # one-way Chamfer [mm]: all / traversable / obstacle
  stembot map eval --snapshot map.npz --gt plant_gt.ply --json           # GT from a labelled PLY (vertex property 'label')
  stembot map eval --snapshot olea.msgpack --gt olea_tum/cloud.ply        # the sim exporter's labelled cloud
  stembot map export --snapshot map.msgpack --ply map.ply                # voxel centroids coloured by class
  stembot map info --snapshot map.msgpack
  stembot map save --out live.msgpack -e tcp/127.0.0.1:7447              # fetch map/snapshot from a running mapper
"""


def add_arguments(subparsers: argparse._SubParsersAction) -> None:
    from cli.groups import command_group, subcommand

    _, sub = command_group(subparsers, "map", "semantic OcTree maps: build, fetch, export, evaluate",
                           "Semantic OcTree map tools.", EXAMPLES)

    def add(name: str, help_: str, func) -> argparse.ArgumentParser:
        return subcommand(sub, name, help_, func, EXAMPLES, description=help_)

    ev = add("eval", "one-way Chamfer distance from the map's occupied voxels to the ground truth", cmd_eval)
    ev.add_argument("--snapshot", required=True, help="snapshot file (.msgpack or .npz)")
    ev.add_argument("--gt", required=True, help="a simulated plant name (e.g. dracaena) or a PLY file, labelled by an "
                    "integer vertex property 'label' (1 traversable, 2 obstacle, 3 other)")
    ev.add_argument("--seed", type=int, default=0, help="plant seed (with a plant name)")
    ev.add_argument("--samples", type=int, default=400000, help="ground-truth surface samples (plant name)")
    ev.add_argument("--coverage-mm", type=float, default=5.0, help="distance for the coverage column")
    ev.add_argument("--json", action="store_true", help="print a JSON list of rows")

    ex = add("export", "write the occupied voxel centroids as a PLY coloured by class", cmd_export)
    ex.add_argument("--snapshot", required=True, help="snapshot file (.msgpack or .npz)")
    ex.add_argument("--ply", required=True, help="output PLY (binary; vertex property 'label': 1, 2, ...)")

    inf = add("info", "print what a snapshot file holds", cmd_info)
    inf.add_argument("--snapshot", required=True)

    bd = add("build", "fuse frames into a semantic OcTree snapshot: a data-set folder, a recording or a "
                      "simulated climb", cmd_build)
    src = bd.add_mutually_exclusive_group()
    src.add_argument("--source", metavar="tum:DIR|mcap:FILE",
                     help="a data-set folder (docs/datasets.md) or a recording; default a simulated climb (--plant)")
    src.add_argument("--plant", help="simulated plant preset (ground-truth poses and labels; default dracaena)")
    bd.add_argument("--intrinsics", metavar="FX,FY,CX,CY", help="folder intrinsics (without/overriding intrinsics.json)")
    bd.add_argument("--depth-scale", type=float, metavar="UNITS_PER_M", help="folder depth units per metre")
    pose = bd.add_mutually_exclusive_group()
    pose.add_argument("--poses", metavar="TRAJ.txt", help="camera poses, TUM format (default: the source's ground truth)")
    pose.add_argument("--slam", metavar="BACKEND", help="estimate the poses with this SLAM backend first (fast, pin)")
    bd.add_argument("--slam-preset", choices=("d405", "room"),
                    help="SLAM parameter preset (default: from the data, as stembot slam run: "
                         "intrinsics.json's depth_range_m, else the depths of the first frames)")
    lab = bd.add_mutually_exclusive_group()
    lab.add_argument("--labels", metavar="DIR", help="label PNGs named like the frames (stembot segment's "
                     "OUT/labels; default: the folder's own labels/)")
    lab.add_argument("--segmenter", metavar="NAME", help="label each frame with this segmenter backend first")
    bd.add_argument("--segmenter-set", action="append", metavar="KEY=VALUE", help="segmenter setting (repeatable)")
    bd.add_argument("--max-dt-ms", type=float, default=20.0, help="pose <-> frame time association window")
    bd.add_argument("--seed", type=int, default=0, help="plant seed (--plant)")
    bd.add_argument("--frames", type=int, default=60, help="frames of the simulated climb (--plant)")
    bd.add_argument("--every", type=int, default=1, help="fuse every n-th frame")
    bd.add_argument("--limit", type=int, help="fuse at most this many frames")
    bd.add_argument("--width", type=int, default=424, help="simulated camera width (--plant)")
    bd.add_argument("--height", type=int, default=240, help="simulated camera height (--plant)")
    bd.add_argument("--no-noise", action="store_true", help="exact depth (no D405 noise model; --plant)")
    bd.add_argument("--config", metavar="FILE", help="mapper settings file (.toml, .json)")
    bd.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override a mapper setting, e.g. --set octree.resolution=0.002 (bare keys are octree's)")
    bd.add_argument("--out", required=True, help="snapshot file (.msgpack or .npz)")
    bd.add_argument("--ply", help="also export the occupied voxels as PLY")

    sv = add("save", "fetch map/snapshot from a running mapper into a file", cmd_save)
    sv.add_argument("--out", required=True, help="snapshot file (.msgpack or .npz)")
    sv.add_argument("--occupied", action="store_true", help="only occupied voxels (smaller; not for replicas)")
    sv.add_argument("--timeout", type=float, default=10.0)
    from common.session import add_bus_arguments

    add_bus_arguments(sv)


def _load(path: str):
    from services.semantics.mapper.files import load_snapshot

    return load_snapshot(path)


def _gt(args) -> tuple:
    import os

    from services.semantics.mapper.files import MapFileError, read_ply

    if args.gt.lower().endswith(".ply") or os.path.isfile(args.gt):
        v = read_ply(args.gt)
        if not all(k in v for k in "xyz"):
            raise MapFileError(f"{args.gt}: vertices need x, y, z")
        pts = np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64)
        if "label" not in v:
            return pts, None
        lab = np.asarray(v["label"])
        if lab.dtype.kind == "f" and not np.array_equal(lab, np.round(lab)):
            raise MapFileError(f"{args.gt}: vertex property 'label' must be integer ids (1 traversable, "
                               "2 obstacle, 3 other)")
        return pts, lab.astype(np.int64)
    from sim.plants import list_plants, make_plant

    if args.gt not in list_plants():
        raise MapFileError(f"--gt {args.gt!r} is neither a PLY file nor a plant ({', '.join(list_plants())})")
    plant = make_plant(args.gt, args.seed)
    pts, lab = plant.sample_surface(args.samples, seed=args.seed, labels=(1, 2))
    return pts, lab.astype(np.int64)


def cmd_eval(args: argparse.Namespace) -> int:
    from services.semantics.mapper.evaluate import format_rows, occupied_voxels, one_way_chamfer

    snap = _load(args.snapshot)
    pts, names = occupied_voxels(snap.keys, snap.logodds, snap.resolution, snap.classes)
    gt_pts, gt_lab = _gt(args)
    rows = one_way_chamfer(pts, names, gt_pts, gt_lab, args.coverage_mm)
    if args.json:
        print(json.dumps([{"snapshot": args.snapshot, "gt": args.gt, **r.as_dict()} for r in rows]))
    else:
        print(f"one-way Chamfer, map {args.snapshot} ({snap.resolution * 1e3:.1f} mm voxels) -> {args.gt}")
        print(format_rows(rows))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from services.semantics.mapper.evaluate import GT_LABEL, occupied_voxels
    from services.semantics.mapper.files import write_ply

    snap = _load(args.snapshot)
    pts, names = occupied_voxels(snap.keys, snap.logodds, snap.resolution, snap.classes)
    labels = np.array([GT_LABEL.get(n, 3) for n in names], np.int32)
    write_ply(args.ply, pts, labels)
    print(f"wrote {len(pts)} voxel centroids to {args.ply}")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from services.semantics.mapper.logodds import decide

    snap = _load(args.snapshot)
    cls = decide(np.asarray(snap.logodds, np.float32)) if len(snap.logodds) else np.zeros(0, int)
    counts = {"free": int((cls == 0).sum())}
    counts.update({c: int((cls == i + 1).sum()) for i, c in enumerate(snap.classes)})
    print(json.dumps({"epoch": snap.epoch, "seq": snap.seq, "resolution_m": snap.resolution,
                      "classes": snap.classes, "voxels": int(len(snap.keys)), "by_class": counts}))
    return 0


def _mapper_config(args: argparse.Namespace):
    from common.config import load_config, parse_sets
    from services.semantics.mapper.config import MapperConfig

    sets = {(k if "." in k else f"octree.{k}"): v for k, v in parse_sets(args.set).items()}
    return load_config(MapperConfig, file=args.config, overrides=sets)


def build_request(args: argparse.Namespace):
    """The ``map build`` arguments as the offline pipeline's request (``app.offline``)."""
    from app.offline import BuildRequest
    from common.datasets import parse_intrinsics_arg

    return BuildRequest(source=args.source, plant=args.plant or "dracaena", seed=args.seed, frames=args.frames,
                        width=args.width, height=args.height, noise=not args.no_noise,
                        intrinsics=parse_intrinsics_arg(args.intrinsics) if args.intrinsics else None,
                        depth_scale=args.depth_scale, poses=args.poses, slam=args.slam,
                        slam_preset=args.slam_preset, labels=args.labels, segmenter=args.segmenter,
                        segmenter_set=tuple(args.segmenter_set or ()), max_dt_ms=args.max_dt_ms,
                        every=args.every, limit=args.limit)


def cmd_build(args: argparse.Namespace) -> int:
    from app.offline import build, write

    cfg = _mapper_config(args)
    result = build(build_request(args), cfg)
    for line in write(result, args.out, args.ply):
        print(line)
    return 0


def cmd_save(args: argparse.Namespace) -> int:
    from common.bus import ZenohBus
    from common.session import bus_settings, open_session
    from services.semantics.mapper.files import save_snapshot
    from services.semantics.mapper.node import fetch_snapshot

    settings = bus_settings(args)
    with open_session(settings) as session:
        snap = fetch_snapshot(ZenohBus(session), settings.keys, occupied_only=args.occupied, timeout=args.timeout)
    save_snapshot(args.out, snap)
    print(f"wrote {args.out}: epoch {snap.epoch} seq {snap.seq}, {len(snap.keys)} voxels")
    return 0

