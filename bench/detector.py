"""Pest detector benchmark: precision and recall per kind, per frame and after fusion (issue 25).

Per scene (``sim/splits.py``: its plant, background, lighting and noise profile): pests placed
with ``--density`` (``sim.pests``, seeded by the scene's seed), a D405 at 424x240 with the
scene's noise, ``--views`` cameras aimed at pests (5-25 cm, within 35 degrees of the side they sit
on, random roll: the views an inspection takes) and ``--climb`` frames of the robot's own climb.
Frame scores: a detection is right when it overlaps a visible pest of its class (at least
``--min-pixels`` pixels of it visible); fused scores: the detections of all frames of a scene
fused with the true poses, an estimate right when within its pest's extent + 1 cm, a second
estimate on one pest a false positive (``services.semantics.detector.evaluate``).
Beside them, recall over the pests a view could resolve: those whose body spans at least
``--resolve-px`` pixels at its depth in some frame (body length x focal length / depth), the
figure an inspection planner controls by going closer.

Figures to report come from the held-out scenes (the default ``--split held_out``, docs/held-out.md);
the blob detector's parameters may be looked at only on ``--split tuning`` (and the presets,
seeds 0-1, which its first version was written on).

    python -m bench.detector                          # held-out crops (9 scenes)
    python -m bench.detector --split tuning --plants tomato --scenes 2
    python -m bench.detector --split presets --plants ficus olea --seeds 2 3 --views 10
    python -m bench.detector --json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

if __package__ in (None, ""):  # run as a file: make the repository root importable, not bench/
    _here = os.path.dirname(os.path.abspath(__file__))
    sys.path = [p for p in sys.path if os.path.abspath(p) != _here]
    sys.path.insert(0, os.path.dirname(_here))

from common import d405  # noqa: E402

PLANTS = ("dracaena", "olea", "monstera", "ficus", "tomato")


def run_scene(spec, density: float, views: int, climb: int, min_pixels: int, width: int = d405.DEFAULT_MODE[0],
              height: int = d405.DEFAULT_MODE[1], gallery: str | None = None, resolve_px: float = 4.0):
    """(frame Score, fused Score, frames, pest groups, resolvable frame Score, resolvable fused
    Score) of one scene (``sim.splits.SceneSpec``): its plant, background, lighting and noise
    profile, with pests seeded by the scene's seed; the resolvable scores count as truth only
    pests whose body spans ``resolve_px`` pixels (their recall is the one to read). With
    ``gallery`` (a folder), also writes the scene's gallery and map picture there."""
    from services.semantics.detector.blob import BlobDetector
    from services.semantics.detector.evaluate import Score, score_map
    from services.semantics.detector.fusion import PestFusion
    from sim.pests import PestConfig, views_of_pests, with_pests
    from sim.splits import sequence

    plant = with_pests(spec.make_plant(), PestConfig(density=density, seed=spec.seed))
    scene = spec.make_scene(plant)
    cam = spec.camera(width, height)
    det = BlobDetector()
    fusion = PestFusion()
    frame_score, frame_res = Score(), Score()
    seen: set[int] = set()
    resolvable: set[int] = set()
    kept: dict[int, object] = {}
    n = 0
    for i, T in enumerate(views_of_pests(plant.pests, views, spec.seed)):
        r = cam.render(scene, T)
        if gallery:
            kept[i] = r.rgb
        _score(det, fusion, (frame_score, frame_res), (seen, resolvable), r.rgb, r.depth_m, cam.intrinsics, T, scene,
               plant, i, min_pixels, resolve_px)
        n += 1
    if climb:
        for fr in sequence(spec, climb, width, height, plant=plant):
            if gallery:
                kept[10_000 + fr.seq] = fr.rgb
            _score(det, fusion, (frame_score, frame_res), (seen, resolvable), fr.rgb, fr.depth_m, fr.intrinsics,
                   fr.T_world_camera, scene, plant, 10_000 + fr.seq, min_pixels, resolve_px)
            n += 1
    fused = score_map(fusion.estimates(), plant.pests.pests, seen)
    fused_res = score_map(fusion.estimates(), plant.pests.pests, resolvable)
    if gallery:
        _write_gallery(gallery, spec.name, fusion, kept, plant)
    return frame_score, fused, n, len(plant.pests), frame_res, fused_res


