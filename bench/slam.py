"""SLAM benchmark: this project's fast backend against KISS-ICP and small_gicp odometry.

All three run in one process on the same frames of each sequence (simulated climbs with the
D405 noise model, and the living-room sequence where present), each from the same depth ->
points conversion (range limits and pixel stride of the preset), and report frames/s (time spent
from depth image to pose, single process, ``--threads`` worker threads) and ATE / RPE against
ground truth (``services.slam.evaluation``, checked against evo in the tests). ``fps`` is wall
time; ``cpu_fps`` is frames per CPU-second of the process (all threads), which stays comparable
when other jobs share the machine.

Peers, tuned for close range (see docs/slam.md for the choice):
- KISS-ICP (``kiss_icp.kiss_icp.KissICP``): point-to-point ICP against a voxel-hash map with its
  adaptive threshold; voxel size and thresholds scaled from LiDAR metres to the D405's centimetres.
- small_gicp odometry: the library's own odometry recipe (README example "odometry"): VGICP of each
  downsampled frame against an incremental Gaussian voxel map, constant-velocity initial guess.

The crop scenes come from the simulator's split (``sim.splits``, ``docs/held-out.md``): parameters
are tuned on ``--split tuning`` only, figures reported on ``--split held_out`` (the harsh D405
profile, in-range walls and curtains, seeds no tuning scene has); every row says its split, and
``ate_vs_sg`` is the row's ATE over small_gicp's on the same frames (<= 1: at or below it).

examples:
  python -m bench.slam --split held_out                  # every held-out crop scene, one row each
  python -m bench.slam --split tuning --crops tomato --frames 60
  python -m bench.slam                                   # four plants + two bench stems
  python -m bench.slam --sequences sim:dracaena --frames 120 --json
  python -m bench.slam --sequences tum:../shared/datasets/livingroom1_clean_micro
  python -m bench.slam --cache /tmp/slam-frames          # keep rendered frames between runs
  python -m bench.slam --sequences sim:dracaena sim:olea --frames 30 --methods fast pin kiss-icp small_gicp
  python -m bench.slam --sequences sim:dracaena sim:olea --frames 120 --methods fast pin --pin-seeds 0 1 2

``--methods pin`` adds the PIN-SLAM-style backend (``services/slam/pin``, ~1 frame/s on a CPU,
so use few ``--frames``; on a GPU machine ``bench/gpu_pin.sh`` times it at full resolution).
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from cli.format import table
from common.errors import StembotError
from services.slam.config import SlamConfig, preset_config
from services.slam.evaluation import EvaluationError, evaluate
from services.slam.fast_backend import FastBackend
from services.slam.preprocess import DepthProjector
from services.slam.sources import FrameSource, open_source

LIVINGROOM = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "livingroom1_clean_micro"
DEFAULT_SEQUENCES = ["sim:dracaena", "sim:olea", "sim:monstera", "sim:ficus", "sim:bench_20mm",
                     "sim:bench_junction90"]


# ----------------------------------------------------------------------------------------- peers
class KissIcpOdometry:
    """KISS-ICP with lengths scaled to the sensing range (``scale`` = the preset's voxel)."""

    name = "kiss-icp"

    def __init__(self, cfg: SlamConfig) -> None:
        from kiss_icp.config import KISSConfig
        from kiss_icp.config.config import AdaptiveThresholdConfig, DataConfig, MappingConfig
        from kiss_icp.kiss_icp import KissICP

        p = cfg.preprocess
        v = p.voxel_m * 1.25  # KISS registers at 1.5 v and maps at 0.5 v: ~ our 4 mm source
        kcfg = KISSConfig(
            data=DataConfig(max_range=p.max_range_m, min_range=p.min_range_m, deskew=False),
            mapping=MappingConfig(voxel_size=v, max_points_per_voxel=20),
            adaptive_threshold=AdaptiveThresholdConfig(initial_threshold=cfg.registration.max_correspondence_m,
                                                       min_motion_th=p.voxel_m * 0.1),
        )
        kcfg.registration.max_num_threads = cfg.registration.num_threads
        self.odom = KissICP(kcfg)

    def __call__(self, points: np.ndarray, stamp_ns: int) -> np.ndarray:
        self.odom.register_frame(points, np.zeros(len(points)))
        return self.odom.last_pose.copy()


class SmallGicpOdometry:
    """small_gicp's odometry recipe: VGICP frame-to-model with a constant-velocity guess."""

    name = "small_gicp"

    def __init__(self, cfg: SlamConfig) -> None:
        import small_gicp

        self.sg = small_gicp
        self.down = cfg.preprocess.voxel_m
        self.threads = cfg.registration.num_threads
        self.map = small_gicp.GaussianVoxelMap(self.down * 2.5)
        self.map.set_lru(horizon=100, clear_cycle=10)
        self.max_corr = cfg.registration.max_correspondence_m
        self.T = np.eye(4)
        self.delta = np.eye(4)

    def __call__(self, points: np.ndarray, stamp_ns: int) -> np.ndarray:
        cloud, _ = self.sg.preprocess_points(points, self.down, num_neighbors=10, num_threads=self.threads)
        if self.map.size() == 0:
            self.map.insert(cloud)
            return self.T.copy()
        res = self.sg.align(self.map, cloud, self.T @ self.delta, max_correspondence_distance=self.max_corr,
                            num_threads=self.threads)
        T = res.T_target_source
        self.delta = np.linalg.inv(self.T) @ T
        self.T = T
        self.map.insert(cloud, T)
        return T.copy()


def run_peer(make: Callable[[SlamConfig], Callable[[np.ndarray, int], np.ndarray]], cfg: SlamConfig,
             frames: list) -> tuple[list[tuple[int, np.ndarray]], float]:
    projector = DepthProjector(cfg.preprocess)
    odom = make(cfg)
    traj, spent = [], 0.0
    c0 = time.process_time()
    for f in frames:
        t0 = time.perf_counter()
        T = odom(projector.points(f), f.stamp_ns)
        spent += time.perf_counter() - t0
        traj.append((int(f.stamp_ns), T))
    cpu = time.process_time() - c0
    return traj, len(frames) / spent if spent > 0 else float("inf"), {"cpu_fps": _rate(len(frames), cpu)}


def _rate(n: int, seconds: float) -> float:
    return round(n / seconds, 1) if seconds > 0 else float("inf")


def run_ours(cfg: SlamConfig, frames: list, backend_name: str = "fast") -> tuple[list[tuple[int, np.ndarray]], float, dict]:
    """One of our backends through the same interface the service uses (``fast`` or ``pin``)."""
    from services.slam.backend import make_backend
    from services.slam.replay import run_backend

    backend = FastBackend(cfg) if backend_name == "fast" else make_backend(replace(cfg, backend=backend_name))
    c0 = time.process_time()
    r = run_backend(backend, frames)
    cpu = time.process_time() - c0
    return r.trajectory, r.fps, {"cpu_fps": _rate(len(frames), cpu), "tracked": round(r.tracked_fraction, 3),
                                 "loops": r.loop_closures, "keyframes": len(backend.keyframes())}


# ------------------------------------------------------------------------------------------ main
def load_frames(spec: str, n: int | None, cache: Path | None) -> tuple[list, list, str]:
    key = spec.replace("/", "_").replace(":", "_") + f"_{n}"
    if cache is not None and (cache / f"{key}.pkl").is_file():
        with open(cache / f"{key}.pkl", "rb") as fh:
            return pickle.load(fh)
    simulated = spec.startswith(("sim:", "scene:"))
    kw = {"frames": n} if simulated and n else {}
    src: FrameSource = open_source(spec, **kw)
    frames = list(src.frames())
    if n and not simulated:
        frames = frames[:n]
    out = (frames, src.ground_truth or [], src.preset)
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        with open(cache / f"{key}.pkl", "wb") as fh:
            pickle.dump(out, fh)
    return out


def bench(sequences: Iterable[str], n: int | None, threads: int, cache: Path | None,
          methods: list[str], pin_seeds: list[int] | None = None) -> list[dict]:
    rows = []
    for spec in sequences:
        frames, gt, preset = load_frames(spec, n, cache)
        cfg = preset_config(preset)
        cfg = replace(cfg, registration=replace(cfg.registration, num_threads=threads))
        runs = {}
        if "fast" in methods:
            runs["fast"] = run_ours(cfg, frames)
        if "pin" in methods:  # a few frames/s on a CPU: bench it with --frames 30-120
            seeds = pin_seeds or [0]
            for seed in seeds:  # PIN's result depends on its seed (initialisation, sampling)
                name = "pin" if len(seeds) == 1 else f"pin:s{seed}"
                runs[name] = run_ours(replace(cfg, pin=replace(cfg.pin, seed=seed)), frames, "pin")
        if "kiss-icp" in methods:
            runs["kiss-icp"] = run_peer(KissIcpOdometry, cfg, frames)
        if "small_gicp" in methods:
            runs["small_gicp"] = run_peer(SmallGicpOdometry, cfg, frames)
        for name, (traj, fps, extra) in runs.items():
            row = {"sequence": spec, "method": name, "frames": len(frames), "fps": round(fps, 1)}
            try:
                e = evaluate(traj, gt)
                row.update(ate_mm=round(e.ate_rmse_m * 1e3, 3), rpe_mm=round(e.rpe_trans_rmse_m * 1e3, 4),
                           rpe_deg=round(e.rpe_rot_rmse_deg, 4), matched=e.matched)
            except EvaluationError as exc:
                row.update(ate_mm=None, rpe_mm=None, rpe_deg=None, matched=0, error=str(exc))
            row.update(extra)
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
        seeded = [r for r in rows if r["sequence"] == spec and r["method"].startswith("pin:s")]
        if seeded and all(r.get("ate_mm") is not None for r in seeded):
            rows.append({"sequence": spec, "method": f"pin:mean{len(seeded)}", "frames": len(frames),
                         "ate_mm": round(float(np.mean([r["ate_mm"] for r in seeded])), 3),
                         "rpe_mm": round(float(np.mean([r["rpe_mm"] for r in seeded])), 4),
                         "rpe_deg": round(float(np.mean([r["rpe_deg"] for r in seeded])), 4)})
        seq_rows = [r for r in rows if r["sequence"] == spec]
        split = split_of(spec)
        for ref_name, col in (("fast", "ate_vs_fast"), ("small_gicp", "ate_vs_sg")):
            ref = next((r.get("ate_mm") for r in seq_rows if r["method"] == ref_name), None)
            for r in seq_rows:
                r[col] = round(r["ate_mm"] / ref, 2) if ref and r.get("ate_mm") is not None else None
        for r in seq_rows:
            r["split"] = split
    return rows


def split_of(spec: str) -> str:
    """The split a sequence belongs to: a ``scene:`` spec's own, else "-" (not a split scene)."""
    if not spec.startswith("scene:"):
        return "-"
    from sim import splits

    return splits.find(spec.partition(":")[2]).split


def split_sequences(split: str, crops: list[str] | None) -> list[str]:
    """``scene:NAME`` specs of every scene of ``split`` (optionally only ``crops``)."""
    from sim import splits

    return [f"scene:{s.name}" for s in splits.scenes(split, crops)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequences", nargs="+", help="source specs (default: plants, bench stems, living room)")
    ap.add_argument("--frames", type=int, default=240,
                    help="frames per simulated sequence (default 240; the split scenes are 120 frames in the docs)")
    ap.add_argument("--threads", type=int, default=1,
                    help="worker threads for every method (default 1: see docs/slam.md)")
    ap.add_argument("--methods", nargs="+", default=["fast", "kiss-icp", "small_gicp"],
                    help="fast, pin, kiss-icp, small_gicp (pin is slow on a CPU: use few --frames)")
    ap.add_argument("--split", choices=("tuning", "held_out", "paper"),
                    help="run every scene of this split of sim.splits (one row per scene and method)")
    ap.add_argument("--crops", nargs="+", help="with --split: only these plants")
    ap.add_argument("--cache", type=Path, help="folder to keep rendered frames between runs")
    ap.add_argument("--pin-seeds", type=int, nargs="+", metavar="SEED",
                    help="run pin once per seed (rows pin:sK) and add their mean (pin:meanN)")
    ap.add_argument("--json", action="store_true", help="print the rows as one JSON list")
    args = ap.parse_args(argv)
    if args.crops and not args.split:
        ap.error("--crops needs --split")
    if args.split:
        try:
            seqs = split_sequences(args.split, args.crops) + (args.sequences or [])
        except StembotError as exc:  # sim's SimError: an unknown crop for that split
            ap.error(str(exc))
    else:
        seqs = args.sequences or DEFAULT_SEQUENCES + ([f"tum:{LIVINGROOM}"] if LIVINGROOM.is_dir() else [])
    rows = bench(seqs, args.frames, args.threads, args.cache, args.methods, args.pin_seeds)
    if args.json:
        print(json.dumps(rows))
    else:
        print(table(rows, ["sequence", "split", "method", "frames", "matched", "cpu_fps", "ate_mm", "ate_vs_sg",
                           "ate_vs_fast", "rpe_mm", "rpe_deg", "tracked", "loops"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
