"""Stereo artifacts are removed before fusion: flying pixels between a foreground and a background
plane inside the range never become occupied voxels, while both planes do; a clean surface, a
thin stem and a steep but real slope are left alone; bad input is one clear error."""

import numpy as np
import pytest
from conftest import intrinsics, pose

from common.depth_artifacts import (DepthArtifactConfig, DepthArtifactError, artifact_mask, clean_depth,
                                    jump_mask, sigma_z, smooth_depth)
from common.messages import SEGMENTER_CLASSES, Frame, Intrinsics, Labels, Pose
from services.semantics.mapper import octree_keys as K
from services.semantics.mapper.config import FusionConfig, MapperConfig, OctreeConfig
from services.semantics.mapper.logodds import decide
from services.semantics.mapper.mapper import Mapper

W, H = 160, 120
SCALE = 10000.0
Z_FG, Z_BG = 0.1515, 0.4005  # a leaf 15 cm away, a wall 40 cm away (both inside the D405's range), mid-voxel


def ray_points(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    return np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], 1)


def step_scene(rng: np.random.Generator, noise: bool = True):
    """(depth, flying) : the left half a plane at Z_FG, the right half at Z_BG, and in the two
    columns at the step every pixel "flying" at a depth between them (the worst case: each one
    a mixed pixel, and a leaf label on all of them); D405 noise z^2 sigma_d / (f B)."""
    fx, fy, cx, cy = intrinsics(W, H)
    depth = np.full((H, W), Z_BG, np.float32)
    depth[:, : W // 2] = Z_FG
    if noise:
        depth += sigma_z(depth, fx, DepthArtifactConfig(subpixel_sigma_px=0.08)) * rng.standard_normal((H, W))
    flying = np.zeros((H, W), bool)
    flying[:, W // 2 - 1: W // 2 + 1] = True
    mix = rng.uniform(0.1, 0.9, flying.sum())  # at least 2.5 cm from either plane
    depth[flying] = Z_FG + mix * (Z_BG - Z_FG)
    return depth.astype(np.float32), flying


def step_messages(seq: int, depth: np.ndarray):
    fx, fy, cx, cy = intrinsics(W, H)
    frame = Frame(seq=seq, stamp_ns=seq * 1000, intrinsics=Intrinsics(fx, fy, cx, cy, W, H), depth_scale=SCALE,
                  depth=np.round(depth * SCALE).astype(np.uint16))
    index = np.full((H, W), SEGMENTER_CLASSES.index("leaves"), np.uint8)  # every pixel an obstacle hit
    labels = Labels(seq=seq, stamp_ns=seq * 1000, classes=list(SEGMENTER_CLASSES), index=index,
                    confidence=np.full((H, W), 0.95, np.float32))
    return frame, Pose(seq=seq, stamp_ns=seq * 1000, T_world_camera=pose()), labels


def fused(depth: np.ndarray, artifacts: DepthArtifactConfig, **fusion) -> Mapper:
    """One frame fused; no hit limit and certain hits by default (at 160x120 the wall at 40 cm has
    sigma_z ~ 3 voxels: one frame of it alone occupies nothing under the noise-weighted model,
    ``test_mapper_noise_model.py``; here the artifact filter is under test)."""
    fusion.setdefault("max_hit_sigma_voxels", 0.0)
    fusion.setdefault("noise_weighted_hits", False)
    m = Mapper(MapperConfig(octree=OctreeConfig(resolution=0.003), fusion=FusionConfig(artifacts=artifacts, **fusion)),
               epoch=1)
    f, p, lab = step_messages(0, depth)
    m.on_frame(f), m.on_labels(lab), m.on_pose(p)
    return m


def occupied_share(m: Mapper, points: np.ndarray) -> float:
    """Share of the points whose voxel is occupied."""
    index, val = m.tree.voxels()
    occ = {tuple(k) for k in np.asarray(index)[decide(val) > 0]}
    keys = np.floor(points / m.tree.resolution).astype(np.int64)
    return float(np.mean([tuple(k) in occ for k in keys]))


def test_flying_pixels_between_two_planes_never_become_occupied_voxels_but_the_planes_do():
    rng = np.random.default_rng(3)
    depth, flying = step_scene(rng)
    fx, fy, cx, cy = intrinsics(W, H)
    fly_pts = ray_points(np.where(flying, depth, 0), fx, fy, cx, cy)
    m = fused(depth, DepthArtifactConfig())
    assert occupied_share(m, fly_pts) == 0.0
    # both planes (away from the step) keep their pixels, each within its noise of the plane,
    # and every one of them is an occupied voxel
    fused_z = m.store.items[0].depth.astype(np.float32) / SCALE
    for cols, z0 in ((slice(0, W // 2 - 3), Z_FG), (slice(W // 2 + 3, W), Z_BG)):
        part = np.zeros_like(fused_z)
        part[:, cols] = fused_z[:, cols]
        assert (part[:, cols] > 0).mean() > 0.99
        assert np.abs(part[:, cols] - z0).max() < 4 * sigma_z(z0, fx)
        assert occupied_share(m, ray_points(part, fx, fy, cx, cy)) == 1.0
    # the same frame without the filter: the flying pixels are fused as leaf hits
    assert occupied_share(fused(depth, DepthArtifactConfig(enabled=False)), fly_pts) > 0.9


def test_every_flying_pixel_is_masked_and_the_silhouette_is_kept():
    depth, flying = step_scene(np.random.default_rng(4))
    fx, fy, cx, cy = intrinsics(W, H)
    mask = artifact_mask(depth, fx, fy, cx, cy)
    assert mask[flying].all()
    far, near = jump_mask(depth, fx, fy, cx, cy)
    assert not far[:, : W // 2 - 2].any()  # the foreground plane is never "behind" a jump
    kept = ~mask
    assert kept[:, : W // 2 - 2].mean() > 0.99 and kept[:, W // 2 + 3:].mean() > 0.99
    # without the flying pixels the foreground's last column is a silhouette: kept; the
    # background column beside it is half covered by the leaf edge: masked
    clean, _ = step_scene(np.random.default_rng(4), noise=False)
    clean[:, : W // 2] = Z_FG
    clean[:, W // 2:] = Z_BG
    m2 = artifact_mask(clean, fx, fy, cx, cy)
    assert not m2[:, W // 2 - 1].any() and m2[:, W // 2].all()


def plane(w: int, h: int, z0: float, tilt_deg: float):
    """Depth of a plane through (0, 0, z0) whose normal is tilted by ``tilt_deg`` about the
    camera's y axis, and each pixel's incidence angle [deg] (0 where the plane is behind)."""
    fx, fy, cx, cy = intrinsics(w, h)
    u, v = np.meshgrid((np.arange(w) - cx) / fx, (np.arange(h) - cy) / fy)
    n = np.array([np.sin(np.radians(tilt_deg)), 0.0, -np.cos(np.radians(tilt_deg))])
    r = np.stack([u, v, np.ones_like(u)], -1)
    den = r @ n
    z = (np.array([0, 0, z0]) @ n) / den  # X = z r on the plane: z (r . n) = p0 . n
    inc = np.degrees(np.arccos(np.clip(np.abs(den) / np.linalg.norm(r, axis=-1), 0, 1)))
    ok = (z > 0) & (z < 0.5)
    return np.where(ok, z, 0).astype(np.float32), np.where(ok, inc, 90.0)


def test_a_clean_noisy_surface_is_left_alone():
    fx, fy, cx, cy = intrinsics(W, H)
    rng = np.random.default_rng(5)
    for z0, tilt_deg in ((0.12, 0.0), (0.3, 45.0), (0.2, 60.0), (0.45, 30.0)):
        depth, inc = plane(W, H, z0, tilt_deg)
        noisy = depth + sigma_z(depth, fx, DepthArtifactConfig(subpixel_sigma_px=0.08)) * rng.standard_normal((H, W))
        noisy = np.where(depth > 0, noisy, 0).astype(np.float32)
        mask = artifact_mask(noisy, fx, fy, cx, cy)
        seen = (inc < 70)
        seen[[0, -1], :] = seen[:, [0, -1]] = False  # border pixels have fewer neighbours
        assert seen.sum() > 1000
        assert mask[seen].mean() < 0.005, (z0, tilt_deg, mask[seen].mean())
    # no step at all: not one pixel
    assert not artifact_mask(np.full((H, W), 0.2, np.float32), fx, fy, cx, cy).any()


def test_a_thin_stem_before_a_wall_keeps_its_pixels():
    """A 5 mm stem 15 cm away (~7 px wide at the D405's 424x240) before a wall at 40 cm: the
    silhouette is the near side of the jump, so the stem keeps its whole width; only the wall
    beside it goes."""
    w, h = 424, 240
    fx, fy, cx, cy = intrinsics(w, h)
    u = (np.arange(w) - cx) / fx * Z_FG  # lateral position at the stem's depth
    r = 0.0025
    inside = np.abs(u) < r
    z = np.where(inside, Z_FG - np.sqrt(np.maximum(r * r - u * u, 0)), Z_BG)
    depth = np.broadcast_to(z[None, :], (h, w)).astype(np.float32)
    mask = artifact_mask(depth, fx, fy, cx, cy)
    assert inside.sum() >= 6
    assert not mask[:, inside].any()
    assert mask[:, np.nonzero(inside)[0].max() + 1].all()


def test_invalid_and_isolated_pixels_are_masked():
    fx, fy, cx, cy = intrinsics(W, H)
    depth = np.zeros((H, W), np.float32)
    depth[50, 60] = 0.2  # one return with no neighbour
    depth[10:20, 10:20] = 0.25
    depth[15, 15] = np.nan
    mask = artifact_mask(depth, fx, fy, cx, cy)
    assert mask[50, 60] and mask[15, 15] and mask[0, 0]
    assert not mask[12, 12]
    assert np.array_equal(clean_depth(depth, fx, fy, cx, cy) > 0, ~mask)


def test_bad_input_is_one_clear_error():
    fx, fy, cx, cy = intrinsics(W, H)
    with pytest.raises(DepthArtifactError):
        artifact_mask(np.zeros((2, 3, 4), np.float32), fx, fy, cx, cy)
    with pytest.raises(DepthArtifactError):
        artifact_mask(np.zeros((H, W), np.float32), 0.0, fy, cx, cy)
    with pytest.raises(DepthArtifactError):
        DepthArtifactConfig(max_incidence_deg=90.0)


def test_the_filter_is_configuration():
    from common.config import load_config

    cfg = load_config(MapperConfig, overrides={"fusion.artifacts.enabled": "false",
                                               "fusion.artifacts.max_incidence_deg": "75"})
    assert cfg.fusion.artifacts == DepthArtifactConfig(enabled=False, max_incidence_deg=75.0)


def test_removed_pixels_are_dropped_whole_also_for_re_integration():
    """A masked pixel's ray is dropped (depth 0 in the stored observation: no hit, no free space),
    so a re-integration after a loop closure fuses the same cleaned depth."""
    depth, flying = step_scene(np.random.default_rng(6))
    m = fused(depth, DepthArtifactConfig())
    obs = m.store.items[0]
    assert (obs.depth[flying] == 0).all() and (obs.depth[:, : W // 2 - 3] > 0).all()
    before = m.tree.voxels()
    m.tree.clear()
    m.tree.insert_scan(obs.scan(), changes=False)
    after = m.tree.voxels()
    assert np.array_equal(before[0], after[0]) and np.array_equal(before[1], after[1])


def test_hits_stop_where_the_noise_exceeds_a_voxel_but_the_rays_still_clear():
    """sigma_z = z^2 sigma_d / (f B) at 160x120 (f = 84 px) reaches 3 mm at ~21 cm: the wall at
    40 cm adds no hits, yet the space in front of it is cleared; the leaf at 15 cm is mapped."""
    depth, _ = step_scene(np.random.default_rng(7), noise=False)
    depth[:, : W // 2] = Z_FG
    depth[:, W // 2:] = Z_BG
    fx, fy, cx, cy = intrinsics(W, H)
    m = fused(depth, DepthArtifactConfig(), max_hit_sigma_voxels=1.0)
    fg = np.zeros_like(depth)
    fg[:, : W // 2 - 3] = Z_FG
    bg = np.zeros_like(depth)
    bg[:, W // 2 + 3:] = Z_BG
    assert occupied_share(m, ray_points(fg, fx, fy, cx, cy)) > 0.99
    assert occupied_share(m, ray_points(bg, fx, fy, cx, cy)) == 0.0
    index, val = m.tree.voxels()
    centres = K.centres(np.asarray(index)[decide(val) == 0], m.tree.resolution)
    assert (centres[:, 2] > 0.3).any()  # free space out to the wall


def test_smoothing_averages_noise_on_a_surface_but_never_across_a_jump():
    fx, fy, cx, cy = intrinsics(W, H)
    depth, inc = plane(W, H, 0.3, 30.0)
    rng = np.random.default_rng(8)
    noisy = (depth + sigma_z(depth, fx) * rng.standard_normal((H, W))).astype(np.float32)
    mask = artifact_mask(noisy, fx, fy, cx, cy)
    out = smooth_depth(noisy, mask, fx, fy, cx, cy)
    inner = (slice(2, -2), slice(2, -2))
    err_raw = (noisy - depth)[inner].std()
    err_out = (out - depth)[inner][~mask[inner]].std()
    assert err_out < 0.45 * err_raw  # ~1/3 for 9 independent pixels
    assert abs(float(np.mean((out - depth)[inner][~mask[inner]]))) < 0.1 * err_raw  # no bias on a slope
    step, _ = step_scene(rng, noise=False)
    step[:, : W // 2] = Z_FG
    step[:, W // 2:] = Z_BG
    m = artifact_mask(step, fx, fy, cx, cy)
    s = smooth_depth(step, m, fx, fy, cx, cy)
    np.testing.assert_allclose(s[~m], step[~m], atol=1e-6)  # each plane keeps its depth
    assert (s[m] == 0).all()


def test_the_disparity_noise_is_measured_from_two_posed_views():
    """Two views of a wall 25-30 cm away, 1 cm apart, each with sigma_d = 0.12 px of noise (half
    of it smooth over 8 px): the estimate finds 0.12, not the 0.1 prior."""
    from services.semantics.mapper.noise import DisparityNoise

    import cv2

    w, h = 424, 240
    fx, fy, cx, cy = intrinsics(w, h)
    rng = np.random.default_rng(9)
    est = DisparityNoise(0.1, 0.018)
    truth = 0.12
    for i in range(4):
        T = pose(t=(0.003 * i, 0.0, 0.0))
        depth, _ = plane(w, h, 0.28, 20.0)
        # the same plane seen from the moved camera: shift the plane by -t in camera coordinates
        u, v = np.meshgrid((np.arange(w) - cx) / fx, (np.arange(h) - cy) / fy)
        n = np.array([np.sin(np.radians(20.0)), 0.0, -np.cos(np.radians(20.0))])
        p0 = np.array([0.0, 0.0, 0.28]) - T[:3, 3]
        z = (p0 @ n) / (np.stack([u, v, np.ones_like(u)], -1) @ n)
        white = rng.standard_normal((h, w))
        low = cv2.resize(rng.standard_normal((h // 8 + 2, w // 8 + 2)).astype(np.float32), (w, h)) * 1.6
        noise = np.sqrt(0.5) * white + np.sqrt(0.5) * low
        zn = (z + z * z * truth / (fx * 0.018) * noise).astype(np.float32)
        est.update(zn, (fx, fy, cx, cy), T)
    assert est.measured and abs(est.sigma_px - truth) < 0.15 * truth, est.sigma_px
    # no motion information (first frame only): the prior
    assert DisparityNoise(0.1, 0.018).sigma_px == 0.1
