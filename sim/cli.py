"""``stembot sim ...``: render, inspect and export simulated plants.

The lead wires ``add_arguments`` into ``cli/main.py``; each subcommand sets ``func(args) -> int``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

EXAMPLES = """examples:
  stembot sim info --plant olea
  stembot sim render --plant olea --out out/olea
  stembot sim export --plant dracaena --frames 120 --out out/dracaena_tum
  stembot sim list
"""


def _plant_args(p: argparse.ArgumentParser) -> None:
    from .plants import list_plants

    p.add_argument("--plant", default="olea", help=f"preset: {', '.join(list_plants())}")
    p.add_argument("--seed", type=int, default=0, help="plant, noise and lighting seed (default 0)")


def _cam_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--width", type=int, default=424, help="D405 mode width (424..1280)")
    p.add_argument("--height", type=int, default=240, help="D405 mode height (240..720)")
    p.add_argument("--no-noise", action="store_true", help="exact depth, clean colour")
    p.add_argument("--no-background", action="store_true", help="no room behind the plant")


def add_arguments(subparsers) -> None:
    sim = subparsers.add_parser("sim", help="simulated plants, D405 and robot",
                                description="Simulated plants, a D405-like camera and the robot.\n\n" + EXAMPLES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = sim.add_subparsers(dest="sim_command", required=True)

    p = sub.add_parser("info", help="plant statistics",
                       description="Print height, stem diameters, junction angles and leaf count.\n\n"
                       "examples:\n  stembot sim info --plant olea\n  stembot sim info --plant ficus --json",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    _plant_args(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("render", help="a few RGB/depth/label images and top/side plots",
                       description="Climb the plant and write RGB, depth and label images of a few "
                       "frames, an overview picture and top/side plots of the ground truth.\n\n"
                       "examples:\n  stembot sim render --plant olea --out out/olea\n"
                       "  stembot sim render --plant monstera --out out/m --width 848 --height 480",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    _plant_args(p)
    _cam_args(p)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--images", type=int, default=4, help="frames to write (default 4)")
    p.add_argument("--stride", type=int, default=90, help="frames of climbing between images")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("export", help="a climbing sequence as a TUM RGB-D folder",
                       description="Write rgb/, depth/, labels/, rgb.txt, depth.txt, groundtruth.txt, "
                       "intrinsics.json and ground-truth cloud.ply / skeleton.ply.\n\n"
                       "examples:\n  stembot sim export --plant olea --frames 100 --out out/olea_tum\n"
                       "  stembot sim export --plant bench_junction90 --frames 300 --out out/j90 --depth-scale 10000",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    _plant_args(p)
    _cam_args(p)
    p.add_argument("--frames", type=int, default=100, help="number of frames (default 100)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    p.add_argument("--depth-scale", type=float, default=5000.0,
                   help="depth PNG units per metre (TUM: 5000, the default; D405 native: 10000)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("list", help="list plant presets", description="List the plant presets.\n\n"
                       "examples:\n  stembot sim list", formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=cmd_list)


def cmd_list(args) -> int:
    from .plants import list_plants

    print("\n".join(list_plants()))
    return 0


def cmd_info(args) -> int:
    from .plants import make_plant

    st = make_plant(args.plant, args.seed).stats()
    if args.json:
        print(json.dumps(st, indent=2))
        return 0
    for k, v in st.items():
        print(f"{k:26s} {v}")
    return 0


def _background(args):
    from .scene import Background

    return None if args.no_background else Background()


def cmd_render(args) -> int:
    import cv2

    from .export import export_ground_truth
    from .plants import make_plant
    from .sequence import climb_sequence
    from .views import overview, plan_plots, write_frame_images

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plant = make_plant(args.plant, args.seed)
    n = max(1, args.images) * max(1, args.stride)
    written = []
    for fr in climb_sequence(plant, n, args.width, args.height, args.seed, noise=not args.no_noise,
                             background=_background(args)):
        if fr.seq % max(1, args.stride) == 0:
            written += write_frame_images(out, f"{fr.seq:04d}", fr)
    cv2.imwrite(str(out / "overview.png"), overview(plant))
    plan_plots(plant, out / "plan.png")
    export_ground_truth(plant, out)
    print(f"wrote {len(written)} frame images, overview.png, plan.png, cloud.ply, skeleton.ply to {out}")
    return 0


def cmd_export(args) -> int:
    from .export import export_ground_truth, write_tum_rgbd
    from .plants import make_plant
    from .sequence import climb_sequence

    plant = make_plant(args.plant, args.seed)
    frames = climb_sequence(plant, args.frames, args.width, args.height, args.seed, fps=args.fps,
                            noise=not args.no_noise, background=_background(args))
    from common.datasets import Progress

    bar = Progress("rendering", args.frames)
    n = write_tum_rgbd(args.out, frames, depth_scale=args.depth_scale, progress=bar.step)
    bar.done()
    export_ground_truth(plant, args.out)
    print(f"wrote {n} frames to {args.out} (TUM RGB-D, depth {args.depth_scale:g} units/m)")
    return 0


def main(argv=None) -> int:
    """Stand-alone entry (``python -m sim.cli``) until the lead wires it into ``stembot``."""
    from common.errors import StembotError

    ap = argparse.ArgumentParser(prog="stembot")
    sub = ap.add_subparsers(dest="command", required=True)
    add_arguments(sub)
    args = ap.parse_args(argv)
    try:
        return int(args.func(args))
    except StembotError as e:
        print(f"error: {e}")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
