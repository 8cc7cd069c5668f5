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
    p = subparsers.add_parser("map", help="semantic OcTree maps: build, fetch, export, evaluate",
                              description="Semantic OcTree map tools.", epilog=EXAMPLES,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="map_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda args: (p.print_help(), 1)[1])

    def add(name: str, help_: str, func) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=help_, epilog=EXAMPLES,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        sp.set_defaults(func=func)
        return sp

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
    from services.semantics.mapper.config import ServiceConfig

    sets = {(k if "." in k else f"octree.{k}"): v for k, v in parse_sets(args.set).items()}
    return load_config(ServiceConfig, file=args.config, overrides=sets)


def cmd_build(args: argparse.Namespace) -> int:
    from common.datasets import Progress
    from services.semantics.mapper.evaluate import GT_LABEL, occupied_voxels
    from services.semantics.mapper.files import save_snapshot, write_ply
    from services.semantics.mapper.offline import build_map

    cfg = _mapper_config(args)
    if args.source:
        items, total, what = _source_items(args)
    else:
        items, total, what = _plant_items(args)
    progress = Progress("fused", total)
    om = build_map(items, cfg, progress.step)
    progress.done()
    snap = om.snapshot()
    save_snapshot(args.out, snap)
    st = om.mapper.tree.stats()
    print(f"{what}; {om.stats.fused} of {om.stats.frames} frames fused"
          + (f" ({om.stats.no_pose} without a pose)" if om.stats.no_pose else "")
          + (f" ({om.stats.mismatched} with labels of another size)" if om.stats.mismatched else ""))
    print(f"wrote {args.out}: {st.known_voxels} voxels ({st.occupied_voxels} occupied), "
          f"{st.memory_bytes / 1e6:.1f} MB in the tree")
    if args.ply:
        pts, names = occupied_voxels(snap.keys, snap.logodds, snap.resolution, snap.classes)
        write_ply(args.ply, pts, np.array([GT_LABEL.get(x, 3) for x in names], np.int32))
        print(f"wrote {len(pts)} voxel centroids to {args.ply}")
    return 0


def _plant_items(args: argparse.Namespace):
    from common.datasets import labels_from_ids
    from common.messages import Frame
    from sim.sequence import climb_sequence

    plant = args.plant or "dracaena"
    every = max(1, args.every)

    def items():
        n = 0
        for f in climb_sequence(plant, n_frames=args.frames, width=args.width, height=args.height,
                                seed=args.seed, noise=not args.no_noise):
            if f.seq % every or (args.limit is not None and n >= args.limit):
                continue
            n += 1
            frame = Frame(seq=f.seq, stamp_ns=f.stamp_ns, intrinsics=f.intrinsics, depth_scale=f.depth_scale,
                          depth=f.depth, rgb=f.rgb, source="sim")
            yield frame, f.T_world_camera, labels_from_ids(f.seq, f.stamp_ns, f.labels, backend="sim")

    total = -(-args.frames // every)
    return items(), (min(total, args.limit) if args.limit is not None else total), \
        f"simulated climb of {plant} (ground-truth poses and labels)"


def _source_items(args: argparse.Namespace):
    from common.datasets import DatasetError, LabelFolder, PoseMatcher, labels_from_ids, read_trajectory, source_from_args

    source = source_from_args(args)
    every = max(1, args.every)
    total = -(-len(source) // every)
    if args.limit is not None:
        total = min(total, args.limit)
    max_dt = args.max_dt_ms / 1e3

    # labels: a label folder, a segmenter, or the folder's own labels/
    label_folder, segmenter, label_what = None, None, ""
    if args.labels:
        label_folder = LabelFolder(args.labels)
        if source.folder is not None:
            label_folder.check(source.folder.names[::every][:total])
        label_what = f"labels from {label_folder.path}"
    elif args.segmenter:
        segmenter = _make_segmenter(args.segmenter, args.segmenter_set)
        label_what = f"labels by the {segmenter.name} segmenter"
    elif source.has_labels:
        label_what = "the folder's labels/"
    else:
        raise DatasetError(f"{args.source} has no labels/ folder: pass --labels DIR (e.g. stembot segment's "
                           "OUT/labels) or --segmenter NAME")

    # poses: a trajectory file, an offline SLAM run, or the source's ground truth
    by_seq = None
    if args.slam:
        by_seq = _slam_poses(source, args, every, total)
        pose_what = f"poses by SLAM ({args.slam})"
        traj = None
    elif args.poses:
        traj = read_trajectory(args.poses)
        pose_what = f"poses from {args.poses}"
    elif source.ground_truth:
        traj = source.ground_truth
        pose_what = "ground-truth poses"
    else:
        raise DatasetError(f"{args.source} has no ground-truth trajectory: pass --poses TRAJ.txt (TUM format, "
                           "e.g. from stembot slam run) or --slam BACKEND")

    find = PoseMatcher(traj, max_dt) if traj is not None else None

    def items():
        from services.semantics.segmenter.offline import label_frame

        own_labels = label_folder is None and segmenter is None
        for name, frame, ids in source.items(with_rgb=segmenter is not None, every=every, limit=args.limit,
                                             with_labels=own_labels):
            T = by_seq.get(frame.seq) if by_seq is not None else find(frame.stamp_ns)  # type: ignore[misc]
            if T is None:
                labels = None
            elif label_folder is not None:
                labels = label_folder.labels(frame, name)
            elif segmenter is not None:
                labels = label_frame(segmenter, frame)
            else:
                labels = labels_from_ids(frame.seq, frame.stamp_ns, ids)
            yield frame, T, labels

    return items(), total, f"{args.source}: {pose_what}, {label_what}"


def _make_segmenter(name: str, sets: list[str] | None):
    from common.config import load_config, parse_sets
    from services.semantics.segmenter.config import SegmenterConfig
    from services.semantics.segmenter.registry import make_segmenter

    overrides = parse_sets(sets)
    overrides["backend"] = name
    return make_segmenter(load_config(SegmenterConfig, overrides=overrides))


def _slam_poses(source, args: argparse.Namespace, every: int, total: int) -> dict:
    """Run a SLAM backend over the frames (all of them up to the last one fused); ``seq -> T``
    of every tracked frame, after the backend's loop closures. With ground truth, the SLAM world
    is anchored at the first frame's ground-truth pose, so the map compares with the truth."""
    import dataclasses

    from common.datasets import Progress, match_poses
    from services.slam.backend import make_backend
    from services.slam.config import resolve_config

    n_slam = min(len(source), total * every)
    frames = source.items(with_rgb=False, limit=n_slam, with_labels=False)
    _, first, _ = next(iter(source.items(with_rgb=False, limit=1, with_labels=False)))
    from services.slam.presets import choose_for_frames  # the one rule, as stembot slam run

    choice = choose_for_frames((f for _, f, _ in source.items(with_rgb=False, with_labels=False)),
                               source.folder.depth_range_m if source.folder is not None else None,
                               args.slam_preset)
    print(choice.message(), flush=True)
    preset = choice.name
    cfg = resolve_config(preset, overrides={"backend": args.slam})
    if source.ground_truth:
        T0 = match_poses([first.stamp_ns], source.ground_truth, args.max_dt_ms / 1e3)[0]
        if T0 is not None:
            cfg = dataclasses.replace(cfg, initial_pose=tuple(float(v) for v in T0.ravel()))
    backend = make_backend(cfg)
    progress = Progress(f"SLAM ({backend.name}, {preset})", n_slam)
    for _, frame, _ in frames:
        backend.process(frame)
        backend.trajectory_updates()  # offline: the final trajectory holds every correction
        progress.step()
    progress.done()
    return {int(seq): np.asarray(T, np.float64) for seq, _, T in backend.trajectory()}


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

