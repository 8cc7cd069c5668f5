"""``stembot segmenter ...``: list backends, score one on simulated frames, write label pictures.

Heavy modules (the simulator, torch) are imported inside the commands, so building the
``stembot`` parser stays fast.
"""

from __future__ import annotations

import argparse
import json

EXAMPLES = """\
examples:
  stembot segmenter backends
  stembot segmenter eval --plant monstera --seeds 0,1,2 --views 4
  stembot segmenter eval --plant olea --backend colour --climb 4 --json
  stembot segmenter eval --plant ficus --backend samclip --set samclip.weights_dir=/weights
  stembot segmenter label --plant dracaena --views 3 --out /tmp/labels
  stembot sim export --plant olea --frames 30 --out olea_tum                    # a labelled folder
  stembot segment --source tum:olea_tum --backend geometric --out seg --gt olea_tum/labels
  stembot segment --source mcap:run.mcap --backend colour --out seg --every 10
  stembot segment --source tum:../shared/datasets/livingroom1_clean_micro --intrinsics 525,525,319.5,239.5 --out seg
"""

SEGMENT_EXAMPLES = """\
examples:
  stembot segment --source tum:olea_tum --backend geometric --out seg --gt olea_tum/labels
  stembot segment --source mcap:run.mcap --backend colour --out seg --every 10
  stembot segment --source tum:room --intrinsics 525,525,319.5,239.5 --depth-scale 1000 --out seg
  stembot map build --source tum:olea_tum --labels seg/labels --out olea.msgpack   # map the result

Writes OUT/labels/<frame>.png (8-bit: 0 none, 1 traversable, 2 obstacle, 3 other), OUT/confidence/
<frame>.png (16-bit, confidence x 65535) and OUT/segment.json; frames are named like the folder's
depth images (a recording's: capture time in seconds). With --gt (a labels/ folder named like the
frames, or a data-set folder holding one) it prints the per-class IoU over all pixels and over the
pixels with valid depth (those the mapper fuses). Folder format: docs/datasets.md.
"""


def add_arguments(subparsers: argparse._SubParsersAction) -> None:
    from cli.groups import command_group, subcommand

    _, sub = command_group(subparsers, "segmenter", "segmenter backends: list, evaluate on the simulator, picture labels",
                           "Segmenter tools.", EXAMPLES)

    b = subcommand(sub, "backends", "list the backends and whether each can start here", cmd_backends, EXAMPLES)
    _settings(b)

    ev = subcommand(sub, "eval", "per-class IoU and frames/s of a backend on simulated frames", cmd_eval, EXAMPLES)
    _frames(ev)
    ev.add_argument("--json", action="store_true", help="print one JSON object")

    lb = subcommand(sub, "label", "write RGB | ground truth | prediction pictures of simulated frames", cmd_label,
                    EXAMPLES)
    _frames(lb)
    lb.add_argument("--out", required=True, help="output directory (created)")

    add_segment_command(subparsers)


def add_segment_command(subparsers: argparse._SubParsersAction) -> None:
    """``stembot segment``: the backend on a data-set folder or a recording (``offline.py``)."""
    from common.datasets import source_arguments

    sg = subparsers.add_parser("segment", help="label every frame of a data-set folder or a recording",
                               description=SEGMENT_EXAMPLES + "\nRun a segmenter backend on recorded frames, offline.",
                               formatter_class=argparse.RawDescriptionHelpFormatter)
    source_arguments(sg)
    _settings(sg)
    sg.add_argument("--out", required=True, help="output directory (created): labels/, confidence/, segment.json")
    sg.add_argument("--gt", metavar="DIR", help="ground-truth labels/ folder (or a folder holding labels/): print IoU")
    sg.add_argument("--every", type=int, default=1, help="label every n-th frame (default 1)")
    sg.add_argument("--limit", type=int, help="label at most this many frames")
    sg.add_argument("--json", action="store_true", help="print one JSON object")
    sg.set_defaults(func=cmd_segment)


