"""D405 noise profiles (issue 20.1): flying pixels at in-range and beyond-range depth jumps,
stereo shadow on the side the stereo geometry predicts, 7 cm - 0.5 m only, numpy = numba."""

import numpy as np
import pytest

from sim import shading
from sim.camera import D405SensorConfig, D405Camera, d405_intrinsics
from sim.depth_model import NOISE_PROFILES, degrade, noise_profile, stereo_shadow
from sim.errors import CameraError
from sim.plants import make_plant
from sim.scene import BACKGROUNDS, make_scene

K = d405_intrinsics(424, 240)
FB = K.fx * NOISE_PROFILES["d405_harsh"].baseline_m
BAR = (200, 230)  # columns of a foreground bar


def bar_scene(z_fg=0.15, z_bg=0.4):
    z = np.full((240, 424), z_bg, np.float32)
    z[:, BAR[0]:BAR[1]] = z_fg
    return z, np.ones_like(z)


def paths():
    return [False, True] if shading.HAVE_NUMBA else [False]


@pytest.mark.parametrize("fast", paths())
@pytest.mark.parametrize("z_bg", [0.40, 0.65])  # a wall inside the range, and one beyond it
def test_harsh_flying_pixels_at_depth_jumps(fast, z_bg):
    z, cos = bar_scene(0.15, z_bg)
    out = degrade(z, cos, K.fx, NOISE_PROFILES["d405_harsh"], np.random.default_rng(0), fast=fast)
    right = out[:, BAR[1] - 2:BAR[1] + 2]  # the bar's right edge: not in its stereo shadow
    between = (right > 0.17) & (right < min(z_bg, 0.5) - 0.02)
    assert between.mean() > 0.2, "many edge pixels fly between foreground and background"
    far = out[:, 300:400]
    assert ((far > 0.17) & (far < z_bg - 0.05)).mean() < 0.01, "no flying pixels away from edges"


def test_d405_keeps_its_rule_beyond_range():
    """The unchanged profile mixes only when both sides are in range."""
    z, cos = bar_scene(0.15, 0.65)
    out = degrade(z, cos, K.fx, NOISE_PROFILES["d405"], np.random.default_rng(0))
    right = out[:, BAR[1] - 2:BAR[1] + 2]
    assert ((right > 0.17) & (right < 0.48)).mean() < 0.01


@pytest.mark.parametrize("fast", paths())
def test_stereo_shadow_on_the_left_with_the_predicted_width(fast):
    z_fg, z_bg = 0.15, 0.40
    z, cos = bar_scene(z_fg, z_bg)
    width = FB * (1 / z_fg - 1 / z_bg)  # ~16 px at 424x240
    out = degrade(z, cos, K.fx, NOISE_PROFILES["d405_harsh"], np.random.default_rng(1), fast=fast)
    inner = out[:, int(BAR[0] - width + 2):BAR[0] - 3]
    assert (inner == 0).mean() > 0.97, "the band left of the bar has no depth"
    outer = out[:, int(BAR[0] - width - 12):int(BAR[0] - width - 3)]
    mirror = out[:, BAR[1] + 3:int(BAR[1] + width - 2)]
    assert (outer > 0).mean() > 0.85 and (mirror > 0).mean() > 0.85, "and only there"
    # the exact geometry: the band ends where the right imager sees past the bar's left edge
    m = stereo_shadow(z, FB)[0]
    cols = np.flatnonzero(m[BAR[0] - 40:BAR[0]]) + BAR[0] - 40
    assert abs(len(cols) - width) <= 1.0 and cols.max() == BAR[0] - 1
    # the left image edge, which the right imager does not see at all
    assert m[:int(FB / z_bg) - 1].all() and not m[int(FB / z_bg) + 1:BAR[0] - 20].any()


@pytest.mark.parametrize("name", ["d405_harsh", "d405_rough"])
def test_nothing_valid_nearer_than_7cm_or_beyond_half_a_metre(name):
    z = np.tile(np.linspace(0.03, 0.8, 424, dtype=np.float32), (240, 1))
    out = degrade(z, np.ones_like(z), K.fx, NOISE_PROFILES[name], np.random.default_rng(2))
    v = out[out > 0]
    assert v.min() >= 0.07 and v.max() <= 0.5
    assert ((out > 0) & (z < 0.069)).sum() == 0


