"""One-shot GPU timing of the PIN backend: frames/s at 424x240 and 640x480 on simulated frames.

Run once on a CUDA machine (prepared here, where there is no GPU)::

    python -m services.slam.pin.gpu_check                 # both resolutions, 60 frames each
    python -m services.slam.pin.gpu_check --frames 30 --stride 1 --json

It renders a climb beside the simulator's Dracaena stem with the D405 model (640x480 is a D405
mode too), runs the backend on full-resolution frames (stride 1 unless told) after two warm-up
frames, and prints one row per resolution: frames/s over the timed frames (CUDA synchronised),
ATE against the simulator's poses, the device name. The target is >= 15 frames/s on one GPU
(the paper ran PIN-SLAM at 5 Hz on an RTX 4080). Exits 2 when no CUDA device is present unless
``--allow-cpu`` is given (then it times the CPU, for a dry run of the script itself).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    eye, target, up = (np.asarray(a, float) for a in (eye, target, up))
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, eye
    return T


def render(width: int, height: int, n: int, seed: int = 0):
    from services.slam.backend import DepthFrame, Intrinsics
    from sim.camera import D405Camera
    from sim.plants import make_plant
    from sim.scene import make_scene

    scene = make_scene(make_plant("dracaena", seed))
    cam = D405Camera(width, height, noise=True, seed=seed)
    k = cam.intrinsics
    K = Intrinsics(k.fx, k.fy, k.cx, k.cy, k.width, k.height)
    frames, truth = [], []
    for i in range(n):
        a = 0.3 * np.sin(2 * np.pi * i / n)
        z = 0.25 + 0.0015 * i
        T = look_at([0.12 * np.cos(a), 0.12 * np.sin(a), z], [0.0, 0.0, z + 0.06])
        stamp = int(round(i * 1e9 / 30))
        frames.append(DepthFrame(i, stamp, K, cam.depth_scale, cam.render(scene, T).depth))
        truth.append((stamp, T))
    return frames, truth


def time_backend(width: int, height: int, n: int, stride: int, device: str) -> dict:
    import torch

    from services.slam.backend import make_backend
    from services.slam.config import PreprocessConfig, SlamConfig
    from services.slam.evaluation import evaluate

    frames, truth = render(width, height, n + 2)
    cfg = SlamConfig(backend="pin", preprocess=PreprocessConfig(pixel_stride=stride),
                     backend_options={"device": device})
    backend = make_backend(cfg)
    sync = torch.cuda.synchronize if backend.device.type == "cuda" else (lambda: None)
    for f in frames[:2]:  # the first frame's long fit and CUDA start-up are not the rate
        backend.process(f)
    sync()
    t0 = time.perf_counter()
    states = [backend.process(f).state.value for f in frames[2:]]
    sync()
    spent = time.perf_counter() - t0
    err = evaluate([(s, T) for _, s, T in backend.trajectory()], truth)
    name = torch.cuda.get_device_name(backend.device) if backend.device.type == "cuda" else "cpu"
    return {"resolution": f"{width}x{height}", "stride": stride, "frames": n,
            "fps": round(n / spent, 2), "ms_per_frame": round(1e3 * spent / n, 1),
            "ate_mm": round(err.ate_rmse_m * 1e3, 3), "tracked": states.count("ok") / n,
            "neural_points": len(backend.map), "device": name}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=60, help="timed frames per resolution (default 60)")
    ap.add_argument("--stride", type=int, default=1, help="pixel stride (default 1: every pixel)")
    ap.add_argument("--resolutions", nargs="+", default=["424x240", "640x480"])
    ap.add_argument("--allow-cpu", action="store_true", help="time the CPU when there is no GPU")
    ap.add_argument("--json", action="store_true", help="print the rows as one JSON list")
    args = ap.parse_args(argv)
    import torch

    if not torch.cuda.is_available() and not args.allow_cpu:
        print("no CUDA device: this check is for a GPU machine (use --allow-cpu for a dry run)",
              file=sys.stderr)
        return 2
    device = "cuda" if torch.cuda.is_available() else "cpu"
    rows = []
    for res in args.resolutions:
        w, h = (int(v) for v in res.lower().split("x"))
        rows.append(time_backend(w, h, args.frames, args.stride, device))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(rows))
    else:
        cols = list(rows[0])
        print("  ".join(cols))
        for r in rows:
            print("  ".join(str(r[c]) for c in cols))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
