"""The external room-scale sequence (ICL-NUIM living room cut, shared/datasets): skipped where absent.

Bound: ATE RMSE < 25 mm over the 211 frames (3.7 m of camera path, 1-3 m range). The reference
is Open3D's own reconstruction of these noise-free frames, not the data set's ground truth, and
Open3D's RGB-D odometry itself drifts by about a centimetre over such a path, so asking for
better than ~2x that would test the reference, not us. We measure ~12 mm (0.3 % of the path).
"""

import numpy as np
import pytest

from services.slam.config import room_config
from services.slam.evaluation import evaluate
from services.slam.fast_backend import FastBackend
from services.slam.replay import run_backend
from services.slam.tum_reader import DatasetError, open_sequence, read_log

from slam_fixtures import livingroom_or_skip


def test_reader_layout_and_ground_truth():
    root = livingroom_or_skip()
    seq = open_sequence(root)
    assert len(seq) == 211 and seq.depth_scale == 1000.0
    assert seq.ground_truth is not None and len(seq.ground_truth) == 211
    f = next(seq.frames(with_rgb=True))
    assert f.depth.dtype == np.uint16 and f.depth.shape == (480, 640) and f.rgb.shape == (480, 640, 3)
    z = f.depth[f.depth > 0] / 1000.0
    assert 0.5 < np.median(z) < 3.0
    assert np.allclose(seq.ground_truth[0][1], np.eye(4), atol=1e-6)
    assert np.allclose(read_log(root / "trajectory.log")[5], seq.ground_truth[5][1])


def test_room_preset_tracks_the_living_room():
    root = livingroom_or_skip()
    seq = open_sequence(root)
    backend = FastBackend(room_config())
    result = run_backend(backend, seq.frames())
    assert result.states() == {"ok": 211}
    e = evaluate(result.trajectory, seq.ground_truth)
    assert e.matched == 211
    assert e.ate_rmse_m < 0.025
    assert e.rpe_rot_rmse_deg < 0.3


def test_primesense_intrinsics_fit_best():
    # The README says the intrinsics are not stored; 525 px is the likely focal length. A wrong
    # focal length bends the geometry, so registration of consecutive frames degrades.
    root = livingroom_or_skip()
    ate = {}
    for fx in (480.0, 525.0, 570.0):
        seq = open_sequence(root, intrinsics=(fx, fx, 319.5, 239.5))
        result = run_backend(FastBackend(room_config()), seq.frames(stop=60, step=2))
        ate[fx] = evaluate(result.trajectory, seq.ground_truth).ate_rmse_m
    assert ate[525.0] < ate[480.0] and ate[525.0] < ate[570.0]


def test_reader_errors(tmp_path):
    with pytest.raises(DatasetError):
        open_sequence(tmp_path / "nothing")
    with pytest.raises(DatasetError):
        open_sequence(tmp_path)
    (tmp_path / "depth.txt").write_text("# ts file\n1.0\n")
    with pytest.raises(DatasetError):
        open_sequence(tmp_path)
