"""The mission report: a Markdown file with PNG plots, written after ``stembot demo``.

Contents: the outcome and its reason; SLAM accuracy (ATE after SE(3) alignment) with the
estimated and the true trajectory seen from the top and the side; the map coloured by class;
one-way Chamfer heatmaps from the map to the plant's ground truth, top and side, as in the
paper's Fig. "mapping experiments"; timings per service (rates and latencies from their
``info`` messages); the moving fraction; the action log.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.mission import MissionResult, moving_fraction


@dataclass
class MissionFigures:
    """The numbers of one mission, for the report and ``stembot bench paper``."""

    reached: bool
    reason: str
    steps: int
    time_to_goal_s: float
    moving_fraction: float
    ate_rmse_mm: float
    chamfer: dict[str, tuple[float, float, float]]  # category -> (mean, std, median) mm
    voxels: dict[str, int]
    # The same after one SE(3) alignment of the SLAM trajectory to the truth (Umeyama), also applied
    # to the map: what SLAM's drift costs the map, as against the map's own error.
    ate_aligned_mm: float = float("nan")
    chamfer_aligned: dict[str, tuple[float, float, float]] = field(default_factory=dict)

    def as_row(self) -> dict[str, Any]:
        row: dict[str, Any] = {"reached": self.reached, "steps": self.steps,
                               "time_to_goal_s": round(self.time_to_goal_s, 1),
                               "moving": round(self.moving_fraction, 3), "ate_rmse_mm": round(self.ate_rmse_mm, 2)}
        for cat, (m, s, med) in self.chamfer.items():
            row[f"chamfer_{cat}_mean_mm"] = round(m, 2)
            row[f"chamfer_{cat}_std_mm"] = round(s, 2)
            row[f"chamfer_{cat}_median_mm"] = round(med, 2)
        row["ate_aligned_rmse_mm"] = round(self.ate_aligned_mm, 2)
        for cat, (m, s, med) in self.chamfer_aligned.items():
            row[f"chamfer_aligned_{cat}_mean_mm"] = round(m, 2)
            row[f"chamfer_aligned_{cat}_median_mm"] = round(med, 2)
        return row


def _pairs(result: MissionResult) -> tuple[np.ndarray, np.ndarray]:
    with result.log.lock:
        est = [(p[0], p[2]) for p in result.log.poses if p[3] != "lost"]
        truth = dict(result.log.truth)
    P = np.array([T[:3, 3] for seq, T in est if seq in truth])
    Q = np.array([truth[seq][1][:3, 3] for seq, T in est if seq in truth])
    return P, Q


def _contact_path(result: MissionResult) -> np.ndarray:
    """The robot body's true origin (its contact point on the stem) per frame, from sim/truth."""
    from sim.robot import default_T_body_camera

    with result.log.lock:
        truth = [result.log.truth[k][1] for k in sorted(result.log.truth)]
    if not truth:
        return np.zeros((0, 3))
    inv = np.linalg.inv(default_T_body_camera())
    return np.array([(T @ inv)[:3, 3] for T in truth])


def ate_mm(result: MissionResult) -> float:
    """ATE RMSE of the SLAM poses against the simulator's truth, matched by frame seq. SLAM
    starts from the true initial pose, so no alignment is applied: this is the error the
    planner actually lived with."""
    P, Q = _pairs(result)
    if len(P) < 3:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum((P - Q) ** 2, axis=1))) * 1000)


def alignment(result: MissionResult) -> np.ndarray | None:
    """The rigid transform that best maps the SLAM camera positions onto the true ones (None with
    fewer than 3 pairs)."""
    from services.slam.evaluation import umeyama

    P, Q = _pairs(result)
    if len(P) < 3:
        return None
    return umeyama(P, Q)[0]


def ate_aligned_mm(result: MissionResult) -> float:
    """ATE RMSE after ``alignment``: the trajectory's shape error, without its frame's offset."""
    A = alignment(result)
    if A is None:
        return float("nan")
    P, Q = _pairs(result)
    return float(np.sqrt(np.mean(np.sum((P @ A[:3, :3].T + A[:3, 3] - Q) ** 2, axis=1))) * 1000)


def map_points(result: MissionResult) -> tuple[np.ndarray, np.ndarray]:
    from services.semantics.mapper.evaluate import occupied_voxels

    snap = result.snapshot
    if snap is None or not len(snap.keys):
        return np.zeros((0, 3)), np.array([], dtype=object)
    return occupied_voxels(snap.keys, snap.logodds, snap.resolution, snap.classes)


