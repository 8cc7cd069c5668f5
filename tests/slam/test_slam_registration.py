import numpy as np
import pytest

from services.slam.config import RegistrationConfig
from services.slam.geometry import inv, pose_distance, transform_points
from services.slam.registration import Model, degeneracy, register

from slam_fixtures import corner_scene, cylinder_points, plane_points, random_pose

CFG = RegistrationConfig(max_iterations=30, max_correspondence_m=0.02,
                         converge_translation_m=1e-6, converge_rotation_rad=1e-6,
                         prior_sigma_translation_m=1.0, prior_sigma_rotation_rad=1.0)


@pytest.mark.parametrize("method", ["point_to_plane", "gicp"])
def test_recovers_known_motion(rng, method):
    world = corner_scene(rng, 6000)
    model = Model(world)
    T_true = random_pose(rng, 0.004, 0.02)  # a few mm and ~1 deg: one frame of fast motion
    source = transform_points(inv(T_true), corner_scene(np.random.default_rng(9), 3000))
    res = register(source, model, np.eye(4), RegistrationConfig(**{**CFG.__dict__, "method": method}))
    dt, dr = pose_distance(res.T, T_true)
    assert dt < 5e-4 and dr < np.radians(0.1)
    assert res.inlier_ratio > 0.9 and res.residual < 1e-3


def test_robust_kernel_ignores_outliers(rng):
    world = corner_scene(rng, 6000)
    model = Model(world)
    T_true = random_pose(rng, 0.003, 0.01)
    clean = corner_scene(np.random.default_rng(5), 3000)
    # 30 % of the source points 3-8 mm off the surfaces (flying pixels at edges).
    bad = clean[:900] + rng.normal(0, 0.005, (900, 3))
    source = transform_points(inv(T_true), np.vstack([clean[900:], bad]))
    res = register(source, model, np.eye(4), CFG)
    dt, dr = pose_distance(res.T, T_true)
    assert dt < 1e-3 and dr < np.radians(0.2)


def test_motion_prior_holds_unobserved_directions(rng):
    # A plane constrains only its normal translation and two tilts: with a prior the pose
    # stays at the prediction along the plane instead of wandering.
    world = plane_points(rng, 4000, [0, 0, 0.2], [1, 0, 0], [0, 1, 0], 0.1)
    model = Model(world)
    T_pred = np.eye(4)
    T_pred[:3, 3] = [0.002, -0.001, 0.0]
    source = plane_points(np.random.default_rng(2), 2000, [0, 0, 0.2], [1, 0, 0], [0, 1, 0], 0.08)
    cfg = RegistrationConfig(max_iterations=20, prior_sigma_translation_m=0.01)
    res = register(source, model, T_pred, cfg)
    assert np.allclose(res.T[:2, 3], T_pred[:2, 3], atol=1e-4)
    assert res.min_eigenvalue < 0.01


def test_degeneracy_measure(rng):
    def score(points):
        model = Model(points)
        return degeneracy(points[model.valid], model.normals[model.valid])

    corner = score(corner_scene(rng, 4000))
    cyl = score(cylinder_points(rng, 4000))
    plane = score(plane_points(rng, 4000, [0, 0, 0.2], [1, 0, 0], [0, 1, 0], 0.1))
    assert corner > 0.03
    assert cyl < 0.003 and plane < 0.003
