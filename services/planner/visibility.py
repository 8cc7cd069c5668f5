"""Visibility goals: the states from which a target point can be seen (paper, "Goal Condition").

Rays leave the target in a Fibonacci-sphere pattern and are marched through the voxel map
(the paper intersects octahedral meshes; ray-voxel casting at 1/3-voxel steps answers the same
question on the map itself). A ray whose first occupied voxel is traversable gives four
candidate states at that centroid (+-n, +-b); a candidate is kept when the target lies in the
camera frustum for the fixed robot-to-camera transform and the segment from the camera to the
target crosses no occupied voxel (leaf or stem). The kept states are the goal set of a
multi-goal A*.
"""

from __future__ import annotations

import math

import numpy as np

from services.planner.config import CameraViewConfig, VisibilityConfig
from services.planner.frames import camera_poses, in_frustum
from services.planner.goals import GoalStates
from services.planner.graph import node_id

_BIAS = 1 << 20
FREE, TRAVERSABLE, OBSTACLE = 0, 1, 2


def _codes(keys: np.ndarray) -> np.ndarray:
    k = keys.astype(np.int64) + _BIAS
    return (k[..., 0] << 42) | (k[..., 1] << 21) | k[..., 2]


class VoxelIndex:
    """Which voxel holds what: traversable (with its centroid index), obstacle or nothing."""

    def __init__(self, traversable: np.ndarray, obstacles: np.ndarray, resolution: float) -> None:
        self.resolution = float(resolution)
        trav = np.asarray(traversable, float).reshape(-1, 3)
        obs = np.asarray(obstacles, float).reshape(-1, 3)
        codes = np.concatenate([_codes(np.floor(trav / resolution)), _codes(np.floor(obs / resolution))])
        label = np.concatenate([np.full(len(trav), TRAVERSABLE), np.full(len(obs), OBSTACLE)]).astype(np.int8)
        index = np.concatenate([np.arange(len(trav)), np.full(len(obs), -1)])
        order = np.argsort(codes, kind="stable")
        self._codes, self._label, self._index = codes[order], label[order], index[order]

    def lookup(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(label, traversable index or -1) of the voxel containing each point."""
        shape = points.shape[:-1]
        if len(self._codes) == 0:
            return np.zeros(shape, np.int8), np.full(shape, -1)
        c = _codes(np.floor(points / self.resolution)).reshape(-1)
        pos = np.minimum(np.searchsorted(self._codes, c), len(self._codes) - 1)
        hit = self._codes[pos] == c
        label = np.where(hit, self._label[pos], FREE).reshape(shape)
        index = np.where(hit, self._index[pos], -1).reshape(shape)
        return label, index

    def segment_blocked(self, starts: np.ndarray, end: np.ndarray, step: float, skip_end: float) -> np.ndarray:
        """Per start: does the segment start -> end cross an occupied voxel (ignoring ``skip_end``
        metres at the end, where the target's own voxel is)?"""
        blocked = np.zeros(len(starts), dtype=bool)
        for lo in range(0, len(starts), 512):
            s = starts[lo:lo + 512]
            d = end[None, :] - s
            length = np.linalg.norm(d, axis=1)
            n = int(math.ceil(length.max() / step)) + 1
            t = np.arange(n)[None, :] * step  # (1, n) metres from the start
            pts = s[:, None, :] + d[:, None, :] / length[:, None, None] * t[:, :, None]
            label, _ = self.lookup(pts)
            inside = t <= (length[:, None] - skip_end)
            blocked[lo:lo + 512] = np.any((label != FREE) & inside, axis=1)
        return blocked


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` unit vectors spread evenly over the sphere (golden-angle spiral)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def first_hits(voxels: VoxelIndex, target: np.ndarray, cfg: VisibilityConfig) -> np.ndarray:
    """Traversable centroid indices where a ray from the target first meets a stem (not a leaf)."""
    res = voxels.resolution
    dirs = fibonacci_sphere(cfg.n_rays)
    t = np.arange(cfg.skip_voxels * res, cfg.max_range, cfg.step_voxels * res)
    hits = []
    for lo in range(0, len(dirs), 256):
        d = dirs[lo:lo + 256]
        label, index = voxels.lookup(target[None, None, :] + d[:, None, :] * t[None, :, None])
        occupied = label != FREE
        any_hit = occupied.any(axis=1)
        first = np.argmax(occupied, axis=1)
        rows = np.flatnonzero(any_hit)
        lab = label[rows, first[rows]]
        hits.append(index[rows, first[rows]][lab == TRAVERSABLE])
    return np.unique(np.concatenate(hits)) if hits else np.zeros(0, np.int64)


def visibility_goals(points: np.ndarray, normals: np.ndarray, headings: np.ndarray, voxels: VoxelIndex,
                     target, camera: CameraViewConfig, cfg: VisibilityConfig,
                     near_to: np.ndarray | None = None) -> tuple[GoalStates, np.ndarray]:
    """The goal set for seeing ``target`` and the node ids of its states.

    ``points``/``normals``/``headings``: the manifold's centroids and canonical vectors.
    ``near_to``: when given, the ``max_goals`` states nearest to it are kept (else nearest the target).
    Candidates: the centroids a ray from the target meets first (the paper) and, with
    ``cfg.camera_candidates``, every centroid within the camera's reach of the target; each of
    their four states is kept when its camera has the target in view with no voxel in between.
    """
    target = np.asarray(target, float)
    hit = first_hits(voxels, target, cfg)
    idx = hit
    if cfg.camera_candidates and len(points):
        reach = camera.far + math.hypot(camera.offset_n, camera.offset_b)
        near = np.flatnonzero(np.linalg.norm(np.asarray(points, float) - target, axis=1) <= reach)
        idx = np.union1d(hit, near)
    if len(idx) == 0:
        return GoalStates(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))), np.zeros(0, np.int64)
    sn = np.array([1, 1, -1, -1])
    sb = np.array([1, -1, 1, -1])
    ci = np.repeat(idx, 4)
    csn, csb = np.tile(sn, len(idx)), np.tile(sb, len(idx))
    p = points[ci]
    n = csn[:, None] * normals[ci]
    b = csb[:, None] * headings[ci]
    poses = camera_poses(p, n, b, camera)
    keep = in_frustum(poses, target, camera) & (np.linalg.norm(poses[:, :3, 3] - target, axis=1) <= cfg.max_view_m)
    res = voxels.resolution
    if keep.any():
        rows = np.flatnonzero(keep)
        # the paper's ray hits are always tested; the camera candidates nearest the robot (or
        # the target) up to ``max_camera_tests``
        extra = rows[~np.isin(ci[rows], hit)]
        if len(extra) > cfg.max_camera_tests:
            ref = target if near_to is None else np.asarray(near_to, float)
            far = np.argsort(np.linalg.norm(p[extra] - ref, axis=1), kind="stable")[cfg.max_camera_tests:]
            keep[extra[far]] = False
            rows = np.flatnonzero(keep)
        blocked = voxels.segment_blocked(poses[rows, :3, 3], target, cfg.step_voxels * res, cfg.skip_voxels * res)
        keep[rows[blocked]] = False
    p, n, b, ci, csn, csb = p[keep], n[keep], b[keep], ci[keep], csn[keep], csb[keep]
    ref = target if near_to is None else np.asarray(near_to, float)
    order = np.argsort(np.linalg.norm(p - ref, axis=1), kind="stable")[: cfg.max_goals]
    nodes = np.array([node_id(i, s1, s2) for i, s1, s2 in zip(ci[order], csn[order], csb[order])], dtype=np.int64)
    exact = ~np.isin(ci[order], hit)  # camera candidates: that state's own camera was checked
    return GoalStates(p[order], n[order], b[order], exact=exact, nodes=nodes), nodes
