import numpy as np
import open3d as o3d
import pytest

from sim.camera import D405_DEPTH_SCALE, D405Camera, d405_intrinsics
from sim.depth_model import DepthNoiseConfig, degrade, min_z
from sim.errors import CameraError
from sim.plants import make_plant
from sim.robot import RobotState, SimRobot
from sim.scene import make_scene
from sim.shading import HAVE_NUMBA
from sim.views import look_at


def test_d405_modes_and_min_z():
    full = d405_intrinsics(1280, 720)
    small = d405_intrinsics(424, 240)
    assert full.fx == pytest.approx(650.0) and small.fx == pytest.approx(650.0 * 424 / 1280)
    hfov = 2 * np.degrees(np.arctan(full.width / 2 / full.fx))
    vfov = 2 * np.degrees(np.arctan(full.height / 2 / full.fy))
    assert 85 < hfov < 92 and 56 < vfov < 60
    cfg = DepthNoiseConfig()
    assert min_z(full.fx, cfg) == pytest.approx(0.07, abs=1e-3)
    assert min_z(small.fx, cfg) < min_z(d405_intrinsics(848, 480).fx, cfg) < 0.07
    with pytest.raises(CameraError, match="no 1000x500 mode"):
        D405Camera(1000, 500)


def _cylinder_depth(o, dirs, r):
    """z of the first hit of rays o + t*dirs (dirs with unit camera z) on x^2 + y^2 = r^2."""
    a = dirs[:, 0] ** 2 + dirs[:, 1] ** 2
    b = 2 * (o[0] * dirs[:, 0] + o[1] * dirs[:, 1])
    c = o[0] ** 2 + o[1] ** 2 - r * r
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    return np.where(disc > 0, t, np.nan)


@pytest.mark.parametrize("mode", [(424, 240), (848, 480)])
def test_depth_matches_analytic_cylinder(mode):
    plant = make_plant("bench_33mm")
    scene = make_scene(plant, background=None)
    cam = D405Camera(*mode, noise=False)
    eye = np.array([0.18, 0.03, 0.25])
    T = look_at(eye, [0.0, 0.0, 0.27])
    res = cam.render(scene, T)
    z_an = _cylinder_depth(eye, (cam._dirs @ T[:3, :3].T).astype(np.float64), 0.0165).reshape(res.depth.shape)
    stem = (res.labels == 1) & np.isfinite(z_an)
    # Away from the silhouette (where the 32-sided tube departs from the circle) and the tip.
    D = (cam._dirs @ T[:3, :3].T).astype(np.float64)
    P = eye + D * np.nan_to_num(z_an).reshape(-1, 1)
    nrm = P[:, :2] / np.linalg.norm(P[:, :2], axis=1, keepdims=True)
    cos = -(nrm * D[:, :2]).sum(1) / np.linalg.norm(D, axis=1)
    sel = stem & (cos.reshape(stem.shape) > 0.5) & (P[:, 2].reshape(stem.shape) < 0.48)
    assert sel.sum() > 50
    assert np.max(np.abs(res.depth_gt_m[sel] - z_an[sel])) < 0.0003
    assert np.max(np.abs(res.depth[sel] / D405_DEPTH_SCALE - z_an[sel])) < 0.0003
    # Nothing else in the scene but the base plate: every other pixel has no stem label.
    assert not np.any((res.labels == 1) & ~np.isfinite(z_an))


@pytest.mark.parametrize("fast", [False, True] if HAVE_NUMBA else [False])
def test_noise_grows_with_range_squared_and_edges_fly_or_drop(fast):
    cfg = DepthNoiseConfig(dropout_prob=0.0)
    rng = np.random.default_rng(0)
    fx = 650.0 * 424 / 1280
    z = np.full((240, 424), 0.15, np.float32)
    z[:, 212:] = 0.45
    cos = np.ones_like(z)
    out = degrade(z, cos, fx, cfg, rng, fast)
    ref = degrade(z, cos, fx, cfg, np.random.default_rng(0), not fast)
    assert np.mean(np.abs(out - ref) < 1e-5) > 0.999  # both paths: the same model
    near, far = out[:, 20:190], out[:, 240:400]
    s_near, s_far = near[near > 0].std(), far[far > 0].std()
    assert s_far / s_near == pytest.approx(9.0, rel=0.25)
    expected = 0.45 ** 2 * cfg.subpixel_sigma / (fx * cfg.baseline_m)
    assert s_far == pytest.approx(expected, rel=0.25)
    edge = out[:, 210:214]
    assert np.mean(edge == 0) > 0.2  # dropouts at the depth step
    flying = (edge > 0.2) & (edge < 0.4)
    assert flying.sum() > 10
    interior = np.concatenate([near.ravel(), far.ravel()])
    assert not np.any((interior > 0.2) & (interior < 0.4))
    # Range limits: beyond 0.5 m and below min-Z there is no depth.
    for zz in (0.6, 0.01):
        z2 = np.full((24, 32), zz, np.float32)
        assert not degrade(z2, np.ones_like(z2), fx, cfg, rng, fast).any()


