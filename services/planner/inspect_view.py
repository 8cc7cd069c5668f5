"""Which surfels a camera pose sees close enough: the one sensor model of inspection.

The same test scores a candidate view (expected gain: how many unseen surfels it would see)
and books what a measured pose did see (coverage), on the planner's map or, for evaluation, on
the simulator's true map. A surfel x with normal n is seen from a camera at c when

* x is inside the D405's field of view (the planner's camera configuration: hfov x vfov);
* ``near_m`` <= |x - c| <= ``fx_px * min_pest_m / min_pixels``: depth is valid and the smallest
  pest spans at least ``min_pixels`` (a pinhole projects size s at range r onto f s / r pixels);
* the surface faces the camera: the angle between n and c - x is at most ``max_incidence_deg``
  (a leaf's underside is seen from below only, a stem voxel from its own side only);
* the segment c -> x crosses no mapped voxel, except the last ``skip_voxels`` at x.

A view that sees a surfel does not make it certain: a pest that spans ``min_pixels`` is found
with probability ``p_min_detect``, one that spans ``sure_pixels`` or more with certainty
(``detect_probability``, linear between). A surfel's uncertainty is the probability that a pest
on it is still unfound (1 unseen, the product of 1 - p over its views after), and a view's
expected gain is the uncertainty it removes: the sum over what it sees of uncertainty x p.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from services.planner.inspect_config import InspectConfig
from services.planner.inspect_surface import Occupancy



class CameraView(Protocol):
    """The field of view a seen-test needs (the planner's camera configuration has it)."""

    hfov_deg: float
    vfov_deg: float


PAIR_CHUNK = 8192  # camera-surfel pairs ray-marched at once (memory: chunk x steps x 3 floats)


def detect_probability(distance_m: np.ndarray, cfg: InspectConfig) -> np.ndarray:
    """Probability that one view finds the smallest pest at this range: ``p_min_detect`` where it
    spans ``min_pixels``, 1 from ``sure_pixels`` on (a pinhole: f s / r pixels), linear between."""
    px = cfg.fx_px * cfg.min_pest_m / np.maximum(np.asarray(distance_m, float), 1e-9)
    ramp = np.clip((px - cfg.min_pixels) / (cfg.sure_pixels - cfg.min_pixels), 0.0, 1.0)
    return cfg.p_min_detect + (1.0 - cfg.p_min_detect) * ramp


def seen_pairs(T_world_camera: np.ndarray, points: np.ndarray, normals: np.ndarray, occupancy: Occupancy,
               camera: CameraView, cfg: InspectConfig,
               tree: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(camera index, surfel index) of every pair where the camera sees the surfel close enough.

    ``T_world_camera``: (K, 4, 4) or (4, 4); ``points``/``normals``: the surfels (S, 3);
    ``tree``: a ``cKDTree`` of ``points`` when the caller has one."""
    cam, surf, _ = seen_views(T_world_camera, points, normals, occupancy, camera, cfg, tree)
    return cam, surf


def seen_views(T_world_camera: np.ndarray, points: np.ndarray, normals: np.ndarray, occupancy: Occupancy | None,
               camera: CameraView, cfg: InspectConfig, tree: cKDTree | None = None,
               max_range_m: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``seen_pairs`` with each pair's detection probability (``detect_probability``).

    ``max_range_m`` (None: the pest range) and ``occupancy`` None (no occlusion test) widen the
    test for exploring: which open surface a camera looks at from farther, to go nearer to it."""
    T = np.asarray(T_world_camera, float).reshape(-1, 4, 4)
    pts = np.asarray(points, float).reshape(-1, 3)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    if not len(T) or not len(pts):
        return empty
    r_max = cfg.max_range_m if max_range_m is None else float(max_range_m)
    tree = tree if tree is not None else cKDTree(pts)
    near = tree.query_ball_point(T[:, :3, 3], r_max)
    counts = np.fromiter((len(x) for x in near), np.int64, len(near))
    if counts.sum() == 0:
        return empty
    cam = np.repeat(np.arange(len(T)), counts)
    surf = np.fromiter((j for x in near for j in x), np.int64, int(counts.sum()))
    c = T[cam, :3, 3]
    rel = pts[surf] - c
    dist = np.linalg.norm(rel, axis=1)
    q = np.einsum("kji,kj->ki", T[cam, :3, :3], rel)  # R^T (x - c): the surfel in camera coordinates
    tx = math.tan(math.radians(camera.hfov_deg) / 2)
    ty = math.tan(math.radians(camera.vfov_deg) / 2)
    z = q[:, 2]
    ok = (z > 1e-9) & (np.abs(q[:, 0]) <= tx * z) & (np.abs(q[:, 1]) <= ty * z)
    ok &= (dist >= cfg.near_m) & (dist <= r_max)
    facing = -np.einsum("ij,ij->i", rel, np.asarray(normals, float)[surf]) / np.maximum(dist, 1e-12)
    ok &= facing >= math.cos(math.radians(cfg.max_incidence_deg))
    rows = np.flatnonzero(ok)
    if len(rows) and occupancy is not None:
        blocked = _blocked(c[rows], pts[surf[rows]], occupancy, cfg)
        ok[rows[blocked]] = False
    return cam[ok], surf[ok], detect_probability(dist[ok], cfg)


def _blocked(starts: np.ndarray, ends: np.ndarray, occupancy: Occupancy, cfg: InspectConfig) -> np.ndarray:
    """Per segment start -> end: does it cross a mapped voxel before ``skip_voxels`` from its end?"""
    res = occupancy.resolution
    step, skip = cfg.step_voxels * res, cfg.skip_voxels * res
    out = np.zeros(len(starts), bool)
    for lo in range(0, len(starts), PAIR_CHUNK):
        s, e = starts[lo:lo + PAIR_CHUNK], ends[lo:lo + PAIR_CHUNK]
        d = e - s
        length = np.linalg.norm(d, axis=1)
        unit = d / np.maximum(length, 1e-12)[:, None]
        n = int(math.ceil(max(float(length.max()) - skip, 0.0) / step)) + 1
        t = np.arange(n) * step
        pts = s[:, None, :] + unit[:, None, :] * t[None, :, None]
        inside = t[None, :] <= (length - skip)[:, None]
        out[lo:lo + PAIR_CHUNK] = np.any(occupancy.occupied(pts) & inside, axis=1)
    return out


def view_gains(T_world_camera: np.ndarray, points: np.ndarray, normals: np.ndarray, occupancy: Occupancy,
               camera: CameraView, cfg: InspectConfig, tree: cKDTree | None = None,
               uncertainty: np.ndarray | None = None) -> np.ndarray:
    """Per camera pose: the expected gain, the sum over the surfels it sees close enough of their
    ``uncertainty`` (None: 1 each, all unseen) times the view's detection probability."""
    T = np.asarray(T_world_camera, float).reshape(-1, 4, 4)
    cam, surf, p = seen_views(T, points, normals, occupancy, camera, cfg, tree)
    w = p if uncertainty is None else p * np.asarray(uncertainty, float)[surf]
    return np.bincount(cam, weights=w, minlength=len(T)).astype(float)
