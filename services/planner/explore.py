"""Exploring the mapped manifold for a goal it does not hold yet (beyond the paper, which stops).

Live, the map holds only what the camera has seen. While it holds no goal state (a visibility
target no mapped stem point sees, a point goal whose stem is not mapped) or none the robot can
reach, the robot moves to the reachable mapped state that scores best on a geometric proxy of
the goal, so that the camera, which looks ahead along the stem, maps what the goal needs:

* how far the distance from the state's camera to a point to look at lies outside the viewing
  band [``view_near_m``, ``view_far_m``] (the D405 maps best at mid-range), plus
  ``angle_weight_m`` per radian between the optical axis and the ray to it (and, for a point on
  a stem, per radian of incidence on that stem's surface), plus ``occluded_m`` where that ray
  crosses mapped voxels (lower is better);
* the point to look at: a visibility goal's target; goal states cut off from the robot: the
  nearest of them. The camera maps what it looks at, 7-50 cm ahead, so the robot goes where it
  sees what the map lacks, not onto it;
* a point goal whose stem is not mapped (``unmapped_point_goals``): the distance from the
  state's contact point to the goal (the robot climbs to it over the stem it maps on the way).

Candidates are every state within ``radius_m`` of path length over the state graph (one Dijkstra
from the start, edges as the robot can drive them); the path to the chosen one comes from the
Dijkstra's predecessors, so it is a real path over mapped, collision-free, docking-checked steps.
A candidate must beat the robot's own score by ``margin_m``, and the previous target is kept
unless a new one beats it by ``margin_m`` (no dithering between two near-equal ones). No I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from services.planner.config import CameraViewConfig, ExploreConfig, VisibilityConfig
from services.planner.frames import camera_poses
from services.planner.graph import StateGraph
from services.planner.visibility import VoxelIndex

Score = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""(p, n, b) rows -> score per state, metres-like, lower is better."""

OCCLUSION_CANDIDATES = 64  # the occlusion test (ray marching) runs on this many best candidates only


@dataclass
class Scorer:
    """A goal's proxy: ``base`` for every candidate; ``penalty`` (costly: ray marching) only for
    the best few and the robot's own state, the rest counted at ``worst_penalty``."""

    base: Score
    penalty: Score | None = None
    worst_penalty: float = 0.0

    def __call__(self, p: np.ndarray, n: np.ndarray, b: np.ndarray, always: int | None = None) -> np.ndarray:
        j = np.asarray(self.base(p, n, b), float).copy()
        if self.penalty is None or not len(j):
            return j
        best = np.argsort(j, kind="stable")[:OCCLUSION_CANDIDATES]
        if always is not None and always not in best:
            best = np.append(best, always)
        extra = np.full(len(j), self.worst_penalty)
        extra[best] = self.penalty(p[best], n[best], b[best])
        return j + extra


@dataclass
class ExploreChoice:
    """Where exploring goes: the path's nodes and primitive indices, and the scores."""

    nodes: list[int]
    primitives: list[int]
    target_point: np.ndarray
    score: float          # the target's score
    start_score: float    # the robot's own
    candidates: int = 0   # reachable states scored


def point_score(point) -> Scorer:
    """Distance from a state's contact point to ``point`` (a point goal whose stem is not mapped:
    the robot goes there, mapping the stem ahead of it on the way)."""
    q = np.asarray(point, float).reshape(3)
    return Scorer(lambda p, n, b: np.linalg.norm(np.asarray(p, float).reshape(-1, 3) - q, axis=1))


def visibility_score(target, camera: CameraViewConfig, cfg: ExploreConfig, voxels: VoxelIndex | None,
                     vis: VisibilityConfig, surface_normal=None) -> Scorer:
    """How near a state's camera is to looking at ``target``: range and facing for every
    candidate, occlusion in the current map for the best ones (see the module docstring).
    ``surface_normal``: the outward normal of the surface the target lies on (a point goal on a
    stem), when known: viewing it at a grazing angle or from behind maps it badly or not at all,
    so ``angle_weight_m`` per radian of incidence is added too."""
    t = np.asarray(target, float).reshape(3)
    ns = None if surface_normal is None else np.asarray(surface_normal, float).reshape(3)

    def base(p: np.ndarray, n: np.ndarray, b: np.ndarray) -> np.ndarray:
        poses = camera_poses(p, n, b, camera)
        ray = t[None, :] - poses[:, :3, 3]
        dist = np.linalg.norm(ray, axis=1)
        unit = ray / np.maximum(dist, 1e-9)[:, None]
        cos = np.einsum("ij,ij->i", poses[:, :3, 2], unit)
        j = np.maximum(dist - cfg.view_far_m, 0.0) + np.maximum(cfg.view_near_m - dist, 0.0)
        j = j + cfg.angle_weight_m * np.arccos(np.clip(cos, -1.0, 1.0))
        if ns is not None:
            j = j + cfg.angle_weight_m * np.arccos(np.clip(-unit @ ns, -1.0, 1.0))
        return j

    def occluded(p: np.ndarray, n: np.ndarray, b: np.ndarray) -> np.ndarray:
        assert voxels is not None
        c = camera_poses(p, n, b, camera)[:, :3, 3]
        res = voxels.resolution
        return np.where(voxels.segment_blocked(c, t, vis.step_voxels * res, vis.skip_voxels * res), cfg.occluded_m, 0.0)

    use = voxels is not None and cfg.occluded_m > 0
    return Scorer(base, occluded if use else None, cfg.occluded_m if use else 0.0)


