"""Segmenter benchmark: per-class IoU and frames/s of every backend available, per preset.

Two kinds of row, each marked with the split it comes from (``sim.splits``, docs/held-out.md):

- **crops** (tomato, pepper, cucumber), one row per crop: the climbs of that crop's scenes of
  ``--split`` (default ``held_out``: seeds, backgrounds and the ``d405_harsh`` noise profile that
  no parameter was tuned on), every ``--every``-th frame of ``--scene-frames``;
- **paper presets** (dracaena, olea, monstera, ficus): inspection views around the stems
  (several plants, several views each) and the climbing robot's own camera. These frames were
  looked at while the default backend was tuned, so their rows say ``tuning``.

IoU pools the pixels of all frames of a row, over all pixels and over the pixels with valid
depth (``valid``: the pixels the mapper fuses); frames/s times ``segment`` alone. Ground truth:
1 traversable stem (``trunk``), 2 obstacle (``leaves``), 3 other (background classes).
Targets (issue 20): traversable IoU >= 0.8 and obstacle IoU >= 0.85 on every held-out crop
scene; (issue 6) traversable IoU >= 0.85 on dracaena and olea, >= 0.7 on monstera and ficus.

    python -m bench.segmenter                      # table
    python -m bench.segmenter --json               # JSON list of flat rows
    python -m bench.segmenter --quick              # fewer frames (CI smoke)
    python -m bench.segmenter --plants tomato --split tuning      # one crop, its tuning scenes
    python -m bench.segmenter --plants tomato pepper cucumber --per-scene   # a row per scene too
    python -m bench.segmenter --samclip-weights /weights       # also the paper's SAM + CLIP
    python -m bench.segmenter --samclip-random     # SAM + CLIP code path, random weights: rate only

samclip needs its checkpoints; without them its rows say why it did not run. With
``--samclip-random`` it runs the published architecture sizes (SAM vit_b, CLIP ViT-B-32) with
random weights: its frames/s are real, its IoU meaningless (reported as NaN).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

PLANTS = ("dracaena", "olea", "monstera", "ficus")
CROPS = ("tomato", "pepper", "cucumber")   # sim.splits.CROPS (not imported: the parser stays light)


def _backends(args) -> dict:
    """name -> segmenter, or name -> str (why it is unavailable)."""
    from common.errors import StembotError
    from services.semantics.segmenter.config import SamClipConfig, SegmenterBackendConfig
    from services.semantics.segmenter.registry import make_segmenter

    out: dict = {}
    for name in args.backends:
        if name == "samclip" and args.samclip_random:
            out["samclip-random"] = _random_samclip()
            continue
        cfg = SegmenterBackendConfig(backend=name)
        if name == "samclip":
            cfg.samclip = SamClipConfig(weights_dir=args.samclip_weights or "")
        try:
            out[name] = make_segmenter(cfg)
        except StembotError as exc:
            out[name] = f"unavailable: {exc}"
    return out


def _random_samclip():
    try:
        import open_clip

        from services.semantics.segmenter.backends.samclip import SamClipSegmenter, make_mask_generator, resolve_device
        from services.semantics.segmenter.backends.samclip_models import build_clip, build_sam
        from services.semantics.segmenter.config import SamClipConfig
    except ImportError as exc:
        return f"unavailable: {exc}"
    device = resolve_device("auto")
    cfg = SamClipConfig(pred_iou_thresh=0.0, stability_score_thresh=0.0)
    sam = build_sam(seed=0).to(device)
    return SamClipSegmenter(cfg, make_mask_generator(sam, cfg), build_clip(seed=0).to(device),
                            open_clip.get_tokenizer("ViT-B-32"), device=device)


def _frame_sets(args, plant: str) -> list[tuple[str, str, list]]:
    """(views, split, frames) of one plant: a crop's scenes of ``args.split``, or a paper
    preset's inspection and climbing views (looked at while tuning: split "tuning")."""
    from services.semantics.segmenter.evaluate import climb_frames, render_frames, scene_frames

    if plant in CROPS:
        from sim import splits

        specs = splits.scenes(args.split, [plant])[:args.scenes]
        per = [(spec, list(scene_frames(spec, args.scene_frames, args.every))) for spec in specs]
        sets = [(f"climb x{len(specs)}", args.split, [f for _, fr in per for f in fr])]
        if args.per_scene:   # the targets hold per scene: one more row for each
            sets += [(_scene_label(spec), args.split, fr) for spec, fr in per]
        return sets
    sets = []
    if args.inspect_views:
        sets.append(("inspect", "tuning", list(render_frames(plant, args.seeds, args.inspect_views))))
    if args.climb_frames:
        sets.append(("climb", "tuning", list(climb_frames(plant, args.seeds[:1], args.climb_frames))))
    return sets