def _settings(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", default=None, help="geometric (default), colour, samclip")
    p.add_argument("--config", metavar="FILE", help="segmenter settings file (.toml, .json)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one segmenter setting, e.g. --set geometric.max_depth_m=0.4")


def _frames(p: argparse.ArgumentParser) -> None:
    _settings(p)
    p.add_argument("--plant", default="olea", help="simulator preset (dracaena, olea, monstera, ficus)")
    p.add_argument("--seeds", default="0", help="plant seeds, comma-separated (default 0)")
    p.add_argument("--views", type=int, default=4, help="inspection views per seed (default 4)")
    p.add_argument("--climb", type=int, default=0, help="also this many frames of the climbing robot's camera")


def _config(args: argparse.Namespace):
    from common.config import load_config, parse_sets
    from services.semantics.segmenter.config import SegmenterBackendConfig

    sets = parse_sets(getattr(args, "set", None))
    if args.backend:
        sets["backend"] = args.backend
    return load_config(SegmenterBackendConfig, file=args.config, env_prefix="STEMBOT_SEGMENTER_SEGMENTER__",
                       overrides=sets)


def _segmenter(args: argparse.Namespace):
    from services.semantics.segmenter.registry import make_segmenter

    return make_segmenter(_config(args))


def _load_frames(args: argparse.Namespace) -> list:
    from services.semantics.segmenter.evaluate import climb_frames, render_frames

    seeds = [int(s) for s in str(args.seeds).split(",") if s.strip()]
    frames = list(render_frames(args.plant, seeds, args.views)) if args.views else []
    if args.climb:
        frames += list(climb_frames(args.plant, seeds[:1], args.climb))
    return frames


def cmd_backends(args: argparse.Namespace) -> int:
    from common.errors import StembotError
    from services.semantics.segmenter.config import SegmenterBackendConfig
    from services.semantics.segmenter.registry import BACKENDS, DESCRIPTIONS, make_segmenter

    base = _config(args)
    for name in BACKENDS:
        try:
            make_segmenter(SegmenterBackendConfig(backend=name, geometric=base.geometric, samclip=base.samclip))
            state = "ready"
        except StembotError as exc:
            state = f"cannot start: {exc}"
        print(f"{name:10s} {DESCRIPTIONS[name]}\n{'':10s} {state}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from common.errors import StembotError
    from services.semantics.segmenter.evaluate import score

    try:
        seg = _segmenter(args)
        frames = _load_frames(args)
        s = score(seg, frames)
    except StembotError as exc:
        print(f"error: {exc}")
        return 2
    row = {"backend": seg.name, "plant": args.plant, "frames": s.frames, "fps": round(s.fps, 2),
           **{f"iou_{k}": round(v, 4) for k, v in s.iou.items()},
           **{f"iou_valid_depth_{k}": round(v, 4) for k, v in s.iou_valid.items()}}
    if args.json:
        print(json.dumps(row))
    else:
        print(f"{seg.name} on {args.plant}: {s.frames} frames, {s.fps:.2f} frames/s")
        print(f"  {'IoU':16s} {'all pixels':>10s} {'valid depth':>12s}")
        for k, v in s.iou.items():
            print(f"  IoU {k:12s} {v:10.3f} {s.iou_valid.get(k, float('nan')):12.3f}")
    return 0


def cmd_label(args: argparse.Namespace) -> int:
    from pathlib import Path

    import cv2
    import numpy as np

    from common.errors import StembotError
    from services.semantics.segmenter.vocabulary import to_gt_ids

    palette = np.array([[0, 0, 0], [220, 60, 40], [40, 190, 60], [140, 140, 140]], np.uint8)  # RGB
    try:
        seg = _segmenter(args)
        frames = _load_frames(args)
    except StembotError as exc:
        print(f"error: {exc}")
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        res = seg.segment(f.rgb, f.depth_m, f.intrinsics)
        pred = palette[to_gt_ids(res.classes, res.index)]
        conf = (np.dstack([res.confidence] * 3) * 255).astype(np.uint8)
        img = np.concatenate([f.rgb, palette[f.labels], pred, conf], axis=1)
        path = out / f"{args.plant}_{i:02d}.png"
        cv2.imwrite(str(path), img[:, :, ::-1])
        print(path)
    print("columns: RGB | ground truth | prediction (red trunk, green leaves, grey other) | confidence")
    return 0


def cmd_segment(args: argparse.Namespace) -> int:
    from pathlib import Path

    from common.datasets import Progress, source_from_args
    from services.semantics.segmenter.offline import LabelFolder, segment_source

    source = source_from_args(args)
    gt = LabelFolder(args.gt) if args.gt else None
    every = max(1, args.every)
    total = -(-len(source) // every)
    if args.limit is not None:
        total = min(total, args.limit)
    if gt is not None and source.folder is not None:
        gt.check(source.folder.names[::every][:total])
    seg = _segmenter(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = Progress(f"segment ({seg.name})", total)
    items = source.items(with_rgb=True, every=every, limit=args.limit, with_labels=False)
    run = segment_source(seg, items, out, gt, progress.step)
    progress.done()
    if args.json:
        print(json.dumps({"source": args.source, "out": str(out), **run.as_dict()}))
        return 0
    print(f"{seg.name} on {args.source}: {run.frames} frames, {run.fps:.2f} frames/s; wrote {out}/labels, "
          f"{out}/confidence")
    if run.iou:
        print(f"  {'IoU':16s} {'all pixels':>10s} {'valid depth':>12s}   (valid depth: the pixels the map fuses)")
        for k, v in run.iou.items():
            print(f"  IoU {k:12s} {v:10.3f} {run.iou_valid.get(k, float('nan')):12.3f}")
    return 0
