"""The inspection section of a mission report (issue 25 point 4): what a grower reads.

Coverage of leaf undersides and stems, the pests found against the truth by kind, a gallery
(one crop per found pest from its most confident view) with a map picture of where they are,
the recall in time and the path taken. Figures come from ``app/inspect_figures.py``; the pest
parts are the detector's (``services/semantics/detector/gallery.py``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from app.inspect_figures import InspectionFigures
from app.inspect_mission import InspectionResult
from services.semantics.detector.fusion import Observation, observe


@dataclass
class _Picked:
    """What ``gallery.crops`` reads of a fusion: the reported pests and each one's best view.
    Here the pests are the detector service's (``semantics/pests``) and the views the received
    detections that lie on them."""

    ests: list
    best: dict[int, Observation]

    def estimates(self) -> list:
        return self.ests

    def best_views(self) -> dict[int, Observation]:
        return self.best


def best_views(result: InspectionResult) -> dict[int, Observation]:
    """Per reported pest: the most confident received detection of its class whose world point
    (its box centre at its depth, by the SLAM pose of its frame) lies within 3 sigma + its size."""
    from services.semantics.detector.config import FusionConfig

    final = result.final_pests
    if final is None:
        return {}
    log, ilog = result.mission.log, result.log
    with log.lock:
        poses = {seq: T for seq, _, T, state, _, _ in log.poses if state != "lost"}
    with ilog.lock:
        dets = {s: d for s, d in ilog.detections.items() if s in ilog.jpegs}
    cfg = FusionConfig()
    cands: list[tuple[Observation, np.ndarray]] = []
    for seq, msg in dets.items():
        T = poses.get(seq)
        if T is None:
            continue
        for det in msg.detections:
            ob = observe(det, msg.intrinsics, seq, cfg)
            if ob is not None:
                cands.append((ob, T[:3, :3] @ ob.p_camera + T[:3, 3]))
    out: dict[int, Observation] = {}
    for e in final.pests:
        pos = np.asarray(e.position, float)
        near = [ob for ob, x in cands if ob.label == e.label
                and np.linalg.norm(x - pos) <= 3 * max(e.sigma_m, ob.sigma_m) + e.size_m]
        if near:
            out[e.id] = max(near, key=lambda o: (o.confidence, o.box[2] - o.box[0]))
    return out


def write_inspection_images(result: InspectionResult, out_dir: str) -> tuple[int, int]:
    """``gallery.png`` and ``pest-map.png``; returns (crops, pests on the map)."""
    import cv2

    from services.semantics.detector.gallery import crops, gallery_image, map_picture

    final = result.final_pests
    ests = list(final.pests) if final is not None else []
    best = best_views(result)
    with result.log.lock:
        frames = {s: cv2.cvtColor(cv2.imdecode(np.frombuffer(result.log.jpegs[s], np.uint8), cv2.IMREAD_COLOR),
                                  cv2.COLOR_BGR2RGB) for s in {o.seq for o in best.values()} if s in result.log.jpegs}
    items = crops(_Picked(ests, best), frames)
    cv2.imwrite(os.path.join(out_dir, "gallery.png"), gallery_image(items))
    pts, _ = result.mission.plant.sample_surface(20_000, seed=3)
    img, where = map_picture(ests, pts)
    cv2.imwrite(os.path.join(out_dir, "pest-map.png"), img)
    return len(items), len(where)


def recall_plot(fig_: InspectionFigures, path: str) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    t = [p.t_s for p in fig_.curve]
    ax.plot(t, [p.recall_under for p in fig_.curve], "-", label="leaf-underside pests found")
    ax.plot(t, [p.recall_all for p in fig_.curve], "--", label="all pests found")
    ax.set_xlabel("time since the start (s)")
    ax.set_ylabel("recall (of the region's pests)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pct(x: float | None) -> str:
    return "-" if x is None or x != x else f"{100 * x:.0f} %"


def inspection_lines(result: InspectionResult, fig_: InspectionFigures, images: tuple[int, int]) -> list[str]:
    """The section's Markdown (the images are written beside it)."""
    cfg = result.config
    res = result.mission
    region = "the whole plant" if cfg.region is None else "region " + ", ".join(f"{v:g}" for v in cfg.region) + " m"
    cov = fig_.coverage
    prims: dict[str, int] = {}
    for _, a in res.log.actions:
        prims[a.primitive] = prims.get(a.primitive, 0) + 1
    climbed = _climb(res)
    lines = ["## Inspection", "",
             f"- strategy: **{cfg.strategy}**, {region}, budget {cfg.budget_s:g} s; pests {cfg.pests:g} groups/dm^2 "
             f"(seed {cfg.seed_of_pests}): {len(fig_.truth_ids)} in the region, {len(fig_.under_ids)} on leaf "
             f"undersides, {len(fig_.seen_ids)} shown to the detector (>= 4 px in a processed frame)",
             f"- ended: `{res.cause.value}` ({res.reason}) after {res.duration_s:.1f} s",
             f"- **coverage** (true surface seen close enough from the true camera poses): leaf undersides "
             f"{_frac(cov.get('leaf_underside'))}, stems {_frac(cov.get('stem'))}, all {_pct(fig_.coverage_fraction())}"
             + (f"; the planner's own book on its map: {_pct(fig_.planner_coverage)}" if fig_.planner_coverage is not None else ""),
             f"- **pests found**: leaf undersides {_pct(fig_.recall_under)} of the region's, all kinds "
             f"{_pct(fig_.recall_all)}; precision {_pct(fig_.precision)}",
             "", "By kind, recall over the pests shown to the detector, precision over the detector's pests:", "",
             "```", *fig_.score_lines_seen, "```", "", "Leaf undersides only:", "", "```", *fig_.score_lines_under, "```",
             "", f"### Gallery ({images[0]} crops) and where the pests are ({images[1]} on the map)", "",
             "![gallery](gallery.png)", "", "![pest map](pest-map.png)", "",
             "### Recall in time", "", "![recall](recall.png)", "",
             "### The path taken", "",
             f"{sum(prims.values())} actions (" + ", ".join(f"{k} {v}" for k, v in sorted(prims.items())) + ")"
             + (f"; the true camera rose {climbed * 100:.1f} cm" if climbed is not None else "")
             + " (the camera's path is in the trajectory figure above; every action is in the log below).", ""]
    return lines


def _frac(v) -> str:
    return "-" if not v else f"{v[0]}/{v[1]} surfels ({_pct(v[0] / v[1] if v[1] else 0.0)})"


def _climb(res) -> float | None:
    with res.log.lock:
        z = [T[2, 3] for _, (_, T) in sorted(res.log.truth.items())]
    return float(max(z) - z[0]) if z else None
