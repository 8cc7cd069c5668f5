"""Analytic depth scenes for the mapper tests: a wall, a vertical cylinder (a stem) and a tilted
square plate (a leaf), rendered exactly by ray intersection, so every expectation can be worked
out by hand."""

from __future__ import annotations

import numpy as np
import pytest


def intrinsics(w: int, h: int, hfov_deg: float = 87.0) -> tuple[float, float, float, float]:
    fx = (w / 2) / np.tan(np.radians(hfov_deg / 2))
    return fx, fx, (w - 1) / 2, (h - 1) / 2


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def pose(R: np.ndarray | None = None, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def render(w: int, h: int, T_world_camera: np.ndarray, *, wall_z: float = 0.45, stem=True, leaf=True,
           holes: bool = False):
    """(depth float32 HxW [m], labels int8 HxW: 0 stem, 1 leaf, -1 wall) seen from the pose.

    World: wall plane z = wall_z; stem: cylinder along y through (0.01, *, 0.12), radius 8 mm;
    leaf: square plate of half-size 35 mm centred at (-0.05, 0.02, 0.2), tilted."""
    fx, fy, cx, cy = intrinsics(w, h)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    d_cam = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, float)], -1)
    R, o = T_world_camera[:3, :3], T_world_camera[:3, 3]
    d = d_cam @ R.T  # world ray per unit camera depth
    t_best = np.full((h, w), np.inf)
    lab = np.full((h, w), -1, np.int8)
    # wall
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wall_z - o[2]) / d[..., 2]
    ok = t > 0
    t_best[ok] = t[ok]
    if stem:
        a, c, r = 0.01, 0.12, 0.008
        A = d[..., 0] ** 2 + d[..., 2] ** 2
        B = 2 * (d[..., 0] * (o[0] - a) + d[..., 2] * (o[2] - c))
        C = (o[0] - a) ** 2 + (o[2] - c) ** 2 - r * r
        disc = B * B - 4 * A * C
        tc = (-B - np.sqrt(np.maximum(disc, 0))) / (2 * A)
        hit = (disc > 0) & (tc > 0) & (tc < t_best)
        t_best[hit], lab[hit] = tc[hit], 0
    if leaf:
        n = np.array([0.3, -0.5, -1.0])
        n /= np.linalg.norm(n)
        p0 = np.array([-0.05, 0.02, 0.2])
        e1 = np.cross(n, [0, 1, 0]); e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        den = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            tl = ((p0 - o) @ n) / den
        P = o + tl[..., None] * d
        inl = (np.abs((P - p0) @ e1) < 0.035) & (np.abs((P - p0) @ e2) < 0.035)
        hit = inl & (tl > 0) & (tl < t_best)
        t_best[hit], lab[hit] = tl[hit], 1
    depth = np.where(np.isfinite(t_best), t_best, 0).astype(np.float32)
    if holes:
        depth[::17, ::13] = 0
    return depth, lab


def frustum_frame(res: float, angle: float, w: int = 96, h: int = 64):
    """(frame, block keys, block states, block corners) of the analytic scene seen at ``angle``
    with holes, the blocks of its frustum classified as ``rays.compute_update`` does."""
    from services.semantics.mapper import rays
    from services.semantics.mapper.config import OctreeConfig

    cfg = OctreeConfig(resolution=res)
    T = pose(rot_y(angle), (0.02, -0.01, -0.03))
    depth, lab = render(w, h, T, holes=True, wall_z=0.3)
    fx, fy, cx, cy = intrinsics(w, h)
    scan = rays.Scan(depth, fx, fy, cx, cy, T, lab)
    dfree = np.where(depth > cfg.min_range, np.minimum(depth, cfg.max_range), 0).astype(np.float32)
    fr = rays._Frame(scan, cfg, dfree)
    keys, state, base, _, _ = rays._frustum_blocks(fr)
    return fr, keys, state, base


@pytest.fixture
def scene():
    return render