def _scene_label(spec) -> str:
    """A scene's row label: its seed, background and variant (the plant and split have columns)."""
    return "-".join([f"s{spec.seed}", spec.background] + [f"{k}={v}" for k, v in spec.overrides])


def run(args) -> list[dict]:
    from services.semantics.segmenter.evaluate import score

    backends = _backends(args)
    rows = []
    for plant in args.plants:
        for views, split, frames in _frame_sets(args, plant):
            for name, seg in backends.items():
                row = {"backend": name, "plant": plant, "views": views, "split": split, "frames": len(frames),
                       "iou_traversable": math.nan, "iou_obstacle": math.nan, "iou_other": math.nan,
                       "iou_valid_traversable": math.nan, "iou_valid_obstacle": math.nan,
                       "fps": math.nan, "s_per_frame": math.nan, "status": "ok"}
                if isinstance(seg, str):
                    row["status"] = seg
                else:
                    use = frames[:args.slow_frames] if name == "samclip-random" else frames
                    s = score(seg, use)
                    row.update(frames=s.frames, fps=round(s.fps, 4), s_per_frame=round(1.0 / s.fps, 3) if s.fps > 0 else math.nan)
                    if name == "samclip-random":
                        row["status"] = "random weights: rate only"
                    else:
                        row.update({f"iou_{k}": round(v, 4) for k, v in s.iou.items()})
                        row.update({f"iou_valid_{k}": round(s.iou_valid[k], 4) for k in ("traversable", "obstacle")})
                rows.append(row)
                print(f"# {name} {plant} {views} ({split}): done", file=sys.stderr, flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.segmenter", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--plants", nargs="+", default=list(CROPS + PLANTS), choices=CROPS + PLANTS)
    p.add_argument("--split", default="held_out", choices=("held_out", "tuning"),
                   help="which scenes of sim.splits the crop rows use (default held_out)")
    p.add_argument("--scenes", type=int, default=99, help="at most this many scenes per crop")
    p.add_argument("--scene-frames", type=int, default=60, help="frames of each crop scene's climb (default 60)")
    p.add_argument("--per-scene", action="store_true",
                   help="also one row per crop scene (the targets hold on every scene)")
    p.add_argument("--every", type=int, default=15, help="score every n-th of them (default 15: 4 per scene)")
    p.add_argument("--backends", nargs="+", default=["geometric", "colour", "samclip"])
    p.add_argument("--seeds", default="20,21,22", help="plant seeds (comma-separated; default 20,21,22)")
    p.add_argument("--inspect-views", type=int, default=4, help="inspection views per seed (default 4)")
    p.add_argument("--climb-frames", type=int, default=4, help="climbing-camera frames, first seed (default 4)")
    p.add_argument("--samclip-weights", metavar="DIR", help="directory with the SAM and CLIP checkpoints")
    p.add_argument("--samclip-random", action="store_true", help="run samclip with random weights (rate only)")
    p.add_argument("--slow-frames", type=int, default=2, help="frames per row for samclip-random (default 2)")
    p.add_argument("--quick", action="store_true", help="one seed, two views, two climbing frames")
    p.add_argument("--json", action="store_true", help="print the rows as a JSON list")
    args = p.parse_args(argv)
    args.seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    if args.quick:
        args.seeds, args.inspect_views, args.climb_frames = args.seeds[:1], 2, min(args.climb_frames, 2)
        args.scenes, args.scene_frames, args.every = 1, 16, 8
    rows = run(args)
    if args.json:   # NaN (not measured) becomes null: strict JSON has no NaN
        print(json.dumps([{k: None if isinstance(v, float) and math.isnan(v) else v for k, v in r.items()}
                          for r in rows]))
    else:
        from cli.format import table

        print(table(rows, ["backend", "plant", "views", "split", "frames", "iou_traversable", "iou_obstacle", "iou_other",
                           "iou_valid_traversable", "iou_valid_obstacle", "fps", "status"],
                    titles={"iou_traversable": "trav IoU", "iou_obstacle": "obst IoU", "iou_other": "other IoU",
                            "iou_valid_traversable": "trav valid", "iou_valid_obstacle": "obst valid",
                            "fps": "frames/s"}, floats=".3g", missing="-", max_width=90))
        print("valid: IoU over the pixels with valid depth (those the map fuses); split: held_out rows were never tuned on")
    return 0


if __name__ == "__main__":
    sys.exit(main())
