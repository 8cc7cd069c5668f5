import numpy as np
import pytest

from services.slam.evaluation import EvaluationError, associate, evaluate, umeyama
from common.se3 import se3_exp
from services.slam.trajectory_io import TrajectoryFileError, read_tum, write_tum


def _trajectory(rng, n=120, noise=0.0):
    poses, T = [], np.eye(4)
    for i in range(n):
        T = T @ se3_exp(np.r_[rng.normal(0.003, 0.001, 3), rng.normal(0, 0.01, 3)])
        P = T.copy()
        if noise:
            P = P @ se3_exp(np.r_[rng.normal(0, noise, 3), rng.normal(0, noise, 3)])
        poses.append((int(1e9 + i * 33_333_333), P))
    return poses


def test_umeyama_recovers_rigid_transform(rng):
    src = rng.normal(size=(50, 3))
    A = se3_exp(rng.normal(size=6))
    dst = src @ A[:3, :3].T + A[:3, 3]
    T, s = umeyama(src, dst)
    assert np.allclose(T, A, atol=1e-9) and s == 1.0


def test_ate_is_zero_for_a_moved_copy(rng):
    gt = _trajectory(rng)
    A = se3_exp(rng.normal(size=6))
    est = [(s, A @ T) for s, T in gt]
    e = evaluate(est, gt)
    assert e.matched == len(gt)
    assert e.ate_rmse_m < 1e-9 and e.rpe_trans_rmse_m < 1e-9 and e.rpe_rot_rmse_deg < 1e-6


def test_matches_evo(rng, tmp_path):
    evo_sync = pytest.importorskip("evo.core.sync")
    from evo.core import metrics
    from evo.tools import file_interface

    gt = _trajectory(rng)
    est = [(s + 2_000_000, T) for s, T in _trajectory(np.random.default_rng(1), noise=0.002)]
    write_tum(tmp_path / "gt.txt", gt)
    write_tum(tmp_path / "est.txt", est)
    ours = evaluate(read_tum(tmp_path / "est.txt"), read_tum(tmp_path / "gt.txt"), rpe_delta=3)

    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.txt"))
    trj = file_interface.read_tum_trajectory_file(str(tmp_path / "est.txt"))
    ref, trj = evo_sync.associate_trajectories(ref, trj, max_diff=0.01)
    trj.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, trj))
    rpe_t = metrics.RPE(metrics.PoseRelation.translation_part, delta=3, delta_unit=metrics.Unit.frames)
    rpe_t.process_data((ref, trj))
    rpe_r = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, delta=3, delta_unit=metrics.Unit.frames)
    rpe_r.process_data((ref, trj))
    rmse = metrics.StatisticsType.rmse
    assert ours.ate_rmse_m == pytest.approx(ape.get_statistic(rmse), rel=1e-6)
    assert ours.ate_max_m == pytest.approx(ape.get_statistic(metrics.StatisticsType.max), rel=1e-6)
    assert ours.rpe_trans_rmse_m == pytest.approx(rpe_t.get_statistic(rmse), rel=1e-6)
    assert ours.rpe_rot_rmse_deg == pytest.approx(rpe_r.get_statistic(rmse), rel=1e-5)


def test_association_window_and_too_few(rng):
    gt = _trajectory(rng, n=10)
    far = [(s + 50_000_000, T) for s, T in gt]  # 50 ms off: beyond the 10 ms window
    assert len(associate(far, gt)) == 0
    with pytest.raises(EvaluationError):
        evaluate(far, gt)


def test_tum_round_trip_and_bad_files(rng, tmp_path):
    traj = _trajectory(rng, n=5)
    write_tum(tmp_path / "t.txt", traj)
    back = read_tum(tmp_path / "t.txt")
    for (s0, T0), (s1, T1) in zip(traj, back):
        assert abs(s0 - s1) < 2 and np.allclose(T0, T1, atol=1e-8)
    (tmp_path / "bad.txt").write_text("# comment\n1.0 2 3\n")
    with pytest.raises(TrajectoryFileError):
        read_tum(tmp_path / "bad.txt")
    with pytest.raises(TrajectoryFileError):
        read_tum(tmp_path / "missing.txt")
