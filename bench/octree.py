"""Map fusion benchmark: this mapper's semantic OcTree against OctoMap 1.10 (octomap-python), side by side.

The same depth frames (a simulated D405 climb of a plant, ``sim.sequence.climb_sequence``, at
424x240 and 640x480) go into both at the same resolutions (2, 3 and 5 mm) and the same range
limit: ``octomap.OcTree.insertPointCloud(points, origin, maxrange)`` with every valid point in the
world frame, and ``SemanticOctree.insert_scan`` with 3-class vectors (traversable, obstacle,
free as the reference): every valid endpoint is a class hit (its ground-truth label where it is
a stem, obstacle elsewhere), so both do the same hit work, and every ray clears free space. The
two are timed frame by frame, alternately, so a busy machine slows both alike.

Rows (``--json`` prints them as a JSON list of flat objects), one per (size, resolution, impl):

- ``impl``: ``mapper`` (insertion only, as OctoMap), ``mapper+delta`` (also extracting the changed
  voxels with their new state for ``map/delta``, the service's real per-frame work), ``coarse``
  (the coarse free-space mode, ``octree.free_level`` = ``--free-level``, default 1), ``octomap``;
- ``fps``, ``points_per_s`` (valid depth points per second), ``cpu_ms_per_frame``: from the
  process CPU time of each insertion (robust to other jobs on a shared machine; both are
  single-threaded, except OpenCV's morphology, whose extra thread is counted against us), and
  ``wall_ms_per_frame``;
- ``memory_mb``: the tree's own accounting (OctoMap ``memoryUsage()``; ours: block table and
  slab capacity) after the last frame; ``known_voxels`` (leaf voxels, pruned nodes expanded);
- ``speedup`` (CPU time) and ``wall_speedup``: this row's rate over OctoMap's on the same frames;
  ``mem_ratio``: this row's memory over OctoMap's;
- ``agree`` (on the ``mapper`` row): the share of the voxels both know on which a binary
  (one-class, ``OctreeConfig.binary()``, fed the same scans untimed) tree makes OctoMap's
  free/occupied decision, ``occ_agree`` the share of OctoMap's occupied voxels it calls occupied;
  ``occ_kept`` (on the ``coarse`` row): the share of the exact tree's occupied voxels that the
  coarse tree calls occupied.

Accuracy (``--accuracy``): maps built from true poses and true labels through the offline
``stembot map build`` path (``services.semantics.mapper.offline.build_map``) on each scene of a
split of ``sim.splits`` (default ``held_out``: the figures to report; ``tuning`` rows say so),
each crop scene on its own row, with the defaults (``on``: artifact filter, ``common.depth_artifacts``,
and the noise-aware inverse sensor model, docs/mapper.md) and, as its peers ``certain`` (the
filter with every hit certain and no occupancy prior: the defaults before the sensor model), limit (``certain``
and no hits where the depth noise exceeds 0.75 voxel, ``fusion.max_hit_sigma_voxels``) and off (the
mapper before issue 20: every pixel fused, certain hits): one-way Chamfer mean / median / p95 [mm] of all occupied voxels to the plant, of
traversable voxels to the stems and obstacle voxels to the leaves, and coverage (the share of the
plant's ground-truth points within 5 mm of an occupied voxel: how much of the surface is kept).

    python -m bench.octree                     # table, 4 frames per size
    python -m bench.octree --accuracy --frames 120 --every 2      # held-out split, one row per scene
    python -m bench.octree --accuracy --split tuning --crops tomato --limit 2
    python -m bench.octree --json              # JSON rows
    python -m bench.octree --quick             # 2 frames, 424x240 only (CI smoke)
    python -m bench.octree --sizes 640x480 --res 3 --frames 8 --plant olea
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from cli.format import table as format_table


def sim_frames(plant: str, n: int, width: int, height: int, seed: int = 0, stride: int = 3) -> list:
    """``n`` frames of a simulated climb (every ``stride``-th, so the views differ)."""
    from sim.sequence import climb_sequence

    out = []
    for f in climb_sequence(plant, n_frames=n * stride, width=width, height=height, seed=seed, noise=True):
        if f.seq % stride == 0:
            out.append(f)
    return out


def _inputs(f, min_range: float):
    k = f.intrinsics
    depth = f.depth.astype(np.float32) / np.float32(f.depth_scale)
    valid = depth > min_range
    v, u = np.nonzero(valid)
    z = depth[v, u].astype(np.float64)
    cam = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], 1)
    T = f.T_world_camera
    pts = cam @ T[:3, :3].T + T[:3, 3]
    classes = np.where(f.labels == 1, 0, 1).astype(np.int8)  # stem: traversable, else obstacle
    return depth, classes, pts, int(valid.sum())


def octomap_leaves(tree, res: float) -> tuple[np.ndarray, np.ndarray]:
    """Every finest-level voxel an OctoMap tree knows (pruned leaves expanded) and its log-odds."""
    rows = [(*leaf.getCoordinate(), leaf.getSize(), leaf.getValue()) for leaf in tree.begin_leafs()]
    if not rows:
        return np.empty((0, 3), np.int64), np.empty(0, np.float32)
    a = np.asarray(rows, np.float64)
    n = np.rint(a[:, 3] / res).astype(np.int64)  # leaf edge in voxels (pruned leaves: 2, 4, ...)
    lo = np.floor((a[:, :3] - a[:, 3:4] / 2) / res + 0.5).astype(np.int64)
    idx, val = [], []
    for e in np.unique(n):  # one vectorised expansion per leaf size
        m = n == e
        g = np.stack(np.meshgrid(*(np.arange(e),) * 3, indexing="ij"), -1).reshape(-1, 3)
        idx.append((lo[m][:, None, :] + g[None]).reshape(-1, 3))
        val.append(np.repeat(a[m, 4], len(g)).astype(np.float32))
    return np.concatenate(idx), np.concatenate(val)


def agreement(ours, ref, res: float) -> tuple[float, float]:
    """(share of the voxels both trees know with the same free/occupied decision, share of
    OctoMap's occupied voxels that ours calls occupied); ``ours`` a binary (one-class) tree."""
    from services.semantics.mapper import octree_keys as K

    oi, ov = octomap_leaves(ref, res)
    mi, mv = ours.voxels()
    _, io, im = np.intersect1d(K.pack_voxels(oi), K.pack_voxels(mi), return_indices=True)
    occ_ref, occ_ours = ov[io] >= 0, mv[im, 0] >= 0  # OctoMap's isNodeOccupied: log-odds >= 0
    return float((occ_ref == occ_ours).mean()), float(occ_ours[occ_ref].mean()) if occ_ref.any() else 1.0


def occupied_kept(exact, coarse) -> float:
    """Share of the exact tree's occupied voxels that the coarse free-space tree calls occupied."""
    from services.semantics.mapper import octree_keys as K
    from services.semantics.mapper.logodds import decide

    ei, ev = exact.voxels()
    ci, cv = coarse.voxels()
    occ = K.pack_voxels(ei[decide(ev) > 0])
    if len(occ) == 0:
        return 1.0
    return float(np.isin(occ, K.pack_voxels(ci[decide(cv) > 0])).mean())


IMPLS = ("mapper", "mapper+delta", "coarse", "octomap")


def run_case(frames: list, res: float, max_range: float = 0.6, min_range: float = 0.03,
             free_level: int = 1) -> list[dict]:
    import octomap

    from services.semantics.mapper.config import OctreeConfig
    from services.semantics.mapper.octree import SemanticOctree
    from services.semantics.mapper.rays import Scan

    cfg = OctreeConfig(resolution=res, max_range=max_range, min_range=min_range)
    ours = SemanticOctree(cfg)
    ours_d = SemanticOctree(cfg)
    coarse = SemanticOctree(OctreeConfig(resolution=res, max_range=max_range, min_range=min_range,
                                         free_level=free_level))
    binary = SemanticOctree(OctreeConfig.binary(resolution=res, max_range=max_range, min_range=min_range))
    ref = octomap.OcTree(res)
    t = {impl: 0.0 for impl in IMPLS}  # wall time
    c = dict(t)  # process CPU time: on a shared machine it counts only our own work
    points = 0
    # warm-up (imports, compilation, first-call allocations) on throwaway trees
    d0, c0, _, _ = _inputs(frames[0], min_range)
    k = frames[0].intrinsics
    for wcfg in (cfg, coarse.cfg):
        SemanticOctree(wcfg).insert_scan(Scan(d0, k.fx, k.fy, k.cx, k.cy, frames[0].T_world_camera, c0))
    for f in frames:
        depth, classes, pts, n = _inputs(f, min_range)
        k = f.intrinsics
        scan = Scan(depth, k.fx, k.fy, k.cx, k.cy, f.T_world_camera, classes, f.seq)
        points += n
        for impl, fn in (("octomap", lambda: ref.insertPointCloud(pts, f.T_world_camera[:3, 3].copy(), max_range)),
                         ("mapper", lambda: ours.insert_scan(scan, changes=False)),
                         ("mapper+delta", lambda: ours_d.insert_scan(scan, changes=True)),
                         ("coarse", lambda: coarse.insert_scan(scan, changes=False))):
            w0, c0 = time.perf_counter(), time.process_time()
            fn()
            t[impl] += time.perf_counter() - w0
            c[impl] += time.process_time() - c0
        # untimed: the binary configuration, whose decisions are compared with OctoMap's
        binary.insert_scan(Scan(depth, k.fx, k.fy, k.cx, k.cy, f.T_world_camera, None, f.seq), changes=False)
    nf = len(frames)
    k = frames[0].intrinsics
    known_ref = sum(int(round(leaf.getSize() / res)) ** 3 for leaf in ref.begin_leafs())
    trees = {"mapper": ours, "mapper+delta": ours_d, "coarse": coarse}
    mem = {name: tr.stats().memory_bytes for name, tr in trees.items()}
    mem["octomap"] = ref.memoryUsage()
    known = {name: tr.stats().known_voxels for name, tr in trees.items()}
    known["octomap"] = known_ref
    agree, occ_agree = agreement(binary, ref, res)
    kept = occupied_kept(ours, coarse)
    rows = []
    for impl in IMPLS:
        rows.append({"size": f"{k.width}x{k.height}", "res_mm": round(res * 1e3, 1), "impl": impl, "frames": nf,
                     "fps": round(nf / c[impl], 2), "points_per_s": round(points / c[impl]),
                     "cpu_ms_per_frame": round(1e3 * c[impl] / nf, 1), "wall_ms_per_frame": round(1e3 * t[impl] / nf, 1),
                     "memory_mb": round(mem[impl] / 1e6, 2), "mem_ratio": round(mem[impl] / max(mem["octomap"], 1), 2),
                     "known_voxels": int(known[impl]),
                     "speedup": round(c["octomap"] / c[impl], 2), "wall_speedup": round(t["octomap"] / t[impl], 2),
                     "agree": round(agree, 4) if impl == "mapper" else None,
                     "occ_agree": round(occ_agree, 4) if impl == "mapper" else None,
                     "occ_kept": round(kept, 4) if impl == "coarse" else None})
    return rows


def scene_items(frames: list, every: int = 1):
    """(Frame, true pose, true labels) of every ``every``-th frame: what ``map build`` fuses."""
    from common.datasets import labels_from_ids
    from common.messages import Frame

    for f in frames[::every]:
        frame = Frame(seq=f.seq, stamp_ns=f.stamp_ns, intrinsics=f.intrinsics, depth_scale=f.depth_scale,
                      depth=f.depth, rgb=f.rgb, source="sim")
        yield frame, f.T_world_camera, labels_from_ids(f.seq, f.stamp_ns, f.labels, backend="sim")


def accuracy_case(spec, n_frames: int, every: int, configs: dict) -> list[dict]:
    """Rows for one scene: one per mapper configuration (name -> ``MapperConfig``)."""
    from services.semantics.mapper.evaluate import occupied_voxels, one_way_chamfer
    from services.semantics.mapper.offline import build_map
    from sim import splits

    frames = list(splits.sequence(spec, n_frames=n_frames))
    gt, gl = splits.gt_points(spec)
    rows = []
    for name, cfg in configs.items():
        t0 = time.process_time()
        om = build_map(scene_items(frames, every), cfg)
        cpu = time.process_time() - t0
        snap = om.snapshot()
        pts, names = occupied_voxels(snap.keys, snap.logodds, snap.resolution, snap.classes)
        by = {r.category: r for r in one_way_chamfer(pts, names, gt, gl)}
        row = {"split": spec.split, "crop": spec.plant, "scene": spec.name, "filter": name,
               "frames": om.stats.fused, "voxels": by["all"].voxels}
        for cat, short in (("all", "all"), ("traversable", "trav"), ("obstacle", "obst")):
            r = by[cat]
            row.update({f"{short}_mean": round(r.mean_mm, 2), f"{short}_median": round(r.median_mm, 2),
                        f"{short}_p95": round(r.p95_mm, 2), f"{short}_cov": round(r.coverage, 3)})
        pre = om.mapper.buffer.preprocess
        row["sigma_d_px"] = round(pre.sigma_px, 3)  # measured disparity noise (the prior if none)
        row["removed"] = round(pre.stats.removed_px / max(pre.stats.valid_px, 1), 3)  # share of valid pixels
        row["cpu_ms_per_frame"] = round(1e3 * cpu / max(om.stats.fused, 1), 1)
        rows.append(row)
    return rows


ACC_COLS = ["crop", "scene", "filter", "frames", "voxels", "all_mean", "all_median", "all_p95", "all_cov",
            "trav_mean", "trav_p95", "trav_cov", "obst_mean", "obst_p95", "obst_cov", "sigma_d_px", "removed", "cpu_ms_per_frame"]


def accuracy(args) -> int:
    from common.depth_artifacts import DepthArtifactConfig
    from services.semantics.mapper.config import FusionConfig, MapperConfig, OctreeConfig
    from sim import splits

    specs = splits.scenes(args.split, crops=args.crops.split(",") if args.crops else None)
    if args.scenes:
        want = [n.strip() for n in args.scenes.split(",") if n.strip()]
        missing = sorted(set(want) - {s.name for s in specs})
        if missing:
            raise SystemExit(f"--scenes: {', '.join(missing)} not in split {args.split!r}")
        specs = [s for s in specs if s.name in want]
    if args.limit:
        specs = specs[: args.limit]
    # on: the defaults (artifacts removed, noise averaged, measured sigma_d)
    filters = {"on": _defaults_with(args.set)}
    if not args.no_peer:
        # the defaults before the noise-aware sensor model: every hit certain, no occupancy prior
        filters["certain"] = MapperConfig(octree=OctreeConfig(prior=0.0), fusion=FusionConfig(noise_weighted_hits=False))
        # the former accuracy-first option: certain hits, none where the depth noise exceeds 0.75 voxel
        filters["limit"] = MapperConfig(octree=OctreeConfig(prior=0.0),
                                        fusion=FusionConfig(noise_weighted_hits=False, max_hit_sigma_voxels=0.75))
        # the mapper before issue 20: every depth pixel fused as it came
        filters["off"] = MapperConfig(octree=OctreeConfig(prior=0.0), fusion=FusionConfig(
            artifacts=DepthArtifactConfig(enabled=False), smooth=False, noise_weighted_hits=False))
    rows = []
    for spec in specs:
        rows.extend(accuracy_case(spec, args.frames, args.every, filters))
        if not args.json:
            print(table(rows[-len(filters):], ACC_COLS).split("\n", 2)[2] if len(rows) > len(filters)
                  else table(rows, ACC_COLS), flush=True)
    if args.json:
        print(json.dumps(rows))
    else:
        print()
        if args.split != "held_out":
            print(f"split {args.split!r}: scenes used for tuning, not figures to report")
        print(table(rows, ACC_COLS))
        for name in filters:
            sel = [r for r in rows if r["filter"] == name]
            worst = {k: max(r[k] for r in sel) for k in ("all_mean", "all_p95")}
            print(f"filter {name}: worst scene all_mean {worst['all_mean']} mm, all_p95 {worst['all_p95']} mm, "
                  f"lowest all_cov {min(r['all_cov'] for r in sel)}")
    return 0


def _defaults_with(sets: list[str] | None):
    """The mapper's defaults with ``--set KEY=VALUE`` overrides (bare keys are the tree's, as in
    ``stembot map build``), so a setting is measured through the same resolution of the config."""
    from common.config import load_config, parse_sets
    from services.semantics.mapper.config import MapperConfig

    overrides = {(k if "." in k else f"octree.{k}"): v for k, v in parse_sets(sets).items()}
    return load_config(MapperConfig, overrides=overrides)


def table(rows: list[dict], cols: list[str] | None = None) -> str:
    return format_table(rows, cols or ["size", "res_mm", "impl", "frames", "fps", "cpu_ms_per_frame",
                                       "wall_ms_per_frame", "memory_mb", "mem_ratio", "known_voxels", "speedup",
                                       "wall_speedup", "agree", "occ_agree", "occ_kept"],
                        align="right")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plant", default="dracaena", help="simulated plant preset")
    ap.add_argument("--frames", type=int, default=4, help="frames per image size (--accuracy: per scene, 120)")
    ap.add_argument("--sizes", default="424x240,640x480", help="comma-separated WxH")
    ap.add_argument("--res", default="2,3,5", help="comma-separated resolutions [mm]")
    ap.add_argument("--max-range", type=float, default=0.6, help="range limit of both trees [m]")
    ap.add_argument("--quick", action="store_true", help="2 frames, 424x240 only")
    ap.add_argument("--free-level", type=int, default=1, help="the coarse rows' octree.free_level (nodes of 2^l voxels)")
    ap.add_argument("--json", action="store_true", help="print a JSON list of rows")
    ap.add_argument("--accuracy", action="store_true", help="map accuracy per scene of a split (see above)")
    ap.add_argument("--split", default="held_out", choices=("held_out", "tuning", "paper"), help="--accuracy scenes")
    ap.add_argument("--crops", help="--accuracy: comma-separated crops (default all)")
    ap.add_argument("--limit", type=int, default=0, help="--accuracy: first N scenes only")
    ap.add_argument("--every", type=int, default=1, help="--accuracy: fuse every n-th frame")
    ap.add_argument("--scenes", help="--accuracy: comma-separated scene names of the split (default all)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="--accuracy: override a setting of the 'on' map, e.g. --set octree.prior=-2.0")
    ap.add_argument("--no-peer", action="store_true", help="--accuracy: skip the unfiltered map")
    args = ap.parse_args(argv)
    if args.accuracy:
        if args.frames == 4:
            args.frames = 120
        return accuracy(args)
    try:
        import octomap  # noqa: F401
    except ImportError:
        print("bench.octree needs octomap-python (pip install octomap-python)", file=sys.stderr)
        return 2
    sizes = ["424x240"] if args.quick else [s.strip() for s in args.sizes.split(",") if s.strip()]
    n = 2 if args.quick else args.frames
    rows = []
    for size in sizes:
        w, h = (int(x) for x in size.lower().split("x"))
        frames = sim_frames(args.plant, n, w, h)
        for r in (float(x) for x in args.res.split(",")):
            rows.extend(run_case(frames, r * 1e-3, args.max_range, free_level=args.free_level))
            n_impl = len(IMPLS)
            if not args.json:
                print(table(rows[-n_impl:]).split("\n", 2)[2] if len(rows) > n_impl else table(rows), flush=True)
    if args.json:
        print(json.dumps(rows))
    else:
        print()
        print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
