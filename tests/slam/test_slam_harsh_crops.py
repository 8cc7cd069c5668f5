"""SLAM on a crop with the harsh D405 artifacts (issue 20.5): a tuning scene of ``sim.splits``
(the ``d405_rough`` profile: z^2 correlated noise, flying pixels, stereo shadow, dropouts, a wall
0.4 m behind a tomato beside its stake)."""

import numpy as np
import pytest

pytest.importorskip("sim.splits")

from services.slam.backend import TrackingState  # noqa: E402
from services.slam.config import RegistrationConfig, SlamConfig, TrackingConfig  # noqa: E402
from services.slam.evaluation import evaluate  # noqa: E402
from services.slam.fast_backend import FastBackend  # noqa: E402
from services.slam.registration import noise_scale  # noqa: E402
from services.slam.replay import run_backend  # noqa: E402
from services.slam.tracking import TrackingMonitor  # noqa: E402

SCENE = "tomato-s5-wall40-d405_rough"  # tuning split: parameters may be fitted here, figures are not reported


@pytest.fixture(scope="module")
def climb():
    from sim import splits

    frames = list(splits.sequence(splits.find(SCENE), n_frames=45))
    return frames, [(int(f.stamp_ns), np.asarray(f.T_world_camera, float)) for f in frames]


def test_a_harsh_crop_climb_tracks_every_frame_within_two_millimetres(climb):
    frames, gt = climb
    result = run_backend(FastBackend(SlamConfig()), frames)
    assert all(e.state is not TrackingState.LOST for e in result.estimates), \
        [(e.seq, e.reason) for e in result.estimates if e.state is TrackingState.LOST]
    e = evaluate(result.trajectory, gt)
    assert e.matched == len(frames)
    assert e.ate_rmse_m < 0.002, e.ate_rmse_m  # the mapper's 2 mm target; measured ~1 mm


def test_far_points_count_less_as_stereo_noise_grows_with_z_squared():
    pts = np.array([[0, 0, 0.1], [0, 0, 0.15], [0, 0, 0.3], [0, 0, 0.45]])
    s = noise_scale(pts, RegistrationConfig(noise_ref_depth_m=0.15))
    assert s == pytest.approx([1.0, 1.0, 4.0, 9.0])
    assert np.all(noise_scale(pts, RegistrationConfig(noise_ref_depth_m=0.0)) == 1.0)


def test_the_correction_bound_grows_with_the_time_since_the_last_registered_frame():
    m = TrackingMonitor(TrackingConfig(max_speed_m_s=0.15, correction_floor_m=0.005, max_correction_m=0.03))
    assert m.correction_bound_m(1 / 30) == pytest.approx(0.005 + 2 * 0.15 / 30)
    assert m.correction_bound_m(1.0) == 0.03  # capped
    assert m.correction_bound_m(None) == 0.03
