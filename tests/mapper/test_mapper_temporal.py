"""The frame-to-frame depth filter (``temporal.py``): noise averaged over posed views of one
surface, never across a surface that appears, disappears or moves."""

import numpy as np
from conftest import intrinsics, pose, render, rot_y

from services.semantics.mapper.temporal import TemporalConfig, TemporalDepthFilter

W, H = 160, 120
K = intrinsics(W, H)
SIG = 0.15 / (K[0] * 0.018)  # sigma_z / z^2 of a 0.15 px, 18 mm stereo pair [1/m]


def noisy(z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    out = z + SIG * z * z * rng.standard_normal(z.shape)
    return np.where(z > 0, out, 0).astype(np.float32)


def wall_views(n: int) -> list[np.ndarray]:
    """A camera sliding and turning slightly before a wall (stem and leaf left out)."""
    return [pose(rot_y(0.01 * i), (0.002 * i, 0.001 * i, 0.0)) for i in range(n)]


def test_noise_drops_with_the_views_and_the_surface_stays_in_place():
    rng = np.random.default_rng(1)
    f = TemporalDepthFilter(TemporalConfig(max_frames=8))
    errs_one, errs_fused = [], []
    for T in wall_views(12):
        z, _ = render(W, H, T, stem=False, leaf=False)
        zn = noisy(z, rng)
        out = f(zn, K, T, SIG)
        ok = (z > 0) & (out > 0)
        errs_one.append((zn - z)[ok])
        errs_fused.append((out - z)[ok])
    one, fused = np.concatenate(errs_one[8:]), np.concatenate(errs_fused[8:])
    # 8 measurements per pixel: ~1/sqrt(8) of one frame's std (bilinear reads average a little more)
    assert fused.std() < 0.45 * one.std()
    assert abs(fused.mean()) < 0.1 * one.std()  # no bias from the reprojection
    assert f.fused_px > 0


def test_a_surface_that_appears_is_not_averaged_with_what_was_behind_it():
    rng = np.random.default_rng(2)
    for drop in (False, True):
        f = TemporalDepthFilter(TemporalConfig(max_frames=8, drop_contradicted=drop))
        T = pose()
        for _ in range(4):  # the wall alone
            z, _ = render(W, H, T, stem=False, leaf=False)
            f(noisy(z, rng), K, T, SIG)
        z, lab = render(W, H, T, stem=True, leaf=True)  # a stem and a leaf come into view
        near = (lab >= 0) & (z > 0)
        out = f(noisy(z, rng), K, T, SIG)
        if drop:  # contradicted by the wall seen before: out of this frame's map, not averaged
            # (all but the last row and column, where no four pixels of the last view interpolate)
            assert np.mean(out[near] == 0) > 0.95 and np.all(f.views[near & (out == 0)] == 0)
            assert f.contradicted_px >= 0.95 * near.sum()
            out = f(noisy(z, rng), K, T, SIG)  # the next view confirms them
            assert np.mean(out[near] > 0) > 0.95
        # the new surfaces keep their own depth: within 4 sigma of the truth, never pulled to the wall
        ok = near & (out > 0)
        assert np.all(np.abs(out[ok] - z[ok]) <= 4 * SIG * z[ok] ** 2 + 1e-4)
        wall = (lab < 0) & (z > 0) & (out > 0)
        assert wall.sum() > 0.5 * (lab < 0).sum()  # the wall itself goes on being fused


def test_a_flying_pixel_whose_depth_no_view_repeats_never_reaches_the_map():
    """Mixed depths behind a leaf that change from view to view by more than the noise: every
    view contradicts the last (neither its own last depth nor the leaf around it), so none is
    passed on after the first frame, while the leaf around them is."""
    rng = np.random.default_rng(5)
    w, h = 424, 240
    k = intrinsics(w, h)
    sig = 0.15 / (k[0] * 0.018)
    f = TemporalDepthFilter(TemporalConfig(max_frames=8))
    T = pose()
    z, lab = render(w, h, T, stem=False, leaf=True)
    leaf = (lab == 1) & (z > 0)
    fly = np.zeros_like(leaf)
    fly[h // 2, :] = True
    fly &= leaf  # a row of mixed pixels across the leaf
    assert fly.sum() > 20
    passed = 0
    for i in range(6):
        m = z + sig * z * z * rng.standard_normal(z.shape)
        m = np.where(z > 0, m, 0).astype(np.float32)
        behind = rng.uniform(0.02, 0.04, fly.sum()) if i % 2 else rng.uniform(0.10, 0.15, fly.sum())
        m[fly] = z[fly] + behind
        out = f(m, k, T, sig)
        if i > 0:
            passed += int((out[fly] > 0).sum())
            assert np.mean(out[leaf & ~fly] > 0) > 0.9
    assert passed == 0


def test_a_jump_in_the_pose_or_a_change_of_camera_starts_again():
    rng = np.random.default_rng(3)
    f = TemporalDepthFilter(TemporalConfig(max_frames=8, max_motion_m=0.05))
    T = pose()
    z, _ = render(W, H, T, stem=False, leaf=False)
    for _ in range(3):
        f(noisy(z, rng), K, T, SIG)
    used = f.fused_px
    far = pose(None, (0.2, 0.0, 0.0))
    z2, _ = render(W, H, far, stem=False, leaf=False)
    m = noisy(z2, rng)
    np.testing.assert_array_equal(f(m, K, far, SIG), m)  # 20 cm away: the measurement as it is
    assert f.fused_px == used
    other = (K[0] * 1.1, K[1] * 1.1, K[2], K[3])
    m2 = noisy(z2, rng)
    np.testing.assert_array_equal(f(m2, other, far, SIG), m2)


def test_off_returns_the_measurement():
    rng = np.random.default_rng(4)
    f = TemporalDepthFilter(TemporalConfig(max_frames=0))
    z, _ = render(W, H, pose())
    for _ in range(3):
        m = noisy(z, rng)
        out = f(m, K, pose(), SIG)
        np.testing.assert_array_equal(out, m)
        assert out is not m


def test_the_hit_limit_follows_the_noise_of_the_fused_depth():
    """A wall at 40 cm (424x240, 0.1 px: sigma_z ~4 mm, over one 3 mm voxel) adds no hits from one
    frame, but once a few views are averaged (sigma_z / sqrt(n) under a voxel) it does."""
    from services.semantics.mapper.config import FusionConfig
    from services.semantics.mapper.preprocess import DepthPreprocessor

    rng = np.random.default_rng(6)
    w, h = 424, 240
    k = intrinsics(w, h)
    sig = 0.1 / (k[0] * 0.018)
    pre = DepthPreprocessor(FusionConfig(max_hit_sigma_voxels=1.0), 0.003)
    z, _ = render(w, h, pose(), wall_z=0.4, stem=False, leaf=False)
    centre = np.zeros((h, w), bool)
    centre[60:180, 100:320] = True
    kept = []
    for _ in range(6):
        m = z + sig * z * z * rng.standard_normal(z.shape)
        depth = np.rint(np.where(z > 0, m, 0) * 10000).astype(np.uint16)
        out, classes = pre(depth, 10000.0, k, pose(), np.ones((h, w), np.int8))
        kept.append(np.mean(classes[centre & (out > 0)] == 1))
    assert kept[0] < 0.05  # one frame: the noise spans more than a voxel, rays only clear
    assert kept[-1] > 0.8  # six views: the averaged depth fits its voxel


def test_the_views_reach_the_hits_only_when_asked():
    """``temporal.weight_hits``: the preprocessor hands the per-pixel view counts on (stored with
    the observation); off, it hands nothing (one measurement each, nothing stored)."""
    from services.semantics.mapper.config import FusionConfig
    from services.semantics.mapper.preprocess import DepthPreprocessor

    rng = np.random.default_rng(8)
    z, _ = render(W, H, pose(), stem=False, leaf=False)
    for weight in (False, True):
        pre = DepthPreprocessor(FusionConfig(temporal=TemporalConfig(weight_hits=weight)), 0.003)
        for _ in range(4):
            depth = np.rint(noisy(z, rng) * 10000).astype(np.uint16)
            pre(depth, 10000.0, K, pose(), np.ones((H, W), np.int8))
        if weight:
            assert pre.views is not None and pre.views.dtype == np.uint8 and pre.views.max() >= 3
        else:
            assert pre.views is None
