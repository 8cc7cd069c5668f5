"""``stembot map ...``: build, fetch, inspect, export and evaluate semantic OcTree maps.

Heavy modules (the simulator, scipy, zenoh) are imported inside the commands, so building the
``stembot`` parser stays fast.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

EXAMPLES = """\
examples:
  stembot map build --plant dracaena --frames 60 --out map.msgpack      # simulated climb, GT poses and labels
  stembot map eval --snapshot map.msgpack --gt dracaena                  # one-way Chamfer [mm]: all / traversable / obstacle
  stembot map eval --snapshot map.npz --gt plant_gt.ply --json           # GT from a labelled PLY (vertex property 'label')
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
    ev.add_argument("--gt", required=True, help="a simulated plant name (e.g. dracaena) or a labelled PLY file")
    ev.add_argument("--seed", type=int, default=0, help="plant seed (with a plant name)")
    ev.add_argument("--samples", type=int, default=400000, help="ground-truth surface samples (plant name)")
    ev.add_argument("--coverage-mm", type=float, default=5.0, help="distance for the coverage column")
    ev.add_argument("--json", action="store_true", help="print a JSON list of rows")

    ex = add("export", "write the occupied voxel centroids as a PLY coloured by class", cmd_export)
    ex.add_argument("--snapshot", required=True, help="snapshot file (.msgpack or .npz)")
    ex.add_argument("--ply", required=True, help="output PLY (binary; vertex property 'label': 1, 2, ...)")

    inf = add("info", "print what a snapshot file holds", cmd_info)
    inf.add_argument("--snapshot", required=True)

    bd = add("build", "map a simulated climb (ground-truth poses and labels) into a snapshot file", cmd_build)
    bd.add_argument("--plant", default="dracaena", help="simulated plant preset")
    bd.add_argument("--seed", type=int, default=0)
    bd.add_argument("--frames", type=int, default=60, help="frames of the climb to fuse")
    bd.add_argument("--every", type=int, default=1, help="fuse every n-th frame")
    bd.add_argument("--width", type=int, default=424)
    bd.add_argument("--height", type=int, default=240)
    bd.add_argument("--no-noise", action="store_true", help="exact depth (no D405 noise model)")
    bd.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override a tree setting, e.g. --set resolution=0.002")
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
        return pts, (v["label"].astype(np.int64) if "label" in v else None)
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


def cmd_build(args: argparse.Namespace) -> int:
    from common.config import load_config, parse_sets
    from services.semantics.mapper.config import OctreeConfig, ServiceConfig
    from services.semantics.mapper.files import save_snapshot, write_ply
    from services.semantics.mapper.mapper import Mapper
    from services.semantics.mapper.rays import Scan
    from sim.sequence import climb_sequence

    tree_cfg = load_config(OctreeConfig, overrides=parse_sets(args.set))
    mapper = Mapper(ServiceConfig(octree=tree_cfg), epoch=0)
    lut = np.full(256, -1, np.int8)
    lut[1], lut[2] = tree_cfg.classes.index("traversable"), tree_cfg.classes.index("obstacle")
    n = 0
    for f in climb_sequence(args.plant, n_frames=args.frames, width=args.width, height=args.height,
                            seed=args.seed, noise=not args.no_noise):
        if f.seq % max(1, args.every):
            continue
        k = f.intrinsics
        scan = Scan(f.depth.astype(np.float32) / np.float32(f.depth_scale), k.fx, k.fy, k.cx, k.cy,
                    f.T_world_camera, lut[f.labels], f.seq)
        mapper.tree.insert_scan(scan, changes=False)
        n += 1
        print(f"\rfused {n} frames", end="", file=sys.stderr)
    print(file=sys.stderr)
    snap = mapper.snapshot()
    save_snapshot(args.out, snap)
    st = mapper.tree.stats()
    print(f"wrote {args.out}: {st.known_voxels} voxels ({st.occupied_voxels} occupied), "
          f"{st.memory_bytes / 1e6:.1f} MB in the tree")
    if args.ply:
        from services.semantics.mapper.evaluate import GT_LABEL, occupied_voxels

        pts, names = occupied_voxels(snap.keys, snap.logodds, snap.resolution, snap.classes)
        write_ply(args.ply, pts, np.array([GT_LABEL.get(x, 3) for x in names], np.int32))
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

