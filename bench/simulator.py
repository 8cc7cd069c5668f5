"""Simulator throughput: scene build, render rate per D405 resolution, robot step rate.

examples:
  python -m bench.simulator
  python -m bench.simulator --json
  python -m bench.simulator --plants olea ficus --frames 60 --resolutions 424x240 848x480

Each row is flat (JSON list with --json). Rates are wall-clock on this machine, single process;
the renderer's ray casting uses every core Embree is given, the shading is numba (or numpy).
``cpu_ms_median`` is the CPU time (all threads) per frame, a figure that does not depend on how
busy the shared machine is.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

if __package__ in (None, ""):  # run as a file: make the repository root importable, not bench/
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path = [p for p in sys.path if os.path.abspath(p) != here]
    sys.path.insert(0, os.path.dirname(here))

import numpy as np  # noqa: E402

from cli.format import table  # noqa: E402


def bench_render(plant_name: str, modes, frames: int, seed: int = 0) -> list[dict]:
    from sim.camera import D405Camera
    from sim.plants import make_plant
    from sim.robot import RobotState, SimRobot
    from sim.scene import make_scene
    from sim.sequence import hold_pitch

    import open3d  # noqa: F401  (its first import costs ~1 s: not part of a scene build)

    rows = []
    t0 = time.perf_counter()
    plant = make_plant(plant_name, seed)
    t1 = time.perf_counter()
    scene = make_scene(plant, seed=seed)
    t2 = time.perf_counter()
    rows.append({"what": "build", "plant": plant_name, "resolution": "", "triangles": scene.n_triangles,
                 "plant_ms": round((t1 - t0) * 1e3, 1), "scene_ms": round((t2 - t1) * 1e3, 1)})
    robot = SimRobot(plant, RobotState(0, 0.05, 0.0, None), seed=seed, scene=scene)
    poses = []
    for _ in range(frames):
        for _ in range(3):
            robot.step(1 / 90, 1.0, 0.2, hold_pitch(robot))
        poses.append(robot.camera_pose())
    for w, h in modes:
        cam = D405Camera(w, h, seed=seed)
        cam.render(scene, poses[0])  # warm-up
        ts, cpu = [], []
        for T in poses:
            a, c = time.perf_counter(), time.process_time()
            cam.render(scene, T)
            ts.append(time.perf_counter() - a)
            cpu.append(time.process_time() - c)
        rays = np.zeros((w * h, 6), np.float32)
        rays[:, :3] = poses[0][:3, 3]
        rays[:, 3:] = cam._dirs @ poses[0][:3, :3].T.astype(np.float32)
        cs = []
        for _ in range(max(3, frames // 4)):
            a = time.perf_counter()
            scene.cast(rays)
            cs.append(time.perf_counter() - a)
        ts = np.array(ts)
        rows.append({"what": "render", "plant": plant_name, "resolution": f"{w}x{h}",
                     "fps": round(1.0 / ts.mean(), 1), "ms_median": round(float(np.median(ts)) * 1e3, 2),
                     "ms_p90": round(float(np.quantile(ts, 0.9)) * 1e3, 2),
                     # CPU time of all threads per frame: what the frame costs when the machine
                     # is shared (wall time then depends on the others' load).
                     "cpu_ms_median": round(float(np.median(cpu)) * 1e3, 2),
                     "raycast_ms_median": round(float(np.median(cs)) * 1e3, 2)})
    n = 3000
    a = time.perf_counter()
    for _ in range(n):
        robot.step(1 / 90, 1.0, 0.2, hold_pitch(robot))
    el = time.perf_counter() - a
    rows.append({"what": "robot_step", "plant": plant_name, "resolution": "",
                 "steps_per_s": round(n / el, 1), "realtime_factor_90hz": round(n / el / 90.0, 1)})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plants", nargs="+", default=["olea", "bench_junction90"])
    ap.add_argument("--resolutions", nargs="+", default=["424x240", "640x480", "848x480", "1280x720"])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--json", action="store_true", help="print a JSON list of flat rows")
    args = ap.parse_args(argv)
    modes = [tuple(int(x) for x in r.lower().split("x")) for r in args.resolutions]
    rows = []
    for p in args.plants:
        rows += bench_render(p, modes, args.frames)
    if args.json:
        print(json.dumps(rows))
    else:
        print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
