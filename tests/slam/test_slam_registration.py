import numpy as np
import pytest

from services.slam.config import RegistrationConfig
from common.se3 import inv, pose_distance, transform_points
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


def _normalised(H, points):
    """``H`` in ``degeneracy``'s units: translation of the centroid, rotation times the RMS spread,
    per point (unit weights, unit inverse variance)."""
    c = points.mean(axis=0)
    L = np.sqrt(np.mean(np.sum((points - c) ** 2, axis=1)))
    A = np.eye(6)
    A[:3, 3:] = np.array([[0.0, c[2], -c[1]], [-c[2], 0.0, c[0]], [c[1], -c[0], 0.0]])
    A[3:, 3:] *= L
    Ai = np.linalg.inv(A)
    return Ai.T @ H @ Ai / len(points)


def test_directions_at_the_normal_noise_floor_are_left_to_the_prior(rng):
    # A bare stem: noisy normals fake a little information along and about its axis; discounted
    # by that floor, those directions carry none (the commanded motion decides them), while a
    # view with structure keeps its data nearly as it was.
    from services.slam.registration import discount_degenerate

    def system(points, normals):
        J = np.hstack([normals, np.cross(points, normals)])
        r = rng.normal(0, 1e-3, len(points))
        return J.T @ J, J.T @ r

    floor = 0.003
    stem = cylinder_points(rng, 3000)
    axis_dist = stem - np.array([0.0, 0.0, 0.11]) * [1, 0, 1]  # radial direction (axis along y at z = 0.11)
    n = axis_dist * [1, 0, 1]
    n = n / np.linalg.norm(n, axis=1, keepdims=True) + rng.normal(0, 0.03, stem.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    H, g = system(stem, n)
    before = np.linalg.eigvalsh(_normalised(H, stem))
    assert before[0] < floor and before[1] < floor < before[2]  # the slide and the turn
    H2, g2 = discount_degenerate(H, g, stem, np.ones(len(stem)), 1.0, floor)
    after = np.linalg.eigvalsh(_normalised(H2, stem))
    assert abs(after[0]) < 1e-12 and abs(after[1]) < 1e-12
    assert np.allclose(after[2:], before[2:] - floor, rtol=1e-6)

    corner = corner_scene(rng, 3000)
    model = Model(corner)
    Hc, gc = system(corner[model.valid], model.normals[model.valid])
    Hc2, gc2 = discount_degenerate(Hc, gc, corner[model.valid], np.ones(int(model.valid.sum())), 1.0, floor)
    assert np.linalg.norm(Hc2 - Hc) < 0.1 * np.linalg.norm(Hc)
    step, step2 = np.linalg.solve(Hc, -gc), np.linalg.solve(Hc2, -gc2)
    assert np.linalg.norm(step2 - step) < 0.1 * np.linalg.norm(step)