def forward_matrix(graph: StateGraph, succ: np.ndarray | None = None) -> scipy.sparse.csr_matrix:
    """The state graph as a sparse matrix u -> v (cost), parallel edges reduced to the cheapest."""
    table = graph.node_succ if succ is None else succ
    n = len(graph)
    src = np.repeat(np.arange(n), 4)
    dst = table.reshape(-1)
    w = graph.node_cost.reshape(-1)
    ok = dst >= 0
    src, dst, w = src[ok], dst[ok], np.maximum(w[ok], 1e-12)
    key = src.astype(np.int64) * n + dst
    order = np.lexsort((w, key))
    first = np.ones(len(order), bool)
    first[1:] = key[order][1:] != key[order][:-1]
    keep = order[first]
    return scipy.sparse.csr_matrix((w[keep], (src[keep], dst[keep])), shape=(n, n))


def route_to(graph: StateGraph, table: np.ndarray, pred: np.ndarray, start: int,
             node: int) -> tuple[list[int], list[int]]:
    """The states from ``start`` to ``node`` along a shortest-path predecessor array, and the
    cheapest primitive of each step (``table[u, a]`` is the state primitive ``a`` leads to)."""
    path = [node]
    while path[-1] != start:
        path.append(int(pred[path[-1]]))
    path.reverse()
    prims = []
    for u, v in zip(path[:-1], path[1:]):
        options = [a for a in range(4) if table[u, a] == v]
        prims.append(min(options, key=lambda a: graph.node_cost[u, a]))
    return path, prims


def explore(graph: StateGraph, start: int, score: Scorer, cfg: ExploreConfig,
            succ: np.ndarray | None = None, keep: np.ndarray | None = None,
            matrix: scipy.sparse.csr_matrix | None = None) -> ExploreChoice | None:
    """The path to the best-scoring reachable state, or None when none beats the robot's own
    state by ``cfg.margin_m`` (the mapped manifold has nothing better to offer yet).

    ``succ``: the successor table to drive (the graph's with banned edges removed);
    ``keep``: the previous target's position, kept while nothing beats it by ``margin_m``;
    ``matrix``: ``forward_matrix(graph, succ)`` when the caller has it already (per map version)."""
    table = graph.node_succ if succ is None else succ
    if matrix is None:
        matrix = forward_matrix(graph, table)
    dist, pred = scipy.sparse.csgraph.dijkstra(matrix, directed=True, indices=int(start),
                                               return_predecessors=True, limit=cfg.radius_m)
    nodes = np.flatnonzero(np.isfinite(dist))
    m = graph.manifold
    i = nodes >> 2
    sn = np.where(nodes & 2, -1.0, 1.0)[:, None]
    sb = np.where(nodes & 1, -1.0, 1.0)[:, None]
    p, n, b = m.points[i], sn * m.normals[i], sb * m.headings[i]
    here = int(np.flatnonzero(nodes == start)[0])
    j = score(p, n, b, always=here)
    j_start = float(j[here])
    order = np.lexsort((dist[nodes], j))  # best score first; the nearer of equals
    best = int(order[0])
    if keep is not None:
        near = np.flatnonzero(np.linalg.norm(p - np.asarray(keep, float), axis=1) <= graph.resolution * 1.5)
        if len(near):
            kept = int(near[np.argmin(j[near])])
            if j[kept] <= j[best] + cfg.margin_m:
                best = kept
    if nodes[best] == start or j[best] > j_start - cfg.margin_m:
        return None
    path, prims = route_to(graph, table, pred, start, int(nodes[best]))
    return ExploreChoice(path, prims, p[best].copy(), float(j[best]), j_start, len(nodes))
