"""A picture of a plan, like the paper's plan figures: the path on the manifold with n and b.

Traversable centroids are green, obstacle centroids red, the path green-black with the surface
normal n (blue) and the branch heading b (magenta) drawn every few states; visibility goal
states are orange, the target a star. matplotlib (Agg) is imported only here.
"""

from __future__ import annotations

import numpy as np


def plot_plan(path_png: str, traversable: np.ndarray, obstacles: np.ndarray, result, start=None,
              goal_point=None, target=None, title: str = "", margin: float = 0.04, arrows: int = 24) -> None:
    """Write a PNG of ``result`` (a ``PlanResult``) over the map, cropped to the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = [np.asarray(result.points).reshape(-1, 3)]
    for extra in (start, goal_point, target):
        if extra is not None:
            pts.append(np.asarray(extra, float).reshape(1, 3))
    allp = np.concatenate(pts)
    lo, hi = allp.min(0) - margin, allp.max(0) + margin
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2

    def crop(cloud: np.ndarray) -> np.ndarray:
        cloud = np.asarray(cloud).reshape(-1, 3)
        keep = np.all(np.abs(cloud - centre) <= half, axis=1)
        c = cloud[keep]
        if len(c) > 20000:
            c = c[np.random.default_rng(0).choice(len(c), 20000, replace=False)]
        return c

    fig = plt.figure(figsize=(8, 8))
    ax = fig.add_subplot(projection="3d", computed_zorder=False)  # draw in zorder: path over clouds
    t, o = crop(traversable), crop(obstacles)
    ax.scatter(t[:, 0], t[:, 1], t[:, 2], s=1, c="#3cb44b", alpha=0.12, depthshade=False, label="traversable", zorder=1)
    if len(o):
        ax.scatter(o[:, 0], o[:, 1], o[:, 2], s=1, c="#e6194b", alpha=0.08, depthshade=False, label="obstacle", zorder=1)
    p = np.asarray(result.points).reshape(-1, 3)
    if len(p):
        ax.plot(p[:, 0], p[:, 1], p[:, 2], c="#111111", lw=2.5, label="path", zorder=5)
        step = max(1, len(p) // arrows)
        k = np.arange(0, len(p), step)
        scale = half * 0.15
        n, b = np.asarray(result.normals)[k], np.asarray(result.headings)[k]
        ax.quiver(p[k, 0], p[k, 1], p[k, 2], n[:, 0], n[:, 1], n[:, 2], length=scale, color="#1f3fbf", lw=1.4,
                  label="n", zorder=6)
        q = p[k] + 0.25 * scale * n  # b drawn just off the surface, else it hides in the path
        ax.quiver(q[:, 0], q[:, 1], q[:, 2], b[:, 0], b[:, 1], b[:, 2], length=scale, color="#c2185b", lw=1.4,
                  label="b", zorder=6)
        ax.scatter(*p[0], s=60, c="#1f77b4", marker="o", label="start", zorder=7)
        ax.scatter(*p[-1], s=60, c="#2ca02c", marker="s", label="end", zorder=7)
    goals = getattr(result, "goals", None)
    if target is not None and goals is not None and len(goals):
        g = crop(goals.points)
        ax.scatter(g[:, 0], g[:, 1], g[:, 2], s=10, c="#ff9900", label="visibility goals", zorder=4)
    if target is not None:
        ax.scatter(*np.asarray(target, float), s=160, c="#ff9900", marker="*", edgecolors="k", label="target", zorder=8)
    if goal_point is not None:
        ax.scatter(*np.asarray(goal_point, float), s=80, c="#ff9900", marker="X", edgecolors="k", label="goal", zorder=8)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title or f"{result.status}: {len(result.primitives)} actions, {result.expansions} expansions, "
                 f"{result.planning_ms:.1f} ms")
    ax.legend(loc="upper left", fontsize=7, markerscale=2)
    fig.tight_layout()
    fig.savefig(path_png, dpi=110)
    plt.close(fig)
