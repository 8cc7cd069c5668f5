"""The mission report: a Markdown file with PNG plots, written after ``stembot demo``.

Contents: the outcome and its reason; SLAM accuracy (ATE after SE(3) alignment) with the
estimated and the true trajectory seen from the top and the side; the map coloured by class;
one-way Chamfer heatmaps from the map to the plant's ground truth, top and side, as in the
paper's Fig. "mapping experiments"; timings per service (rates and latencies from their
``info`` messages); the moving fraction; the action log.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from cli.mission import MissionResult, moving_fraction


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

    def as_row(self) -> dict[str, Any]:
        row: dict[str, Any] = {"reached": self.reached, "steps": self.steps,
                               "time_to_goal_s": round(self.time_to_goal_s, 1),
                               "moving": round(self.moving_fraction, 3), "ate_rmse_mm": round(self.ate_rmse_mm, 2)}
        for cat, (m, s, med) in self.chamfer.items():
            row[f"chamfer_{cat}_mean_mm"] = round(m, 2)
            row[f"chamfer_{cat}_std_mm"] = round(s, 2)
            row[f"chamfer_{cat}_median_mm"] = round(med, 2)
        return row


def _pairs(result: MissionResult) -> tuple[np.ndarray, np.ndarray]:
    with result.log.lock:
        est = [(p[0], p[2]) for p in result.log.poses if p[3] != "lost"]
        truth = dict(result.log.truth)
    P = np.array([T[:3, 3] for seq, T in est if seq in truth])
    Q = np.array([truth[seq][1][:3, 3] for seq, T in est if seq in truth])
    return P, Q


def ate_mm(result: MissionResult) -> float:
    """ATE RMSE of the SLAM poses against the simulator's truth, matched by frame seq. SLAM
    starts from the true initial pose, so no alignment is applied: this is the error the
    planner actually lived with."""
    P, Q = _pairs(result)
    if len(P) < 3:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum((P - Q) ** 2, axis=1))) * 1000)


def map_points(result: MissionResult) -> tuple[np.ndarray, np.ndarray]:
    from services.semantics.mapper.evaluate import occupied_voxels

    snap = result.snapshot
    if snap is None or not len(snap.keys):
        return np.zeros((0, 3)), np.array([], dtype=object)
    return occupied_voxels(snap.keys, snap.logodds, snap.resolution, snap.classes)


def chamfer(result: MissionResult, plant) -> tuple[dict[str, tuple[float, float, float]], np.ndarray, np.ndarray]:
    """Per-category one-way Chamfer (mm) and, per map voxel, its distance to the ground truth."""
    from scipy.spatial import cKDTree

    from services.semantics.mapper.evaluate import one_way_chamfer

    pts, names = map_points(result)
    gt_pts, gt_labels = plant.sample_surface(200_000, seed=1)
    out: dict[str, tuple[float, float, float]] = {}
    if len(pts):
        for row in one_way_chamfer(pts, names, gt_pts, gt_labels):
            out[row.category] = (row.mean_mm, row.std_mm, row.median_mm)
        d, _ = cKDTree(gt_pts).query(pts, k=1)
        return out, pts, d * 1000
    return out, pts, np.zeros(0)


def figures(result: MissionResult, plant) -> MissionFigures:
    ch, _, _ = chamfer(result, plant)
    pts, names = map_points(result)
    t_end = result.t_end
    return MissionFigures(result.reached, result.reason, result.steps, result.duration_s,
                          moving_fraction(result.log, result.t_goal_sent, t_end), ate_mm(result), ch,
                          {str(c): int((names == c).sum()) for c in set(names.tolist())})


def _views(ax_top, ax_side) -> None:
    ax_top.set_xlabel("x (m)")
    ax_top.set_ylabel("y (m)")
    ax_top.set_aspect("equal")
    ax_side.set_xlabel("x (m)")
    ax_side.set_ylabel("z (m)")
    ax_side.set_aspect("equal")


def write_report(result: MissionResult, plant, path: str | None = None) -> str:
    """Write ``report.md`` and its PNGs into the mission's folder; returns the report's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = result.out_dir
    os.makedirs(out, exist_ok=True)
    fig_ = figures(result, plant)
    P, Q = _pairs(result)
    gt_pts, gt_labels = plant.sample_surface(60_000, seed=2)

    # trajectories
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 5))
    for ax, (i, j) in ((a, (0, 1)), (b, (0, 2))):
        ax.scatter(gt_pts[::10, i], gt_pts[::10, j], s=0.2, c="0.8")
        if len(Q):
            ax.plot(Q[:, i], Q[:, j], "k-", lw=2, label="true camera")
            ax.plot(P[:, i], P[:, j], "r--", lw=1.5, label="SLAM")
        ax.plot([result.mission.goal[i]], [result.mission.goal[j]], "*", c="orange", ms=14, label="goal")
    _views(a, b)
    a.legend(loc="best", fontsize=8)
    fig.suptitle(f"camera trajectory: ATE {fig_.ate_rmse_mm:.1f} mm")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "trajectory.png"), dpi=110)
    plt.close(fig)

    # map by class
    pts, names = map_points(result)
    colours = {"traversable": "tab:brown", "obstacle": "tab:green"}
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 5))
    for ax, (i, j) in ((a, (0, 1)), (b, (0, 2))):
        for cls, c in colours.items():
            m = names == cls
            ax.scatter(pts[m, i], pts[m, j], s=1, c=c, label=f"{cls} ({m.sum()})")
    _views(a, b)
    a.legend(loc="best", fontsize=8, markerscale=6)
    fig.suptitle("semantic map (occupied voxels by most likely class)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "map.png"), dpi=110)
    plt.close(fig)

    # chamfer heatmaps
    _, cpts, dist = chamfer(result, plant)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 5))
    sc = None
    for ax, (i, j) in ((a, (0, 1)), (b, (0, 2))):
        ax.scatter(gt_pts[::10, i], gt_pts[::10, j], s=0.2, c="0.85")
        if len(cpts):
            sc = ax.scatter(cpts[:, i], cpts[:, j], s=1.5, c=np.clip(dist, 0, 10), cmap="turbo", vmin=0, vmax=10)
    _views(a, b)
    if sc is not None:
        fig.colorbar(sc, ax=[a, b], label="one-way Chamfer distance (mm)")
    fig.suptitle("map to ground truth: one-way Chamfer (top, side)")
    fig.savefig(os.path.join(out, "chamfer.png"), dpi=110)
    plt.close(fig)

    lines = [f"# Mission report: {result.mission.plant}", "",
             f"**{'Goal reached' if result.reached else 'Goal NOT reached'}**: {result.reason}", "",
             f"- mission: {result.mission.describe()}",
             f"- actions sent: {fig_.steps}; time from goal to end: {fig_.time_to_goal_s:.1f} s",
             f"- robot moving {fig_.moving_fraction:.0%} of that time (paper: 300 ms per 1.3 s = 23 %)",
             f"- SLAM ATE (RMSE against the simulator's truth): {fig_.ate_rmse_mm:.2f} mm", "",
             "## Trajectory", "", "![trajectory](trajectory.png)", "",
             "## Semantic map", "", "![map](map.png)", "",
             "voxels: " + ", ".join(f"{k} {v}" for k, v in sorted(fig_.voxels.items())), "",
             "## Mapping accuracy (one-way Chamfer, map voxels to ground truth)", "", "![chamfer](chamfer.png)", "",
             "| category | mean mm | std mm | median mm |", "| --- | --- | --- | --- |"]
    for cat, (m, s, med) in fig_.chamfer.items():
        lines.append(f"| {cat} | {m:.2f} | {s:.2f} | {med:.2f} |")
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
