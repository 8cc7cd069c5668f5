"""The mission report's raw and aligned figures: a SLAM frame that is rotated and shifted against
the truth costs the raw ATE, not the aligned one; a trajectory with a wrong shape costs both."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
from scipy.spatial.transform import Rotation

from app.report import alignment, ate_aligned_mm, ate_mm


def _pose(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _result(truth_pts: np.ndarray, est_pts: np.ndarray) -> SimpleNamespace:
    poses = [(k, 0, _pose(p), "tracking", 10.0) for k, p in enumerate(est_pts)]
    truth = {k: (0, _pose(q)) for k, q in enumerate(truth_pts)}
    return SimpleNamespace(log=SimpleNamespace(lock=threading.Lock(), poses=poses, truth=truth))


def _climb(n: int = 60) -> np.ndarray:
    t = np.linspace(0, 1, n)
    return np.stack([0.02 * np.cos(3 * t), 0.02 * np.sin(3 * t), 0.3 * t], axis=1)


def test_a_rotated_frame_is_raw_error_only():
    Q = _climb()
    R = Rotation.from_euler("z", 20, degrees=True).as_matrix()
    P = Q @ R.T + [0.004, -0.002, 0.001]
    res = _result(Q, P)
    assert ate_mm(res) > 5.0
    assert ate_aligned_mm(res) < 1e-6
    A = alignment(res)
    assert np.allclose(A[:3, :3], R.T, atol=1e-9)


def test_a_wrong_shape_stays_in_the_aligned_figure():
    Q = _climb()
    P = Q.copy()
    P[:, 2] *= 1.1  # 10 % too tall: no rigid transform explains it
    res = _result(Q, P)
    assert ate_aligned_mm(res) > 3.0
    assert ate_aligned_mm(res) <= ate_mm(res) + 1e-9


def test_lost_poses_and_too_few_pairs():
    Q = _climb(2)
    res = _result(Q, Q)
    assert np.isnan(ate_aligned_mm(res)) and alignment(res) is None