def _write_gallery(folder: str, name: str, fusion, frames_rgb, plant) -> None:
    """``<name>-gallery.png`` (a crop per found pest) and ``<name>-map.png`` (where they are)."""
    from pathlib import Path

    import cv2
    import numpy as np

    from services.semantics.detector.gallery import crops, gallery_image, map_picture

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out / f"{name}-gallery.png"), gallery_image(crops(fusion, frames_rgb)))
    pts = np.concatenate([p.vertices for p in plant.parts])
    cv2.imwrite(str(out / f"{name}-map.png"), map_picture(fusion.estimates(), pts[:: max(1, len(pts) // 20000)])[0])


def scene_specs(split: str, plants: list[str] | None, seeds: list[int]):
    """The scenes to score: a split of ``sim.splits`` (its crops, optionally only ``plants``), or
    with ``split == "presets"`` each of ``plants`` x ``seeds`` on the lab background (d405 noise)."""
    from sim.splits import SceneSpec, scenes

    if split != "presets":
        return scenes(split, crops=plants)
    return [SceneSpec(f"{name}-s{seed}-lab-d405", name, seed, "lab", "d405", "custom")
            for name in (plants or PLANTS) for seed in seeds]


def resolved(views, pests, fx: float, min_pixels: int, resolve_px: float) -> list:
    """The views (``sim.pests.PestView``) whose pest is visible and whose body spans at least
    ``resolve_px`` pixels at its depth: body length x focal length / depth."""
    return [v for v in views if v.pixels >= min_pixels and v.depth_m > 0 and
            pests[v.pest_id].size_m * fx / v.depth_m >= resolve_px]


def _score(det, fusion, frame_scores, seen_sets, rgb, depth_m, k, T, scene, plant, seq, min_pixels, resolve_px):
    from services.semantics.detector.evaluate import score_frame
    from sim.pests import pest_views

    found = det.detect(rgb, depth_m, k)
    views = pest_views(scene, plant.pests, k, T)
    sharp = resolved(views, plant.pests.pests, k.fx, min_pixels, resolve_px)
    frame_scores[0].add(score_frame(found, views, min_pixels))
    frame_scores[1].add(score_frame(found, sharp, min_pixels))
    seen_sets[0].update(v.pest_id for v in views if v.pixels >= min_pixels)
    seen_sets[1].update(v.pest_id for v in sharp)
    fusion.add([d.message() for d in found], k, T, seq)


def _num(x: float) -> float | None:
    """NaN (no detection, or no pest of a kind) as JSON null, which every JSON reader takes."""
    return None if math.isnan(x) else x


def _fmt(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.detector", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--split", default="held_out", choices=("held_out", "tuning", "presets"),
                    help="scenes of sim/splits.py (default held_out: the figures to report), or "
                         "'presets': --plants x --seeds on the lab background")
    ap.add_argument("--plants", nargs="+", default=None, help="only these plants (presets: default "
                    + ", ".join(PLANTS) + ")")
    ap.add_argument("--seeds", nargs="+", type=int, default=[2, 3, 4], help="seeds of --split presets")
    ap.add_argument("--scenes", type=int, default=0, help="at most this many scenes per plant (0: all)")
    ap.add_argument("--density", type=float, default=2.0, help="pest groups per dm^2 of leaf (default 2)")
    ap.add_argument("--views", type=int, default=8, help="pest-aimed views per scene (default 8)")
    ap.add_argument("--climb", type=int, default=0, help="frames of the robot's climb per scene")
    ap.add_argument("--min-pixels", type=int, default=4, help="visible pixels a pest needs to count (default 4)")
    ap.add_argument("--resolve-px", type=float, default=4.0,
                    help="body pixels a pest needs to count as resolvable, for the R>=px column (default 4)")
    ap.add_argument("--gallery", metavar="DIR", help="write each scene's gallery and map picture to DIR")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    from cli.format import table
    from common.messages import PEST_CLASSES
    from services.semantics.detector.evaluate import Score

    specs = scene_specs(args.split, args.plants, args.seeds)
    by_plant: dict[str, list] = {}
    for spec in specs:
        if not args.scenes or len(by_plant.get(spec.plant, [])) < args.scenes:
            by_plant.setdefault(spec.plant, []).append(spec)
    rows = []
    totals = [Score() for _ in range(4)]  # frame, fused, and the same over resolvable pests
    for name, group in by_plant.items():
        sc4, frames, groups = [Score() for _ in range(4)], 0, 0
        for spec in group:
            f, m, n, g, fr, mr = run_scene(spec, args.density, args.views, args.climb, args.min_pixels,
                                           gallery=args.gallery, resolve_px=args.resolve_px)
            for acc, one in zip(sc4, (f, m, fr, mr)):
                acc.add(one)
            frames += n
            groups += g
        for acc, one in zip(totals, sc4):
            acc.add(one)
        rows.append((name, frames, groups, *sc4))
    rows.append(("all", sum(r[1] for r in rows), sum(r[2] for r in rows), *totals))
    if args.json:
        out = []
        for name, frames, groups, sf, sm, rf, rm in rows:
            for stage, sc, rs in (("frame", sf, rf), ("fused", sm, rm)):
                for kind in list(PEST_CLASSES) + ["all"]:
                    s = sc.pooled() if kind == "all" else sc.kinds[kind]
                    r = rs.pooled() if kind == "all" else rs.kinds[kind]
                    out.append({"plant": name, "stage": stage, "kind": kind, "frames": frames, "groups": groups,
                                "tp": s.tp, "fp": s.fp, "truth": s.truth, "found": s.found,
                                "precision": _num(s.precision), "recall": _num(s.recall),
                                "resolvable": r.truth, "recall_resolvable": _num(r.recall)})
        print(json.dumps(out, indent=1))
        return 0
    print(f"split {args.split}: {', '.join(sp.name for g in by_plant.values() for sp in g)}")
    print(f"density {args.density:g}/dm^2, {args.views} aimed views + {args.climb} climb frames per scene, "
          f"a pest counts from {args.min_pixels} visible px")
    kinds = list(PEST_CLASSES) + ["all"]
    table_rows = []
    res = f"R>={args.resolve_px:g}px"
    for name, frames, groups, sf, sm, rf, rm in rows:
        for stage, sc, rs in (("frame", sf, rf), ("fused", sm, rm)):
            row: dict[str, object] = {"plant": name, "stage": stage, "frames": frames, "pests": groups}
            for kind in kinds:
                s = sc.pooled() if kind == "all" else sc.kinds[kind]
                row[kind] = f"{_fmt(s.precision)}/{_fmt(s.recall)}"
            row[res] = _fmt(rs.pooled().recall)
            table_rows.append(row)
    print(f"{res}: recall over the pests whose body spans at least {args.resolve_px:g} px at its depth in some frame")
    print(table(table_rows, titles={k: f"{k[:5]} P/R" for k in kinds}, align="right"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