def test_numpy_and_numba_paths_agree():
    if not shading.HAVE_NUMBA:
        pytest.skip("numba not installed")
    z, cos = bar_scene(0.15, 0.40)
    a = degrade(z, cos, K.fx, NOISE_PROFILES["d405_harsh"], np.random.default_rng(3), fast=False)
    b = degrade(z, cos, K.fx, NOISE_PROFILES["d405_harsh"], np.random.default_rng(3), fast=True)
    assert ((a > 0) == (b > 0)).mean() > 0.999
    both = (a > 0) & (b > 0)
    assert np.abs(a[both] - b[both]).max() < 1e-4


def test_harsh_noise_grows_with_z_squared():
    cfg = noise_profile("d405_harsh")
    cfg.dropout_prob = cfg.cluster_dropout = 0.0
    cfg.stereo_shadow = False
    errs = []
    for zz in (0.15, 0.30):
        z = np.full((240, 424), zz, np.float32)
        out = degrade(z, np.ones_like(z), K.fx, cfg, np.random.default_rng(4))
        errs.append(np.std(out[out > 0] - zz))
    assert 3.0 < errs[1] / errs[0] < 5.0  # (0.30 / 0.15)^2 = 4


def test_unknown_profile_is_one_clear_error():
    with pytest.raises(CameraError, match="unknown noise profile"):
        noise_profile("kinect")


def test_rendered_stem_before_wall_has_a_left_shadow_band():
    """A 16 mm stem 12 cm in front of the camera, the wall25 backdrop behind it (~0.37 m)."""
    plant = make_plant("bench_16mm")
    scene = make_scene(plant, BACKGROUNDS["wall25"])
    cam = D405Camera(424, 240, seed=0, config=D405SensorConfig(depth=noise_profile("d405_harsh")))
    T = np.eye(4)
    T[:3, :3] = np.array([[0, 0, -1], [1, 0, 0], [0, -1, 0]], float)  # columns: x=+y, y=-z, z=-x
    T[:3, 3] = [0.12, 0.0, 0.25]
    r = cam.render(scene, T)
    row = 120
    stem = np.flatnonzero(r.labels[row] == 1)
    assert len(stem) > 10
    z_fg, z_bg = 0.12 - 0.008, 0.37
    width = FB * (1 / z_fg - 1 / z_bg)
    rows = slice(100, 140)
    left = r.depth_m[rows, int(stem.min() - width + 3):stem.min() - 3]
    right = r.depth_m[rows, stem.max() + 4:int(stem.max() + width)]
    assert (left == 0).mean() > 0.95
    assert (right > 0).mean() > 0.7
    edge = r.depth_m[rows, stem.max() - 1:stem.max() + 3]  # the stem's right edge, outside the shadow
    assert ((edge > z_fg + 0.02) & (edge < z_bg - 0.02)).mean() > 0.15  # flying pixels between stem and wall
    wall = r.depth_m[rows, stem.max() + 40:stem.max() + 80]
    assert np.median(wall[wall > 0]) == pytest.approx(z_bg, abs=0.02)


def test_every_profile_has_the_d405s_stereo_geometry_and_range():
    """The profiles differ in their artifacts, never in the camera: baseline, range and the default
    disparity noise come from common/d405.py, and the noise is the z^2 law of that geometry."""
    from common import d405

    for name, cfg in NOISE_PROFILES.items():
        assert cfg.baseline_m == d405.BASELINE_M and cfg.max_range_m == d405.FAR_M, name
        assert cfg.min_range_m in (0.0, d405.NEAR_M), name
    assert NOISE_PROFILES["d405"].subpixel_sigma == d405.SUBPIXEL_SIGMA_PX
    sigma = d405.depth_sigma_m(np.array([0.1, 0.2, 0.4]), K.fx)
    assert sigma[1] == pytest.approx(4 * sigma[0]) and sigma[2] == pytest.approx(4 * sigma[1])
    assert sigma[2] == pytest.approx(0.4 ** 2 * d405.SUBPIXEL_SIGMA_PX / (K.fx * d405.BASELINE_M))
