import numpy as np

from common.se3 import inv, pose_distance, se3_exp
from services.slam.pose_graph import Edge, optimise, total_cost


def _circle(n):
    return [se3_exp(np.array([0.1 * np.cos(2 * np.pi * i / n), 0.1 * np.sin(2 * np.pi * i / n), 0,
                              0, 0, 2 * np.pi * i / n])) for i in range(n)]


def test_loop_edge_removes_accumulated_drift():
    # A circular loop of 40 poses; noisy odometry drifts, a loop edge says the last pose is
    # back at the first. Optimisation must bring the end back and lower the error on average.
    rng = np.random.default_rng(3)
    n = 40
    truth = _circle(n) + [_circle(n)[0]]
    est = [truth[0].copy()]
    edges = []
    info = np.diag([1e5] * 3 + [1e4] * 3)
    for i in range(n):
        noise = se3_exp(np.r_[rng.normal(0, 0.001, 3), rng.normal(0, 0.01, 3)])
        Z = inv(truth[i]) @ truth[i + 1] @ noise
        est.append(est[-1] @ Z)
        edges.append(Edge(i, i + 1, Z, info))
    drift_before = pose_distance(est[-1], truth[-1])[0]
    mean_before = np.mean([pose_distance(e, t)[0] for e, t in zip(est, truth)])
    edges.append(Edge(0, n, np.eye(4), info * 100))
    out = optimise(est, edges, iterations=20)
    assert total_cost(out, edges) < total_cost(est, edges) * 1e-2
    drift_after = pose_distance(out[-1], truth[-1])[0]
    mean_after = np.mean([pose_distance(o, t)[0] for o, t in zip(out, truth)])
    assert drift_before > 0.01
    assert drift_after < 0.1 * drift_before
    assert mean_after < 0.6 * mean_before
    # The first pose is the gauge and does not move.
    assert np.allclose(out[0], est[0], atol=1e-9)


def test_consistent_graph_stays_put(rng):
    poses = [se3_exp(rng.normal(0, 0.1, 6)) for _ in range(5)]
    edges = [Edge(i, i + 1, inv(poses[i]) @ poses[i + 1], np.eye(6)) for i in range(4)]
    out = optimise(poses, edges)
    for a, b in zip(out, poses):
        assert np.allclose(a, b, atol=1e-8)