def chamfer(result: MissionResult, plant, T: np.ndarray | None = None
            ) -> tuple[dict[str, tuple[float, float, float]], np.ndarray, np.ndarray]:
    """Per-category one-way Chamfer (mm) and, per map voxel, its distance to the ground truth;
    ``T`` first moves the map (the trajectory's ``alignment``), else it is taken as built."""
    from scipy.spatial import cKDTree

    from services.semantics.mapper.evaluate import one_way_chamfer

    pts, names = map_points(result)
    if T is not None and len(pts):
        pts = pts @ T[:3, :3].T + T[:3, 3]
    gt_pts, gt_labels = plant.sample_surface(200_000, seed=1)
    out: dict[str, tuple[float, float, float]] = {}
    if len(pts):
        for row in one_way_chamfer(pts, names, gt_pts, gt_labels):
            out[row.category] = (row.mean_mm, row.std_mm, row.median_mm)
        plant_pts = gt_pts[np.isin(gt_labels, (1, 2))]  # as the "all" row: stem and leaves, not the pot
        d, _ = cKDTree(plant_pts if len(plant_pts) else gt_pts).query(pts, k=1)
        return out, pts, d * 1000
    return out, pts, np.zeros(0)


def figures(result: MissionResult, plant) -> MissionFigures:
    ch, _, _ = chamfer(result, plant)
    A = alignment(result)
    ch_aligned = chamfer(result, plant, A)[0] if A is not None else {}
    pts, names = map_points(result)
    t_end = result.t_end
    return MissionFigures(result.reached, result.reason, result.steps, result.duration_s,
                          moving_fraction(result.log, result.t_goal_sent, t_end), ate_mm(result), ch,
                          {str(c): int((names == c).sum()) for c in set(names.tolist())},
                          ate_aligned_mm(result), ch_aligned)


def _views(ax_top, ax_side) -> None:
    ax_top.set_xlabel("x (m)")
    ax_top.set_ylabel("y (m)")
    ax_top.set_aspect("equal")
    ax_side.set_xlabel("x (m)")
    ax_side.set_ylabel("z (m)")
    ax_side.set_aspect("equal")


STRAY_MM = 50.0
"""A map voxel farther than this from the ground truth is a stray (noise, not misregistered plant):
the heatmaps are framed without them."""


def _heatmap_view(ax, pts: np.ndarray, dist_mm: np.ndarray, i: int, j: int, depth: int, reverse: bool,
                  vmax: float):
    """One panel of the paper's point-wise error heatmap: map voxels only, coloured by their
    one-way Chamfer distance, seen along axis ``depth`` (nearest to the viewer drawn last), axes
    in cm, framed on the voxels near the plant (within ``STRAY_MM`` of the ground truth), so a
    few stray voxels far off do not shrink the plant; those outside are counted in the corner."""
    order = np.argsort(pts[:, depth] * (-1 if reverse else 1), kind="stable")
    p, d = pts[order] * 100.0, dist_mm[order]
    sc = ax.scatter(p[:, i], p[:, j], s=2.0, marker="s", linewidths=0, c=np.clip(d, 0, vmax), cmap="jet",
                    vmin=0, vmax=vmax, rasterized=True)
    near = d <= STRAY_MM
    on = p[near] if near.sum() >= 10 else p
    lo, hi = on[:, [i, j]].min(0), on[:, [i, j]].max(0)
    pad = 0.05 * (hi - lo).max() + 0.5
    lo, hi = lo - pad, hi + pad
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    outside = int(((p[:, i] < lo[0]) | (p[:, i] > hi[0]) | (p[:, j] < lo[1]) | (p[:, j] > hi[1])).sum())
    return sc, outside


def _voxel_sized(fig, panels, voxel: float) -> None:
    """Make each square marker one voxel wide (and a little) at the panel's final scale, so the map
    reads as a surface: no white grid between voxels, and no overlap that hides the error pattern."""
    fig.canvas.draw()
    for ax, sc in panels:
        bbox = ax.get_window_extent()
        x0, x1 = ax.get_xlim()
        pt_per_unit = bbox.width / fig.dpi * 72.0 / (x1 - x0)
        px = voxel * bbox.width / (x1 - x0)  # a voxel's width in pixels
        grow = 1.15 + 0.35 * float(np.clip((6.0 - px) / 4.0, 0.0, 1.0))  # more overlap where pixels snap
        sc.set_sizes([max((grow * voxel * pt_per_unit) ** 2, 0.25)])


