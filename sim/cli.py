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
  stembot sim export --scene pepper-s100-wall25-d405_harsh --frames 120 --out out/pepper_held_out
  stembot sim export --plant cucumber --set support=post --background curtain_striped --noise d405_harsh --out out/c
  stembot sim list
"""


def _plant_args(p: argparse.ArgumentParser) -> None:
    from .plants import list_plants

    p.add_argument("--plant", default="olea", help=f"preset: {', '.join(list_plants())}")
    p.add_argument("--seed", type=int, default=0, help="plant, noise and lighting seed (default 0)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="preset override, repeatable (stem_colour=brown, stem_diameter_mm=6, support=post)")
    p.add_argument("--pests", type=float, default=0.0, metavar="DENSITY",
                   help="pest groups per dm^2 of leaf (sim/pests.py, docs/detector.md); default 0: none")
    p.add_argument("--pest-seed", type=int, default=None, help="pest placement seed (default: --seed)")


def _with_pests(plant, args):
    """The plant with ``--pests`` pests on it (unchanged without the option)."""
    if not getattr(args, "pests", 0.0):
        return plant
    from .pests import PestConfig, with_pests

    seed = args.seed if args.pest_seed is None else args.pest_seed
    return with_pests(plant, PestConfig(density=args.pests, seed=seed))


def _write_pests(plant, out) -> str:
    """``pests.json`` (the ground truth of every pest) next to an export; '' without pests."""
    if plant.pests is None:
        return ""
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / "pests.json").write_text(json.dumps([p.as_dict() for p in plant.pests.pests], indent=1))
    return ", pests.json"


def _cam_args(p: argparse.ArgumentParser) -> None:
    from common import d405

    p.add_argument("--width", type=int, default=d405.DEFAULT_MODE[0], help="D405 mode width (424..1280)")
    p.add_argument("--height", type=int, default=d405.DEFAULT_MODE[1], help="D405 mode height (240..720)")
    p.add_argument("--no-noise", action="store_true", help="exact depth, clean colour")
    p.add_argument("--no-background", action="store_true", help="no room behind the plant")


def _command(sub, name: str, help: str, description: str, *examples: str) -> argparse.ArgumentParser:
    """One ``stembot sim`` subcommand, its description followed by its examples."""
    text = description + "\n\nexamples:\n" + "\n".join(f"  {e}" for e in examples)
    return sub.add_parser(name, help=help, description=text, formatter_class=argparse.RawDescriptionHelpFormatter)


def _scene_args(p: argparse.ArgumentParser, noise: str | None, background_help: str) -> None:
    """What a command that renders a plant's scene takes: the plant, the camera, the background
    and the depth noise."""
    from .depth_model import NOISE_PROFILES
    from .scene import BACKGROUNDS

    _plant_args(p)
    _cam_args(p)
    p.add_argument("--background", choices=list(BACKGROUNDS), default=None, help=background_help)
    p.add_argument("--noise", choices=list(NOISE_PROFILES), default=noise, help="D405 depth-noise profile")


def add_arguments(subparsers) -> None:
    sim = subparsers.add_parser("sim", help="simulated plants, D405 and robot",
                                description="Simulated plants, a D405-like camera and the robot.\n\n" + EXAMPLES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = sim.add_subparsers(dest="sim_command", required=True)

    p = _command(sub, "info", "plant statistics", "Print height, stem diameters, junction angles and leaf count.",
                 "stembot sim info --plant olea", "stembot sim info --plant ficus --json")
    _plant_args(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_info)

    p = _command(sub, "render", "a few RGB/depth/label images and top/side plots",
                 "Climb the plant and write RGB, depth and label images of a few frames, an overview picture "
                 "and top/side plots of the ground truth.",
                 "stembot sim render --plant olea --out out/olea",
                 "stembot sim render --plant monstera --out out/m --width 848 --height 480")
    _scene_args(p, noise="d405", background_help="scene background (default lab)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--images", type=int, default=4, help="frames to write (default 4)")
    p.add_argument("--stride", type=int, default=90, help="frames of climbing between images")
    p.set_defaults(func=cmd_render)

    p = _command(sub, "export", "a climbing sequence as a TUM RGB-D folder",
                 "Write rgb/, depth/, labels/, rgb.txt, depth.txt, groundtruth.txt, intrinsics.json and "
                 "ground-truth cloud.ply / skeleton.ply.",
                 "stembot sim export --plant olea --frames 100 --out out/olea_tum",
                 "stembot sim export --plant bench_junction90 --frames 300 --out out/j90 --depth-scale 10000")
    _scene_args(p, noise=None, background_help="scene background (then the climb turns round the stem and "
                "gt_points.ply is written)")
    p.add_argument("--scene", default=None, help="a sim.splits scene name (docs/held-out.md): plant, seed, "
                   "background, noise and overrides from it")
    p.add_argument("--frames", type=int, default=100, help="number of frames (default 100)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    p.add_argument("--depth-scale", type=float, default=5000.0,
                   help="depth PNG units per metre (TUM: 5000, the default; D405 native: 10000)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_export)

    p = _command(sub, "list", "list plant presets", "List the plant presets.", "stembot sim list")
    p.set_defaults(func=cmd_list)

    p = _command(sub, "scenes", "the tuning / held-out scenes (docs/held-out.md)",
                 "List the scenes of a split; with --frames, render that many frames of each and print what its "
                 "depth looks like (valid share, flying pixels, stereo shadow).",
                 "stembot sim scenes --split held_out", "stembot sim scenes --split tuning --crops pepper --frames 10")
    p.add_argument("--split", default="held_out", choices=["tuning", "held_out", "paper"])
    p.add_argument("--crops", nargs="*", default=None, help="only these plants")
    p.add_argument("--frames", type=int, default=0, help="frames to render per scene for the depth figures")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_scenes)


def cmd_list(args) -> int:
    from .plants import list_plants

    print("\n".join(list_plants()))
    return 0


def _overrides(items: list[str]) -> tuple:
    """``KEY=VALUE`` strings as (key, value) pairs; numbers become floats, true/false bools."""
    from .errors import PlantError

    out = []
    for it in items:
        key, sep, val = it.partition("=")
        if not sep or not key:
            raise PlantError(f"--set needs KEY=VALUE, got {it!r}")
        v: object = val
        if val.lower() in ("true", "false"):
            v = val.lower() == "true"
        else:
            try:
                v = float(val)
            except ValueError:
                pass
        out.append((key, v))
    return tuple(out)


def cmd_scenes(args) -> int:
    from dataclasses import asdict

    from .depth_model import noise_profile
    from .scene_stats import depth_stats
    from .splits import scenes, sequence

    rows = []
    for spec in scenes(args.split, args.crops):
        row = {"name": spec.name, "plant": spec.plant, "seed": spec.seed, "background": spec.background,
               "noise": spec.noise, "overrides": dict(spec.overrides)}
        if args.frames > 0:
            row.update(asdict(depth_stats(sequence(spec, args.frames), noise_profile(spec.noise))))
        rows.append(row)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    if args.frames <= 0:
        print("\n".join(r["name"] for r in rows))
        return 0
    print(f"{'scene':62s} {'valid':>6s} {'stem':>6s} {'flying':>7s} {'shadow':>7s} {'bg>0.2m':>8s}  "
          f"(shares; {args.frames} frames each)")
    for r in rows:
        print(f"{r['name']:62s} {r['valid']:6.3f} {r['valid_stem']:6.3f} {r['flying']:7.3f} {r['shadow']:7.3f} "
              f"{r['background_valid']:8.3f}")
    return 0


def cmd_info(args) -> int:
    from .depth_model import NOISE_PROFILES
    from .plants import list_plants, make_plant
    from .scene import BACKGROUNDS

    plant = _with_pests(make_plant(args.plant, args.seed, **dict(_overrides(args.set))), args)
    st = plant.stats()
    if plant.pests is not None and not args.json:
        rows = plant.pests.pests
        st["pests"] = ", ".join(f"{k}={v}" for k, v in plant.pests.summary().items() if k != "by_kind"
                                and k != "by_side") + "; " + ", ".join(
            f"{k} {v}" for k, v in {**plant.pests.counts(), **plant.pests.summary()["by_side"]}.items())
        for p in rows:
            st[f"  pest {p.id}"] = (f"{p.kind:11s} {p.organ:7s} {p.side:5s} {p.size_m * 1000:4.1f} mm x{p.bodies:<3d} "
                                    f"at ({p.position[0]:+.3f}, {p.position[1]:+.3f}, {p.position[2]:+.3f}) m")
    elif plant.pests is not None:
        st["pests"] = dict(plant.pests.summary(), pests=[p.as_dict() for p in plant.pests.pests])
    avail = {"presets": list_plants(), "backgrounds": list(BACKGROUNDS), "noise_profiles": list(NOISE_PROFILES)}
    if args.json:
        print(json.dumps(dict(st, available=avail), indent=2))
        return 0
    for k, v in st.items():
        print(f"{k:26s} {v}")
    print()
    for k, v in avail.items():
        print(f"{k:26s} {', '.join(v)}")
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
    plant = _with_pests(make_plant(args.plant, args.seed, **dict(_overrides(args.set))), args)
    n = max(1, args.images) * max(1, args.stride)
    written = []
    bg = args.background if args.background is not None else _background(args)
    for fr in climb_sequence(plant, n, args.width, args.height, args.seed, noise=not args.no_noise,
                             background=bg, noise_profile=args.noise):
        if fr.seq % max(1, args.stride) == 0:
            written += write_frame_images(out, f"{fr.seq:04d}", fr)
    cv2.imwrite(str(out / "overview.png"), overview(plant))
    plan_plots(plant, out / "plan.png")
    export_ground_truth(plant, out)
    extra = _write_pests(plant, out)
    print(f"wrote {len(written)} frame images, overview.png, plan.png, cloud.ply, skeleton.ply{extra} to {out}")
    return 0


def _export_spec(args):
    """The ``SceneSpec`` an export asks for, or None for the plain climb of before issue 20."""
    from .errors import SimError
    from .splits import SceneSpec, find

    if args.scene is not None:
        if args.background or args.noise or args.set:
            raise SimError("--scene names its own background, noise and overrides: drop --background/--noise/--set")
        return find(args.scene)
    if args.background is None and args.noise is None:
        return None
    if args.no_noise:
        raise SimError("--noise and --no-noise contradict each other")
    bg = args.background or ("none" if args.no_background else "lab")
    noise = args.noise or "d405"
    ov = _overrides(args.set)
    name = f"{args.plant}-s{args.seed}-{bg}-{noise}" + "".join(f"-{k}={v}" for k, v in ov)
    return SceneSpec(name, args.plant, args.seed, bg, noise, "custom", ov)


def cmd_export(args) -> int:
    from common.datasets import Progress

    from .camera import D405Camera
    from .export import export_ground_truth, write_ply_points, write_tum_rgbd
    from .plants import make_plant
    from .sequence import climb_sequence

    spec = _export_spec(args)
    if spec is None:
        plant = _with_pests(make_plant(args.plant, args.seed, **dict(_overrides(args.set))), args)
        frames = climb_sequence(plant, args.frames, args.width, args.height, args.seed, fps=args.fps,
                                noise=not args.no_noise, background=_background(args))
        cam = D405Camera(args.width, args.height)
    else:
        from .splits import gt_points, sequence

        plant = _with_pests(spec.make_plant(), args)
        frames = sequence(spec, args.frames, args.width, args.height, plant=plant)
        cam = spec.camera(args.width, args.height)
    bar = Progress("rendering", args.frames)
    n = write_tum_rgbd(args.out, frames, depth_scale=args.depth_scale, progress=bar.step,
                       depth_range_m=(cam.min_z, cam.max_z))
    bar.done()
    export_ground_truth(plant, args.out)
    extra = _write_pests(plant, args.out)
    if spec is not None:
        pts, lab = gt_points(spec, plant=plant)
        write_ply_points(Path(args.out) / "gt_points.ply", pts, lab)
        extra += f", scene {spec.name}, gt_points.ply ({len(pts)} points, in-range background included)"
    print(f"wrote {n} frames to {args.out} (TUM RGB-D, depth {args.depth_scale:g} units/m{extra})")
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