@pytest.mark.parametrize("fast", [False, True] if HAVE_NUMBA else [False])
def test_no_flying_pixels_against_an_out_of_range_background(fast):
    """A leaf edge in front of a far wall (1.2 m) or of nothing gives no depth in the free air
    behind the leaf: the mixed pixels keep the leaf's depth, not one spread over 0.2..0.5 m."""
    cfg = DepthNoiseConfig(dropout_prob=0.0)
    fx = 650.0 * 424 / 1280
    for bg in (1.2, np.inf):
        z = np.full((240, 424), bg, np.float32)
        z[:, :212] = 0.2
        cos = np.ones_like(z)
        out = degrade(z, cos, fx, cfg, np.random.default_rng(1), fast)
        ref = degrade(z, cos, fx, cfg, np.random.default_rng(1), not fast)
        assert np.mean(np.abs(out - ref) < 1e-5) > 0.999
        assert not np.any(out > 0.21)  # nothing behind the foreground
        # the leaf's edge column: only the edge dropouts (45 %) have no depth
        assert np.mean(out[:, 211] == 0) == pytest.approx(cfg.edge_dropout_prob, abs=0.1)
        assert np.mean(out[:, 20:190] > 0) > 0.99  # the leaf itself keeps its depth


def test_labels_agree_with_geometry():
    plant = make_plant("dracaena")
    scene = make_scene(plant)
    cam = D405Camera(424, 240, noise=False)
    robot = SimRobot(plant, RobotState(0, 0.25, 0.5, None), scene=scene)
    poses = [robot.camera_pose(), look_at([0.35, 0.1, 0.45], [0, 0, 0.5])]
    per_label = {}
    for label in (1, 2, 3):
        rc = o3d.t.geometry.RaycastingScene()
        for p in plant.parts:
            if p.label == label:
                rc.add_triangles(p.vertices.astype(np.float32), p.triangles.astype(np.uint32))
        per_label[label] = rc
    seen = set()
    for T in poses:
        res = cam.render(scene, T)
        zs = res.depth_gt_m.reshape(-1)
        pts = (cam._dirs * zs[:, None]) @ T[:3, :3].T + T[:3, 3]
        lab = res.labels.reshape(-1)
        for label in (1, 2):
            sel = (lab == label) & (zs > 0) & (zs < 1.0)
            if sel.sum() == 0:
                continue
            seen.add(label)
            d = per_label[label].compute_distance(o3d.core.Tensor(pts[sel].astype(np.float32))).numpy()
            assert np.quantile(d, 0.999) < 0.0005
        assert np.all(lab[zs == 0] == 0)
    assert seen == {1, 2}


def test_same_seed_same_images(olea_scene):
    robot = SimRobot(olea_scene.plant, scene=olea_scene)
    T = robot.camera_pose()
    a = D405Camera(seed=5).render(olea_scene, T)
    b = D405Camera(seed=5).render(olea_scene, T)
    c = D405Camera(seed=6).render(olea_scene, T)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    assert np.array_equal(a.labels, c.labels)
    assert not np.array_equal(a.depth, c.depth)


def test_render_result_contract(olea_scene):
    cam = D405Camera()
    robot = SimRobot(olea_scene.plant, scene=olea_scene)
    res = cam.render(olea_scene, robot.camera_pose())
    assert res.rgb.shape == (240, 424, 3) and res.rgb.dtype == np.uint8
    assert res.depth.shape == (240, 424) and res.depth.dtype == np.uint16
    assert res.labels.dtype == np.uint8 and set(np.unique(res.labels)) <= {0, 1, 2, 3}
    assert cam.depth_scale == 10000.0
    assert np.max(np.abs(res.depth - res.depth_m.astype(np.float64) * 10000)) <= 0.5 + 1e-3
    valid = res.depth > 0
    assert valid.mean() > 0.03
    assert res.depth_m[valid].min() >= cam.min_z and res.depth_m[valid].max() <= 0.5
    # The camera looks up the stem: traversable pixels fill the bottom of the image.
    assert (res.labels[-20:] == 1).mean() > 0.1
    assert (res.labels == 2).any()
    with pytest.raises(CameraError):
        cam.render(olea_scene, np.eye(3))


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed: only the numpy path exists")
def test_numpy_and_numba_shading_agree(olea_scene):
    robot = SimRobot(olea_scene.plant, scene=olea_scene)
    T = robot.camera_pose()
    fast = D405Camera(noise=False)
    slow = D405Camera(noise=False)
    slow.use_numba = False
    a, b = fast.render(olea_scene, T), slow.render(olea_scene, T)
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.depth, b.depth)
    diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int))
    assert np.mean(diff <= 2) > 0.995


def test_the_default_mode_is_the_one_of_common_d405_everywhere():
    """The simulator's camera and climb sequences and the bridge's camera default to one D405 mode."""
    import inspect

    from common import d405
    from services.bridge.config import CameraSourceConfig
    from sim.camera import D405Camera
    from sim.sequence import climb_sequence

    assert d405.DEFAULT_MODE in d405.MODES
    k = D405Camera(noise=False).intrinsics
    assert (k.width, k.height) == d405.DEFAULT_MODE
    params = inspect.signature(climb_sequence).parameters
    assert (params["width"].default, params["height"].default) == d405.DEFAULT_MODE
    cam = CameraSourceConfig()
    assert (cam.width, cam.height) == d405.DEFAULT_MODE
