import numpy as np
from hypothesis import given, settings, strategies as st

from common.se3 import inv, orthonormalise, pose_distance, se3_exp, se3_log, so3_log

twists = st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6).map(np.array)


@settings(max_examples=60, deadline=None)
@given(twists)
def test_exp_log_round_trip(xi):
    xi = xi.copy()
    xi[3:] *= 3.0  # rotations up to ~pi
    if np.linalg.norm(xi[3:]) > np.pi - 1e-3:
        xi[3:] *= (np.pi - 1e-3) / np.linalg.norm(xi[3:])
    T = se3_exp(xi)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    assert np.allclose(se3_log(T), xi, atol=1e-6)


def test_log_near_pi_keeps_axis():
    w = np.array([0.0, 0.0, np.pi - 1e-7])
    assert np.allclose(np.abs(so3_log(se3_exp(np.r_[0, 0, 0, w])[:3, :3])), np.abs(w), atol=1e-5)


def test_inverse_and_distance(rng):
    T = se3_exp(rng.normal(size=6))
    assert np.allclose(inv(T) @ T, np.eye(4), atol=1e-12)
    D = se3_exp(np.array([0.0, 0, 0, 0, 0, 0.1]))
    D[:3, 3] = [0.006, 0.0, 0.008]
    dt, dr = pose_distance(T, T @ D)
    assert abs(dt - 0.01) < 1e-12 and abs(dr - 0.1) < 1e-12


def test_orthonormalise_repairs_drift(rng):
    T = se3_exp(rng.normal(size=6))
    T[:3, :3] += 1e-4 * rng.normal(size=(3, 3))
    R = orthonormalise(T)[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