def chamfer_heatmaps(path: str, pts: np.ndarray, dist_mm: np.ndarray, title: str, vmax: float = 20.0,
                     resolution_m: float = 0.003) -> None:
    """The paper's Fig. mapping-experiments heatmaps: top-down X-Y and side X-Z, map voxels
    coloured by their one-way Chamfer distance on a 0-20 mm jet scale."""
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 5.6), layout="constrained")
    if len(pts):
        sa, out_a = _heatmap_view(a, pts, dist_mm, 0, 1, 2, False, vmax)   # from above: highest on top
        sb, out_b = _heatmap_view(b, pts, dist_mm, 0, 2, 1, True, vmax)    # from -y: nearest (lowest y) on top
        fig.colorbar(sa, ax=[a, b], label="one-way Chamfer distance (mm)", shrink=0.85)
        for ax, n in ((a, out_a), (b, out_b)):
            if n:
                ax.text(0.01, 0.01, f"{n} stray voxels outside the frame", transform=ax.transAxes, fontsize=7, color="0.4")
    else:
        for ax in (a, b):
            ax.text(0.5, 0.5, "empty map", ha="center", va="center", transform=ax.transAxes)
    a.set_title("Top-down X-Y")
    b.set_title("Side X-Z")
    a.set_xlabel("X (cm)")
    a.set_ylabel("Y (cm)")
    b.set_xlabel("X (cm)")
    b.set_ylabel("Z (cm)")
    fig.suptitle(title)
    if len(pts):
        _voxel_sized(fig, [(a, sa), (b, sb)], resolution_m * 100.0)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(result: MissionResult, plant=None, path: str | None = None, inspection=None) -> str:
    """Write ``report.md`` and its PNGs into the mission's folder; returns the report's path.
    ``plant``: the ground truth (default: the plant the mission ran on, ``result.plant``).
    ``inspection``: an ``app.inspect_mission.InspectionResult`` whose mission ``result`` is; the
    report then has no goal and gains the inspection section (``app/inspect_report.py``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plant = plant if plant is not None else result.plant
    if plant is None:
        raise ValueError("write_report needs the mission's plant (result.plant is None)")
    out = result.out_dir
    os.makedirs(out, exist_ok=True)
    fig_ = figures(result, plant)
    P, Q = _pairs(result)
    gt_pts, gt_labels = plant.sample_surface(60_000, seed=2)
    C = _contact_path(result)

    # trajectories
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 5))
    for ax, (i, j) in ((a, (0, 1)), (b, (0, 2))):
        ax.scatter(gt_pts[::10, i], gt_pts[::10, j], s=0.2, c="0.8")
        if len(Q):
            ax.plot(Q[:, i], Q[:, j], "k-", lw=2, label="true camera")
            ax.plot(P[:, i], P[:, j], "r--", lw=1.5, label="SLAM camera")
        if len(C):
            ax.plot(C[:, i], C[:, j], "-", c="tab:blue", lw=1.5, label="true contact point (body)")
        if inspection is None:
            label = "goal" if result.mission.goal_kind == "state" else "target to observe"
            ax.plot([result.mission.goal[i]], [result.mission.goal[j]], "*", c="orange", ms=14, label=label)
    _views(a, b)
    a.legend(loc="best", fontsize=8)
    fig.suptitle(f"camera trajectory: ATE {fig_.ate_rmse_mm:.1f} mm")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "trajectory.png"), dpi=110)
    plt.close(fig)

    # map by class
    pts, names = map_points(result)
    colours = {"obstacle": "tab:red", "traversable": "tab:green"}  # the paper's overlay; stem on top
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 5), layout="constrained")
    panels = []
    for ax, (i, j) in ((a, (0, 1)), (b, (0, 2))):
        for cls, c in colours.items():
            m = names == cls
            panels.append((ax, ax.scatter(pts[m, i], pts[m, j], s=1, marker="s", c=c, linewidths=0,
                                          label=f"{cls} ({m.sum()})", rasterized=True)))
    _views(a, b)
    if len(pts):
        _voxel_sized(fig, panels, result.snapshot.resolution if result.snapshot is not None else 0.003)
    a.legend(loc="best", fontsize=8, markerscale=2)
    fig.suptitle("semantic map (occupied voxels by most likely class)")
    fig.savefig(os.path.join(out, "map.png"), dpi=110)
    plt.close(fig)

    # chamfer heatmaps (the paper's Fig. mapping experiments, last two columns)
    _, cpts, dist = chamfer(result, plant)
    chamfer_heatmaps(os.path.join(out, "chamfer.png"), cpts, dist,
                     f"{result.mission.plant}: point-wise one-way Chamfer error, map voxels to ground truth",
                     resolution_m=result.snapshot.resolution if result.snapshot is not None else 0.003)

    if inspection is not None:
        lines = [f"# Inspection report: {result.mission.plant}", "", *_inspection_section(inspection, out), "## Mission", ""]
    else:
        lines = [f"# Mission report: {result.mission.plant}", "",
                 f"**{'Goal reached' if result.reached else 'Goal NOT reached'}**: {result.reason}", "",
                 f"- mission: {result.mission.describe()}" + (f" ({result.mission.notes})" if result.mission.notes else "")]
    lines += [
             f"- actions sent: {fig_.steps}; time from goal to end: {fig_.time_to_goal_s:.1f} s",
             f"- robot moving {fig_.moving_fraction:.0%} of that time (paper: 300 ms per 1.3 s = 23 %)",
             f"- SLAM ATE (RMSE against the simulator's truth): raw {fig_.ate_rmse_mm:.2f} mm (SLAM starts at the "
             f"nominal start pitched as its ToF measures: the error the planner lived with); after aligning the trajectory to the truth "
             f"{fig_.ate_aligned_mm:.2f} mm", "",
             "## Trajectory", "", "![trajectory](trajectory.png)", "",
             "## Semantic map", "", "![map](map.png)", "",
             "voxels: " + ", ".join(f"{k} {v}" for k, v in sorted(fig_.voxels.items())), "",
             "## Mapping accuracy (one-way Chamfer, map voxels to ground truth)", "", "![chamfer](chamfer.png)", "",
             "Raw: the map as built, in SLAM's frame. Aligned: the map moved by the rigid transform that "
             "aligns the SLAM trajectory to the truth (the heatmap shows the raw map).", "",
             "| category | mean mm | std mm | median mm | aligned mean mm | aligned median mm |",
             "| --- | --- | --- | --- | --- | --- |"]
    for cat, (m, s, med) in fig_.chamfer.items():
        am, _, amed = fig_.chamfer_aligned.get(cat, (float("nan"),) * 3)
        lines.append(f"| {cat} | {m:.2f} | {s:.2f} | {med:.2f} | {am:.2f} | {amed:.2f} |")
    lines += ["", "## Services", "", "| service | output | rate Hz | dropped in | errors |", "| --- | --- | --- | --- | --- |"]
    with result.log.lock:
        infos = dict(result.log.infos)
        actions = list(result.log.actions)
        statuses = list(result.log.statuses)
        lat = [p[4] for p in result.log.poses]
    for name, info in sorted(infos.items()):
        outs = {k.rsplit("/", 2)[-2] + "/" + k.rsplit("/", 1)[-1]: v for k, v in info.stats.get("outputs", {}).items()}
        drops = sum(v.get("dropped", 0) for v in info.stats.get("inputs", {}).values())
        for k, v in outs.items():
            if not k.startswith("info/"):
                lines.append(f"| {name} | {k} | {v.get('rate_hz', 0)} | {drops} | {info.stats.get('errors', 0)} |")
    if lat:
        lines += ["", f"SLAM processing latency: median {np.median(lat):.1f} ms, p95 {np.percentile(lat, 95):.1f} ms"]
    done = {s.id: (t, s.state) for t, s in statuses if s.state in ("done", "failed", "rejected")}
    lines += ["", "## Action log", "", "| t (s) | id | primitive | magnitude | outcome |", "| --- | --- | --- | --- | --- |"]
    for t, a in actions:
        end = done.get(a.id)
        lines.append(f"| {t - result.t_goal_sent:.2f} | {a.id} | {a.primitive} | {a.magnitude:.4f} | "
                     f"{end[1] + f' after {end[0] - t:.2f} s' if end else '-'} |")
    if result.events:
        lines += ["", "## Events", ""] + [f"- {e}" for e in result.events]
    path = path or os.path.join(out, "report.md")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return path


def _inspection_section(inspection, out: str) -> list[str]:
    """The inspection's figures against the truth, its images and its Markdown lines."""
    from app.inspect_figures import inspection_figures
    from app.inspect_report import inspection_lines, recall_plot, write_inspection_images

    figs = inspection_figures(inspection)
    inspection.figures = figs
    images = write_inspection_images(inspection, out)
    recall_plot(figs, os.path.join(out, "recall.png"))
    return inspection_lines(inspection, figs, images)
