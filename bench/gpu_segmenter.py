"""One-shot GPU check of the SAM + CLIP segmenter's rate at 424x240 and 640x480.

Run once on a CUDA machine (``bench/gpu_check.sh`` runs it after the PIN check)::

    python -m bench.gpu_segmenter                         # both resolutions, 20 timed frames
    python -m bench.gpu_segmenter --weights DIR           # the real checkpoints in DIR instead
    python -m bench.gpu_segmenter --tiny --allow-cpu --frames 1 --resolutions 424x240   # dry run

Without ``--weights`` the models have the published layouts (SAM vit_b, CLIP ViT-B-32) and
RANDOM weights: nothing is downloaded, so the figures are rates only, and every row says so.
Random SAM masks would fail SAM's quality filters and leave CLIP nothing to do, so the filters are
off in that mode: every proposal reaches CLIP, an upper bound on CLIP's share of the cost. Frames
are the simulated Dracaena climb (the D405 model), two warm-up frames first (CUDA start-up, cuDNN
autotuning). The target (issue 24): >= 5 frames/s on one GPU. Exits 2 when no CUDA device is
present unless ``--allow-cpu`` (then it times the CPU: a dry run, not a figure to report).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from cli.format import table


def _frames(plant: str, width: int, height: int, n: int):
    from sim.sequence import climb_sequence

    return list(climb_sequence(plant, n, width, height, seed=0))


def build(weights: str | None, tiny: bool, device: str, points_per_side: int = 16):
    """The segmenter under test: real checkpoints from ``weights``, else random published layouts."""
    import open_clip

    from services.semantics.segmenter.backends.samclip import SamClipSegmenter, load_samclip, make_mask_generator
    from services.semantics.segmenter.backends.samclip_models import build_clip, build_sam, tiny_clip, tiny_sam
    from services.semantics.segmenter.config import SamClipConfig

    if weights:
        return load_samclip(SamClipConfig(weights_dir=weights, device=device, points_per_side=points_per_side)), "checkpoints"
    cfg = SamClipConfig(device=device, pred_iou_thresh=0.0, stability_score_thresh=0.0, points_per_side=points_per_side)
    sam = (tiny_sam(0) if tiny else build_sam(seed=0)).to(device)
    clip = (tiny_clip(0) if tiny else build_clip(seed=0)).to(device)
    seg = SamClipSegmenter(cfg, make_mask_generator(sam, cfg), clip, open_clip.get_tokenizer("ViT-B-32"), device=device)
    return seg, "random weights (tiny test models)" if tiny else "random weights (vit_b + ViT-B-32 layouts)"


def run_one(seg, weights_label: str, plant: str, width: int, height: int, n: int, device: str) -> dict:
    import torch

    frames = _frames(plant, width, height, n + 2)
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    for f in frames[:2]:
        seg.segment(f.rgb, f.depth_m, f.intrinsics)
    sync()
    t0 = time.perf_counter()
    masks = 0
    for f in frames[2:]:
        r = seg.segment(f.rgb, f.depth_m, f.intrinsics)
        masks += int((r.index != 255).any())
    sync()
    spent = time.perf_counter() - t0
    return {"backend": "samclip", "weights": weights_label, "plant": plant, "resolution": f"{width}x{height}",
            "frames": n, "fps": round(n / spent, 2), "ms_per_frame": round(1e3 * spent / n, 1),
            "frames_with_labels": masks, "points_per_side": seg.config.points_per_side, "device": device,
            "gpu": torch.cuda.get_device_name(0) if device.startswith("cuda") else "cpu"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.gpu_segmenter", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=20, help="timed frames per resolution (default 20)")
    ap.add_argument("--resolutions", nargs="+", default=["424x240", "640x480"])
    ap.add_argument("--plant", default="dracaena")
    ap.add_argument("--weights", default=None, help="a folder with the SAM and CLIP checkpoints (default: random)")
    ap.add_argument("--points-per-side", type=int, default=16,
                    help="SAM's prompt grid (default 16, the backend's default)")
    ap.add_argument("--tiny", action="store_true", help="tiny random models (a dry run of this script)")
    ap.add_argument("--allow-cpu", action="store_true", help="run without CUDA (a dry run, not a figure)")
    ap.add_argument("--json", action="store_true", help="JSON rows instead of the table")
    args = ap.parse_args(argv)
    if args.frames < 1:
        ap.error("--frames must be >= 1")
    sizes = []
    for r in args.resolutions:
        try:
            w, h = (int(v) for v in r.lower().split("x"))
        except ValueError:
            ap.error(f"--resolutions: {r!r} is not WIDTHxHEIGHT")
        sizes.append((w, h))
    if args.weights and not Path(args.weights).is_dir():
        ap.error(f"--weights {args.weights}: no such folder")
    import torch

    device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu" and not args.allow_cpu:
        print("no CUDA device: this check measures a GPU (--allow-cpu for a dry run)", file=sys.stderr)
        return 2
    if args.points_per_side < 1:
        ap.error("--points-per-side must be >= 1")
    seg, label = build(args.weights, args.tiny, device, args.points_per_side)
    rows = []
    for w, h in sizes:
        rows.append(run_one(seg, label, args.plant, w, h, args.frames, device))
        print(f"[gpu_segmenter] {w}x{h}: {rows[-1]['fps']} frames/s", file=sys.stderr)
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(table(rows, ["backend", "weights", "resolution", "frames", "fps", "ms_per_frame",
                           "frames_with_labels", "gpu"]))
        print("target: >= 5 frames/s on one GPU; random weights measure the rate only")
    return 0


if __name__ == "__main__":
    sys.exit(main())
