"""Command odometry as the motion prior: a bare stem (degenerate geometry) stays tracked.

The commands are what the climb controller told the simulated motors (recorded the way the
bridge's robot/state reports them), never the simulator's pose: SLAM sees depth frames and
commands only. Without the prior the same view is ``lost`` (test_slam_sim_accuracy.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from services.slam.backend import DepthFrame, TrackingState
from services.slam.config import SlamConfig
from services.slam.evaluation import evaluate
from services.slam.fast_backend import FastBackend
from services.slam.odometry import CommandOdometry, body_motion_in_camera

sequence = pytest.importorskip("sim.sequence")


class Recording(sequence.ClimbController):
    """The climb controller, recording each (time, vertical, yaw) command it gives."""

    def __init__(self, *a, t0_ns: int, **k) -> None:
        super().__init__(*a, **k)
        self.t0_ns, self.log = t0_ns, []

    def command(self, robot, dt):
        v, y, p = super().command(robot, dt)
        self.log.append((self.t0_ns + int(round(robot.time * 1e9)), v, y))
        return v, y, p


def test_integration_is_sample_and_hold_and_says_none_without_samples():
    o = CommandOdometry()
    assert o.integrate(0, 10) is None
    o.add(0, 1.0, 0.0)
    o.add(500_000_000, 0.0, 1.0)
    s, a = o.integrate(0, 1_000_000_000)
    assert s == pytest.approx(0.5 * 0.015) and a == pytest.approx(0.5 * 1.25)
    assert o.integrate(-1, 10) is None  # before the first sample: no prior
    # a turn about the stem axis 8 mm behind the contact moves the contact sideways by r sin(a)
    D = body_motion_in_camera(0.0, 0.3, 0.008, np.eye(4))
    assert D[1, 3] == pytest.approx(0.008 * np.sin(0.3))


@pytest.mark.parametrize("plant", ["bench_20mm", "bench_16mm"])
def test_bare_stem_is_tracked_with_the_commanded_motion(plant):
    t0 = sequence.T0_NS
    ctl = Recording(setpoint_m=0.020, t0_ns=t0)
    frames = list(sequence.climb_sequence(plant, n_frames=30, fps=15.0, controller=ctl, t0_ns=t0))
    odo = CommandOdometry()
    backend = FastBackend(SlamConfig(initial_pose=tuple(frames[0].T_world_camera.ravel())))
    states, est = [], []
    fed = 0
    for f in frames:
        while fed < len(ctl.log) and ctl.log[fed][0] <= f.stamp_ns:
            odo.add(*ctl.log[fed])
            fed += 1
        frame = DepthFrame(seq=f.seq, stamp_ns=f.stamp_ns, depth=f.depth, intrinsics=f.intrinsics,
                           depth_scale=f.depth_scale)
        e = backend.process(frame, odometry=lambda a, b, T=f.T_body_camera: odo.motion(a, b, T))
        states.append((e.state.value, e.reason))
        est.append((f.stamp_ns, e.T_world_camera))
    assert all(s == "ok" for s, _ in states), states
    gt = [(f.stamp_ns, f.T_world_camera) for f in frames]
    err = evaluate(est, gt)
    climbed = np.linalg.norm(frames[-1].T_world_camera[:3, 3] - frames[0].T_world_camera[:3, 3])
    assert climbed > 0.02
    # dead reckoning along the axis: within 15 % of the climb, not the whole climb
    drift = np.linalg.norm(est[-1][1][:3, 3] - gt[-1][1][:3, 3])
    print(f"{plant}: climbed {climbed * 1e3:.1f} mm, end error {drift * 1e3:.2f} mm, ATE {err.ate_rmse_m * 1e3:.2f} mm")
    assert drift < 0.15 * climbed, (drift, climbed)
    assert err.ate_rmse_m < 0.004


def test_a_frame_waits_for_the_motor_state_that_covers_it():
    import threading
    import time

    from services.slam.odometry import CommandOdometry, OdometryConfig

    odo = CommandOdometry(OdometryConfig(sync_wait_s=5.0))
    assert odo.wait_cover(10, 0.01) is False  # no state ever: nothing to wait for
    odo.add(1_000_000_000, 0.0, 0.0)
    late = threading.Timer(0.2, lambda: odo.add(1_100_000_000, 0.0, 1.0))
    late.start()
    t0 = time.monotonic()
    assert odo.wait_cover(1_050_000_000) is True  # returned when the covering sample came
    assert time.monotonic() - t0 < 4.0
    late.join()
    # the turn commanded from 1.1 s on is in the interval's motion, not lost to a zero hold
    slide, turn = odo.integrate(1_000_000_000, 1_200_000_000)
    assert turn > 0.1
    # a stream that stopped long ago is not waited for
    assert odo.wait_cover(5_000_000_000, 5.0) is False


def test_the_turn_rate_the_bridge_reports_integrates_the_yaw():
    o = CommandOdometry()
    o.add(0, 0.0, 1.0, 0.5)        # the bridge timed this turn at 0.5 rad/s (a thick stem)
    o.add(1_000_000_000, 0.0, 0.0)  # stopped; no rate given: the nominal (irrelevant at yaw 0)
    assert o.integrate(0, 1_000_000_000)[1] == pytest.approx(0.5)
    o2 = CommandOdometry()
    o2.add(0, 0.0, 1.0)             # no rate (an older bridge): the configured nominal
    assert o2.integrate(0, 1_000_000_000)[1] == pytest.approx(1.25)
