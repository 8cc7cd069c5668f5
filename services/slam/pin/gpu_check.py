"""One-shot GPU check of the PIN backend: frames/s at 424x240 and 640x480, and ATE against the
fast backend, on the benchmark's simulated plant climbs.

Run once on a CUDA machine (``bench/gpu_pin.sh`` wraps it)::

    python -m services.slam.pin.gpu_check                      # both resolutions, 60 frames
    python -m services.slam.pin.gpu_check --frames 30 --plants dracaena olea --json
    python -m services.slam.pin.gpu_check --frames 5 --allow-cpu --resolutions 424x240   # dry run

Per plant and resolution it renders the climb of ``bench/slam.py`` (``sim:PLANT``: the robot,
the D405 model with its noise, ``frames`` frames at 30 frames/s, 424x240 or 640x480, both D405
modes), runs the PIN backend on every pixel (``--stride 1`` unless told) after two warm-up frames,
and prints one row: frames/s over the timed frames (CUDA synchronised; the warm-up frames hold
the long first fit and CUDA's start-up), ATE RMSE of PIN against the simulator's poses, and the
fast backend's ATE on the same frames at the same stride for reference. The targets (issue 12):
>= 15 frames/s on one GPU (the paper ran PIN-SLAM at 5 Hz on an RTX 4080) and ATE no worse than
the fast backend's. Exits 2 when no CUDA device is present unless ``--allow-cpu`` is given
(then it times the CPU: a dry run of the script, not a measurement to report).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace


def run_one(plant: str, width: int, height: int, n: int, stride: int, device: str) -> dict:
    import torch

    from services.slam.backend import make_backend
    from services.slam.config import preset_config
    from services.slam.evaluation import evaluate
    from services.slam.replay import run_backend
    from services.slam.sources import open_source

    src = open_source(f"sim:{plant}", frames=n + 2, width=width, height=height)
    frames, truth = list(src.frames()), src.ground_truth or []
    cfg = preset_config(src.preset)
    cfg = replace(cfg, preprocess=replace(cfg.preprocess, pixel_stride=stride))
    pin = make_backend(replace(cfg, backend="pin", pin=replace(cfg.pin, device=device)))
    cuda = pin.device.type == "cuda"
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    for f in frames[:2]:
        pin.process(f)
    sync()
    t0 = time.perf_counter()
    states = [pin.process(f).state.value for f in frames[2:]]
    sync()
    spent = time.perf_counter() - t0
    ate = evaluate([(s, T) for _, s, T in pin.trajectory()], truth).ate_rmse_m
    fast = run_backend(make_backend(replace(cfg, backend="fast")), frames)
    fast_ate = evaluate(fast.trajectory, truth).ate_rmse_m
    return {"plant": plant, "resolution": f"{width}x{height}", "stride": stride, "frames": n,
            "fps": round(n / spent, 2), "ms_per_frame": round(1e3 * spent / n, 1),
            "ate_mm": round(ate * 1e3, 3), "fast_ate_mm": round(fast_ate * 1e3, 3),
            "ate_ratio": round(ate / fast_ate, 2) if fast_ate > 0 else None,
            "tracked": round(states.count("ok") / n, 3), "neural_points": len(pin.map),
            "device": torch.cuda.get_device_name(pin.device) if cuda else "cpu"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=60, help="timed frames per run (default 60)")
    ap.add_argument("--stride", type=int, default=1, help="pixel stride (default 1: every pixel)")
    ap.add_argument("--resolutions", nargs="+", default=["424x240", "640x480"])
    ap.add_argument("--plants", nargs="+", default=["dracaena"], help="simulated plants (default dracaena)")
    ap.add_argument("--allow-cpu", action="store_true", help="time the CPU when there is no GPU (dry run)")
    ap.add_argument("--json", action="store_true", help="print the rows as one JSON list")
    args = ap.parse_args(argv)
    import torch

    if not torch.cuda.is_available() and not args.allow_cpu:
        print("no CUDA device: this check is for a GPU machine (use --allow-cpu for a dry run)",
              file=sys.stderr)
        return 2
    if not torch.cuda.is_available():
        torch.set_num_threads(1)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    rows = []
    for plant in args.plants:
        for res in args.resolutions:
            w, h = (int(v) for v in res.lower().split("x"))
            rows.append(run_one(plant, w, h, args.frames, args.stride, device))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(rows))
    else:
        cols = list(rows[0])
        widths = [max(len(c), *(len(str(r[c])) for r in rows)) for c in cols]
        print("  ".join(c.ljust(w) for c, w in zip(cols, widths)))
        for r in rows:
            print("  ".join(str(r[c]).ljust(w) for c, w in zip(cols, widths)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
